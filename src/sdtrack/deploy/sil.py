"""Software in the loop: the one loop with the deliverable ``sdtrack_law.c`` compiled in.

:func:`run_sil` generates the law's C (:func:`sdtrack.deploy.generate`), compiles it as it
is shipped, with the strict flags (:mod:`sdtrack.engine.compiler`), and links it as the law
of the simulation's one C loop, ``engine/c/loop.c`` (the law unit ``deploy/c/sil_law.c``:
the deliverable's API on one lane), with the plant's exact hold step. The loop, not a copy
of it, supplies the sampler, the saturation, the hold and every timing rule (sample
instants, the hold split at the actuation, skipped and aborted steps, lost samples and
actuator messages). It compares every output with :func:`sdtrack.run.simulate.simulate` of
the same scenario: in LSBs of each input's type in fixed point (target: 0 at every step,
and the same overflow counts), as a relative error in floating point. The loop also
records what the law read and wrote at each step (:class:`LawRecord`), raw in fixed point:
what PIL sends the board and expects back (:mod:`sdtrack.deploy.pil`).
"""

from __future__ import annotations

import csv
import ctypes
import hashlib
import io
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.deploy.law import CLaw, generate
from sdtrack.errors import ParameterError
from sdtrack.run.results import atomic_write_text


@dataclass(frozen=True)
class LawRecord:
    """The raw values a fixed-point law read and wrote at each step of the loop (the board's
    ``sdtrack_step`` arguments), as the loop called it.

    Attributes
    ----------
    y : array (N, n)
        The sample the law read (the previous one where a sample was lost).
    ref : array (N, 2, nder, 2)
        The reference samples at ``t_k`` and ``t_{k+1}``.
    ti : array (N, n_ti) or None
        The timestamps of a timestamp-aware law (``sdtrack_set_timestamps``).
    u : array (N, p)
        The law's outputs, before the saturation.
    run : array (N,) of bool
        Whether the loop kept the step (False: an aborted or skipped overrun's).
    """

    y: np.ndarray
    ref: np.ndarray
    ti: np.ndarray | None
    u: np.ndarray
    run: np.ndarray


