"""The yardstick: the best zero-order-hold input sequence found with full preview.

For a scenario's period ``T``, ``N`` periods, initial state ``x(0)`` and limits, the bound
fits ``U_0 ... U_{N-1}`` knowing the whole reference (docs/predictive.md)::

    (B2)  min  1/2 sum_k sum_{m=1..M} |z(t_k + m T/M) - z_d(t_k + m T/M)|^2
    (Binf) min  e  subject to  |z(t) - z_d(t)| <= e  at the M points per period with
           t >= steady_state_from
    both  subject to  |u_1| <= L_1, |u_2| <= L_2, V(t_k) >= V_min,

with the exact plant (the ZOH step of (25)) and its exact Jacobian
(:func:`sdtrack.engine.c_predictive.residuals`, the law's own). (B2) is solved by
``scipy.optimize.least_squares`` (trust-region reflective, then dogbox where it stalls; box
limits; ``V >= V_min`` by a quadratic penalty of weight ``1e3`` per m/s, then made exactly
feasible by raising the accelerations where the speed would fall below). (Binf) starts from
(B2)'s optimum: a p-norm continuation (``p = 8, 32``) by ``least_squares``, then the epigraph
step by SLSQP, taken where SLSQP reports success. Both start from several initial
sequences (by default the saturated SD law's inputs and the predictive law's; the CLI adds
the scenario's law and the steering law). The reported error is the metric
``max |z(t_k) - z_d(t_k)|, t_k >= steady_state_from`` of the best sequence found (and its max
over the points between the samples): a local optimum, a yardstick, not a proof of
optimality. (Binf) bounds the points between the samples too: at the samples alone the
problem is degenerate, since two inputs per period can place the position exactly at the
next sample (a deadbeat sequence, error 0 without limits).

Nearly all of the time goes to ``least_squares``' SVD of the dense Jacobian, one per
iteration, of ``2 N M`` residual rows, ``N`` speed-penalty rows and the ``2 N`` rows the
trust-region reflective method appends, by ``2 N`` columns (1463 x 266 for the paper's
``N = 133``, ``M = 4``; 650 of them for ``examples/predictive.toml``). A multithreaded BLAS
makes these slower, not faster, on a machine whose cores are busy (its threads wait for each
other): the CLI runs BLAS on one thread (:func:`sdtrack.cli.main.single_threaded_blas`); a
program calling this module gets the same by setting ``OPENBLAS_NUM_THREADS=1`` before it
imports numpy (README, Performance).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sdtrack.errors import ParameterError, SdtrackError
from sdtrack.run.metrics import STEADY_STATE_FROM


class BoundNotConverged(SdtrackError, RuntimeError):
    """The bound's optimizer did not converge: no number is reported."""


OBJECTIVES = ("ls", "max")
MAX_BOUND_PERIODS = 1000
"""The longest run the bound takes. It fits ``2 N`` inputs with a dense Jacobian of
``2 N M`` rows: ``32 M N^2`` bytes, and work per iteration growing as ``N^3``. The paper's
``N = 133`` takes a minute or two; ``N = 1000`` would take hours."""


def check_bound_size(n_steps: int, points: int) -> None:
    """Refuse, before any work, a run longer than :data:`MAX_BOUND_PERIODS` periods."""
    if n_steps > MAX_BOUND_PERIODS:
        from sdtrack.validation import format_bytes

        raise ParameterError(
            f"the bound fits all {2 * n_steps} inputs of a {n_steps}-period run at once (a "
            f"dense Jacobian of {format_bytes(8.0 * 2 * n_steps * points * 2 * n_steps)}, "
            f"work growing as N^3); N must be at most {MAX_BOUND_PERIODS} periods: shorten "
            "t_end or lengthen the period")


@dataclass
class BoundResult:
    """One bound: the best sequence found, its metric, and how the optimizer got there."""

    objective: str
    error: float  # max position error at t_k >= steady_state_from (m)
    inputs: np.ndarray  # (N, 2)
    status: str  # the optimizer's status message (best start)
    starts: list[dict] = field(default_factory=list)  # per start: error, cost, status, converged
    intersample_error: float = math.nan  # the same max over the M points per period
    min_speed: float = math.nan
    max_abs_u: tuple[float, float] = (math.nan, math.nan)

    def as_row(self) -> dict:
        return {"objective": self.objective, "bound_m": self.error,
                "bound_intersample_m": self.intersample_error, "status": self.status,
                "starts": len(self.starts),
                "converged_starts": sum(s["converged"] for s in self.starts),
                "spread_m": (max(s["error"] for s in self.starts)
                             - min(s["error"] for s in self.starts)),
                "min_speed": self.min_speed, "max_abs_u1": self.max_abs_u[0],
                "max_abs_u2": self.max_abs_u[1]}


