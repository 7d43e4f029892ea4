"""Software in the loop: the generated C, compiled on the host, in closed loop with the plant.

:func:`run_sil` generates the law's C (:func:`sdtrack.deploy.generate`), compiles it with
the strict flags (:mod:`sdtrack.engine.compiler`) into a shared library, and runs it through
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

from sdtrack.deploy.law import CLaw, generate
from sdtrack.engine.compiler import compile_shared, load_library
from sdtrack.run.results import atomic_write_text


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
            workdir: str | Path | None = None, title: str = "",
            timing: Any = None, input_limits: Any = None) -> SilResult:
    """Run the generated C of ``controller`` in closed loop and compare it with
    :func:`sdtrack.run.simulate.simulate` of the same arguments.

    Parameters
    ----------
    controller, reference, x0, period, t_end, plant, arithmetic, timing, input_limits
        As for :func:`sdtrack.run.simulate.simulate` (one loop, scalar gains; the plant gets
        ``clip(U_k, -L, L)``, as the simulation's saturation). With ``timing``
        the loop follows the same draws (:mod:`sdtrack.run.timing`): sample instants, the hold
        split at the actuation, skipped or aborted steps (the C state is restored, as the
        simulation discards it), lost samples and actuator messages; a timestamp-aware law
        gets the step's timestamps through ``sdtrack_set_timestamps``.
    float32 : bool
        Generate ``float`` C (floating-point laws only).
    workdir : path, optional
        Where the C and the library are written (default: a temporary folder, removed).
    """
    from sdtrack.laws.registry import require
    from sdtrack.run.simulate import simulate

    require(controller, "sil")
    from sdtrack.laws.predictive import PredictiveSD

    if isinstance(controller, PredictiveSD):  # not traced: its solver's own C text
        from sdtrack.deploy.predictive import run_predictive_sil

        return run_predictive_sil(controller, reference, x0, period, t_end, plant=plant,
                                  input_limits=input_limits, timing=timing, workdir=workdir,
                                  title=title, float32=float32)
    sim = simulate(controller, reference, x0, period, t_end, plant=plant,
                   arithmetic=arithmetic, timing=timing, input_limits=input_limits)
    limits = (np.full(len(plant.input_names), np.inf) if input_limits is None
              else np.broadcast_to(np.asarray(input_limits, dtype=float),
                                   (len(plant.input_names),)))
    claw = generate(controller, plant, period, arithmetic, float32=float32, title=title)
    table = None
    if timing is not None and not timing.perfect:
        table = timing.table(float(period), len(sim.times) - 1, 1)[0]
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="sdtrack-sil-") as tmp:
            return _closed_loop(claw, Path(tmp), sim, plant, reference, period, table,
                                limits)
    folder = Path(workdir)
    folder.mkdir(parents=True, exist_ok=True)
    return _closed_loop(claw, folder, sim, plant, reference, period, table, limits)


class _Board:
    """The compiled law through ctypes: the step on a sample, state saved and restored."""

    def __init__(self, claw: CLaw, folder: Path, period: float, n_steps: int) -> None:
        from sdtrack.ir.columns import COLUMNS
        from sdtrack.run.timing import perfect_table

        claw.write(folder)
        self.lib = lib = load_library(compile_shared(folder))
        self.state = ctypes.create_string_buffer(lib.sdtrack_sil_state_size())
        lib.sdtrack_init(self.state)
        self.claw = claw
        dbl = ctypes.POINTER(ctypes.c_double)
        self.y = np.empty(claw.n_states)
        self.r = np.empty((2, claw.n_der, 2))
        self.u = np.empty(claw.n_inputs)
        self.ti = np.empty(max(len(claw.timing_leaves), 1))
        self.ptr = [a.ctypes.data_as(dbl) for a in (self.y, self.r, self.u, self.ti)]
        self.cols = [COLUMNS.index(c) for c in claw.timing_leaves]
        if self.cols:
            lib.sdtrack_set_timestamps.argtypes = [ctypes.c_void_p, dbl]
        self.perfect = perfect_table(float(period), n_steps)[0]
        self.off = lib.sdtrack_sil_overflows_offset()

    def step(self, y, r_now, r_next, row) -> np.ndarray:
        """U_k of the law on this sample (``row``: the step's timing row, None: perfect)."""
        self.y[:] = y
        self.r[0], self.r[1] = r_now, r_next
        if self.cols:
            self.ti[:len(self.cols)] = row[self.cols]
            self.lib.sdtrack_set_timestamps(self.state, self.ptr[3])
        self.lib.sdtrack_step_f64(self.state, self.ptr[0], self.ptr[1], self.ptr[2])
        return self.u.copy()

    def discard_since(self, saved: bytes) -> None:
        """Restore the law's state to ``saved``, keeping the overflow counts (the simulation
        counts the saturations of a discarded step too)."""
        n = 4 * len(self.claw.signals) if self.claw.fixed else 0
        counts = self.state.raw[self.off:self.off + n]
        ctypes.memmove(self.state, saved, len(saved))
        if n:
            ctypes.memmove(ctypes.addressof(self.state) + self.off, counts, n)

    def counts(self) -> np.ndarray:
        n = len(self.claw.signals)
        return np.frombuffer(self.state.raw[self.off:self.off + 4 * n], dtype=np.uint32)


def _closed_loop(claw, folder, sim, plant, reference, period, table, limits) -> SilResult:
    from sdtrack.engine.run import reference_hold
    from sdtrack.run.simulate import reference_grid

    times = sim.times
    n_steps = len(times) - 1
    board = _Board(claw, folder, period, n_steps)
    ref = np.ascontiguousarray(reference_grid([reference], times)[0, :, :claw.n_der, :])
    hold = reference_hold(plant)
    x0 = np.array(sim.states[0], dtype=float)
    if table is None:
        states, inputs = _nominal(board, hold, x0, ref, period, n_steps, limits)
    else:
        states, inputs = _timed(board, hold, x0, ref, period, n_steps, table, limits)
    lsb = None
    over_c: dict[str, int] = {}
    over_sim: dict[str, int] = {}
    if claw.fixed:
        lsb = np.array([t.lsb for t in claw.input_types])
        over_c = {s: int(c) for s, c in zip(claw.signals, board.counts(), strict=True)}
        over_sim = {s: int(np.sum(sim.overflow_counts.get(s, 0))) for s in claw.signals}
    return SilResult(times, inputs, np.asarray(sim.inputs), states, np.asarray(sim.states),
                     tuple(plant.input_names), lsb, claw, over_c, over_sim)


def _clip(u: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """The actuator saturation, as ``array_math.clip`` (NaN passes)."""
    m = np.where(-limits > u, -limits, u)
    return np.where(limits < m, limits, m)


def _nominal(board, hold, x, ref, period, n_steps, limits):
    states = np.empty((n_steps + 1, len(x)))
    inputs = np.empty((n_steps, board.claw.n_inputs))
    states[0] = x
    for k in range(n_steps):
        u = _clip(board.step(x, ref[k], ref[k + 1], board.perfect[k]), limits)
        inputs[k] = u
        x = np.asarray(hold(tuple(x), tuple(u), float(period)), dtype=float)
        states[k + 1] = x
    return states, inputs


def _timed(board, hold, x, ref, period, n_steps, tm, limits):
    """The timed loop of :mod:`sdtrack.engine.codegen` (``_timed_lines``) around the C step,
    on the same timing table: a second implementation of its event order."""
    from sdtrack.ir.columns import COLUMNS

    c = {name: j for j, name in enumerate(COLUMNS)}
    period = float(period)  # as the table was built
    states = np.empty((n_steps + 1, len(x)))
    inputs = np.empty((n_steps, board.claw.n_inputs))

    def h(x0, u, tau):
        return np.asarray(hold(tuple(x0), tuple(u), float(tau)), dtype=float)

    def clip(u):
        return _clip(u, limits)

    states[0] = x
    y = x.copy()
    q = clip(board.step(y, ref[0], ref[1], tm[0]))  # the pending output
    a = q.copy()  # the applied input: U_0 until the first actuation
    glo = 1  # the next grid instant to write
    for k in range(n_steps):
        tk = tm[k]
        if k > 0:
            if tk[c["pre"]] > 0.5:
                a = q
            if tk[c["fresh"]] > 0.5:
                y = x.copy()
            saved = board.state.raw
            u = board.step(y, ref[k], ref[k + 1], tk)
            if tk[c["run"]] > 0.5:
                q = clip(u)
            else:
                board.discard_since(saved)
        xa, aa = x, a
        x = h(x, a, tk[c["d1"]])
        xb = x
        if tk[c["apply"]] > 0.5:
            a = q
        x = h(x, a, tk[c["d2"]])

        def segment(tau, tk=tk, xa=xa, aa=aa, xb=xb, a=a):
            inb = tau >= tk[c["d1"]]
            return h(xb if inb else xa, a if inb else aa, tau - tk[c["d1"]] if inb else tau)

        # every grid instant g T before the next sample, s_{k+1} (the loop's own test)
        while glo <= n_steps and (glo - k - 1) * period - tm[k + 1, c["offset"]] < 0.0:
            states[glo] = segment((glo - k) * period - tk[c["offset"]])
            glo += 1
        inputs[k] = a
    tf = 0.0 * tm[n_steps, c["offset"]]  # after the last sample: held instant to instant
    for g in range(glo, n_steps + 1):
        tau = (g - n_steps) * period - tm[n_steps, c["offset"]]
        x = states[g] = h(x, a, tau - tf)
        tf = tau
    return states, inputs
