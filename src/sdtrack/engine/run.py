"""Running a traced loop on a batch: compiled C, or on numpy (the reference engine).

:func:`run_batch` fills ``states (B, N+1, n)`` (``states[:, 0]`` given) and
``inputs (B, N, p)`` for every arithmetic. What an arithmetic changes is only what it feeds
the one loop of :mod:`sdtrack.engine.codegen`: float64 passes the reference and the
parameters as they are; fixed point passes them quantized, with its type layout and the
scale of one output LSB.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from sdtrack.engine import cache, codegen
from sdtrack.errors import ParameterError
from sdtrack.fixed.fixed import FixedPoint, Overflow, output_scale, overflow_error, quantize_inputs
from sdtrack.ir.program import LoopProgram, trace_loop

ENGINES = ("auto", "numpy", "c", "c-vector")
REMOVED_ENGINES = {"numba": "engine='numba' is gone: the C engine ('c', the default where a C "
                            "compiler works, or zig cc from the ziglang wheel) gives its bits, "
                            "and 'numpy' runs the same loop without a compiler"}


def kernel_module(lp: LoopProgram, flavour: str) -> ModuleType:
    """The generated module of ``lp`` in ``flavour``, from the disk cache."""
    mod = lp.modules.get(flavour)
    if mod is None:
        mod = lp.modules[flavour] = cache.load(codegen.module_source(lp, flavour))
    return mod


def check_engine(engine: Any) -> str:
    """``engine`` if it is one of :data:`ENGINES`, else a :class:`ParameterError` naming them
    (and what replaced a removed one)."""
    if isinstance(engine, str) and engine in REMOVED_ENGINES:
        raise ParameterError(REMOVED_ENGINES[engine])
    if not isinstance(engine, str) or engine not in ENGINES:
        raise ParameterError(f"engine must be one of {ENGINES}, got {engine!r}")
    return engine


def c_refusal(lp: LoopProgram) -> str | None:
    """Why the C engine cannot run ``lp`` (None: it can): the one message of the first extern
    it calls that has no C form (:func:`sdtrack.ir.externs.no_c_form`)."""
    from sdtrack.ir import externs

    for name in lp.externs:
        ext = externs.get(name)
        if ext.c_symbol is None:
            return externs.no_c_form(ext)
    return None


def check_loop_engine(lp: LoopProgram, engine: str) -> None:
    """Refuse ``engine="c"``/``"c-vector"`` for a loop the C engine cannot run, with
    :func:`c_refusal`'s message, before any work (``"auto"`` runs it on numpy)."""
    why = c_refusal(lp) if engine in ("c", "c-vector") else None
    if why is not None:
        raise ParameterError(f"engine={engine!r}: {why}")


@dataclass
class Tracking:
    """What a metrics-only run folds its metrics into (None: full trajectories kept)."""

    ref_pos: np.ndarray  # (R, N+1, 2) float64 reference positions
    acc: np.ndarray  # (B, 5 + p) accumulators, see engine.array_math.track_state
    steady_k: int  # first step of the steady-state window

    @classmethod
    def start(cls, ref: np.ndarray, n_loops: int, n_inputs: int, steady_k: int) -> Tracking:
        acc = np.zeros((n_loops, 5 + n_inputs))
        acc[:, 3] = np.inf  # min speed
        return cls(np.ascontiguousarray(ref[:, :, 0, :]), acc, steady_k)

    def metrics(self, n_samples: int) -> dict[str, np.ndarray]:
        """The metrics of :func:`sdtrack.run.metrics.tracking_metrics` from the accumulators
        (the RMS sums sequentially, so it may differ from the full run's in the last ulp)."""
        a = self.acc
        with np.errstate(over="ignore", invalid="ignore"):
            out = {"rms_error_m": np.sqrt(a[:, 0] / n_samples),
                   "max_error_after_2s_m": a[:, 1], "final_error_m": a[:, 2]}
        for j in range(a.shape[1] - 5):
            out[f"max_abs_u{j + 1}"] = a[:, 5 + j]
        out["min_speed"] = a[:, 3]
        return out

    @property
    def diverged(self) -> np.ndarray:
        return self.acc[:, 4] > 0


_NO_TRACKING = Tracking(np.zeros((1, 1, 2)), np.zeros((1, 1)), 0)


