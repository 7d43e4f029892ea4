"""The public entry of sampled-data simulation: checks, picks the engine, returns a result.

Conventions (docs/conventions.md): ``t_k = k T``, ``k = 0 ... N``, ``N = round(t_end / T)``;
``U_k`` is held on ``[t_k, t_{k+1})``; the sampler gives ``y_k = x(t_k)`` (plus noise). The
law is a state machine (:mod:`sdtrack.laws.contract`) traced into a program; the one loop
(sampler -> noise -> law -> saturation -> hold -> plant) of :mod:`sdtrack.engine.codegen`
runs it, on the engine :func:`simulate`'s ``engine`` names:

``"auto"`` (default)
    the C engine where a C compiler works (the system's, or ``zig cc``), else the numpy
    reference (:func:`sdtrack.engine.c_build.auto_engine`);
``"c"``, ``"c-vector"``
    the loop as generated C (:mod:`sdtrack.engine.c_kernel`), compiled and cached on disk;
    ``"c-vector"`` with glibc's vector sin/cos/atan2 (last bits differ);
``"numpy"``
    the Python reference loop (:mod:`sdtrack.engine.codegen`) on numpy arrays with the
    batch as an axis.

Every engine but ``"c-vector"`` gives the same bits, and each loop's arithmetic is
independent of the batch it runs in.

Batch first: ``x0`` of shape ``(..., n)``, gains of any broadcastable shape and a list of
references give a batch of independent closed loops simulated in one call.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sdtrack.engine import run as engine_run
from sdtrack.errors import ParameterError
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.ir import FLOAT64
from sdtrack.ir.columns import COLUMNS
from sdtrack.ir.program import trace_loop
from sdtrack.laws.contract import DigitalController, GeneralLaw
from sdtrack.laws.cthold import ContinuousLaw, linearizing_law
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.laws.status import LoopStatus
from sdtrack.model.estimators import EXACT_IN_FLOAT64_ONLY
from sdtrack.model.plants import FlatSystem, Unicycle
from sdtrack.model.plants.capabilities import capabilities
from sdtrack.model.references import Reference, check_reference
from sdtrack.model.truth import as_truth
from sdtrack.run.metrics import STEADY_STATE_FROM, steady_window
from sdtrack.run.results import MetricsResult, SimulationResult
from sdtrack.run.timing import Timing, TimingTrace
from sdtrack.validation import (
    check_run_size,
    describe,
    finite_array,
    horizon_steps,
    number_array,
    positive_finite,
)

ENGINES = engine_run.ENGINES
MAX_CT_STEPS = 5_000
"""DOP853 steps after which the CT loop is reported as singular or too stiff and stopped
(the paper's CT run takes 298)."""
KEEP = ("trajectories", "metrics")


def _references(reference: Reference | Sequence[Reference],
                t_last: float | None = None) -> list[Reference]:
    """The references as a list; each must be defined up to ``t_last`` (s), the run's end (a
    spline is not extrapolated past its last waypoint; the predictive law's last plans look
    up to ``H`` periods past the end, where a spline is extrapolated)."""
    check_reference(reference)
    refs = [reference] if isinstance(reference, Reference) else list(reference)
    for ref in refs:
        start, end = ref.domain
        if start > 1e-12:
            raise ParameterError(f"the reference ({type(ref).__name__}) starts at t = "
                                 f"{start:g} s; a run starts at t = 0: give a first waypoint "
                                 "at t = 0")
        if t_last is not None and t_last > end * (1 + 1e-12) + 1e-12:
            raise ParameterError(f"the reference ({type(ref).__name__}) ends at t = {end:g} s; "
                                 f"t_end = {t_last:g} s must not exceed it (or give waypoints "
                                 "that cover the run)")
    return refs


def _check_speed_floor(controller: Any, refs: list[Reference], t_end: float) -> None:
    """A law that keeps ``V >= v_min`` (the predictive and steering laws) must leave every
    reference room: ``v_min`` below its speed on ``[0, t_end]``."""
    v_min = getattr(controller, "v_min", None)
    if v_min is not None:
        from sdtrack.laws.predictive import check_speed_bound

        for ref in refs:
            check_speed_bound(ref, v_min, t_end)


def reference_grid(refs: list[Reference], times: np.ndarray) -> np.ndarray:
    """``[z_d, z_d', z_d'', z_d''']`` of each reference on ``times``: ``(R, len(times), 4, 2)``."""
    return np.stack([r.derivatives(times) for r in refs])


def _result_reference(ref: np.ndarray, refs: list[Reference], batch: tuple) -> np.ndarray:
    """``z_d, z_d', z_d''`` on the grid, with batch axes (of length 1 for a shared one)."""
    lead = batch if len(refs) > 1 else (1,) * len(batch)
    return ref[:, :, :3, :].reshape((*lead, ref.shape[1], 3, 2))


def _batch_setup(
    plant: FlatSystem, controller: Any, refs: list[Reference], x0: Any
) -> tuple[tuple[int, ...], np.ndarray]:
    x0 = finite_array("x0", x0, last_dim=plant.n_states)
    shapes = [x0.shape[:-1], controller.batch_shape]
    if len(refs) > 1:
        shapes.append((len(refs),))
    try:
        batch = np.broadcast_shapes(*shapes)
    except ValueError:
        raise ParameterError(
            f"batch shapes do not broadcast: x0 {x0.shape[:-1]}, gains "
            f"{controller.batch_shape}, references ({len(refs)},)"
        ) from None
    if len(refs) > 1 and batch != (len(refs),):
        raise ParameterError(
            f"a list of {len(refs)} references needs a 1-D batch of {len(refs)} loops, "
            f"got batch shape {batch}"
        )
    return batch, np.ascontiguousarray(np.broadcast_to(x0, (*batch, plant.n_states)))


def _engine_law(controller: Any, plant: Any) -> DigitalController:
    """The state machine the loop runs: a general-method law's on ``plant`` (traced where the
    plant allows, else with externs), else the law itself."""
    if isinstance(controller, GeneralLaw):
        return controller.state_machine(plant)
    return controller


def _check_externs(controller: Any, law: DigitalController, plant: Any, fixed: bool,
                   engine: str) -> None:
    """Refuse, before any work, fixed point or the C engine to a law that calls an extern
    without that form (:mod:`sdtrack.ir.externs`): one message each."""
    from sdtrack.ir import externs

    lp = trace_loop(law, plant, fixed=False)
    if fixed and lp.externs:
        first = externs.get(lp.externs[0])
        raise ParameterError(
            f"{type(controller).__name__} on the plant {plant.name!r} runs in float64 only, "
            "fixed point needs the traced law: " + _not_traced(
                controller, plant, externs.no_fixed_form(first)) + "; or give arithmetic=None")
    engine_run.check_loop_engine(lp, engine)


def _not_traced(controller: Any, plant: Any, generic: str) -> str:
    """Why ``controller`` is not traced on ``plant``: the registry's one reason (the option or
    plant capability its traced form lacks), else ``generic``."""
    from sdtrack.laws.registry import traced_refusal

    return traced_refusal(controller, plant) or generic


def _arithmetic(arithmetic: Any) -> FixedPoint | None:
    if arithmetic is None or (isinstance(arithmetic, str) and arithmetic == "float64"):
        return None
    if isinstance(arithmetic, FixedPoint):
        return arithmetic
    raise ParameterError(f"arithmetic must be None, 'float64' or a FixedPoint, got "
                         f"{describe(arithmetic)}")


def simulate(
    controller: DigitalController | GeneralLaw,
    reference: Reference | Sequence[Reference],
    x0: Any,
    period: float,
    t_end: float,
    *,
    plant: FlatSystem | None = None,
    engine: str = "auto",
    arithmetic: Any = None,
    measurement_noise: Any = None,
    noise_std: Any = None,
    seed: int | None = None,
    input_limits: Any = None,
    label: str | None = None,
    keep: str = "trajectories",
    steady_state_from: float | None = None,
    timing: Timing | None = None,
    truth: Any = None,
) -> SimulationResult | MetricsResult:
    """Simulate a batch of sampled-data closed loops.

    Parameters
    ----------
    controller : DigitalController, GeneralLaw or PredictiveSD
        :class:`~sdtrack.laws.EstimatorPredictor`, :class:`~sdtrack.laws.CTHold`,
        a general-method law (:mod:`sdtrack.laws.flat`; where it is not traced to the end,
        it calls externs and runs on the numpy reference engine) or the multistep predictive
        law :class:`~sdtrack.laws.predictive.PredictiveSD` (a law of the loop whose solver is
        C on every engine, float64).
    reference : Reference or sequence of Reference
        One reference for every loop, or one per loop (1-D batch).
    x0 : array (..., n)
        Initial states; leading axes are batch axes.
    period : float
        Sample period ``T`` (s), finite and > 0.
    t_end : float
        Horizon (s), a positive integer multiple of ``T``.
    plant : FlatSystem, optional
        Default :class:`~sdtrack.model.plants.Unicycle`.
    engine : {"auto", "numpy", "c", "c-vector"}
        ``"c"``: the loop as generated C compiled on this machine
        (:mod:`sdtrack.engine.c_kernel`, the loop of ``engine/c/loop.c``; needs a C
        compiler); ``"numpy"``: the Python reference loop on numpy arrays. Both give the same
        bits, in float64 and in fixed point. ``"c-vector"``: ``"c"`` with glibc's vector
        sin/cos/atan2 (libmvec, <= 4 ulp): about twice the float64 throughput on large
        batches, the states within 1e-12 relative of the others but not their bits (in
        fixed point it is ``"c"``).
        ``"auto"`` (default): the C engine where a C compiler works and the loop is one it
        runs, else ``"numpy"`` (e.g. a law calling an extern without a C form,
        :mod:`sdtrack.ir.externs`; ``"c"`` refuses it with the extern's message);
        ``$SDTRACK_ENGINE`` (``c`` or ``numpy``) overrides the
        choice. The predictive law's solver is C on every engine (the reference engine calls
        it through ctypes, with the C engine's bits); ``"c-vector"`` vectorizes its estimate
        and plant, not its solver.
    arithmetic : None, "float64" or FixedPoint
        The digital law's arithmetic: float64 (default) or bit-true fixed point
        (:class:`~sdtrack.fixed.fixed.FixedPoint`; its overflow counts land in
        ``result.overflow_counts``).
    measurement_noise : array (..., N+1, n), optional
        Additive noise on the sampled state, ``y_k = x(t_k) + n_k``, given sample by sample.
    noise_std : float or array (..., n), optional
        Or: Gaussian noise of these standard deviations per state component (a number: the
        same for every state), drawn from ``numpy.random.default_rng(seed)`` for the whole
        batch.
    seed : int, optional
        Seed of ``noise_std``'s generator.
    input_limits : array (..., p), optional
        Actuator saturation: the plant receives ``clip(U_k, -L, L)`` (> 0, inf allowed). The
        law is not told (it keeps its own ``U_{k-1}``), unless it asks (``reads_saturation``:
        the predictive law sends and estimates with its input within them); the result's
        inputs are the applied ones.
    label : str, optional
    keep : {"trajectories", "metrics"}
        Keep every state and input (a :class:`~sdtrack.run.results.SimulationResult`), or only
        the tracking metrics, folded in while the loop runs (a
        :class:`~sdtrack.run.results.MetricsResult`: memory independent of the horizon, for
        sweeps).
    steady_state_from : float, optional
        Start (s) of the steady-state window of the metrics, at most the horizon: a
        metrics-only run's, and the default of a full result's
        :meth:`~sdtrack.run.results.SimulationResult.metrics` (default 2 s).
    timing : Timing, optional
        The board's timing faults (:class:`sdtrack.run.timing.Timing`: jitter, latency, overruns,
        lost samples and actuator messages, drift, or a trace), drawn per loop from its seed.
        States stay on the nominal grid ``t_k = k T``; ``inputs[..., k, :]`` is the input
        applied at the end of step ``k``. Default: perfect timing.
    truth : plant or Truth, optional
        The simulated vehicle, apart from the law's model ``plant``
        (:mod:`sdtrack.model.truth`: e.g. ``perturb(plant, bias={"x4": 0.5}, lag=0.01)``,
        another parameter value of the model, or a ``Truth(plant, measure=...)``). The loop
        integrates it; the law samples the model's states from it (by name, or as
        ``measure`` maps them), with ``measurement_noise`` on those. ``x0`` is the model's
        initial state; the truth's own states start at their ``initial`` values (default 0).
        The result's states are the truth's. Default: the loop integrates ``plant``.
        ``perturb``'s values may be arrays of the batch's shape: each loop its own truth
        parameters, in one call.

    Returns
    -------
    SimulationResult or MetricsResult
        States at ``t_0 ... t_N``, inputs ``U_0 ... U_{N-1}``, reference on the grid; or the
        metrics.
    """
    plant = plant or Unicycle()
    _check_features(controller, timing, arithmetic, keep, truth)
    if not isinstance(controller, DigitalController | GeneralLaw):
        raise ParameterError(
            f"controller must be a digital law (EstimatorPredictor, CTHold, "
            f"FlatEstimatorPredictor, FlatCTHold), got {controller!r}; use "
            "simulate_continuous for the CT law"
        )
    controller.supports(plant)
    engine_run.check_engine(engine)
    fx = _arithmetic(arithmetic)
    law = _engine_law(controller, plant)
    if fx is not None or engine in ("c", "c-vector"):
        _check_externs(controller, law, plant, fx is not None, engine)
    if fx is not None and getattr(getattr(controller, "estimator", None), "name", "") == "exact":
        raise ParameterError(f"estimator {EXACT_IN_FLOAT64_ONLY}")
    period = positive_finite("period", period)
    n_steps = horizon_steps(t_end, period)
    if keep not in KEEP:
        raise ParameterError(f"keep must be one of {KEEP}, got {keep!r}")
    metrics_only = keep == "metrics"
    times = np.arange(n_steps + 1) * period
    steady_state_from, steady_k = _steady_start(times, steady_state_from, metrics_only)
    refs = _references(reference, n_steps * period)
    batch, x0 = _batch_setup(plant, controller, refs, x0)
    if isinstance(law, PredictiveSD):
        _check_predictive(law, n_steps, x0)
    _check_speed_floor(controller, refs, n_steps * period)
    if getattr(law, "observer", None) is not None and input_limits is not None:
        raise ParameterError("input_limits with an observer (observer=...): the law is not "
                             "told the limits, so a saturated input reads as a disturbance "
                             "and winds the observer up; give input_limits=None or "
                             "observer=None")
    if (getattr(law, "observer", None) is not None and timing is not None
            and not timing.perfect):
        raise ParameterError("timing faults with an observer (observer=...): (O1) assumes the "
                             "law's input was applied for T on a fresh sample, so a lost "
                             "sample or message, an overrun or jitter reads as a disturbance; "
                             "give timing=None or observer=None")
    integral = getattr(law, "integral", None)
    if integral is not None and integral.limits is None and input_limits is not None:
        raise ParameterError("input_limits with integral action (integral=...) and the law "
                             "not told them: a saturated input winds the integral up; give "
                             "the law the same limits (input_limits=... on the law, its "
                             "anti-windup) or give input_limits=None")
    if (integral is not None and not getattr(law, "predict_lost", False) and timing is not None
            and (timing.sample_loss > 0 or (timing.trace is not None
                                            and timing.trace.sample_lost is not None))):
        raise ParameterError("lost samples with integral action (integral=...) and "
                             "lost_samples='stale': the stale sample is integrated again and "
                             "the loop degrades (it diverges at 20 % loss on a straight line); "
                             "give the law lost_samples='predict' (it integrates its estimate)")
    truth, loop_plant, x0 = _truth_setup(plant, truth, period, batch, x0, n_steps)
    n_x = loop_plant.n_states
    check_run_size(int(np.prod(batch)), n_steps, n_x, plant.n_inputs,
                   what="simulate()", keep_trajectories=not metrics_only,
                   way_out="a shorter t_end, a longer period, fewer loops per call or "
                           "keep='metrics'")
    _check_seed(seed, noise_std)
    n_loops = int(np.prod(batch))
    table = _timing_table(timing, law, period, n_steps, n_loops)
    ref = reference_grid(refs, times)
    loop_ref = ref  # with the law's reference preview, if it reads one, as rows after z_d'''
    if getattr(law, "preview_width", 0):
        pv = law.preview_rows(refs, n_steps, period)
        loop_ref = np.concatenate([ref, pv.reshape(*pv.shape[:2], -1, 2)], axis=2)
    ring = metrics_only
    states = np.empty((n_loops, 2 if ring else n_steps + 1, n_x))
    states[:, 0] = x0.reshape(n_loops, n_x)
    inputs = np.empty((n_loops, 1 if ring else n_steps, plant.n_inputs))
    noise, limits = _disturbances(plant, batch, n_steps, measurement_noise, noise_std, seed,
                                  input_limits)
    if truth is not None:  # a measurement bias: y = M x + b + noise
        noise = truth.sampled(plant, noise, n_loops, n_steps)
    overflow_counts: dict[str, np.ndarray] = {}
    status = LoopStatus(n_loops)
    events = status.events
    tracking = (engine_run.Tracking.start(ref, n_loops, plant.n_inputs, steady_k) if ring
                else None)
    sample_states = (np.empty((n_loops, n_steps + 1, n_x))
                     if table is not None and not metrics_only else None)
    lp, counts = engine_run.run_batch(law, plant, fx, engine, states, inputs, loop_ref,
                                      law_parameters(law, period, limits, batch), batch,
                                      period, times,
                                      noise, limits, tracking, table, sample_states,
                                      truth)
    n_sig = len(lp.signals)
    if fx is not None:
        overflow_counts = {s: counts[:, i].reshape(batch) for i, s in enumerate(lp.signals)}
        status.count("overflows", counts[:, :n_sig].sum(axis=1))
        hits = {k: int(v.sum()) for k, v in overflow_counts.items() if v.sum()}
        if hits:
            events.append("fixed-point overflows (saturations/wraps) per signal: "
                          + ", ".join(f"{k}: {v}" for k, v in sorted(hits.items())))
    for j, name in enumerate(lp.counters):  # the externs' status counters
        status.count(name, counts[:, n_sig + j])
    if lp.counters:
        events += law.counter_events({c: status.total(c) for c in lp.counters})
    arith_name = FLOAT64.name if fx is None else fx.name
    counters = {k: v.reshape(batch) for k, v in status.counters.items()}
    if metrics_only:
        if tracking is not None:
            values, diverged = tracking.metrics(n_steps + 1), tracking.diverged
        else:
            full = _result(states, inputs, ref, refs, batch, times, controller, period,
                           arith_name, loop_plant, label, events, overflow_counts, counters,
                           steady_state_from)
            values, diverged = full.metrics(steady_state_from), full.diverged.ravel()
        return MetricsResult(
            values={k: np.asarray(v).reshape(batch) for k, v in values.items()},
            diverged=diverged.reshape(batch), steady_state_from=steady_state_from,
            controller=controller.name, period=period, arithmetic=arith_name,
            plant=loop_plant, label=label or controller.name, events=events,
            overflow_counts=overflow_counts, counters=counters)
    res = _result(states, inputs, ref, refs, batch, times, controller, period, arith_name,
                  loop_plant, label, events, overflow_counts, counters, steady_state_from)
    if sample_states is not None:
        offset = table[:, :, COLUMNS.index("offset")]
        res.sample_times = (times + offset).reshape((*batch, n_steps + 1))
        res.sample_states = sample_states.reshape((*batch, *sample_states.shape[1:]))
    return res


def _truth_setup(plant: Any, truth: Any, period: float, batch: tuple[int, ...], x0: Any,
                 n_steps: int) -> tuple[Any, Any, Any]:
    """``(truth, loop_plant, x0)``: the truth checked and made ready for the period
    (:func:`~sdtrack.model.truth.as_truth`; None without one), the plant the loop
    integrates, and the initial state in its states (a truth's own from their initial
    values); a dead time at or beyond the horizon is refused."""
    truth = as_truth(plant, truth, period, batch)
    if truth is None:
        return None, plant, x0
    truth.check_horizon(n_steps * period)
    return truth, truth.plant, truth.initial_state(plant, x0)


def _check_features(controller: Any, timing: Any, arithmetic: Any, keep: Any,
                    truth: Any = None) -> None:
    """The features a run asks for, against the law registry (one refusal each)."""
    from sdtrack.laws.registry import LAWS, require

    if timing is not None and not isinstance(timing, Timing):
        hint = ("; a recorded trace is given as Timing(trace=...)"
                if isinstance(timing, TimingTrace) else "")
        raise ParameterError(f"timing must be a sdtrack.run.timing.Timing or None, got "
                             f"{describe(timing)}{hint}")
    if getattr(controller, "name", None) not in LAWS:
        return  # a law of the user's own (the loop's features), or not a law (refused later)
    if timing is not None:
        require(controller, "timing")
    if _arithmetic(arithmetic) is not None:
        require(controller, "fixed")
    if keep == "metrics":
        require(controller, "metrics")
    if truth is not None:
        require(controller, "truth")


def _timing_table(timing: Any, law: Any, period: float, n_steps: int,
                  n_loops: int) -> np.ndarray | None:
    """The per-loop timing table (None: perfect timing), checked before any work."""
    if timing is None:
        return None
    timing.check(period, n_steps, n_loops)
    unused = timing.unused_option()
    if unused:
        raise ParameterError(unused)
    if timing.perfect:
        return None
    return timing.table(period, n_steps, n_loops)


def _check_predictive(law: PredictiveSD, n_steps: int, x0: np.ndarray) -> None:
    """The predictive law's run, before any work: its solver compiled (no C compiler:
    the one refusal of :data:`~sdtrack.engine.c_predictive.NEEDS_C`), its horizon within the run
    and its start above ``v_min``."""
    from sdtrack.engine.c_predictive import c_required

    problem = c_required()
    if problem:
        raise ParameterError(problem)
    law.check_run(n_steps, x0)


def law_parameters(law: Any, period: float, limits: np.ndarray,
                   batch: tuple[int, ...]) -> dict[str, np.ndarray]:
    """The law's runtime parameters for a run with the actuator limits ``limits`` (``(B or
    1, n_u)``): :meth:`params`, and for a law told the actuator's limits
    (``reads_saturation``, the predictive law) ``saturation.<j>``, per loop."""
    params = law.params(period)
    if getattr(law, "reads_saturation", False):
        lim = np.asarray(limits, dtype=float)
        for j in range(lim.shape[1]):
            params[f"saturation.{j}"] = (np.asarray(lim[0, j]) if lim.shape[0] == 1
                                         else lim[:, j].reshape(batch))
    return params


def _check_seed(seed: Any, noise_std: Any) -> None:
    """Refuse a ``seed`` that is no integer >= 0, or that draws nothing (no ``noise_std``)."""
    if seed is None:
        return
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ParameterError(f"seed must be an integer >= 0 or None, got {seed!r}")
    if noise_std is None:
        raise ParameterError("seed draws noise_std's measurement noise, and no noise_std is "
                             "given: give noise_std, or leave seed out (timing faults take "
                             "Timing(seed=...))")


def _steady_start(times: np.ndarray, steady_state_from: float | None,
                  metrics_only: bool) -> tuple[float, int]:
    """The steady-state window's start (default :data:`STEADY_STATE_FROM`) and its first
    sample; refused (:func:`~sdtrack.run.metrics.steady_window`) if it is no number >= 0 or
    lies after the horizon, where a metrics-only run needs it or the caller gave it."""
    if steady_state_from is None and not metrics_only:
        return STEADY_STATE_FROM, 0  # a short run's metrics() names its own window
    start = STEADY_STATE_FROM if steady_state_from is None else steady_state_from
    return start, int(np.argmax(steady_window(times, start)))


def _result(states, inputs, ref, refs, batch, times, controller, period, arith_name, plant,
            label, events, overflow_counts, counters, steady_state_from) -> SimulationResult:
    return SimulationResult(
        times=times,
        states=states.reshape(batch + states.shape[1:]),
        inputs=inputs.reshape(batch + inputs.shape[1:]),
        reference=_result_reference(ref, refs, batch),
        controller=controller.name,
        period=period,
        arithmetic=arith_name,
        plant=plant,
        label=label or controller.name,
        events=events,
        references=refs,
        overflow_counts=overflow_counts,
        counters=counters,
        steady_state_from=steady_state_from,
    )


def _disturbances(plant, batch, n_steps, noise, noise_std, seed, limits):
    """``(noise (B, N+1, n) or None, limits (B or 1, p))`` for the loop."""
    n_loops = int(np.prod(batch))
    n, p = plant.n_states, plant.n_inputs
    if noise is not None and noise_std is not None:
        raise ParameterError("give measurement_noise or noise_std, not both")
    if noise_std is not None:
        std = finite_array("noise_std", noise_std)
        if np.any(std < 0):
            got = (f"{float(std):g}" if std.ndim == 0
                   else f"an array of shape {std.shape} with a value < 0")
            raise ParameterError(f"noise_std must be >= 0 (one standard deviation for every "
                                 f"state, or one per state), got {got}")
        std = np.broadcast_to(std, (n,)) if std.ndim == 0 else std  # one for every state
        if std.shape[-1] != n:
            raise ParameterError(f"noise_std must be a number >= 0 or have shape (..., {n}) "
                                 f"(one per state), got shape {std.shape}")
        try:
            std = np.broadcast_to(std, (*batch, n)).reshape(n_loops, 1, n)
        except ValueError:
            raise ParameterError(f"noise_std shape {std.shape} does not broadcast to the "
                                 f"batch {batch}") from None
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal((n_loops, n_steps + 1, n)) * std
    elif noise is not None:
        noise = finite_array("measurement_noise", noise, last_dim=n)
        try:
            noise = np.broadcast_to(noise, (*batch, n_steps + 1, n)).reshape(
                n_loops, n_steps + 1, n)
        except ValueError:
            raise ParameterError(
                f"measurement_noise must broadcast to {(*batch, n_steps + 1, n)}, got "
                f"{noise.shape}") from None
    noise = None if noise is None else np.ascontiguousarray(noise, dtype=float)
    if limits is None:
        lim = np.full((1, p), np.inf)
    else:
        try:  # numbers (inf: none), not bools or strings
            lim = number_array("input_limits", limits)
        except ParameterError:
            raise ParameterError(f"input_limits must be numbers > 0 (inf for none), got "
                                 f"{limits!r}") from None
        if lim.ndim == 0 or lim.shape[-1] != p or np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ParameterError(f"input_limits must have shape (..., {p}) with values > 0 "
                                 f"(inf for none), got {limits!r}")
        try:
            lim = np.ascontiguousarray(np.broadcast_to(lim, (*batch, p)).reshape(n_loops, p))
        except ValueError:
            raise ParameterError(f"input_limits shape {lim.shape} does not broadcast to the "
                                 f"batch {batch}") from None
    return noise, lim


def record_ranges(
    controller: DigitalController,
    reference: Reference | Sequence[Reference],
    x0: Any,
    period: float,
    t_end: float,
    *,
    plant: FlatSystem | None = None,
    timing: Timing | None = None,
    truth: Any = None,
    input_limits: Any = None,
    measurement_noise: Any = None,
) -> dict[str, tuple[float, float]]:
    """Run the float law once and return the range ``(min, max)`` of every named signal
    (measurement, references, parameters, every ``xp.cast``): the input of
    :func:`sdtrack.fixed.formats.autoscale`. With ``timing`` the run follows its draws (the
    ranges of a timestamp-aware law's timing signals then cover its faults); with ``truth``
    (as :func:`simulate`'s) the law samples the truth, and the ranges are the ones it meets
    there; ``input_limits`` and ``measurement_noise`` as :func:`simulate`'s (the law then
    meets the saturated loop's and the noisy samples' values)."""
    plant = plant or Unicycle()
    if not isinstance(controller, DigitalController | GeneralLaw):
        raise ParameterError(f"the signal ranges of a type table come from a traced "
                             f"one-step law (sd, cthold); {type(controller).__name__} runs "
                             "in float64 only and has no fixed-point table")
    controller.supports(plant)
    law = _engine_law(controller, plant)
    if trace_loop(law, plant, fixed=False).externs:
        from sdtrack.ir import externs

        first = externs.get(trace_loop(law, plant, fixed=False).externs[0])
        raise ParameterError(f"{type(controller).__name__} on the plant {plant.name!r} is not "
                             "traced, so it has no fixed-point signals to record: " + _not_traced(
                                 controller, plant, externs.no_fixed_form(first)))
    controller = law
    period = positive_finite("period", period)
    n_steps = horizon_steps(t_end, period)
    refs = _references(reference, n_steps * period)
    batch, x0 = _batch_setup(plant, controller, refs, x0)
    n_loops = int(np.prod(batch))
    if truth is not None:
        _check_features(controller, None, None, "trajectories", truth)
    truth, _, x0 = _truth_setup(plant, truth, period, batch, x0, n_steps)
    n_x = x0.shape[-1]
    states = np.empty((n_loops, n_steps + 1, n_x))
    states[:, 0] = x0.reshape(n_loops, n_x)
    inputs = np.empty((n_loops, n_steps, plant.n_inputs))
    table = _timing_table(timing, controller, period, n_steps, n_loops)
    ref = reference_grid(refs, np.arange(n_steps + 1) * period)
    noise, limits = _disturbances(plant, batch, n_steps, measurement_noise, None, None,
                                  input_limits)
    if truth is not None:  # a measurement bias
        noise = truth.sampled(plant, noise, n_loops, n_steps)
    ranges = engine_run.record_ranges(controller, plant, states, inputs, ref,
                                      controller.params(period), batch, period, table, truth,
                                      noise, limits)
    needed = trace_loop(controller, plant, fixed=True).signals
    missing = [s for s in needed if s not in ranges]
    if missing:
        raise ParameterError(f"no finite values were recorded for signals {missing}")
    return {s: ranges[s] for s in needed}


def simulate_continuous(
    reference: Reference | Sequence[Reference],
    x0: Any,
    t_end: float,
    *,
    law: ContinuousLaw | None = None,
    plant: FlatSystem | None = None,
    output_period: float = 0.005,
    rtol: float = 1e-11,
    atol: float = 1e-11,
    label: str = "ct",
) -> SimulationResult:
    """The CT law (27) in closed loop with the plant, integrated by DOP853.

    The whole batch is one ODE system (so the step size is shared); states are returned every
    ``output_period`` seconds (dense output), and ``inputs[..., k, :]`` is ``u(t_k)``.

    Parameters
    ----------
    reference, x0, plant, label
        As in :func:`simulate`.
    t_end : float
        Horizon (s), a multiple of ``output_period``.
    law : ContinuousLaw, optional
        Gains (default ``k1 = 14, k2 = 100``).
    output_period : float
        Grid of the returned samples (s).
    rtol, atol : float
        DOP853 tolerances.
    """
    from scipy.integrate import DOP853

    plant = plant or Unicycle()
    law = law or ContinuousLaw()
    output_period = positive_finite("output_period", output_period)
    positive_finite("rtol", rtol)
    positive_finite("atol", atol)
    n_steps = horizon_steps(t_end, output_period)
    refs = _references(reference, n_steps * output_period)
    batch, x0 = _batch_setup(plant, law, refs, x0)
    check_run_size(int(np.prod(batch)), n_steps, plant.n_states, plant.n_inputs,
                   what="simulate_continuous()",
                   way_out="a shorter t_end, a longer output_period or fewer loops")
    n = plant.n_states
    n_loops = int(np.prod(batch))
    general = "unicycle_states" not in capabilities(plant)
    if general:
        from sdtrack.laws.flat import chain_gains, flat_linearizing_input

        if law.chain is None and plant.flat_order != 2:
            raise ParameterError(f"give ContinuousLaw(gains=...) with {plant.flat_order} "
                                 f"coefficients for the order-{plant.flat_order} plant "
                                 f"{plant.name}")
        chain = chain_gains(law.chain or (float(law.k2), float(law.k1)), plant.flat_order)

        def kappa(x, rt, k1, k2):
            xa = np.stack(np.broadcast_arrays(*x), -1)
            ra = np.stack([np.stack(np.broadcast_arrays(*rt[j]), -1)
                           for j in range(plant.flat_order + 1)], -2)
            u = flat_linearizing_input(plant, chain, xa, ra)
            return tuple(u[..., j] for j in range(u.shape[-1]))
    else:
        kappa = linearizing_law(FLOAT64)
    f = plant.vector_field(FLOAT64)
    k1 = np.broadcast_to(law.k1, batch).ravel()
    k2 = np.broadcast_to(law.k2, batch).ravel()

    times = np.arange(n_steps + 1) * output_period
    ref = reference_grid(refs, times)  # checked (shape, finite) on the output grid first
    derivatives = [r._derivatives for r in refs]  # then checked here, at less cost

    def closed_loop(t, y):
        x = y.reshape(n, n_loops)
        tt = np.array([t], dtype=np.float64)
        r = np.stack([np.asarray(d(tt), dtype=np.float64) for d in derivatives])  # (R, 1, 4, 2)
        if r.shape != (len(refs), 1, 4, 2) or not np.isfinite(r).all():
            for rf in refs:
                rf.derivatives(tt)  # raises the reference's own error (shape or not finite)
            raise ParameterError(f"the references' derivatives are not finite at t = {t:g}")
        r = r[:, 0]  # (R, 4, 2)
        rt = tuple((r[:, j, 0], r[:, j, 1]) for j in range(4))
        u = kappa(tuple(x), rt, k1, k2)
        return np.concatenate(np.broadcast_arrays(*f(tuple(x), u)))

    y0 = x0.reshape(n_loops, n).T.ravel()
    out = np.full((n_steps + 1, y0.size), np.inf)
    out[0] = y0
    events: list[str] = []
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        solver = DOP853(closed_loop, 0.0, y0, times[-1], rtol=rtol, atol=atol)
        i, steps = 1, 0
        while i <= n_steps:
            message = solver.step()
            steps += 1
            if solver.status == "failed":
                events.append(f"integration stopped early at t = {solver.t:.6g} s: {message}")
                break
            dense = solver.dense_output()
            while i <= n_steps and times[i] <= solver.t:
                out[i] = dense(times[i])
                i += 1
            if i <= n_steps and steps >= MAX_CT_STEPS:
                events.append(f"integration stopped early at t = {solver.t:.6g} s after "
                              f"{steps} DOP853 steps (the closed loop is singular or too stiff "
                              "for the tolerances)")
                break
    states = out.reshape(n_steps + 1, n, n_loops).transpose(2, 0, 1).copy()
    rt = tuple((ref[:, :-1, j, 0], ref[:, :-1, j, 1]) for j in range(4))
    xs = tuple(states[:, :-1, j] for j in range(n))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = kappa(xs, rt, k1[:, None], k2[:, None])
    inputs = np.stack(np.broadcast_arrays(*u), axis=-1)
    return SimulationResult(
        times=times,
        states=states.reshape(batch + states.shape[1:]),
        inputs=inputs.reshape(batch + inputs.shape[1:]),
        reference=_result_reference(ref, refs, batch),
        controller="ct",
        period=None,
        arithmetic=FLOAT64.name,
        plant=plant,
        label=label,
        events=events,
        references=refs,
    )
