"""Processor in the loop: the integer step on an emulated Cortex-M4.

:func:`run_pil` generates the fixed-point law, cross-compiles it for ARM Cortex-M4 (Thumb-2,
``arm-none-eabi-gcc -Os``, newlib with semihosting), links it with a start-up file, a linker
script for QEMU's ``mps2-an386`` board and a program that replays what the law read in the
one loop (:func:`sdtrack.deploy.sil.run_sil`: the loop with the same deliverable compiled in,
which records each step's raw sample, reference samples and timestamps, the raw outputs and
which steps it kept), runs it under ``qemu-system-arm`` and compares every raw output with the
loop's, bit for bit, and the overflow counts; the loop itself agrees with the simulation bit
for bit (SIL). It reports:

flash
    the program's code and constant bytes minus those of the same program with a stub law
    (so the law's share, the compiler-runtime routines it pulls in included), built as a
    board would: the integer step alone (:data:`LAW_ONLY`);
RAM
    ``sizeof(sdtrack_state)``, which the caller provides, and the law's own static data (none);
stack
    the deepest call chain from ``sdtrack_step`` in gcc's ``-fcallgraph-info=su`` report;
instructions per step
    from the SysTick count under ``-icount shift=0`` (one instruction per virtual ns, SysTick
    at the board's 25 MHz: 40 instructions per tick), an estimate to within one tick per step.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.deploy.law import CLaw
from sdtrack.engine.compiler import STRICT_FLAGS, ToolchainError, harness_file, run_tool
from sdtrack.errors import ParameterError

CROSS_GCC = "arm-none-eabi-gcc"
CROSS_SIZE = "arm-none-eabi-size"
QEMU = "qemu-system-arm"
TARGET_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-Os")
QEMU_ARGS = ("-M", "mps2-an386", "-cpu", "cortex-m4", "-nographic", "-semihosting-config",
             "enable=on,target=native", "-icount", "shift=0")
INSTRUCTIONS_PER_TICK = 40  # SysTick at 25 MHz, one instruction per ns under -icount shift=0
LAW_ONLY = ("-DSDTRACK_NO_F64", "-DSDTRACK_NO_NAMES")
"""The board build: the integer step alone (no double wrapper, no signal-name strings)."""
DEBIAN_PACKAGES = "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"


def cross_tools() -> dict[str, str]:
    """The cross compiler, ``size`` and QEMU (and newlib's semihosting specs), or a
    :class:`ToolchainError` naming what is missing and the Debian packages that provide it."""
    tools = {t: shutil.which(t) for t in (CROSS_GCC, CROSS_SIZE, QEMU)}
    missing = [t for t, path in tools.items() if path is None]
    if not missing:
        specs = run_tool([str(tools[CROSS_GCC]), "-print-file-name=rdimon.specs"],
                         "asking the cross compiler for newlib").stdout.strip()
        if not Path(specs).is_file():  # gcc-arm-none-eabi only suggests newlib
            missing.append("newlib's rdimon.specs")
    if missing:
        raise ToolchainError(f"PIL needs {', '.join(missing)} (Debian: apt-get install "
                             f"{DEBIAN_PACKAGES})")
    return {t: str(p) for t, p in tools.items()}


def cross_available() -> bool:
    """Whether :func:`cross_tools` finds everything PIL needs."""
    try:
        cross_tools()
    except ToolchainError:
        return False
    return True


@dataclass
class PilResult:
    """A PIL run: the target's raw outputs beside the one loop's, and the footprint.

    ``outputs_sim`` are the law's raw outputs in the one loop with the deliverable compiled
    in (SIL), which agrees with :func:`sdtrack.run.simulate.simulate` bit for bit when
    ``loop_bit_true``; ``overflows_sim`` its counts of the signals the integer step
    saturates (the ADC's and the reference quantizer's run on the host)."""

    outputs_target: np.ndarray  # (N, p) raw
    outputs_sim: np.ndarray  # (N, p) raw
    input_names: tuple[str, ...]
    flash_bytes: int
    state_bytes: int
    static_ram_bytes: int
    stack_bytes: int
    instructions_per_step: float
    overflows_target: dict[str, int]
    overflows_sim: dict[str, int]
    claw: CLaw
    loop_bit_true: bool = True
    fixed_point = True  # raw integer outputs, compared bit for bit

    def mismatch(self) -> dict[str, int]:
        """Per input: the largest ``|raw_target - raw_loop|`` (LSB)."""
        d = np.abs(self.outputs_target - self.outputs_sim)
        return {n: int(d[:, j].max()) if d.size else 0
                for j, n in enumerate(self.input_names)}

    @property
    def bit_true(self) -> bool:
        return (all(v == 0 for v in self.mismatch().values())
                and self.overflows_target == self.overflows_sim and self.loop_bit_true)

    @property
    def passed(self) -> bool:
        """The integer step passes only bit for bit."""
        return self.bit_true

    def report(self) -> str:
        lines = [f"{n}: max mismatch {v} LSB over {len(self.outputs_sim)} steps"
                 for n, v in self.mismatch().items()]
        same = self.overflows_target == self.overflows_sim
        lines += [f"overflow counts: {'same as' if same else 'DIFFERENT from'} the simulation",
                  "the one loop with this C (SIL): "
                  + ("bit-true against the simulation" if self.loop_bit_true
                     else "DIFFERS from the simulation"),
                  *footprint_lines(self)]
        return "\n".join(lines)


def footprint_lines(res: Any, flash_note: str = "", state_note: str = "",
                    stack_note: str = "", step_note: str = "") -> list[str]:
    """The footprint part of a PIL report (flash, RAM, stack, instructions per step), each
    line with what it counts; ``*_note`` adds to a line's parenthesis."""
    return [f"flash: {res.flash_bytes} B (the law's code and constants{flash_note}, "
            "Cortex-M4 -Os)",
            f"RAM: {res.state_bytes} B of sdtrack_state{state_note}, "
            f"{res.static_ram_bytes} B static",
            f"stack: {res.stack_bytes} B (deepest call chain from sdtrack_step{stack_note})",
            f"instructions per step: ~{res.instructions_per_step:.0f} (QEMU icount"
            f"{step_note})"]


def _c_array(name: str, ctype: str, dims: str, values: np.ndarray) -> str:
    def nest(a: np.ndarray) -> str:
        if a.ndim == 1:
            return "{" + ", ".join(str(int(v)) for v in a) + "}"
        return "{" + ", ".join(nest(b) for b in a) + "}"

    rows = ",\n    ".join(nest(v) for v in values)
    return f"static const {ctype} {name}{dims} = {{\n    {rows}}};\n"


def _stack_depth(ci: str, root: str = "sdtrack_step") -> int:
    """The deepest stack of a call chain from ``root`` in a gcc ``.ci`` call graph (bytes of
    the functions gcc reports; runtime routines without a report count 0)."""
    size = {m.group(1): int(m.group(2)) for m in re.finditer(
        r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes', ci)}
    calls: dict[str, set[str]] = {}
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci):
        calls.setdefault(m.group(1), set()).add(m.group(2))

    def deepest(f: str, seen: frozenset) -> int:
        if f in seen:  # the generated code has no recursion; guard anyway
            raise ToolchainError(f"recursion through {f} in the generated code")
        return size.get(f, 0) + max((deepest(g, seen | {f}) for g in calls.get(f, ())),
                                    default=0)

    return deepest(root, frozenset())


def run_pil(controller: Any, reference: Any, x0: Any, period: float, t_end: float, *,
            plant: Any, arithmetic: Any, workdir: str | Path | None = None,
            title: str = "", timeout: float = 120.0, input_limits: Any = None,
            timing: Any = None, float32: bool = False, truth: Any = None) -> PilResult:
    """Replay what the law read in the one loop through the generated integer step on QEMU.

    The loop is SIL's (:func:`sdtrack.deploy.sil.run_sil`: the same deliverable compiled in,
    checked against the simulation), which records at each step the raw sample the law read
    (under ``timing``, the one at the actual sample instant or the previous one when it was
    lost), the raw reference samples, a timestamp-aware law's raw timestamps, the raw
    outputs, and whether it kept the step. The board gets the same inputs, discards the state
    of the steps the loop discarded, and must give the same raw outputs and overflow counts.

    Parameters
    ----------
    controller, reference, x0, period, t_end, plant, arithmetic, timing
        As for :func:`sdtrack.run.simulate.simulate`; ``arithmetic`` must be fixed point.
    workdir : path, optional
        Where the C, the objects and the image are written (default: a temporary folder).
    timeout : float
        Seconds the emulator may run.
    float32 : bool
        The predictive law's float build on the M4's FPU (that law only).
    """
    from sdtrack.deploy.law import engine_law
    from sdtrack.ir.trace import TraceError
    from sdtrack.laws.registry import require

    require(controller, "pil")
    from sdtrack.laws.predictive import PredictiveSD

    if isinstance(controller, PredictiveSD):  # not traced: its solver's own C text
        from sdtrack.deploy.predictive import run_predictive_pil

        return run_predictive_pil(controller, reference, x0, period, t_end, plant=plant,
                                  input_limits=input_limits, timing=timing, workdir=workdir,
                                  title=title, timeout=max(timeout, 600.0), float32=float32,
                                  truth=truth)
    if float32:
        raise ParameterError("float32=True (--float32): PIL runs the integer-only step of "
                             "this law; float32 applies to the predictive law only")
    try:
        engine_law(controller, plant)  # a traced law, or why there is no C for it
    except TraceError as err:
        raise ParameterError(f"PIL runs the generated step of a traced law: {err}") from None
    if arithmetic is None:
        raise ParameterError("PIL runs the integer-only step: give a fixed-point scenario "
                             "(arithmetic = 'fixed'; the laws sd and cthold)")
    from sdtrack.deploy.sil import folder_for, run_sil

    tools = cross_tools()
    with folder_for(workdir, "sdtrack-pil-") as folder:
        sil = run_sil(controller, reference, x0, period, t_end, plant=plant,
                      arithmetic=arithmetic, input_limits=input_limits, timing=timing,
                      title=title, workdir=folder / "sil", truth=truth)
        rec = sil.record
        # The ADC and the reference quantizer run on the host (sdtrack_quantize in the
        # loop): the target counts what the integer step itself saturates.
        over_loop = {s: 0 if s.startswith(("measurement.", "reference.", "timing.")) else c
                     for s, c in sil.overflows_c.items()}
        img = build_and_run(folder, tools, sil.claw, board_data(rec), "pil_main.c", timeout)
    rows = [list(map(int, m.group(1).split())) for m in re.finditer(r"^u (.+)$", img.out,
                                                                     re.M)]
    got = np.array([row[1:] for row in rows], dtype=np.int64).reshape(-1, sil.claw.n_inputs)
    if got.shape != rec.u.shape:
        raise ToolchainError(f"the emulated program printed {len(got)} of {len(rec.u)} "
                             f"steps: {img.out.strip().splitlines()[-1:]}")
    counts = list(map(int, re.search(r"^overflows(.*)$", img.out, re.M).group(1).split()))
    return PilResult(got, rec.u, tuple(plant.input_names), img.flash_bytes,
                     img.value("state"), img.static_ram_bytes, img.stack_bytes,
                     img.value("ticks") * INSTRUCTIONS_PER_TICK / len(rec.u),
                     dict(zip(sil.claw.signals, counts, strict=True)), over_loop, sil.claw,
                     sil.bit_true)


def board_data(rec: Any) -> str:
    """``pil_data.h``: what the loop's law read at each step (the raw samples, reference
    samples and timestamps of a :class:`~sdtrack.deploy.sil.LawRecord`) and, where the loop
    discarded a step's state (an aborted or skipped overrun), which steps it kept."""
    text = (f"#define PIL_STEPS {len(rec.y)}\n"
            + _c_array("pil_y", "sdtrack_raw", "[PIL_STEPS][SDTRACK_NX]", rec.y)
            + _c_array("pil_ref", "sdtrack_raw", "[PIL_STEPS][2][SDTRACK_NDER][SDTRACK_NZ]",
                       rec.ref))
    if not rec.run.all():
        text = ("#define PIL_TIMED 1\n" + text
                + "static const unsigned char pil_run[PIL_STEPS] = {"
                + ", ".join(str(int(v)) for v in rec.run) + "};\n")
    if rec.ti is not None:
        text += _c_array("pil_ti", "sdtrack_raw", "[PIL_STEPS][SDTRACK_NTI]", rec.ti)
    return text


@dataclass(frozen=True)
class Image:
    """A PIL image built and run: the emulator's output and the law's footprint."""

    out: str
    flash_bytes: int
    static_ram_bytes: int
    stack_bytes: int

    def value(self, tag: str) -> int:
        """The number the program printed after ``tag``."""
        return int(re.search(rf"^{tag} (-?\d+)", self.out, re.M).group(1))


def build_and_run(folder: Path, tools: dict[str, str], claw: Any, data: str, main: str,
                  timeout: float, target: tuple[str, ...] = TARGET_FLAGS,
                  startup: str = "pil_startup.c", law_flags: tuple[str, ...] = LAW_ONLY,
                  defines: tuple[str, ...] = (), libs: tuple[str, ...] = ()) -> Image:
    """Cross-compile the deliverable (strict flags, ``law_flags``), the start-up and the PIL
    program ``main`` on ``data`` (``pil_data.h``) for ``target``, link the image and the
    same image with a stub law (``-DPIL_NO_LAW``, the flash baseline), measure the law and
    run the image under QEMU."""
    claw.write(folder)
    for name in (main, "pil_startup.c", "pil_startup_fpu.c", "pil_cortex_m4.ld"):
        (folder / name).write_text(harness_file(name), encoding="utf-8")
    (folder / "pil_data.h").write_text(data, encoding="utf-8")
    gcc = tools[CROSS_GCC]
    harness = [gcc, *target, "-std=gnu99", "-Wall", "-ffunction-sections", *defines, "-c"]
    run_tool([gcc, *target, *STRICT_FLAGS, *law_flags, *defines, "-ffunction-sections",
              "-fstack-usage", "-fcallgraph-info=su", "-c", "sdtrack_law.c", "-o",
              "sdtrack_law.o"], "cross-compiling the generated C", folder)
    run_tool([*harness, startup, "-o", "pil_startup.o"], "cross-compiling the start-up",
             folder)
    run_tool([*harness, main, "-o", "pil_main.o"], "cross-compiling the PIL program", folder)
    run_tool([*harness, "-DPIL_NO_LAW", main, "-o", "pil_stub.o"],
             "cross-compiling the PIL baseline", folder)
    link = [gcc, *target, "--specs=rdimon.specs", "-T", "pil_cortex_m4.ld",
            "-Wl,--gc-sections"]
    run_tool([*link, "pil_startup.o", "pil_main.o", "sdtrack_law.o", "-o", "pil.elf", *libs],
             "linking the PIL image", folder)
    run_tool([*link, "pil_startup.o", "pil_stub.o", "-o", "pil_stub.elf", *libs],
             "linking the PIL baseline", folder)
    flash = _flash(tools, folder / "pil.elf") - _flash(tools, folder / "pil_stub.elf")
    static = _ram(tools, folder / "sdtrack_law.o")
    stack = _stack_depth((folder / "sdtrack_law.ci").read_text(encoding="utf-8"))
    out = run_tool([tools[QEMU], *QEMU_ARGS, "-kernel", "pil.elf"], "running the emulator",
                   folder, timeout=timeout).stdout
    return Image(out, flash, static, stack)


def _sizes(tools, path: Path) -> tuple[int, int, int]:
    proc = run_tool([tools[CROSS_SIZE], str(path)], "measuring the image")
    text, data, bss = (int(v) for v in proc.stdout.strip().splitlines()[1].split()[:3])
    return text, data, bss


def _flash(tools, path: Path) -> int:
    text, data, _ = _sizes(tools, path)
    return text + data


def _ram(tools, path: Path) -> int:
    _, data, bss = _sizes(tools, path)
    return data + bss