@dataclass
class Feed:
    """The arrays one run passes to the loop (see :func:`sdtrack.engine.codegen`)."""

    ref: np.ndarray  # (R, N+1, 4, 2), float64 or raw int64
    params: np.ndarray  # (B or 1, n_params), float64 or raw int64
    p_init: np.ndarray  # fixed-point layouts (int64; empty in float)
    p_step: np.ndarray
    hold_params: np.ndarray  # float64 parameters of the hold: (n_hp,) shared, (B, n_hp) per loop
    out_scale: np.ndarray  # (p,)


def hold_matrix(hold_params: tuple[tuple[str, Any], ...]) -> np.ndarray:
    """The values of a hold's parameters (a :class:`LoopProgram`'s ``hold_params``):
    ``(n_hp,)`` when every loop shares them, else ``(B, n_hp)``, a row per loop (a truth's
    per-loop values, in the batch's C order)."""
    values = [np.asarray(v, dtype=float) for _, v in hold_params]
    sizes = {v.size for v in values if v.ndim}
    if not sizes:
        return np.array(values, dtype=float)
    n = sizes.pop()
    return np.stack([np.broadcast_to(v.ravel(), (n,)) for v in values], axis=1)


def parameter_matrix(lp: LoopProgram, law_params: dict[str, np.ndarray],
                     batch: tuple[int, ...]) -> np.ndarray:
    """Per-loop parameters ``(B, n_params)`` (or ``(1, n_params)`` when all loops share
    them): the law's by name, then the plant's."""
    cols = [np.asarray(law_params[name], dtype=float) for name in lp.law_params]
    shared = all(c.ndim == 0 for c in cols)
    n = 1 if shared else int(np.prod(batch))
    out = np.empty((n, len(lp.param_names)))
    for j, c in enumerate(cols):
        out[:, j] = c if shared else np.broadcast_to(c, batch).ravel()
    for j, (_, value) in enumerate(lp.plant_params):
        out[:, len(cols) + j] = value
    return out


def feed(lp: LoopProgram, fx: FixedPoint | None, ref: np.ndarray, params: np.ndarray,
         counts: np.ndarray) -> Feed:
    """What ``fx`` (None: float64) feeds the loop; fixed-point inputs count their overflows
    in ``counts``."""
    hold = hold_matrix(lp.hold_params)
    if fx is None:
        empty = np.zeros(1, dtype=np.int64)
        return Feed(ref, params, empty, empty, hold, np.ones(lp.n_inputs))
    fx.table.check_signals(lp.signals)
    lay_init, lay_step = codegen.layouts(lp, fx.table, fx.cordic_iterations)
    ref_raw, params_raw = quantize_inputs(fx, lp.signal_index, ref, params, lp.param_names,
                                          counts)
    return Feed(ref_raw, params_raw, lay_init.params, lay_step.params, hold,
                output_scale(fx, _input_names(lp)))


def _input_names(lp: LoopProgram) -> tuple[str, ...]:
    ins = lp.init.instructions
    return tuple(ins[o].signal for o in lp.init.outputs[:lp.n_inputs])


def _timing_rows(lp: LoopProgram, timing: np.ndarray | None, period: float,
                 n_steps: int) -> np.ndarray | None:
    """The timing table the loop follows: the given one; perfect timing for a law that reads
    timing leaves; None (the nominal loop) otherwise."""
    if timing is None and lp.timing_leaves:
        from sdtrack.run.timing import perfect_table

        return perfect_table(period, n_steps)
    return timing


def _sample_states(lp: LoopProgram, sample_states: np.ndarray | None,
                   n_loops: int) -> np.ndarray:
    return (sample_states if sample_states is not None
            else np.empty((n_loops, 1, lp.n_states)))


def run_reference(lp: LoopProgram, f: Feed, states, inputs, cnt, noise, limits,
                  period: float, flavour: str = "numpy",
                  tracking: Tracking | None = None,
                  timing: np.ndarray | None = None,
                  sample_states: np.ndarray | None = None) -> None:
    """All loops at once on numpy arrays (the batch as the last axis), the same loop text.

    ``cnt`` is the counter array as the primitives index it: ``(n_signals, B)`` overflow
    counters, or ``(n_signals, 2)`` ranges for ``flavour = "record"``.
    """
    noisy = noise is not None
    w = noise.transpose(1, 2, 0) if noisy else None
    tr = tracking or _NO_TRACKING
    timing = _timing_rows(lp, timing, period, f.ref.shape[1] - 1)
    tm = None
    if timing is not None:  # one table per loop along the batch axis
        tm = np.broadcast_to(timing, (states.shape[0], *timing.shape[1:])).transpose(1, 2, 0)
    with np.errstate(all="ignore"):
        kernel_module(lp, flavour).run_loop(
            states.transpose(1, 2, 0), inputs.transpose(1, 2, 0), f.ref.transpose(1, 2, 3, 0),
            tr.ref_pos.transpose(1, 2, 0), tr.acc.T, f.params.T, f.p_init, f.p_step,
            f.hold_params.T, cnt, w, limits.T, f.out_scale, float(period), noisy,
            tracking is not None, tr.steady_k, tm, tm is not None,
            _sample_states(lp, sample_states, states.shape[0]).transpose(1, 2, 0))