@dataclass
class _Problem:
    x0: np.ndarray
    zref: np.ndarray  # complex, (N M + 1,)
    zvel: np.ndarray  # complex, (N + 1,), unused (no terminal term)
    period: float
    points: int
    n_steps: int
    limits: tuple[float, float]
    v_min: float | None
    steady_k: int

    def trajectory(self, u: np.ndarray) -> np.ndarray:
        from sdtrack.engine.c_predictive import zoh_state

        x = np.empty((self.n_steps + 1, 4))
        x[0] = self.x0
        for k in range(self.n_steps):
            x[k + 1] = zoh_state(x[k], u[2 * k], u[2 * k + 1], self.period)
        return x

    def residuals(self, u: np.ndarray, jac: bool) -> tuple[np.ndarray, np.ndarray | None]:
        from sdtrack.engine.c_predictive import residuals

        rows = 2 * self.points * self.n_steps
        r = np.empty(rows + 2)
        j = np.empty((rows + 2, 2 * self.n_steps)) if jac else np.empty((1, 1))
        residuals(self.x0, np.ascontiguousarray(u), self.zref, self.zvel, 0, self.period,
                  self.points, self.n_steps, 0.0, r, j, jac)  # no terminal term
        return r[:rows], (j[:rows] if jac else None)

    def speeds(self, u: np.ndarray) -> np.ndarray:
        """``V(t_1) ... V(t_N)``: affine in the accelerations."""
        return self.x0[2] + self.period * np.cumsum(u[0::2])

    def speed_matrix(self) -> np.ndarray:
        """``dV(t_k)/du``: ``T`` on the accelerations of the periods before ``t_k``."""
        n = self.n_steps
        a = np.zeros((n, 2 * n))
        for k in range(n):
            a[k, 0:2 * k + 1:2] = self.period
        return a

    def feasible(self, u: np.ndarray) -> np.ndarray:
        """``u`` within the limits and ``V >= V_min`` (the accelerations raised where the
        speed would fall below, sequentially; a no-op on a feasible sequence)."""
        lo, hi = self.bounds()
        u = np.clip(u, lo, hi)
        if self.v_min is None:
            return u
        v = self.x0[2]
        for k in range(self.n_steps):
            low = min(max(-self.limits[0], (self.v_min - v) / self.period), self.limits[0])
            u[2 * k] = max(u[2 * k], low)
            v = v + self.period * u[2 * k]
        return u

    def metric(self, u: np.ndarray) -> float:
        x = self.trajectory(u)
        z = self.zref[:: self.points]
        err = np.abs(x[:, 0] + 1j * x[:, 1] - z)
        return float(np.max(err[self.steady_k:]))

    def intersample_metric(self, u: np.ndarray) -> float:
        """The max error over the ``M`` points per period of the steady-state window."""
        r, _ = self.residuals(u, False)
        e = np.hypot(r[0::2], r[1::2])
        return float(np.max(e[self.steady_k * self.points - 1:]))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        hi = np.tile(np.asarray(self.limits, float), self.n_steps)
        return -hi, hi


def _solve(fun, u, jac, lo, hi, max_nfev):
    """``least_squares``: trust-region reflective, then, if it did not converge, dogbox from
    where it stopped (each converges where the other stalls on these problems)."""
    from scipy.optimize import least_squares

    kw = dict(jac=jac, bounds=(lo, hi), x_scale="jac", xtol=1e-10, ftol=1e-10, gtol=1e-8,
              max_nfev=max_nfev)
    sol = least_squares(fun, u, method="trf", **kw)
    if sol.status <= 0 and np.all(np.isfinite(hi)):
        sol = least_squares(fun, sol.x, method="dogbox", **kw)
    return sol