@dataclass
class SilResult:
    """A SIL run beside the simulation of the same scenario.

    Attributes
    ----------
    times : array (N+1,)
    inputs_c, inputs_sim : arrays (N, p)
        ``U_k`` of the compiled C and of the simulation.
    states_c, states_sim : arrays (N+1, n)
    input_names : tuple of str
    lsb : array (p,) or None
        One LSB of each input's type (fixed point).
    overflows_c, overflows_sim : dict
        Total overflow count per signal, C and simulation (fixed point).
    claw : CLaw
        The generated code.
    record : LawRecord or None
        What the law read and wrote at each step (fixed point).
    sample_states_c : array (N+1, n) or None
        The C loop's states at the actual sample instants (under timing).
    """

    times: np.ndarray
    inputs_c: np.ndarray
    inputs_sim: np.ndarray
    states_c: np.ndarray
    states_sim: np.ndarray
    input_names: tuple[str, ...]
    lsb: np.ndarray | None
    claw: CLaw
    overflows_c: dict[str, int] = field(default_factory=dict)
    overflows_sim: dict[str, int] = field(default_factory=dict)
    record: LawRecord | None = None
    sample_states_c: np.ndarray | None = None

    @property
    def fixed(self) -> bool:
        return self.lsb is not None

    def mismatch(self) -> dict[str, float]:
        """Per input: the largest ``|U_C - U_sim|`` over the run, in LSBs (fixed point) or
        relative to ``max(|U_sim|, 1)`` (floating point). NaN on either side counts unless
        both are NaN."""
        out = {}
        for j, name in enumerate(self.input_names):
            a, b = self.inputs_c[:, j], self.inputs_sim[:, j]
            both_nan = np.isnan(a) & np.isnan(b)
            with np.errstate(invalid="ignore"):
                d = np.where(both_nan, 0.0, np.abs(a - b))
            d = np.where(np.isnan(d), np.inf, d)
            if self.fixed:
                out[name] = float(np.max(d) / self.lsb[j]) if d.size else 0.0
            else:
                scale = np.maximum(np.abs(np.nan_to_num(b)), 1.0)
                out[name] = float(np.max(d / scale)) if d.size else 0.0
        return out

    @property
    def bit_true(self) -> bool:
        """Every output equal to the simulation's at every step (fixed point: 0 LSB, and the
        same overflow count for every signal)."""
        return (all(v == 0.0 for v in self.mismatch().values())
                and self.overflows_c == self.overflows_sim)

    def to_csv(self, path: str | Path) -> Path:
        """Columns ``k, t, <u>_c, <u>_sim, ...`` and the state columns of both, atomically."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        n = self.states_c.shape[1]
        w.writerow(["k", "t", *(f"{u}_{s}" for u in self.input_names for s in ("c", "sim")),
                    *(f"x{j + 1}_{s}" for j in range(n) for s in ("c", "sim"))])
        for k in range(len(self.inputs_c)):
            row = [k, repr(float(self.times[k]))]
            for j in range(len(self.input_names)):
                row += [repr(float(self.inputs_c[k, j])), repr(float(self.inputs_sim[k, j]))]
            for j in range(n):
                row += [repr(float(self.states_c[k, j])), repr(float(self.states_sim[k, j]))]
            w.writerow(row)
        return atomic_write_text(path, buf.getvalue())

    def report(self) -> str:
        """One line per input, and the overflow counts."""
        unit = "LSB" if self.fixed else "relative"
        lines = [f"{name}: max mismatch {v:.3g} {unit} over {len(self.inputs_c)} steps"
                 for name, v in self.mismatch().items()]
        if self.fixed:
            same = self.overflows_c == self.overflows_sim
            total = sum(self.overflows_c.values())
            lines.append(f"overflows: {total} in C, {sum(self.overflows_sim.values())} in the "
                         f"simulation ({'same' if same else 'different'} counts per signal)")
        return "\n".join(lines)


def run_sil(controller: Any, reference: Any, x0: Any, period: float, t_end: float, *,
            plant: Any, arithmetic: Any = None, float32: bool = False,
            workdir: str | Path | None = None, title: str = "",
            timing: Any = None, input_limits: Any = None, truth: Any = None) -> SilResult:
    """Run the generated C of ``controller`` in the one loop and compare it with
    :func:`sdtrack.run.simulate.simulate` of the same arguments.

    Parameters
    ----------
    controller, reference, x0, period, t_end, plant, arithmetic, timing, input_limits
        As for :func:`sdtrack.run.simulate.simulate` (one loop, scalar gains). With
        ``timing`` the loop follows the simulation's draws (:mod:`sdtrack.run.timing`); a
        timestamp-aware law gets the step's timestamps through ``sdtrack_set_timestamps``.
    float32 : bool
        Generate ``float`` C (floating-point laws only).
    truth : plant or Truth, optional
        The vehicle the loop integrates apart from the law's model, as for
        :func:`~sdtrack.run.simulate.simulate`: the generated C then drives the truth.
    workdir : path, optional
        Where the C and the library are written (default: a temporary folder, removed).
    """
    from sdtrack.laws.predictive import PredictiveSD
    from sdtrack.laws.registry import require
    from sdtrack.run.simulate import simulate
    from sdtrack.run.timing import perfect_table

    require(controller, "sil")
    if getattr(getattr(truth, "plant", truth), "measurement_bias", ()):
        raise ParameterError("truth: SIL cannot run a measurement bias (measurement_bias): "
                             "its C loop feeds the law the truth's states with no "
                             "measurement term; simulate() runs it, or give the truth "
                             "without measurement_bias")
    predictive = isinstance(controller, PredictiveSD)  # not traced: its solver's own C text
    if predictive:
        from sdtrack.deploy.predictive import generate_predictive, sil_loop, sil_refusal

        sil_refusal(controller, timing)
        claw = generate_predictive(controller, period, title=title, input_limits=input_limits,
                                   float32=float32)
    else:
        claw = generate(controller, plant, period, arithmetic, float32=float32, title=title)
    sim = simulate(controller, reference, x0, period, t_end, plant=plant,
                   arithmetic=arithmetic, timing=timing, input_limits=input_limits,
                   truth=truth)  # a truth the law cannot run is refused here
    n_steps, table = len(sim.times) - 1, None  # the nominal loop, unless the simulation's
    if timing is not None and not timing.perfect:  # loop follows a table: the draw, or
        table = timing.table(float(period), n_steps, 1)
    elif not predictive and claw.timing_leaves:  # perfect timing for a timestamp-aware law
        table = perfect_table(float(period), n_steps)
    with folder_for(workdir, "sdtrack-sil-") as folder:
        if predictive:
            return sil_loop(claw, folder, sim, controller, plant, reference, period, table,
                            input_limits, truth)
        return _compare(claw, folder, sim, controller, plant, reference, period, table,
                        input_limits, truth)


@contextmanager
def folder_for(workdir: str | Path | None, prefix: str) -> Iterator[Path]:
    """``workdir`` (created if need be), or a temporary folder removed afterwards."""
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
            yield Path(tmp)
        return
    folder = Path(workdir)
    folder.mkdir(parents=True, exist_ok=True)
    yield folder


def _compare(claw, folder, sim, controller, plant, reference, period, table,
             input_limits, truth=None) -> SilResult:
    from sdtrack.deploy.law import engine_law
    from sdtrack.engine.c_fixed import scalar_hold
    from sdtrack.engine.c_lanes import loop_defines
    from sdtrack.ir.columns import COLUMNS
    from sdtrack.ir.program import trace_loop
    from sdtrack.model.truth import as_truth
    from sdtrack.run.simulate import reference_grid

    lp = trace_loop(engine_law(controller, plant), plant, fixed=claw.fixed,
                    truth=as_truth(plant, truth, period))
    kernel = sil_kernel_source(scalar_hold(lp.hold, lp.hold_params, lp.n_states, lp.n_inputs),
                               loop_defines(lp, "double", "double"),
                               tuple(COLUMNS.index(c) for c in claw.timing_leaves),
                               tuple(t.lsb for t in claw.input_types))
    times = sim.times
    n_steps, n_ti = len(times) - 1, len(claw.timing_leaves)
    rec = {"y": np.zeros((n_steps, lp.n_measured)),
           "ref": np.zeros((n_steps, 2, claw.n_der, 2)),
           "ti": np.zeros((n_steps, max(n_ti, 1))), "u": np.zeros((n_steps, lp.n_inputs)),
           "run": np.zeros(n_steps)}
    ctx = SilContext(*(rec[k].ctypes.data for k in ("y", "ref", "ti", "u", "run")))
    from sdtrack.engine.run import hold_matrix

    hp = hold_matrix(lp.hold_params)  # SIL runs one loop: its row
    hp = (hp[0] if hp.ndim > 1 else hp) if hp.size else np.zeros(1)
    states, inputs, xs, counts = call_loop(
        build_loop(claw, folder, kernel), np.asarray(sim.states[0]),
        reference_grid([reference], times)[0].reshape(-1, 8), input_limits, lp.n_inputs,
        period, table, hp, len(claw.signals), ctx)
    lsb, record = None, None
    over_c: dict[str, int] = {}
    over_sim: dict[str, int] = {}
    if claw.fixed:
        record = LawRecord(*(rec[k].astype(np.int64) for k in ("y", "ref")),
                           rec["ti"].astype(np.int64) if n_ti else None,
                           rec["u"].astype(np.int64), rec["run"] > 0.5)
        lsb = np.array([t.lsb for t in claw.input_types])
        over_c = {s: int(c) for s, c in zip(claw.signals, counts, strict=True)}
        over_sim = {s: int(np.sum(sim.overflow_counts.get(s, 0))) for s in claw.signals}
    return SilResult(times, inputs, np.asarray(sim.inputs), states, np.asarray(sim.states),
                     tuple(plant.input_names), lsb, claw, over_c, over_sim, record,
                     None if table is None else xs)


def sil_kernel_source(hold: list[str], defines: list[str], ti_columns: tuple[int, ...] = (),
                      lsb: tuple[float, ...] = ()) -> str:
    """The C of a SIL loop: the plant's ``hold``, the one loop's sizes (``defines``), the
    deliverable as its law (``deploy/c/sil_law.c`` on its header, with the timing table's
    column of each timestamp and, in fixed point, each output's LSB) and
    ``sdtrack_kernel``."""
    from sdtrack import __version__
    from sdtrack.engine.c_lanes import export_lines, unit_begin, unit_end

    cols = ", ".join(str(c) for c in ti_columns)
    values = ", ".join(repr(float(v)) for v in lsb)
    lines = [f"/* Generated by sdtrack {__version__}: SIL, the one loop with the deliverable "
             "sdtrack_law.c as its law. */",
             "#include <math.h>", "#include <stdint.h>", "#include <string.h>", "",
             '#include "sdtrack_law.h"', "", *hold, "", *defines, *unit_begin(1),
             *([f"#define SIL_TI_COLUMNS {{{cols}}}"] if cols else []),
             *([f"static const double sil_lsb[N_U] = {{{values}}};"] if lsb else []),
             '#include "sil_law.c"', '#include "lane_hold.c"', *unit_end(), *export_lines((1,))]
    return "\n".join(lines) + "\n"


def build_loop(claw: Any, folder: Path, kernel: str, files: dict[str, str] | None = None,
               sources: tuple[str, ...] = (), law_flags: tuple[str, ...] = ()) -> Path:
    """Write the deliverable, the SIL loop's C (``kernel``, ``deploy/c/sil_law.c``, the one
    loop's files and ``files``) into ``folder`` and build them: ``sdtrack_law.c`` alone with
    the strict flags (and ``law_flags``), as a board builds it, then the kernel (and the
    translation units ``sources`` of ``files``) around it, into one shared library named by
    its content (a process cannot load two libraries from one path)."""
    from sdtrack.engine.c_build import PORTABLE_FLAGS, packaged_source
    from sdtrack.engine.c_lanes import LOOP_FILES
    from sdtrack.engine.compiler import HOST_FLAGS, STRICT_FLAGS, find_cc, harness_file, run_tool

    claw.write(folder)
    files = {**(files or {}), "kernel.c": kernel, "sil_law.c": harness_file("sil_law.c"),
             **{name: packaged_source(name) for name in LOOP_FILES}}
    for name, text in files.items():
        (folder / name).write_text(text, encoding="utf-8")
    cc = find_cc()
    key = hashlib.sha256("".join([claw.header, claw.source, *law_flags,
                                  *files.values()]).encode())
    lib = folder / f"libsdtrack_sil_{key.hexdigest()[:16]}.so"
    run_tool([*cc, *STRICT_FLAGS, *HOST_FLAGS, *law_flags, "-fPIC", "-c", "sdtrack_law.c",
              "-o", "sdtrack_law.o"], "compiling the generated C", folder)
    run_tool([*cc, *PORTABLE_FLAGS, "kernel.c", *sources, "sdtrack_law.o", "-o",
              lib.name, "-lm"], "compiling the SIL loop", folder)
    return lib


def call_loop(lib: Path, x0: np.ndarray, ref: np.ndarray, input_limits: Any, p: int,
              period: float, table: np.ndarray | None, hp: np.ndarray, n_signals: int,
              ctx: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One loop of a SIL library (``sdtrack_kernel``, ``engine/c/loop_export.c``) from
    ``x0`` on the reference rows ``ref (N+1, 8)``, its ``p`` inputs clipped to
    ``input_limits`` (None: none), under ``table (1, N+1, columns)`` if given: the grid
    states ``(N+1, n)``, the applied inputs ``(N, p)``, the states at the sample instants
    (timed) and the ``n_signals`` counters."""
    from sdtrack.engine.c_kernel import kernel_function

    fn = kernel_function(lib)
    n_steps, n = ref.shape[0] - 1, len(x0)
    states = np.zeros((1, n_steps + 1, n))
    states[0, 0] = x0
    inputs = np.zeros((1, n_steps, p))
    counts = np.zeros((1, max(n_signals, 1)), dtype=np.int64)
    ref8 = np.ascontiguousarray(ref, dtype=np.float64)
    par = np.zeros((1, 1))
    hp = np.ascontiguousarray(hp, dtype=np.float64)
    lim = np.ascontiguousarray(np.broadcast_to(
        np.inf if input_limits is None else np.asarray(input_limits, dtype=float), (1, p)))
    tm = np.ascontiguousarray(table, dtype=np.float64) if table is not None else np.zeros(1)
    xs = np.zeros_like(states)
    zero = np.zeros((1, 1, 2))
    start = np.ascontiguousarray(states[:, 0])
    fn(1, n_steps, start.ctypes.data, ref8.ctypes.data, 1, zero.ctypes.data,
       par.ctypes.data, 1, hp.ctypes.data, 0, lim.ctypes.data, 1, zero.ctypes.data, 0,
       float(period), states.ctypes.data, inputs.ctypes.data, 1, zero.ctypes.data, 0, 0,
       tm.ctypes.data, 1, int(table is not None), xs.ctypes.data, counts.ctypes.data,
       ctypes.byref(ctx))
    return states[0], inputs[0], xs[0], counts[0, :n_signals]


class SilContext(ctypes.Structure):
    """``sil_context`` of ``deploy/c/sil_law.c`` (the record, then the predictive law's
    preview, which a traced law's C does not have)."""

    _fields_ = [(name, ctypes.c_void_p)
                for name in ("y", "ref", "ti", "u", "run", "zref", "zvel")]
