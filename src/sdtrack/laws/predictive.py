"""The multistep predictive SD law: causal receding-horizon tracking under actuator limits.

At step ``k`` (docs/predictive.md)::

    x_hat_k = y_0 (k = 0),   x_hat_k = Phi_T(y_{k-1}, U_{k-1}) (k >= 1)            (29)
    min over U_k ... U_{k+H-1} of  1/2 sum_{i<H} sum_{m=1..M} |z(t_{k+i} + m T/M) - z_d(.)|^2
        + 1/2 (terminal T)^2 |z'(t_{k+H}) - z_d'(t_{k+H})|^2 + effort term
        subject to |u_1| <= L_1, |u_2| <= L_2, V(t_{k+i+1}) >= V_min                 (P1)
    apply U_k; shift the plan; repeat at k + 1.

``Phi_T`` is the exact ZOH step of (25) (``systems.unicycle.Unicycle.zoh_step``), used both
as the estimator (29) and as the predictor over the ``H`` periods of (P1). (P1) is solved
by a fixed number of Gauss-Newton steps with the exact Jacobian, each subproblem (a convex
QP within the limits, the speed floors and a trust region) solved by a bounded active-set
method (``engine/c/predictive_solver.c``, :mod:`sdtrack.engine.c_predictive`), warm-started
from the previous plan shifted by one period, and at ``k = 0`` from the SD law's (30)-(32)
input held over the horizon: the cost per step is bounded and deterministic.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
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


class PredictiveSD:
    """The multistep predictive SD law (P1) on the unicycle (25).

    It is not traced like the one-step laws: a Gauss-Newton solve over ``2H`` inputs is a
    loop over small matrices, which its compiled loops
    (:mod:`sdtrack.engine.predictive_run`) run directly (straight-line tracing of it
    is tens of thousands of operations for ``H = 10``). It keeps the laws' causality: the
    estimate is (29) from ``y_{k-1}, U_{k-1}``.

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

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The broadcast shape of the gains (``()`` for scalar gains): a batch of loops may
        give each its own ``k1``, ``k2`` (a sweep's gain axes)."""
        return np.broadcast_shapes(self.k1.shape, self.k2.shape)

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

    def plan_rows(self, period: float, batch: tuple[int, ...]) -> np.ndarray:
        """The kernel's per-loop constants ``(L1, L2, V_min, Phi_21, Phi_22)`` (31): one row
        shared by every loop for scalar gains, else one per loop of ``batch``."""
        phi = error_transition(self.k1, self.k2, period)
        if phi.ndim > 2:
            phi = np.broadcast_to(phi, (*batch, 2, 2)).reshape(-1, 2, 2)
        phi = phi.reshape(-1, 2, 2)
        rows = np.empty((phi.shape[0], 5))
        rows[:, :3] = [*self.limits, -math.inf if self.v_min is None else self.v_min]
        rows[:, 3], rows[:, 4] = phi[:, 1, 0], phi[:, 1, 1]
        return rows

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