def run_batch(controller: Any, plant: Any, fx: FixedPoint | None, engine: str,
              states: np.ndarray, inputs: np.ndarray, ref: np.ndarray,
              law_params: dict[str, np.ndarray], batch: tuple[int, ...], period: float,
              times: np.ndarray, noise: np.ndarray | None,
              limits: np.ndarray,
              tracking: Tracking | None = None,
              timing: np.ndarray | None = None,
              sample_states: np.ndarray | None = None,
              truth: Any = None) -> tuple[LoopProgram, np.ndarray]:
    """Run every loop; returns the program and the counts ``(B, n_signals + n_counters)``:
    the overflow counts per signal, then the status counters of its externs
    (``lp.counters``).
    With ``tracking``, ``states``/``inputs`` may be rings of 2 and 1 steps; ``timing`` is the
    per-loop table of :func:`sdtrack.run.timing.timing_table` (None: perfect timing), and
    ``sample_states`` (if given) receives the states at its actual sample instants. With
    ``truth`` (a :class:`~sdtrack.model.truth.Truth`) the loop integrates it: ``states`` are
    the truth's, ``noise`` is on the model's states the law samples."""
    lp = trace_loop(controller, plant, fixed=fx is not None, truth=truth)
    check_loop_engine(lp, engine)
    counts = np.zeros((states.shape[0], len(lp.signals) + len(lp.counters)), dtype=np.int64)
    f = feed(lp, fx, ref, parameter_matrix(lp, law_params, batch), counts)
    x0 = states[:, 0].copy()
    if engine == "auto":
        import os

        from sdtrack.engine.c_build import ENGINE_VAR, auto_engine

        engine = auto_engine()
        forced = os.environ.get(ENGINE_VAR, "") == "c"  # no fallback: say why C cannot run
        if forced:
            check_loop_engine(lp, "c")
        elif engine == "c" and c_refusal(lp) is not None:
            engine = "numpy"  # an extern without a C form: the reference engine runs it
        if engine == "c" and not _run_c(lp, f, states, inputs, noise, limits, period,
                                        tracking, fx, controller, plant, counts, timing,
                                        sample_states, fall_back=not forced):
            engine = "numpy"
    elif engine in ("c", "c-vector"):
        _run_c(lp, f, states, inputs, noise, limits, period, tracking, fx, controller, plant,
               counts, timing, sample_states, vector=engine == "c-vector")
    if engine == "numpy":
        run_reference(lp, f, states, inputs, counts.T, noise, limits, period,
                      tracking=tracking, timing=timing, sample_states=sample_states)
    if fx is not None and fx.on_overflow == "error" and counts.any():
        _raise_first_overflow(lp, fx, f, x0, noise, limits, period, times, counts, ref,
                              timing)
    return lp, counts


def _run_c(lp, f, states, inputs, noise, limits, period, tracking, fx, controller, plant,
           counts, timing, sample_states, fall_back: bool = False,
           vector: bool = False) -> bool:
    """Run every loop on the C engine. With ``fall_back``, return False instead of raising
    when it cannot build or load this loop (no working compiler, a hold step it cannot
    write, a cache folder the loader may not map): the caller then runs the numpy
    reference engine, which runs it or names what it cannot run."""
    import os

    from sdtrack.engine import c_build
    from sdtrack.engine.c_kernel import run_c
    from sdtrack.engine.compiler import ToolchainError
    from sdtrack.ir.trace import TraceError

    threads = (os.cpu_count() or 1) if states.shape[0] >= c_build.PARALLEL_FROM else 1
    try:
        run_c(lp, f, states, inputs, noise, limits, period, tracking, threads,
              fixed=None if fx is None else (controller, plant, fx), counts=counts,
              timing=_timing_rows(lp, timing, period, f.ref.shape[1] - 1),
              sample_states=sample_states, vector=vector)
    except (ToolchainError, TraceError, OSError):
        if not fall_back:
            raise
        return False
    return True


