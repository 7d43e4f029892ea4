"""Software in the loop: the generated C, compiled on the host, in closed loop with the plant.

:func:`run_sil` generates the law's C (:func:`sdtrack.codegen.generate`), compiles it with
the strict flags (:mod:`sdtrack.codegen.build`) into a shared library, and runs it through
ctypes against sdtrack's plant (the same compiled hold step the simulation uses) for the
whole horizon. It compares every output with the Python simulation of the same scenario:
in LSBs of each input's type in fixed point (target: 0 at every step), as a relative error
in floating point.
"""

from __future__ import annotations

import csv
import ctypes
import io
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.codegen.build import compile_shared, load_library
from sdtrack.codegen.law import CLaw, generate
from sdtrack.results import atomic_write_text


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
            workdir: str | Path | None = None, title: str = "") -> SilResult:
    """Run the generated C of ``controller`` in closed loop and compare it with
    :func:`sdtrack.simulate.simulate` of the same arguments.

    Parameters
    ----------
    controller, reference, x0, period, t_end, plant, arithmetic
        As for :func:`sdtrack.simulate.simulate` (one loop, scalar gains).
    float32 : bool
        Generate ``float`` C (floating-point laws only).
    workdir : path, optional
        Where the C and the library are written (default: a temporary folder, removed).
    """
    from sdtrack.engine.run import compiled_hold
    from sdtrack.simulate import reference_grid, simulate

    sim = simulate(controller, reference, x0, period, t_end, plant=plant,
                   arithmetic=arithmetic)
    claw = generate(controller, plant, period, arithmetic, float32=float32, title=title)
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="sdtrack-sil-") as tmp:
            return _closed_loop(claw, Path(tmp), sim, plant, reference, period,
                                compiled_hold, reference_grid)
    folder = Path(workdir)
    folder.mkdir(parents=True, exist_ok=True)
    return _closed_loop(claw, folder, sim, plant, reference, period, compiled_hold,
                        reference_grid)


def _closed_loop(claw, folder, sim, plant, reference, period, compiled_hold,
                 reference_grid) -> SilResult:
    claw.write(folder)
    lib = load_library(compile_shared(folder))
    size = lib.sdtrack_sil_state_size()
    state = ctypes.create_string_buffer(size)
    lib.sdtrack_init(state)
    times = sim.times
    n_steps = len(times) - 1
    ref = np.ascontiguousarray(reference_grid([reference], times)[0, :, :claw.n_der, :])
    hold = compiled_hold(plant)
    x = np.array(sim.states[0], dtype=float)
    states = np.empty((n_steps + 1, claw.n_states))
    states[0] = x
    inputs = np.empty((n_steps, claw.n_inputs))
    y = np.empty(claw.n_states)
    r = np.empty((2, claw.n_der, 2))
    u = np.empty(claw.n_inputs)
    dbl = ctypes.POINTER(ctypes.c_double)
    py, pr, pu = (a.ctypes.data_as(dbl) for a in (y, r, u))
    for k in range(n_steps):
        y[:] = x
        r[0], r[1] = ref[k], ref[k + 1]
        lib.sdtrack_step_f64(state, py, pr, pu)
        inputs[k] = u
        x = np.asarray(hold(tuple(x), tuple(u), float(period)), dtype=float)
        states[k + 1] = x
    lsb = None
    over_c: dict[str, int] = {}
    over_sim: dict[str, int] = {}
    if claw.fixed:
        lsb = np.array([t.lsb for t in claw.input_types])
        off = lib.sdtrack_sil_overflows_offset()
        counts = np.frombuffer(state.raw[off:off + 4 * len(claw.signals)], dtype=np.uint32)
        over_c = {s: int(c) for s, c in zip(claw.signals, counts, strict=True)}
        over_sim = {s: int(np.sum(sim.overflow_counts.get(s, 0))) for s in claw.signals}
    return SilResult(times, inputs, np.asarray(sim.inputs), states, np.asarray(sim.states),
                     tuple(plant.input_names), lsb, claw, over_c, over_sim)