def _least_squares(prob: _Problem, u0: np.ndarray, max_nfev: int) -> tuple[np.ndarray, dict]:

    lo, hi = prob.bounds()
    u = np.clip(u0, lo, hi)
    a_speed = prob.speed_matrix()
    weights = [0.0] if prob.v_min is None else [1e3]
    status, message, converged = 0, "", True
    for w in weights:
        def fun(v, w=w):
            r, _ = prob.residuals(v, False)
            if w == 0.0:
                return r
            return np.concatenate([r, w * np.minimum(prob.speeds(v) - prob.v_min, 0.0)])

        def jac(v, w=w):
            _, j = prob.residuals(v, True)
            if w == 0.0:
                return j
            active = (prob.speeds(v) - prob.v_min) < 0.0
            return np.vstack([j, w * a_speed * active[:, None]])

        sol = _solve(fun, u, jac, lo, hi, max_nfev)
        u = sol.x
        status, message = sol.status, sol.message
        converged = converged and sol.status > 0
    u = prob.feasible(u)
    violation = 0.0 if prob.v_min is None else float(max(0.0, np.max(prob.v_min
                                                                     - prob.speeds(u))))
    return u, {"status": f"least_squares: {message} (status {status})",
               "converged": bool(converged and violation < 1e-6), "violation": violation,
               "cost": float(0.5 * np.sum(prob.residuals(u, False)[0] ** 2))}