def _raise_first_overflow(lp, fx, f, x0, noise, limits, period, times, counts, ref,
                          timing=None):
    """Re-run the first loop that overflowed with the raising primitives, which name the
    signal and value; the step is where that loop's inputs stop."""
    b = int(np.flatnonzero(counts.any(axis=1))[0])
    one = slice(b, b + 1)
    st = np.empty((1, len(times), lp.n_states))
    st[:, 0] = x0[b]
    u = np.full((1, len(times) - 1, lp.n_inputs), np.nan)
    sub = Feed(f.ref[one] if f.ref.shape[0] > 1 else f.ref,
               f.params[one] if f.params.shape[0] > 1 else f.params, f.p_init, f.p_step,
               f.hold_params[one] if f.hold_params.ndim > 1 else f.hold_params, f.out_scale)
    cnt = np.zeros((len(lp.signals), 1), dtype=np.int64)
    lim = limits[one] if limits.shape[0] > 1 else limits
    try:
        tm = None if timing is None else timing[one] if timing.shape[0] > 1 else timing
        run_reference(lp, sub, st, u, cnt, None if noise is None else noise[one], lim, period,
                      flavour="strict", timing=tm)
    except Overflow as ov:
        k = int(np.argmax(np.isnan(u[0, :, 0]))) if np.isnan(u[0, :, 0]).any() else 0
        raise overflow_error(fx, lp.signals[ov.slot], k, float(times[k]), b,
                             ov.target_units) from None
    # A reference or parameter overflowed (quantized before the loop): name it, with the
    # first sample of the reference that does not fit (a parameter is used from k = 0).
    slot = int(np.flatnonzero(counts[b])[0])
    signal = lp.signals[slot]
    k, value = 0, float("nan")
    if signal.startswith("reference."):
        from sdtrack.fixed.fixedtypes import float_to_raw
        from sdtrack.ir.program import REFERENCE_DERIVATIVES

        _, deriv, comp = signal.split(".")
        series = ref[min(b, ref.shape[0] - 1), :, REFERENCE_DERIVATIVES.index(deriv),
                     int(comp) - 1]
        flags = np.asarray(float_to_raw(series, fx.table[signal])[1])
        k = int(np.argmax(flags))
        value = float(np.ldexp(series[k], fx.table[signal].fraction_length))
    raise overflow_error(fx, signal, k, float(times[k]), b, value)


def record_ranges(controller: Any, plant: Any, states: np.ndarray, inputs: np.ndarray,
                  ref: np.ndarray, law_params: dict[str, np.ndarray], batch: tuple[int, ...],
                  period: float,
                  timing: np.ndarray | None = None,
                  truth: Any = None, noise: np.ndarray | None = None,
                  limits: np.ndarray | None = None) -> dict[str, tuple[float, float]]:
    """Run the float law on numpy recording the range of every named signal (under the
    timing table ``timing``, if given; on ``truth``, if given, as :func:`run_batch`; with
    ``noise (B, N+1, n)`` added to the samples, if given; the inputs saturated at
    ``limits (B or 1, p)``, if given)."""
    lp = trace_loop(controller, plant, fixed=False, truth=truth)
    f = feed(lp, None, ref, parameter_matrix(lp, law_params, batch), np.zeros((0, 0)))
    ranges = np.tile([np.inf, -np.inf], (len(lp.signals), 1))
    lim = np.full((1, lp.n_inputs), np.inf) if limits is None else limits
    run_reference(lp, f, states, inputs, ranges, noise, lim, period, flavour="record",
                  timing=timing)
    return {s: (float(lo), float(hi)) for s, (lo, hi) in zip(lp.signals, ranges, strict=True)
            if lo <= hi}


def reference_hold(plant: Any) -> Any:
    """The plant's traced hold step as the reference engine runs it, as ``step(x, u, tau)``
    on one loop's scalars (the simulated robot of :mod:`sdtrack.deploy.ros`, tools and tests;
    the loops run the same text)."""
    from sdtrack.ir.program import trace_hold

    program, params = trace_hold(plant)
    hold = cache.load(codegen.hold_module_source(program, params)).hold
    h = np.array([v for _, v in params], dtype=float)

    def step(x: tuple, u: tuple, tau: float) -> tuple:
        out = hold(tuple(np.float64(v) for v in x), tuple(np.float64(v) for v in u),
                   np.float64(tau), h)
        return tuple(float(v) for v in out)

    return step
