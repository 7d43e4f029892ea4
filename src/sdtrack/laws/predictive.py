"""The multistep predictive SD law: causal receding-horizon tracking under actuator limits.

At step ``k`` (docs/predictive.md)::

    x_hat_k = y_0 (k = 0),   x_hat_k = Phi_T(y_{k-1}, U_{k-1}) (k >= 1)            (29)
    min over U_k ... U_{k+H-1} of  1/2 sum_{i<H} sum_{m=1..M} |z(t_{k+i} + m T/M) - z_d(.)|^2
        + 1/2 (terminal T)^2 |z'(t_{k+H}) - z_d'(t_{k+H})|^2 + effort term
        subject to |u_1| <= L_1, |u_2| <= L_2, V(t_{k+i+1}) >= V_min                 (P1)
    apply U_k; shift the plan; repeat at k + 1.

``Phi_T`` is the exact ZOH step of (25): the plant's own hold step as the estimator (29),
and the solver's moment form of it (with its exact derivatives in the inputs) as the
predictor over the ``H`` periods of (P1). (P1) is solved by a fixed number of Gauss-Newton
steps with the exact Jacobian, each subproblem (a convex QP within the limits, the speed
floors and a trust region) solved by a bounded active-set method
(``engine/c/predictive_solver.c``, :mod:`sdtrack.engine.c_predictive`), warm-started from
the previous plan shifted by one period, and at ``k = 0`` from the SD law's (30)-(32) input
held over the horizon: the cost per step is bounded and deterministic.

:class:`PredictiveSD` is a state machine of the one loop like every law: its state is the
last sample (or, over a lost one, its own estimate) and the plan; its solve is one extern
per period (:func:`~sdtrack.engine.c_predictive.solve_extern`, the C of
``engine/c/predictive_extern.c``), and the
reference preview of (P1) is a per-step input row (:meth:`PredictiveSD.preview_rows`).
Timing faults, limits, noise, truth plants, metrics-only runs and the per-loop count of
capped subproblems are the loop's.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.ir.externs import Extern
from sdtrack.laws.contract import DigitalController
from sdtrack.laws.registry import require_plant
from sdtrack.laws.sd import error_transition

MAX_HORIZON = 64
MAX_POINTS = 16
MAX_ITERATIONS = 50
MAX_QP_PASSES = 10_000


def _int_in(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not (
            low <= value <= high):
        raise ParameterError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return int(value)


def _limit(name: str, value: Any) -> float:
    from sdtrack.validation import is_number

    if not is_number(value):
        raise ParameterError(f"{name} must be a number > 0 (inf for none), got {value!r}")
    v = float(value)
    if not v > 0:  # NaN too
        raise ParameterError(f"{name} must be > 0 (inf for none), got {value!r}")
    return v


class PredictiveSD(DigitalController):
    """The multistep predictive SD law (P1) on the unicycle (25).

    A state machine of the one loop (see the module docstring): the estimate (29) from
    ``y_{k-1}, U_{k-1}`` by the plant's hold step, then one call of the solver
    (:func:`~sdtrack.engine.c_predictive.solve_extern`: a Gauss-Newton solve over ``2H``
    inputs is a loop over small
    matrices, which straight-line tracing would unroll into tens of thousands of
    operations for ``H = 10``).

    Parameters
    ----------
    horizon : int
        ``H``, the number of periods planned (1 ... 64; default 10).
    points : int
        ``M``, position errors per period in (P1), at ``t_k + m T / M``, ``m = 1 ... M``.
    iterations : int
        Gauss-Newton steps per period (``k >= 1``), warm-started from the shifted plan.
    first_iterations : int
        Gauss-Newton steps at ``k = 0`` (a cold start from the SD law's input).
    damping : float
        Levenberg-Marquardt factor on the diagonal of the normal equations (>= 0).
    effort : float
        Weight of the effort term ``effort (T^2/2)^2 |U|^2 / 2`` of (P1) (>= 0): the
        displacement an input gives over a period, in m, against the position errors.
    terminal : float
        Weight of the terminal flat-velocity error ``terminal T |z'(t_{k+H}) -
        z_d'(t_{k+H})|`` of (P1) (>= 0).
    limits : (float, float), optional
        ``(L_1, L_2)``: the plan keeps ``|u_1| <= L_1`` and ``|u_2| <= L_2`` (inf: none).
    v_min : float, optional
        The plan keeps the speed ``V >= v_min`` at the end of every period (hence over it:
        the speed is affine over a hold interval).
    k1, k2 : float or array
        Gains of the SD law (30)-(32) that gives the initial guess at ``k = 0``, each in
        ``(0, 1e12]``; arrays give each loop of a batch its own (a sweep's gain axes).
    qp_passes : int, optional
        The most passes of the active-set QP that solves each Gauss-Newton subproblem
        (1 ... 10 000; default ``4 * 2H + 4``). A subproblem stopped there keeps a feasible,
        not an optimal, step; ``simulate()`` reports how many did in the result's events.
    lost_samples : {"stale", "predict"}, optional
        What the law does with a lost sample under timing faults (:mod:`sdtrack.run.timing`):
        ``"stale"`` (default, the law as written) reads the previous sample as if it were
        new; ``"predict"`` remembers its own estimate ``x_hat_k`` in the lost sample's place,
        so that the next estimate (29) predicts from it (as ``EstimatorPredictor`` does).
    """

    name = "predictive"
    requires = frozenset({"unicycle_states", "unicycle_hold"})
    param_names = ("period", "limit.u1", "limit.u2", "v_min", "phi.1.0", "phi.1.1", "weight",
                   "saturation.0", "saturation.1")
    reads_saturation = True
    """The loop gives the law the actuator's limits (``saturation.<j>``: a run's
    ``input_limits``, inf where none; :meth:`params` gives the law's own limits to a caller
    that has no actuator limits to give): it sends and estimates with its plan's first input
    within them."""

    def __init__(self, horizon: int = 10, *, points: int = 4, iterations: int = 3,
                 first_iterations: int = 20, damping: float = 1e-3, effort: float = 1e-4,
                 terminal: float = 0.3,
                 limits: Any = None, v_min: float | None = None,
                 k1: Any = 14.0, k2: Any = 100.0, qp_passes: int | None = None,
                 lost_samples: str = "stale"):
        self.horizon = _int_in("horizon", horizon, 1, MAX_HORIZON)
        self.points = _int_in("points", points, 1, MAX_POINTS)
        self.iterations = _int_in("iterations", iterations, 1, MAX_ITERATIONS)
        self.first_iterations = _int_in("first_iterations", first_iterations, 1,
                                        MAX_ITERATIONS)
        if not (isinstance(damping, int | float) and math.isfinite(damping) and damping >= 0):
            raise ParameterError(f"damping must be a finite number >= 0, got {damping!r}")
        self.damping = float(damping)
        if not (isinstance(effort, int | float) and math.isfinite(effort) and effort >= 0):
            raise ParameterError(f"effort must be a finite number >= 0, got {effort!r}")
        self.effort = float(effort)
        if not (isinstance(terminal, int | float) and math.isfinite(terminal)
                and terminal >= 0):
            raise ParameterError(f"terminal must be a finite number >= 0, got {terminal!r}")
        self.terminal = float(terminal)
        if limits is None:
            limits = (math.inf, math.inf)
        if np.ndim(limits) != 1 or len(limits) != 2:
            raise ParameterError(f"limits must be a pair (L1, L2) of numbers > 0, got "
                                 f"{limits!r}")
        self.limits = (_limit("limits.u1", limits[0]), _limit("limits.u2", limits[1]))
        if v_min is not None and not (isinstance(v_min, int | float)
                                      and math.isfinite(v_min)):
            raise ParameterError(f"v_min must be a finite number (m/s) or None, got {v_min!r}")
        self.v_min = None if v_min is None else float(v_min)
        from sdtrack.laws.contract import gain_array

        self.k1, self.k2 = gain_array("k1", k1), gain_array("k2", k2)
        try:
            np.broadcast_shapes(self.k1.shape, self.k2.shape)
        except ValueError:
            raise ParameterError(f"k1 and k2 must broadcast together, got shapes "
                                 f"{self.k1.shape} and {self.k2.shape}") from None
        self.qp_passes = (None if qp_passes is None
                          else _int_in("qp_passes", qp_passes, 1, MAX_QP_PASSES))
        from sdtrack.laws.timestamps import LOST_SAMPLES

        if lost_samples not in LOST_SAMPLES:
            raise ParameterError(f"lost_samples must be one of {LOST_SAMPLES}, got "
                                 f"{lost_samples!r}")
        self.lost_samples = lost_samples

    def gains(self) -> tuple[np.ndarray, ...]:
        """``k1``, ``k2``: a batch of loops may give each its own (a sweep's gain axes)."""
        return self.k1, self.k2

    @property
    def timing_inputs(self) -> tuple[str, ...]:
        """``fresh`` with ``lost_samples = "predict"`` (the law keeps its estimate in a lost
        sample's place), else none."""
        return ("fresh",) if self.lost_samples == "predict" else ()

    @property
    def preview_width(self) -> int:
        """The values of the step's reference preview (:meth:`preview_rows`)."""
        return 2 * (self.horizon * self.points + 1) + 2 * (self.horizon + 1)

    @property
    def structure(self) -> tuple:
        from sdtrack.engine.c_predictive import solver_options

        return ("predictive", self.solve.name, solver_options(self), self.lost_samples)

    @functools.cached_property
    def solve(self) -> Extern:
        """The solver of (P1) as the extern this law calls
        (:func:`sdtrack.engine.c_predictive.solve_extern`)."""
        from sdtrack.engine.c_predictive import solve_extern

        return solve_extern(self)

    def params(self, period: float) -> dict[str, np.ndarray]:
        """``T``, the plan's limits and speed floor (``-inf``: none), the error transition's
        second row (31) for the SD start at ``k = 0`` (per loop with per-loop gains), the
        effort weight ``effort (T^2 / 2)^2`` and the actuator's limits (the law's own; a run
        with ``input_limits`` gives its own, :data:`reads_saturation`)."""
        phi = error_transition(self.k1, self.k2, period)
        return {"period": np.asarray(float(period)),
                "limit.u1": np.asarray(self.limits[0]), "limit.u2": np.asarray(self.limits[1]),
                "v_min": np.asarray(-math.inf if self.v_min is None else self.v_min),
                "phi.1.0": np.asarray(phi[..., 1, 0]), "phi.1.1": np.asarray(phi[..., 1, 1]),
                "weight": np.asarray(self.effort * (period * period / 2) ** 2),
                "saturation.0": np.asarray(self.limits[0]),
                "saturation.1": np.asarray(self.limits[1])}

    def _solve(self, xp: Any, x_hat: tuple, first: float, plan: tuple, p: Any) -> tuple:
        from sdtrack.engine.c_predictive import solver_options

        names = ("limit.u1", "limit.u2", "v_min", "phi.1.0", "phi.1.1", "period", "weight",
                 "saturation.0", "saturation.1")
        out = xp.call(self.solve.name, *solver_options(self), *x_hat, first,
                      *(p[n] for n in names), *plan, *p["preview"])
        return tuple(out)  # the plan (2 H), then U_k within the actuator's limits

    def init(self, xp, plant, y, ref_now, ref_next, p):
        """``k = 0``: the SD law's input held over the horizon, refined from ``y_0``; the
        state is ``(y_0, U_0, plan)``."""
        from sdtrack.laws.timestamps import held_sample

        out = self._solve(xp, y, 1.0, (0.0,) * (2 * self.horizon), p)
        u = out[2 * self.horizon:]
        return u, (*held_sample(xp, plant, y, y, None), *u, *out[:2 * self.horizon])

    def step(self, xp, plant, state, y, ref_now, ref_next, p):
        """``k >= 1``: the estimate (29) from ``y_{k-1}`` and ``U_{k-1}`` (the plan's first
        input) by the plant's hold step, the plan shifted and refined from it."""
        from sdtrack.laws.timestamps import held_sample

        x_hat = plant.hold(xp)(state[:4], state[4:6], p["period"])  # (29)
        out = self._solve(xp, x_hat, 0.0, state[6:], p)
        u = out[2 * self.horizon:]
        fresh = p["timing.fresh"] if self.lost_samples == "predict" else None
        return u, (*held_sample(xp, plant, y, x_hat, fresh), *u, *out[:2 * self.horizon])

    def preview_rows(self, refs: list, n_steps: int, period: float) -> np.ndarray:
        """The reference preview of every step, ``(R, N + 1, preview_width)``: at step ``k``
        the pairs ``z_d(t_k + j T / M)``, ``j = 0 ... H M``, then ``z_d'(t_k + i T)``,
        ``i = 0 ... H`` (the layout of ``engine/c/predictive_extern.c`` and of the
        deliverable's ``sdtrack_step``)."""
        h, m = self.horizon, self.points
        zref = self.reference_positions(refs, n_steps, period)  # (R, (N + H) M + 1)
        tv = np.arange(n_steps + h + 1) * period
        dz = np.stack([r.derivatives(tv)[:, 1, :] for r in refs])  # (R, N + H + 1, 2)
        pos = np.stack([zref.real, zref.imag], -1)
        k = np.arange(n_steps + 1)
        rows_z = pos[:, k[:, None] * m + np.arange(h * m + 1)]  # (R, N + 1, H M + 1, 2)
        rows_v = dz[:, k[:, None] + np.arange(h + 1)]  # (R, N + 1, H + 1, 2)
        n_r = len(refs)
        return np.ascontiguousarray(np.concatenate(
            [rows_z.reshape(n_r, n_steps + 1, -1), rows_v.reshape(n_r, n_steps + 1, -1)],
            axis=2))

    def supports(self, plant: Any) -> None:
        """The unicycle (25) itself: the solver predicts with the exact ZOH of (25), so a
        plant whose hold step differs (a subclass with other dynamics or parameters that
        enter them) is refused rather than controlled as if it were the unicycle."""
        require_plant(self, plant)

    def check_run(self, n_steps: int, x0: np.ndarray) -> None:
        """Refuse, before any work, a horizon longer than the run and a start below
        ``v_min``."""
        if self.horizon > n_steps:
            raise ParameterError(f"horizon H = {self.horizon} is longer than the run's "
                                 f"{n_steps} periods; choose H in [1, {n_steps}]")
        if self.v_min is not None:
            low = float(np.min(x0[..., 2]))
            if low < self.v_min:
                raise ParameterError(f"infeasible start: x(0) has speed {low:g} m/s below "
                                     f"v_min = {self.v_min:g} m/s")

    def reference_positions(self, refs: list, n_steps: int, period: float) -> np.ndarray:
        """``z_d`` at ``t = j T / M``, ``j = 0 ... (N + H) M``, as complex numbers,
        ``(R, (N + H) M + 1)``: the preview (P1) needs ``H`` periods past ``t_k``."""
        m = self.points
        t = np.arange((n_steps + self.horizon) * m + 1) * (period / m)
        z = np.stack([r.derivatives(t)[:, 0, :] for r in refs])
        return np.ascontiguousarray(z[..., 0] + 1j * z[..., 1])

    def counter_events(self, totals: dict[str, int]) -> list[str]:
        n = totals.get("qp_capped", 0)
        if not n:
            return []
        passes = self.qp_passes or 4 * 2 * self.horizon + 4
        return [f"the predictive law's QP stopped at its limit of {passes} "
                f"pass{'' if passes == 1 else 'es'} in {n} subproblems: their steps are "
                "feasible, not optimal (raise qp_passes)"]

    def __repr__(self) -> str:
        return (f"PredictiveSD(horizon={self.horizon}, points={self.points}, "
                f"iterations={self.iterations}, limits={self.limits}, v_min={self.v_min}, "
                f"qp_passes={self.qp_passes}, lost_samples={self.lost_samples!r})")


@functools.lru_cache(maxsize=64)
def _slowest(reference: Any, t_end: float, samples_per_second: int) -> tuple[float, float]:
    """``(speed, t)`` where the reference is slowest on ``[0, t_end]``, sampled at
    ``samples_per_second`` (at most 200 000 instants)."""
    t = np.linspace(0.0, t_end, min(max(int(samples_per_second * t_end), 2), 200_000) + 1)
    speed = np.hypot(*reference.derivatives(t)[:, 1, :].T)
    i = int(np.argmin(speed))
    return float(speed[i]), float(t[i])


def check_speed_bound(reference: Any, v_min: float | None, t_end: float,
                      samples_per_second: int = 2000) -> None:
    """Refuse ``v_min`` at or above the reference's own speed somewhere on ``[0, t_end]``
    (the reference needs less speed there than the law may take). The slowest instant is
    remembered per reference and horizon: every run of a law with a speed floor checks it."""
    if v_min is None:
        return
    try:
        speed, t = _slowest(reference, float(t_end), samples_per_second)
    except TypeError:  # a reference that cannot be hashed: sampled again
        speed, t = _slowest.__wrapped__(reference, float(t_end), samples_per_second)
    if v_min >= speed:
        raise ParameterError(f"v_min = {v_min:g} m/s is not below the reference's speed "
                             f"{speed:.4g} m/s at t = {t:.4g} s: the reference needs "
                             "less there; choose v_min below it")