def _pnorm(prob: _Problem, u0: np.ndarray, max_nfev: int,
           powers: tuple[int, ...] = (8, 32)) -> tuple[np.ndarray, dict]:
    """The max error of the window approached by ``sum_q (|e_q| / e0)^p``, ``p`` continued
    8 then 32 (``least_squares`` on ``(|e_q| / e0)^(p/2)``, box limits, ``V_min`` penalty):
    the start of the epigraph step, where SLSQP's linearization holds."""

    lo, hi = prob.bounds()
    u = prob.feasible(np.asarray(u0, float))
    m, n, sk = prob.points, prob.n_steps, prob.steady_k
    idx = np.flatnonzero(np.arange(1, n * m + 1) >= sk * m)
    a_speed = prob.speed_matrix()
    w = 0.0 if prob.v_min is None else 1e3
    converged, message, status = True, "", 0
    for p in powers:
        e0 = max(prob.intersample_metric(u), 1e-12)

        def parts(v, jac, p=p, e0=e0):
            r, j = prob.residuals(v, jac)
            ex, ey = r[2 * idx], r[2 * idx + 1]
            f = (ex * ex + ey * ey) / e0**2
            rho = f ** (p / 4)
            pen = w * np.minimum(prob.speeds(v) - prob.v_min, 0.0) if w else np.zeros(0)
            if not jac:
                return np.concatenate([rho, pen]), None
            df = 2 * (ex[:, None] * j[2 * idx] + ey[:, None] * j[2 * idx + 1]) / e0**2
            drho = (p / 4) * (f ** (p / 4 - 1))[:, None] * df
            if w:
                active = (prob.speeds(v) - prob.v_min) < 0.0
                drho = np.vstack([drho, w * a_speed * active[:, None]])
            return np.concatenate([rho, pen]), drho

        sol = _solve(lambda v: parts(v, False)[0], u, lambda v: parts(v, True)[1], lo, hi,
                     max_nfev if p == powers[-1] else max_nfev // 10)
        u = prob.feasible(sol.x)
        status, message = sol.status, sol.message
        converged = sol.status > 0  # the earlier powers only warm-start the last
    return u, {"status": f"least_squares p = {powers[-1]}: {message} (status {status})",
               "converged": bool(converged), "violation": 0.0,
               "cost": prob.intersample_metric(u)}


def _minimax(prob: _Problem, u0: np.ndarray, maxiter: int) -> tuple[np.ndarray, dict]:
    """(Binf) by SLSQP on ``(U, e)``: ``min e`` s.t. ``e^2 - |err_q|^2 >= 0`` at every point
    ``q`` (``M`` per period) of the steady-state window."""
    from scipy.optimize import minimize

    from sdtrack.engine.c_predictive import residuals

    n = prob.n_steps
    sk = prob.steady_k
    lo, hi = prob.bounds()
    m = prob.points

    def errs(v):
        r = np.empty(2 * m * n + 2)
        j = np.empty((2 * m * n + 2, 2 * n))
        residuals(prob.x0, np.ascontiguousarray(v), prob.zref, prob.zvel, 0, prob.period, m,
                  n, 0.0, r, j, True)
        idx = np.flatnonzero(np.arange(1, n * m + 1) >= sk * m)  # points t >= t_sk
        return r[2 * idx], r[2 * idx + 1], j[2 * idx], j[2 * idx + 1]

    # variables: the inputs as displacements over a period (u T^2 / 2, m) and e / e0
    scale = np.full(2 * n, 2.0 / prob.period**2)
    u = np.clip(u0, lo, hi)
    e0 = max(prob.intersample_metric(u), 1e-9)
    z0 = np.concatenate([u / scale, [1.01]])

    def unscale(z):
        return z[:-1] * scale

    def cons(z):
        ex, ey, _, _ = errs(unscale(z))
        return z[-1] ** 2 - (ex * ex + ey * ey) / e0**2

    def cons_jac(z):
        ex, ey, jx, jy = errs(unscale(z))
        g = -2 * (ex[:, None] * jx + ey[:, None] * jy) * scale / e0**2
        return np.hstack([g, 2 * z[-1] * np.ones((len(ex), 1))])

    constraints = [{"type": "ineq", "fun": cons, "jac": cons_jac}]
    if prob.v_min is not None:
        a_speed = np.hstack([prob.speed_matrix() * scale, np.zeros((n, 1))])
        constraints.append({"type": "ineq",
                            "fun": lambda z: prob.speeds(unscale(z)) - prob.v_min,
                            "jac": lambda z: a_speed})
    last = np.zeros(2 * n + 1)
    last[-1] = 1.0
    sol = minimize(lambda z: z[-1], z0, jac=lambda z: last, method="SLSQP",
                   bounds=[*zip(lo / scale, hi / scale, strict=True), (0.0, None)],
                   constraints=constraints, options={"maxiter": maxiter, "ftol": 1e-10})
    u = prob.feasible(unscale(sol.x))
    violation = 0.0 if prob.v_min is None else float(max(0.0, np.max(prob.v_min
                                                                     - prob.speeds(u))))
    return u, {"status": f"SLSQP: {sol.message} (status {sol.status})",
               "converged": bool(sol.success and violation < 1e-6), "violation": violation,
               "cost": float(sol.x[-1] * e0)}


def optimal_bound(reference, x0, period: float, t_end: float, *, limits=None,
                  v_min: float | None = None, objective: str = "ls", points: int = 4,
                  starts: list[np.ndarray] | None = None,
                  steady_state_from: float = STEADY_STATE_FROM,
                  max_nfev: int = 2000,
                  progress: Callable[[str], None] | None = None) -> BoundResult:
    """The yardstick (module docstring) for one scenario.

    Parameters
    ----------
    reference : Reference
    x0 : array (4,)
        The initial state.
    period, t_end : float
        ``T`` and the horizon ``N T``.
    limits : (L1, L2), optional
        Box limits on the inputs (inf: none).
    v_min : float, optional
        Lower bound on the speed at every sampling instant.
    objective : {"ls", "max"}
        (B2) least squares, or (Binf) the max error by its epigraph (started from (B2)).
    points : int
        ``M`` points per period in (B2).
    starts : list of arrays (N, 2), optional
        Initial sequences; default: the saturated SD law's inputs and the predictive law's.
    progress : callable, optional
        Called with a short description after each optimizer phase of each start:
        :func:`phases_per_start` times per start (for a progress display).

    Raises
    ------
    BoundNotConverged
        If no start converged (the best converged start is reported; the others, and the
        spread of their errors, are in ``starts``).
    """
    from sdtrack.validation import horizon_steps, positive_finite, steady_state_start

    if objective not in OBJECTIVES:
        raise ParameterError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    period = positive_finite("period", period)
    n = horizon_steps(t_end, period)
    if isinstance(points, bool) or not isinstance(points, int) or not 1 <= points <= 16:
        raise ParameterError(f"points must be an integer in [1, 16], got {points!r}")
    check_bound_size(n, points)
    lims = (math.inf, math.inf) if limits is None else tuple(float(v) for v in limits)
    if len(lims) != 2 or not all(v > 0 for v in lims):
        raise ParameterError(f"limits must be a pair of numbers > 0, got {limits!r}")
    x0 = np.asarray(x0, float)
    if v_min is not None and x0[2] < v_min:
        raise ParameterError(f"infeasible start: x(0) has speed {x0[2]:g} m/s below "
                             f"v_min = {v_min:g} m/s")
    times = np.arange(n + 1) * period
    sk = int(np.argmax(times >= steady_state_start(steady_state_from) - 1e-9))
    t = np.arange(n * points + 1) * (period / points)
    z = reference.derivatives(t)[:, 0, :]
    prob = _Problem(x0, np.ascontiguousarray(z[:, 0] + 1j * z[:, 1]),
                    np.zeros(n + 1, complex), period, points, n, lims, v_min, sk)
    if starts is None:
        starts = default_starts(reference, x0, period, t_end, lims, v_min)
    rows: list[dict] = []
    best: tuple[float, np.ndarray, str] | None = None

    def done(i: int, what: str, count: int = 1) -> None:
        for _ in range(count):
            if progress:
                progress(f"bound: start {i + 1}/{len(starts)}, {what}")

    for i, s in enumerate(starts):
        u0 = np.asarray(s, float).reshape(-1)
        u, info = _least_squares(prob, u0, max_nfev)
        done(i, "least squares")
        if objective == "max" and info["converged"]:
            u, info = _pnorm(prob, u, max_nfev)
            done(i, "p-norm continuation")
            if info["converged"]:
                u_e, info_e = _minimax(prob, u, maxiter=200)
                done(i, "epigraph step")
                if info_e["converged"] and (prob.intersample_metric(u_e)
                                            <= prob.intersample_metric(u)):
                    u, info = u_e, info_e
                else:
                    info["status"] += f"; epigraph polish not taken ({info_e['status']})"
            else:
                done(i, "epigraph step skipped")
        elif objective == "max":
            done(i, "not converged, skipped", 2)
        err = prob.metric(u)
        rows.append({"error": err, **info})
        if info["converged"] and (best is None or err < best[0]):
            best = (err, u, info["status"])
    if best is None:
        raise BoundNotConverged("the bound's optimizer did not converge from any start ("
                                + "; ".join(r["status"] for r in rows) + ")")
    u = best[1]
    x = prob.trajectory(u)
    from sdtrack.experiments import bound_store

    bound_store.record(bound_store.problem_key(reference, x0, period, t_end, lims, v_min,
                                               steady_state_from, objective, points),
                       best[0], objective, best[2])
    return BoundResult(objective, best[0], u.reshape(n, 2), best[2], rows,
                       prob.intersample_metric(u), float(np.min(x[:, 2])),
                       (float(np.max(np.abs(u[0::2]))), float(np.max(np.abs(u[1::2])))))


def phases_per_start(objective: str) -> int:
    """How many optimizer phases :func:`optimal_bound` runs per start: 1 for ``ls``; 3 for
    ``max`` (least squares, p-norm continuation, epigraph step)."""
    return 1 if objective == "ls" else 3


def scenario_bound_steps(sc, objective: str = "ls") -> int:
    """How many times :func:`scenario_bound` calls its ``progress``: one per law simulated,
    then :func:`phases_per_start` per start (one start per law)."""
    laws = 1 + sum(sc.controller.kind != k for k in ("sd", "predictive", "sd_steer"))
    return laws * (1 + phases_per_start(objective))


def default_starts(reference, x0, period, t_end, limits, v_min) -> list[np.ndarray]:
    """The initial sequences of the bound: the SD law (29)-(32) saturated, and the
    predictive law (P1) with ``H = 5`` under the same limits."""
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.laws.predictive import PredictiveSD
    from sdtrack.run.simulate import simulate

    lim = np.asarray(limits, float)
    sd = simulate(EstimatorPredictor(estimator="exact"), reference, x0, period, t_end,
                  input_limits=lim)
    pred = simulate(PredictiveSD(5, limits=limits, v_min=v_min, iterations=4), reference, x0,
                    period, t_end, input_limits=lim)
    return [sd.inputs, pred.inputs]


def stored_scenario_bound(sc, plant, ref, x0) -> dict | None:
    """The bound recorded for a scenario's problem
    (:mod:`sdtrack.experiments.bound_store`; the unicycle
    and a digital law only), or None: what ``sdtrack simulate`` adds to its metrics row."""
    from sdtrack.experiments import bound_store
    from sdtrack.model.plants.capabilities import capabilities

    if "unicycle_states" not in capabilities(plant) or sc.controller.kind == "ct":
        return None
    return bound_store.lookup(ref, x0, sc.period, sc.t_end, sc.input_limits(),
                              sc.limits.v_min if sc.limits else None, sc.steady_state_from)


def scenario_bound(sc, base_dir=".", objective: str = "ls",
                   progress: Callable[[str], None] | None = None
                   ) -> tuple[BoundResult, list[dict]]:
    """The bound of a scenario and the metrics rows of its law, the saturated SD law
    (29)-(32), the SD law with constraint-aware steering and the predictive law (P1)
    (``H = 10`` unless the scenario's own), each with
    ``bound_ratio`` = error / bound. ``progress`` is called with a short description after
    each law's run and each optimizer phase (:func:`scenario_bound_steps` times in all).

    Raises
    ------
    ConfigError
        For a scenario the bound cannot take (not the unicycle, a continuous law, fixed
        point, a ``[timing]`` or ``[truth]`` table, measurement noise) or a bad input
        (``v_min``, the start).
    BoundNotConverged
        If the optimizer did not converge.
    """
    from sdtrack.config.scenario import check_scenario
    from sdtrack.errors import ConfigError
    from sdtrack.experiments.tables import metrics_row
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.laws.predictive import PredictiveSD
    from sdtrack.model.plants.capabilities import capabilities
    from sdtrack.run.simulate import simulate
    from sdtrack.validation import horizon_steps

    plant, ref, _ = check_scenario(sc, base_dir)
    if sc.timing is not None:
        raise ConfigError(f"scenario {sc.name!r}: the bound is the best ZOH input sequence "
                          "held on the nominal grid t_k = k T; remove the [timing] table "
                          "(the laws' timed runs are for `sdtrack simulate`)")
    if sc.truth is not None:
        raise ConfigError(f"scenario {sc.name!r}: the bound is the best ZOH input sequence "
                          "on the law's own model; remove the [truth] table (the laws' runs "
                          "on a truth are for `sdtrack simulate`)")
    if any(sc.noise_std):
        raise ConfigError(f"scenario {sc.name!r}: the bound is computed from noise-free "
                          "states; give noise_std = 0 (the laws' noisy runs are for "
                          "`sdtrack simulate`)")
    try:
        check_bound_size(horizon_steps(sc.t_end, sc.period), 4)
    except ParameterError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    if "unicycle_states" not in capabilities(plant) or sc.controller.kind == "ct":
        raise ConfigError(f"scenario {sc.name!r}: the bound is computed for the unicycle and a "
                          "digital law (kind = 'sd', 'cthold' or 'predictive')")
    if sc.arithmetic != "float64":
        raise ConfigError(f"scenario {sc.name!r}: the bound compares float64 laws; give "
                          "arithmetic = 'float64'")
    v_min = sc.limits.v_min if sc.limits else None
    limits = sc.input_limits() or (math.inf, math.inf)
    try:
        x0 = np.asarray(sc.initial_states(plant, ref), float)
        laws = {"scenario": sc.build_law(plant)}
        if sc.controller.kind != "sd":
            laws["sd"] = EstimatorPredictor(sc.controller.k1, sc.controller.k2, "exact")
        if sc.controller.kind != "predictive":
            laws["predictive"] = PredictiveSD(10, limits=limits, v_min=v_min)
        if sc.controller.kind != "sd_steer":
            from sdtrack.laws.steering import SteeringSD

            laws["sd_steer"] = SteeringSD(limits, v_min, sc.controller.k1, sc.controller.k2)
        runs = {}
        for k, law in laws.items():
            runs[k] = simulate(law, ref, x0, sc.period, sc.t_end, input_limits=sc.input_limits(),
                               label=f"{sc.name}.{k}")
            if progress:
                progress(f"simulated the {k} law")
        starts = [r.inputs for r in runs.values()]
        bound = optimal_bound(ref, x0, sc.period, sc.t_end, limits=limits, v_min=v_min,
                              objective=objective, starts=starts,
                              steady_state_from=sc.steady_state_from, progress=progress)
    except ParameterError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    rows = []
    for k, res in runs.items():
        row = metrics_row(res, f"{sc.name}.{k}", sc.steady_state_from)
        row["bound_objective"] = objective
        row["bound_m"] = bound.error
        row["bound_ratio"] = row["max_error_after_2s_m"] / bound.error
        rows.append(row)
    return bound, rows
