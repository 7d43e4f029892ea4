"""The general method of Section III for any plant of the class (1): Steps 1-3.

At step ``k``, from the estimate ``x_hat_k`` (Step 3, eq. 12):

1. the flat flag of the estimate ``zeta_k = [z, ..., z^(r-1)](x_hat_k)`` and the target
   (Step 1): from the linearized error dynamics (31), ``zeta^t = zeta_d(t_{k+1}) +
   e^{A_d T} (zeta_k - zeta_d(t_k))`` with ``A_d`` the companion matrix of
   ``s^r + c_{r-1} s^(r-1) + ... + c_0``; or (5)/(13) in state coordinates,
   ``x^t = x^d_{k+1} + mu (x_hat_k - x^d_k)`` with ``mu`` a scalar or an ``n x n`` matrix;
2. the steering polynomial ``p_k`` on ``[0, T]``: per flat component the Hermite polynomial of
   degree ``2r - 1`` matching ``z ... z^(r-1)`` of the estimate at ``0`` and of the target at
   ``T`` (the endpoint conditions ``beta`` needs);
3. along it ``x_k(nu) = beta(p_k(nu), ...)`` and ``u_k(nu) = alpha(p_k(nu), ...)``, and the
   averaging law (11) (Step 2) by an error-controlled adaptive Gauss-Kronrod quadrature over
   ``[0, T]`` (:mod:`sdtrack.laws.averaging`)::

       U_k = (int g1(x_k(nu)) dnu)^(-1) int g1(x_k(nu)) u_k(nu) dnu

   with the time average (8) ``U_k = (1/T) int u_k`` where ``int g1`` is singular or
   ill-conditioned (counted in the result's events, as are steps where the quadrature did
   not reach its tolerance).

For the unicycle (``g1 = I``) this is the closed-form law (32) up to the quadrature's
tolerance (whole turns removed from the heading row as (32)'s ``wrap`` does).
With the adaptive rule the law is a state machine whose averaging step is an extern
(:class:`~sdtrack.laws.flat_externs.AveragingSD`), run by the one loop on the numpy reference
engine in float64. Where the plant allows, :meth:`FlatEstimatorPredictor.traced` gives the
same law as a state machine the tracer records to the end, compiled and in fixed point:
:class:`EndpointSD` (``g1 = I``: (11) exact from the
endpoints) and :class:`QuadratureSD` (``g1`` diagonal, given ``nodes``: ``int g1`` by a fixed
Gauss rule, what a board runs).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.linalg import expm

from sdtrack.errors import ParameterError
from sdtrack.laws import integral as itg
from sdtrack.laws import observer as obs
from sdtrack.laws import timestamps as ts
from sdtrack.laws.averaging import (
    Integrals,
    adaptive_integrals,
    endpoint_average,
    fixed_gauss_integrals,
    solve_average,
    wrap_angle_rows,
)
from sdtrack.laws.contract import DigitalController, GeneralLaw
from sdtrack.laws.cthold import MAX_DELAY, CTHold
from sdtrack.laws.registry import require_plant
from sdtrack.model.estimators import Estimator, get_estimator
from sdtrack.model.plants.capabilities import capabilities
from sdtrack.validation import nonnegative_int

_TINY = np.finfo(float).tiny


def chain_gains(gains: Sequence[float], order: int) -> np.ndarray:
    """Validated coefficients ``(c_0, ..., c_{r-1})`` of a Hurwitz polynomial
    ``s^r + c_{r-1} s^(r-1) + ... + c_0``."""
    c = np.asarray(gains, dtype=float)
    if c.shape != (order,) or not np.all(np.isfinite(c)):
        raise ParameterError(f"gains must be {order} finite numbers (c_0 ... c_{order - 1}) for "
                             f"a flat output of order r = {order}, got {gains!r}")
    roots = np.roots(np.concatenate([[1.0], c[::-1]]))
    if np.any(roots.real >= 0):
        raise ParameterError(f"gains {tuple(c)} give error dynamics with roots {roots}; all "
                             "must have negative real parts")
    return c


def gains_from_poles(poles: Sequence[float]) -> tuple[float, ...]:
    """``(c_0, ..., c_{r-1})`` of ``prod (s - p_i)``: e.g. ``(-5, -5, -5)`` -> (125, 75, 15)."""
    coeffs = np.real(np.poly(np.asarray(poles)))
    return tuple(float(v) for v in coeffs[1:][::-1])


def companion(c: np.ndarray) -> np.ndarray:
    """The error dynamics ``A_d`` of ``z^(r) = -sum c_j z^(j)`` (eq. 28 for r = 2)."""
    r = len(c)
    a = np.zeros((r, r))
    a[:-1, 1:] = np.eye(r - 1)
    a[-1] = -c
    return a


def default_gains(plant: Any, k1: float = 14.0, k2: float = 100.0) -> tuple[float, ...]:
    """The paper's ``(k2, k1)`` for ``r = 2``; a triple pole at -5 for ``r = 3``."""
    r = plant.flat_order
    if r == 2:
        return (k2, k1)
    return gains_from_poles([-5.0] * r)


class _Hermite:
    """Hermite interpolation of degree ``2r-1`` on ``[0, T]`` (Step 1's steering polynomial)."""

    def __init__(self, r: int) -> None:
        k = np.arange(2 * r)
        m = np.zeros((2 * r, 2 * r))
        for j in range(r):
            fall = np.array([math.perm(int(i), j) for i in k], dtype=float)
            m[j] = np.where(k == j, fall, 0.0)  # derivative j at s = 0
            m[r + j] = fall  # derivative j at s = 1
        self.minv = np.linalg.inv(m)
        self.r = r

    def coefficients(self, start: np.ndarray, end: np.ndarray, period: float) -> np.ndarray:
        """Monomial coefficients in ``s = nu / T`` ``(B, 2r, m)`` from endpoint flags
        ``(B, r, m)``, of the polynomial minus its start value ``z(0)``: the position step
        ``z(T) - z(0)`` is exact in floating point when the two are close, so the
        derivatives of the polynomial do not inherit the rounding of the positions' size."""
        scale = period ** np.arange(self.r)
        start = start * scale[:, None]
        end = end * scale[:, None]
        offset = start[..., :1, :]
        rhs = np.concatenate([start[..., 1:, :], end[..., :1, :] - offset, end[..., 1:, :]],
                             axis=-2)
        c = np.einsum("kl,blm->bkm", self.minv[:, 1:], rhs)
        c[:, 0] = 0.0
        return np.concatenate([offset, c], axis=-2)

    def flags(self, coef: np.ndarray, s: np.ndarray, period: float) -> np.ndarray:
        """``[p, p', ..., p^(r)]`` (derivatives in ``nu``) at ``s`` ``(K, M)`` from
        :meth:`coefficients` ``(M, 1 + 2r, m)``: shape ``(K, M, r+1, m)``."""
        r, deg = self.r, 2 * self.r
        offset, coef = coef[None, :, 0, :], coef[:, 1:]
        s = s[..., None]
        out = []
        for j in range(r + 1):
            # Horner: sum_{i >= j} perm(i, j) c_i s^(i-j)
            acc = math.perm(deg - 1, j) * coef[None, :, deg - 1, :]
            for i in range(deg - 2, j - 1, -1):
                acc = acc * s + math.perm(i, j) * coef[None, :, i, :]
            out.append(acc / period**j if j else acc + offset)
        return np.stack(out, axis=-2)


class FlatEstimatorPredictor(GeneralLaw):
    """The general SD law of Section III (see the module docstring).

    Parameters
    ----------
    gains : sequence of float, optional
        ``(c_0, ..., c_{r-1})`` of the linearized error dynamics (default: the paper's
        ``(100, 14)`` for ``r = 2``, a triple pole at -5 for ``r = 3``).
    mu : float or (n, n) array, optional
        Use the target (5)/(13) in state coordinates with this contraction instead.
    estimator : str or Estimator
        ``rk1`` ... ``rk5``, ``exact`` (the plant's hold step) or ``ideal``.
    nodes : int, optional
        Use one fixed Gauss-Legendre rule with this many nodes for the averaging integrals
        instead of the adaptive rule (no error control). On a plant with a diagonal ``g1``
        (``diagonal_input_gain``, the curvature unicycle) this is the compiled, fixed-point
        law :class:`QuadratureSD`, where the rule integrates only ``int g1`` (the path
        length) and ``int g1 u`` is exact from the endpoints. Elsewhere it runs on numpy and
        integrates both (kept for comparison: 48 nodes miss the law (32) by a relative 0.28
        at step 26 of the paper run with initial error (40, -30), and by up to ~1e3 on
        random steering polynomials whose speed dips).
    rtol : float
        Relative tolerance of the adaptive Gauss-Kronrod quadrature of (11) and (8)
        (:func:`sdtrack.laws.averaging.adaptive_integrals`), against ``int |integrand|``.
    max_depth, max_intervals : int
        Bisection depth and intervals per step of the adaptive rule; where they do not
        suffice for ``rtol`` the run reports it in its events.
    max_condition : float
        ``int g1`` with a larger condition number uses the time average (8).
    timestamps : bool
        Use the board's timestamps (:mod:`sdtrack.laws.timestamps`); needs the traced
        law (:meth:`traced`).
    lost_samples : {"stale", "predict"}, optional
        As in :class:`~sdtrack.laws.EstimatorPredictor`; ``"predict"`` needs the
        traced law.
    integral, input_limits, anti_windup : optional
        Integral action on the flat error with anti-windup (:mod:`sdtrack.laws.integral`,
        (I1)-(I5)), as in :class:`~sdtrack.laws.EstimatorPredictor`: the extra pole
        ``p_I < 0`` of each flat output's error polynomial, the law's input limits (one per
        input); needs the traced :class:`EndpointSD`.
    observer : {None, "constant", "ramp"}
        The causal input-disturbance observer (:mod:`sdtrack.laws.observer`, (O1)-(O6)):
        on a plant with ``x_a' = u`` the disturbance on ``u``, on a plant with first-order
        actuators the disturbance at the actuators' output (a turn-rate bias ``theta' = w +
        d``). Needs the traced law :class:`EndpointSD` and the plant capability
        ``input_disturbance``; not with ``integral``. Default None.
    observer_gain : float or sequence of float
        The observer's gain in (0, 1], one or one per input.

    Notes
    -----
    The actuated angle rows of ``int g1 u`` are the heading change along the steering
    polynomial; whole turns are removed from them (the shortest turn, as in (32)):
    see :mod:`sdtrack.laws.averaging`.
    """

    name = "sd"

    def __init__(self, gains: Sequence[float] | None = None, mu: Any = None,
                 estimator: str | Estimator = "rk4", nodes: int | None = None,
                 rtol: float = 1e-12, max_depth: int = 30, max_intervals: int = 200,
                 max_condition: float = 1e10, timestamps: bool = False,
                 lost_samples: str | None = None, integral: float | None = None,
                 input_limits: Any = None, anti_windup: bool = True,
                 observer: str | None = None, observer_gain: Any = 1.0) -> None:
        self.timestamps, self.predict_lost = ts.timing_options(timestamps, lost_samples)
        self.observer = obs.check_observer(observer, observer_gain, get_estimator(estimator),
                                           self.timestamps, self.predict_lost, None)
        self.integral = itg.check_integral(integral, input_limits, anti_windup,
                                           self.timestamps, self.observer)
        self.lost_samples = lost_samples
        if timestamps:
            self.name = "sd_ts"
        self.gains_input = None if gains is None else tuple(float(g) for g in gains)
        self.mu = None if mu is None else np.asarray(mu, dtype=float)
        if self.mu is not None and (not np.all(np.isfinite(self.mu))
                                    or (self.mu.ndim == 0 and not 0 <= self.mu < 1)):
            raise ParameterError(f"mu must be a number in [0, 1) or an n x n matrix, got {mu!r}")
        if self.mu is not None and self.mu.ndim == 2 and np.max(
                np.abs(np.linalg.eigvals(self.mu))) >= 1:
            raise ParameterError("mu must have all eigenvalues inside the unit circle")
        self.estimator = get_estimator(estimator)
        self.lag = self.estimator.lag
        if nodes is not None and (isinstance(nodes, bool) or not isinstance(nodes, int)
                                  or not 2 <= nodes <= 200):
            raise ParameterError(f"nodes must be None or an integer in [2, 200], got "
                                 f"{nodes!r}")
        self.nodes = nodes
        if not 1e-14 <= rtol < 1:
            raise ParameterError(f"rtol must be in [1e-14, 1), got {rtol!r}")
        self.rtol = float(rtol)
        self.max_depth = nonnegative_int("max_depth", max_depth)
        self.max_intervals = nonnegative_int("max_intervals", max_intervals)
        if self.max_intervals < 1:
            raise ParameterError("max_intervals must be >= 1")
        if not max_condition > 1:
            raise ParameterError("max_condition must be > 1")
        self.max_condition = float(max_condition)

    @property
    def key(self) -> tuple:
        return ("flat-sd", self.estimator.name, self.gains_input, self.nodes, self.rtol,
                self.max_depth, self.max_intervals,
                None if self.mu is None else self.mu.tobytes(), self.timestamps,
                self.predict_lost, self.integral, self.observer)

    def supports(self, plant: Any) -> None:
        super().supports(plant)
        itg.check_inputs(self.integral, plant)
        for option, on in (("timestamps", self.timestamps), ("integral", self.integral)):
            why = self.traced_refusal(plant) if on else None
            if why is not None:  # (lost_samples='predict' runs with externs too)
                raise ParameterError(f"{option} {'need' if option == 'timestamps' else 'needs'}"
                                     f" the traced general SD law: {why}")
        if self.observer is not None:
            obs.check_plant(self.observer, self, plant)
            why = self.traced_refusal(plant)
            if why is not None:
                raise ParameterError(f"observer needs the traced general SD law: {why}")

    def traced_refusal(self, plant: Any) -> str | None:
        """Why :meth:`traced` gives None on ``plant`` with these options (None: it gives a
        law): an option that excludes the traced law, or the plant capabilities
        (:mod:`sdtrack.model.plants.capabilities`) its traced form requires
        (:attr:`EndpointSD.requires`, :attr:`QuadratureSD.requires`), in one message."""
        from sdtrack.laws.registry import plant_refusal
        from sdtrack.model.plants.capabilities import capabilities

        name = plant.name
        have = capabilities(plant)
        if self.mu is not None:
            return "mu excludes it (give no mu: the target (31))"
        if self.integral is not None and "endpoint_averaging" not in have:
            return (f"with integral it is EndpointSD only, and the plant {name!r} lacks "
                    "'endpoint_averaging' (x_a' = u on the actuated states)")
        if "endpoint_averaging" in have:
            if self.nodes is not None:
                return (f"on the plant {name!r} ((11) closed form from the ends) nodes "
                        "excludes it: (11) is exact there, give no nodes")
            return plant_refusal("the traced general SD law (EndpointSD)", plant,
                                 EndpointSD.requires)
        if "diagonal_input_gain" in have:
            if self.timestamps:
                return (f"on the plant {name!r} (g1 depends on the state) the traced law is "
                        "QuadratureSD, whose fixed rule is laid out for T: it does not run "
                        "with timestamps (lost_samples='predict' without timestamps does)")
            if self.nodes is None:
                return (f"on the plant {name!r} (g1 depends on the state) it needs a fixed "
                        "rule: give nodes=N (an integer in [2, 200])")
            return plant_refusal("the traced general SD law (QuadratureSD)", plant,
                                 QuadratureSD.requires)
        return plant_refusal("the traced general SD law (EndpointSD, or QuadratureSD with "
                             "nodes)", plant,
                             EndpointSD.requires if self.nodes is None else QuadratureSD.requires)

    def target(self, plant: Any, x_hat: np.ndarray, zd_k: np.ndarray, zd_k1: np.ndarray,
               transition: np.ndarray) -> np.ndarray:
        """The target flag ``[z, ..., z^(r-1)]`` at ``t_{k+1}``, shape ``(B, r, m)``
        (``transition``: ``e^{A_d T}``, ``(r, r)`` or one per loop ``(B, r, r)``).

        Linear mode (31): ``zeta_d(t_{k+1}) + e^{A_d T} (zeta(x_hat) - zeta_d(t_k))``.
        ``mu`` mode (13): the flag of ``x^d_{k+1} + mu (x_hat - x^d_k)``, angle states'
        differences wrapped. (On unicycle-like plants a scalar ``mu`` does not correct the
        position: the target velocity carries no position feedback; (31) does.)
        """
        if self.mu is None:
            zeta = plant.flat_output(x_hat)
            rule = "bij,bjm->bim" if np.ndim(transition) == 3 else "ij,bjm->bim"  # per loop
            return zd_k1 + np.einsum(rule, transition, zeta - zd_k)
        xd_k = plant.beta(zd_k, check=False)
        xd_k1 = plant.beta(zd_k1, check=False)
        dx = x_hat - xd_k
        for i in plant.angles:
            dx[..., i] = np.angle(np.exp(1j * dx[..., i]))
        mu = self.mu
        return plant.flat_output(xd_k1 + (mu * dx if mu.ndim == 0 else dx @ mu.T))

    def state_machine(self, plant: Any) -> DigitalController:
        """:meth:`traced` where the plant allows, else :class:`~sdtrack.laws.flat_externs.
        AveragingSD`: the same law with (11) by the adaptive quadrature (or ``nodes``) as an
        extern, on the numpy reference engine."""
        law = self.traced(plant)
        return law if law is not None else self.with_externs(plant)

    def with_externs(self, plant: Any) -> DigitalController:
        """The law with (11) as an extern on ``plant``, even where it is traced (there, an
        independent computation of the traced law's averaging step)."""
        from sdtrack.laws.flat_externs import AveragingSD

        if self.observer is not None:
            raise ParameterError("observer runs in the traced law only (EndpointSD): "
                                 "give observer=None for the law with externs")
        return AveragingSD(self, plant)

    def traced(self, plant: Any) -> DigitalController | None:
        """The same law as a traced state machine, where the plant allows, with flatness maps
        written against ``xp`` (``flat_flag``, ``state_from_flag``) and the target (31):

        * a plant whose actuated states obey ``x_a' = u`` (``identity_input_gain``) with the
          default adaptive averaging, which is then exact (no quadrature): :class:`EndpointSD`;
        * a plant with ``x_a,j' = g_j(x) u_j`` (``diagonal_input_gain``, ``input_gain``)
          given ``nodes``: (11) with ``int g1`` by that fixed Gauss rule,
          :class:`QuadratureSD` (no timestamps).

        It runs compiled, batch-independent and in fixed point; None otherwise (then
        :meth:`state_machine` is the law with externs, e.g. the adaptive rule on a
        state-dependent ``g1``; :meth:`traced_refusal` says why)."""
        if self.traced_refusal(plant) is not None:
            return None
        r = plant.flat_order
        chain = chain_gains(self.gains_input or default_gains(plant), r)
        if self.nodes is None:
            ob = self.observer
            return EndpointSD(chain, self.estimator, r, self.timestamps, self.lost_samples,
                              integral=self.integral,
                              observer=None if ob is None else ob.model,
                              observer_gain=1.0 if ob is None else ob.gain)
        return QuadratureSD(chain, self.estimator, r, self.nodes, unit_gain_rows(plant),
                            self.lost_samples)

    def __repr__(self) -> str:
        extra = ("" if self.observer is None else f", observer={self.observer.model!r}, "
                 f"observer_gain={self.observer.gain}")
        return (f"FlatEstimatorPredictor(gains={self.gains_input}, estimator="
                f"{self.estimator.name!r}, nodes={self.nodes}, rtol={self.rtol:g}{extra})")


def steering_average(plant: Any, start: np.ndarray, end: np.ndarray, period: float, *,
                     nodes: int | None = None, rtol: float = 1e-12, max_depth: int = 30,
                     max_intervals: int = 200, max_condition: float = 1e10,
                     hermite: _Hermite | None = None) -> tuple[np.ndarray, np.ndarray, Any]:
    """Steps 1-2 from the flags: the held input (11) (or (8)) along the Hermite steering
    polynomial from the flag ``start`` at ``0`` to ``end`` at ``T`` (both ``(B, r, m)``).

    Returns ``(U (B, m), fallback (B,) bool, integrals)`` with the
    :class:`sdtrack.laws.averaging.Integrals` of the quadrature (``nodes=None``: adaptive to
    ``rtol``; an int: one fixed Gauss-Legendre rule). Angle rows: see
    :func:`sdtrack.laws.averaging.wrap_angle_rows`.

    A plant whose actuated states obey ``x_a' = u`` (``g1 = I``, no drift on them) may say
    so with a true attribute ``identity_input_gain`` (the capability of that name): (11) is
    then
    :func:`sdtrack.laws.averaging.endpoint_average` of ``beta`` at the two ends (for the unicycle,
    (32)), with no quadrature (empty integrals).
    """
    r = plant.flat_order
    herm = hermite or _Hermite(r)
    start = np.asarray(start, dtype=float)
    end = np.broadcast_to(np.asarray(end, dtype=float), start.shape)
    m = start.shape[-1]
    actuated = list(plant.actuated)
    angle_rows = [i for i, j in enumerate(actuated) if j in plant.angles]
    angle_states = [actuated[i] for i in angle_rows]
    if "identity_input_gain" in capabilities(plant):
        # x_a' = u on the actuated states: (11) in closed form, no quadrature
        xs = [plant.beta(f, check=False)[:, actuated] for f in (start, end)]
        out = endpoint_average(*xs, period, tuple(angle_rows))
        b = len(out)
        ones = np.ones(b, dtype=bool)
        return out, ~ones, Integrals(np.full((b, 0), np.nan), np.zeros((b, 0)),
                                     np.zeros((b, 0)), ones, np.zeros(b, dtype=np.int64))
    coef = herm.coefficients(start, end, period)

    def integrand(owner, s):
        # (11)'s integrands along x_k = beta(p_k), u_k = alpha(p_k), then (8)'s u_k, then f
        # on the actuated angle rows (for wrap_angle_rows)
        flags = herm.flags(coef[owner], s, period)
        xs = plant.beta(flags[..., :r, :], check=False)
        with np.errstate(all="ignore"):
            us = plant.alpha(flags, check=False)
            g = plant.g1(xs)
            gu = np.einsum("...ij,...j->...i", g, us)
        parts = [np.reshape(g, (*s.shape, m * m)), gu, us]
        if angle_rows:
            parts.append(plant.f(xs)[..., angle_states])
        return np.concatenate(parts, axis=-1)

    if nodes is None:
        res = adaptive_integrals(integrand, len(coef), rtol, max_depth, max_intervals)
    else:
        res = fixed_gauss_integrals(integrand, len(coef), nodes)
    ints = res.value * period
    g_int = ints[:, : m * m].reshape(-1, m, m)
    gu_int = ints[:, m * m: m * m + m]
    u_int = ints[:, m * m + m: m * m + 2 * m]
    if angle_rows:
        ends = [plant.beta(f, check=False)[:, angle_states] for f in (start, end)]
        gu_int[:, angle_rows] = wrap_angle_rows(gu_int[:, angle_rows], ints[:, m * m + 2 * m:],
                                                *ends)
    out, fallback = solve_average(g_int, gu_int, u_int, period, max_condition)
    return out, fallback, res


class FlatCTHold(GeneralLaw):
    """CT+Hold for any plant of the class: the linearizing law
    ``u = alpha(flag(x), z_d^(r) - sum c_j (z^(j) - z_d^(j)))`` on the sample ``y_{k-d}``."""

    name = "cthold"

    def __init__(self, gains: Sequence[float] | None = None, delay: int = 1) -> None:
        self.gains_input = None if gains is None else tuple(float(g) for g in gains)
        self.delay = nonnegative_int("delay", delay, MAX_DELAY)
        self.lag = self.delay

    @property
    def key(self) -> tuple:
        return ("flat-cthold", self.delay, self.gains_input)

    def traced_refusal(self, plant: Any) -> str | None:
        """Why :meth:`traced` gives None on ``plant``: the plant capabilities
        :attr:`LinearizingCTHold.requires` it lacks (None: it gives a law)."""
        from sdtrack.laws.registry import plant_refusal

        return plant_refusal("the traced general CT+Hold (LinearizingCTHold)", plant,
                             LinearizingCTHold.requires)

    def traced(self, plant: Any) -> DigitalController | None:
        """The same law as a traced state machine where the plant gives its flatness maps
        against ``xp`` (compiled, batch-independent, fixed point); None otherwise."""
        if self.traced_refusal(plant) is not None:
            return None
        r = plant.flat_order
        return LinearizingCTHold(chain_gains(self.gains_input or default_gains(plant), r),
                                 self.delay, r)

    def state_machine(self, plant: Any) -> DigitalController:
        """:meth:`traced` where the plant allows, else :class:`~sdtrack.laws.flat_externs.
        ArrayMapsCTHold`: the same law with the plant's numpy flatness maps as an extern."""
        law = self.traced(plant)
        return law if law is not None else self.with_externs(plant)

    def with_externs(self, plant: Any) -> DigitalController:
        """The law on the plant's numpy flatness maps (an extern), even where it is traced
        (there, an independent computation of the traced law)."""
        from sdtrack.laws.flat_externs import ArrayMapsCTHold

        r = plant.flat_order
        return ArrayMapsCTHold(chain_gains(self.gains_input or default_gains(plant), r),
                               self.delay, plant)


def flat_linearizing_input(plant: Any, c: np.ndarray, x: np.ndarray,
                           ref: np.ndarray) -> np.ndarray:
    """``u`` making ``z^(r) = z_d^(r) - sum_j c_j (z^(j) - z_d^(j))`` at ``x``;
    ``ref = [z_d, ..., z_d^(r)]`` of shape ``(..., r+1, m)``."""
    r = plant.flat_order
    flag = plant.flat_output(x)
    v = ref[..., r, :] - np.einsum("j,...jm->...m", c, flag - ref[..., :r, :])
    with np.errstate(all="ignore"):
        return plant.alpha(np.concatenate([flag, v[..., None, :]], axis=-2), check=False)


@functools.lru_cache(maxsize=256)
def _transition(chain: tuple[float, ...], period: float) -> np.ndarray:
    """``e^{A_d T}`` of the companion matrix of ``chain`` (remembered per configuration):
    for ``r = 2`` the SD law's closed form (:func:`sdtrack.laws.transition.error_transition_2x2`,
    so that the general law on the unicycle is the paper law's bits), else ``expm``."""
    if len(chain) == 2:
        from sdtrack.laws.transition import error_transition_2x2

        return error_transition_2x2(chain[1], chain[0], period)
    return expm(companion(np.asarray(chain)) * period)


class EndpointSD(DigitalController):
    """The general SD law of Section III for plants whose actuated states obey
    ``x_a' = u``, as a state machine (what :meth:`FlatEstimatorPredictor.traced` returns).

    Along the steering polynomial ``x_a' = u``, so the averaging law (11) is exact from the
    endpoint states: ``U_k = (x_a(target) - x_a(x_hat_k)) / T`` with
    ``x(.) = beta(flag)``, angle rows the shortest turn as in (32); the target flag is (31),
    ``zeta^t = zeta_d(t_{k+1}) + e^{A_d T} (zeta(x_hat_k) - zeta_d(t_k))``. On the unicycle
    this is (29)-(32) operation for operation. The state is ``(y_{k-1}, U_{k-1})``.
    ``timestamps`` and ``lost_samples`` as in
    :class:`~sdtrack.laws.EstimatorPredictor` (:mod:`sdtrack.laws.timestamps`). ``integral``
    (an :class:`sdtrack.laws.integral.Integral`, from
    :func:`~sdtrack.laws.integral.check_integral`): integral action on the flat error, the
    target (I3) and the integral (I4)-(I5) after the state. ``observer`` and
    ``observer_gain`` as in :class:`FlatEstimatorPredictor` (the estimate (O6) of
    :mod:`sdtrack.laws.observer`, the plant capability ``input_disturbance``).
    """

    name = "sd"
    requires = frozenset({"xp_dynamics", "xp_flag", "xp_beta", "endpoint_averaging"})
    equations = {  # noqa: RUF012 - read-only class data
        "period": "the sample period T (29)",
        "inv_period": "1/T in the averaging law (11)",
        "phi": "a row of e^{A_d T} (31)",
        "flag": "the flat flag zeta(x_hat_k) of the estimate (Step 1)",
        "xi": "the flag error zeta(x_hat_k) - zeta_d(t_k) (30)",
        "target": "the target flag zeta^t (31)",
        "turn": "an angle row of beta(target) - x_hat, shortest turn as in (32)",
        "u1": "U_k1, the endpoint average (11)",
        "u2": "U_k2, the endpoint average (11)",
        **itg.EQUATIONS,
        **obs.EQUATIONS,
    }

    def __init__(self, chain: np.ndarray, estimator: str | Estimator, order: int,
                 timestamps: bool = False, lost_samples: str | None = None,
                 integral: itg.Integral | None = None, observer: str | None = None,
                 observer_gain: Any = 1.0) -> None:
        if isinstance(order, bool) or not isinstance(order, int) or order < 1:
            raise ParameterError(f"order must be an integer >= 1 (the flat output's r), got "
                                 f"{order!r}")
        self.chain = chain_gains(chain, order)
        self.estimator = get_estimator(estimator)
        self.order = order
        self.timestamps, self.predict_lost = ts.timing_options(timestamps, lost_samples)
        self.timing_inputs = ts.timing_inputs(self.timestamps, self.predict_lost)
        self.param_names = ("period", "inv_period",
                            *(f"phi.{i}.{j}" for i in range(1, order) for j in range(order)),
                            *((f"c.{j}" for j in range(order)) if timestamps else ()))
        if integral is not None and (not isinstance(integral, itg.Integral) or timestamps):
            raise ParameterError(f"integral must be None or an Integral "
                                 f"(sdtrack.laws.integral.check_integral), without "
                                 f"timestamps, got {integral!r}")
        self.integral = integral
        self.param_names += itg.param_names(integral, order, None)
        if integral is not None:
            self.equations = {**EndpointSD.equations, "target": "the target flag zeta^t (I3)"}
        if timestamps:
            self.name = "sd_ts"
        self.observer = obs.check_observer(observer, observer_gain, self.estimator,
                                           self.timestamps, self.predict_lost, None)
        if self.observer is not None and integral is not None:
            raise ParameterError("integral and observer are two answers to one disturbance: "
                                 "give one of them")
        self.param_names += obs.param_names(self.observer)
        if self.observer is not None:  # (O5) on the disturbed rows, in the one message
            self.requires = EndpointSD.requires | obs.REQUIRES

    @property
    def structure(self) -> tuple:
        return ("flat-sd-endpoint", self.estimator.structure, self.order, *self.timing_inputs,
                *(("predict",) if self.predict_lost else ()), *itg.structure(self.integral),
                *obs.structure(self.observer))

    def gains(self) -> tuple[np.ndarray, ...]:
        return ()

    def params(self, period: float) -> dict[str, np.ndarray]:
        """``T``, ``1/T`` and the rows ``1 ... r-1`` of ``e^{A_d T}`` (row 0 only moves the
        target position, which no actuated state depends on)."""
        phi = _transition(tuple(self.chain), float(period))
        out = {"period": np.asarray(period, dtype=float),
               "inv_period": np.asarray(1.0 / period, dtype=float)}
        for i in range(1, self.order):
            for j in range(self.order):
                out[f"phi.{i}.{j}"] = np.asarray(phi[i, j])
        if self.timestamps:
            out.update({f"c.{j}": np.asarray(c) for j, c in enumerate(self.chain)})
        out.update(itg.params(self.integral, self.chain, self.order, float(period)))
        out.update(obs.params(self.observer))
        return out

    def supports(self, plant: Any) -> None:
        _order(self, plant)
        require_plant(self, plant)
        itg.check_inputs(self.integral, plant)
        obs.check_plant(self.observer, self, plant)

    def _control(self, xp: Any, plant: Any, xh: tuple, r_k: tuple, r_k1: tuple,
                 p: Any, rows: Any = None) -> tuple:
        r = self.order
        zeta = plant.flat_flag(xp, xh)
        if rows is not None:  # the integral's (I3), from the flag error (30)
            xi = [tuple(xp.cast(zeta[j][m] - r_k[j][m], f"xi.{j}.{m + 1}")
                        for m in range(len(zeta[0]))) for j in range(r)]
            return self._average(xp, plant, zeta, (zeta[0], *rows(xi)), p["inv_period"])
        phi = {i: [p[f"phi.{i}.{j}"] for j in range(r)] for i in range(1, r)}
        inv = p["inv_period"]
        if self.timestamps:  # from the expected write of U_k, to the next nominal instant
            o = ts.offset(xp, p)
            r_k = ts.reference_at(xp, r_k, ts.actuation_offset(xp, o, p), r)
            r_k1 = ts.reference_at(xp, r_k1, p["timing.delay"], r, "target")
            phi = ts.transition_rows(xp, phi, [p[f"c.{j}"] for j in range(r)], -o)
            inv = ts.inverse_remaining(xp, p)
        target = [zeta[0]]  # the position row is not needed by beta's actuated rows
        for i in range(1, r):
            row = []
            for m in range(len(zeta[0])):
                acc = r_k1[i][m]
                for j in range(r):
                    err = xp.cast(zeta[j][m] - r_k[j][m], f"xi.{j}.{m + 1}")
                    acc = acc + phi[i][j] * err
                row.append(xp.cast(acc, f"target.{i}.{m + 1}"))
            target.append(tuple(row))
        return self._average(xp, plant, zeta, tuple(target), inv)

    @staticmethod
    def _average(xp: Any, plant: Any, zeta: tuple, target: tuple, inv: Any) -> tuple:
        """The endpoint average (11) from the estimate's flag to the target's."""
        x_e = plant.state_from_flag(xp, zeta)
        x_t = plant.state_from_flag(xp, target)
        if not plant.identity_input_gain:  # the plant's own closed form of (11)
            return tuple(plant.endpoint_average(xp, x_e, x_t, inv))
        u = []
        for j, a in enumerate(plant.actuated):
            d = x_t[a] - x_e[a]
            if a in plant.angles:
                d = xp.cast(xp.wrap_angle(d), f"turn.{plant.state_names[a]}")
            u.append(xp.cast(d * inv, plant.input_names[j]))
        return tuple(u)

    def init(self, xp, plant, y, ref_now, ref_next, p):
        if self.integral is not None:
            return itg.law_init(self, xp, plant, y, ref_now, ref_next, p, lambda xh, rows:
                                self._control(xp, plant, xh, ref_now, ref_next, p, rows))
        if self.observer is not None:
            return obs.observer_init(self.observer, xp, plant, y, lambda xh: self._control(
                xp, plant, xh, ref_now, ref_next, p))
        return ts.sd_init(self, xp, plant, y,
                          lambda xh: self._control(xp, plant, xh, ref_now, ref_next, p))

    def step(self, xp, plant, state, y, ref_now, ref_next, p):
        if self.integral is not None:
            return itg.law_step(self, xp, plant, state, y, ref_now, ref_next, p,
                                lambda xh, rows: self._control(xp, plant, xh, ref_now,
                                                               ref_next, p, rows))
        if self.observer is not None:
            return obs.observer_step(self.observer, self.estimator, xp, plant, state, y, p,
                                     lambda xh: self._control(xp, plant, xh, ref_now,
                                                              ref_next, p))
        return ts.sd_step(self, xp, plant, state, y, p,
                          lambda xh: self._control(xp, plant, xh, ref_now, ref_next, p))


class LinearizingCTHold(CTHold):
    """CT+Hold of the general method as a state machine (what :meth:`FlatCTHold.traced`
    returns): ``kappa(y, t) = alpha(flag(y), z_d^(r) - sum_j c_j (z^(j) - z_d^(j)))`` on the
    delayed sample, with CT+Hold's delay line."""

    requires = frozenset({"xp_dynamics", "xp_flag", "xp_alpha"})

    def __init__(self, chain: np.ndarray, delay: int, order: int) -> None:
        self.chain = np.asarray(chain, dtype=float)
        self.delay = nonnegative_int("delay", delay, MAX_DELAY)
        self.order = order
        self.param_names = tuple(f"c.{j}" for j in range(order))

    @property
    def structure(self) -> tuple:
        return ("flat-cthold", self.delay, self.order)

    def gains(self) -> tuple[np.ndarray, ...]:
        return ()

    def params(self, period: float) -> dict[str, np.ndarray]:
        return {f"c.{j}": np.asarray(c) for j, c in enumerate(self.chain)}

    def supports(self, plant: Any) -> None:
        _order(self, plant)
        require_plant(self, plant)

    def kappa(self, xp: Any, plant: Any, y: tuple, ref: tuple, p: Any) -> tuple:
        r = self.order
        flag = plant.flat_flag(xp, y)
        v = []
        for m in range(len(flag[0])):
            acc = ref[r][m]
            for j in range(r):
                err = xp.cast(flag[j][m] - ref[j][m], f"xi.{j}.{m + 1}")
                acc = acc - p[f"c.{j}"] * err
            v.append(xp.cast(acc, f"v.{m + 1}"))
        return plant.input_from_flag(xp, (*flag, tuple(v)))


def unit_gain_rows(plant: Any) -> tuple[bool, ...]:
    """Which diagonal entries of the plant's :meth:`input_gain` are the constant ``1.0``;
    checked first: one traced value (or ``1.0``) per actuated state, and equal to the
    diagonal of ``g1`` read off the plant's dynamics (1) (off-diagonal zero; ``g1`` itself
    is derived from ``input_gain``) at a few states."""
    from sdtrack.ir import FLOAT64
    from sdtrack.ir.trace import Node, Tracer

    name = plant.name
    tr = Tracer(literals=True)
    x = tuple(tr.leaf(None, ("x", j)) for j in range(plant.n_states))
    try:
        gains = tuple(plant.input_gain(tr, x))
    except Exception as err:  # a user's plant: say which method and why, not a traceback
        raise ParameterError(f"plant {name!r}: input_gain(xp, x) failed on traced values "
                             f"({type(err).__name__}: {err}); write it against xp "
                             "(operators, xp.sqrt, xp.cos, ...)") from None
    if len(gains) != len(plant.actuated):
        raise ParameterError(f"plant {name!r}: input_gain must give one entry per "
                             f"actuated state ({len(plant.actuated)}), got {len(gains)}")
    unit = tuple(not isinstance(g, Node) and g == 1.0 for g in gains)
    if not all(u or isinstance(g, Node) for u, g in zip(unit, gains, strict=True)):
        raise ParameterError(f"plant {name!r}: each entry of input_gain must be a traced "
                             f"expression of x or the float 1.0, got {gains!r}")
    states = np.random.default_rng(0).normal(size=(8, plant.n_states)) + 2.0
    try:
        with np.errstate(all="ignore"):
            got = [np.broadcast_to(np.asarray(g, dtype=float), (8,))
                   for g in plant.input_gain(FLOAT64, tuple(states.T))]
            g1 = np.asarray(plant.field_g1(states), dtype=float)
    except Exception as err:
        raise ParameterError(f"plant {name!r}: input_gain or the dynamics failed on numpy "
                             f"states ({type(err).__name__}: {err})") from None
    want = np.stack([g1[:, j, j] for j in range(len(gains))], -1)
    off = g1 - np.einsum("bj,jk->bjk", want, np.eye(len(gains)))
    if not (np.allclose(np.stack(got, -1), want, rtol=1e-12, atol=1e-12, equal_nan=True)
            and np.allclose(off, 0.0, atol=1e-12, equal_nan=True)):
        raise ParameterError(f"plant {name!r}: input_gain(xp, x) is not the diagonal of "
                             "g1(x) of its dynamics (or g1 is not diagonal), checked at 8 "
                             "states")
    return unit


def steering_nodes(order: int, nodes: int, period: float) -> tuple[np.ndarray, np.ndarray]:
    """The steering polynomial's flag at the nodes of the ``nodes``-point Gauss-Legendre rule
    on ``[0, T]``, as weights on the law's inputs, and the rule's weights.

    With the inputs ``v = (zeta_1 ... zeta_{r-1}, z^t - z, zeta^t_1 ... zeta^t_{r-1})`` (the
    estimate's and the target's flag derivatives and the position step, per component),
    ``p^(j)(nu_i) = [j = 0] z + sum_l K[i, j, l] v_l`` is the Hermite polynomial of Step 1
    (degree ``2r - 1``) and ``int_0^T h dnu ~ sum_i w_i h(nu_i)``.

    Returns
    -------
    K : (nodes, r, 2r - 1) array
    w : (nodes,) array
        ``T`` times the rule's weights on ``[0, 1]``.
    """
    herm = _Hermite(order)
    x, w = np.polynomial.legendre.leggauss(nodes)
    s = 0.5 * (x + 1.0)
    r = order
    lifts = np.array([*range(1, r), 0, *range(1, r)], dtype=float)  # derivative order of v_l
    k = np.zeros((nodes, r, 2 * r - 1))
    for j in range(r):
        for i in range(j, 2 * r):
            k[:, j, :] += (math.perm(i, j) * s[:, None] ** (i - j)
                           * herm.minv[i, 1:][None, :])
        k[:, j, :] *= period ** (lifts - j)[None, :]
    return k, 0.5 * w * period


class QuadratureSD(EndpointSD):
    """The general SD law of Section III for plants whose actuated states obey
    ``x_a,j' = g_j(x) u_j`` (``diagonal_input_gain``), as a state machine (what
    :meth:`FlatEstimatorPredictor.traced` returns for such a plant when given ``nodes``).

    With ``g1`` diagonal, ``int g_j(x_k) u_j dnu`` along the steering polynomial is the
    increment of ``x_a,j`` between its endpoint states, so the averaging law (11) is::

        U_kj = (x_a,j(target) - x_a,j(x_hat_k)) / int_0^T g_j(x_k(nu)) dnu            (11)

    angle rows the shortest turn as in (32), rows with ``g_j = 1`` divided by ``T`` exactly,
    and ``int g_j`` by a fixed ``nodes``-point Gauss-Legendre rule along
    ``x_k(nu) = beta(p_k(nu))`` (:func:`steering_nodes`; the target flag is (31)). For the
    curvature unicycle ``U = (dv / T, dtheta / L)`` with ``L`` the steering polynomial's path
    length. A fixed rule is what a board runs (a bounded, deterministic cost), so the law is
    traced, compiled, and runs in fixed point; its error is the rule's on ``int g_j`` alone.
    Where ``int g_j`` vanishes (at rest) it has no fallback (8): the loop diverges and is
    reported so. Timestamps are not supported (the rule is laid out for ``T``).
    """

    requires = frozenset({"xp_dynamics", "xp_flag", "xp_beta", "diagonal_input_gain"})

    def __init__(self, chain: np.ndarray, estimator: Estimator, order: int, nodes: int,
                 unit_rows: Sequence[bool], lost_samples: str | None = None) -> None:
        super().__init__(chain, estimator, order, False, lost_samples)
        if isinstance(nodes, bool) or not isinstance(nodes, int) or not 2 <= nodes <= 200:
            raise ParameterError(f"nodes must be an integer in [2, 200], got {nodes!r}")
        self.nodes = nodes
        if (not isinstance(unit_rows, tuple | list)
                or not all(isinstance(g, bool | np.bool_) for g in unit_rows)):
            raise ParameterError(f"unit_rows must be a tuple of booleans (which input gains "
                                 f"are 1, unit_gain_rows(plant)), got {unit_rows!r}")
        self.unit_rows = tuple(bool(g) for g in unit_rows)
        r = order
        self.param_names = ("period", "inv_period",
                            *(f"phi.{i}.{j}" for i in range(r) for j in range(r)),
                            *(f"steer.{i}.{j}.{v}" for i in range(nodes) for j in range(r)
                              for v in range(2 * r - 1)),
                            *(f"quad.weight.{i}" for i in range(nodes)))
        self.equations = {**EndpointSD.equations,
                          "steer": "the steering polynomial's flag at a Gauss node (Step 1)",
                          "averaging": "int g_j along the steering polynomial (11)"}

    @property
    def structure(self) -> tuple:
        return ("flat-sd-quadrature", self.estimator.structure, self.order, self.nodes,
                self.unit_rows, *self.timing_inputs)

    def params(self, period: float) -> dict[str, np.ndarray]:
        """``T``, ``1/T``, ``e^{A_d T}`` and the rule of :func:`steering_nodes`."""
        phi = _transition(tuple(self.chain), float(period))
        r = self.order
        out = {"period": np.asarray(period, dtype=float),
               "inv_period": np.asarray(1.0 / period, dtype=float)}
        out.update({f"phi.{i}.{j}": np.asarray(phi[i, j]) for i in range(r) for j in range(r)})
        k, w = steering_nodes(r, self.nodes, float(period))
        for i in range(self.nodes):
            out[f"quad.weight.{i}"] = np.asarray(w[i])
            for j in range(r):
                for v in range(2 * r - 1):
                    out[f"steer.{i}.{j}.{v}"] = np.asarray(k[i, j, v])
        return out

    def supports(self, plant: Any) -> None:
        _order(self, plant)
        require_plant(self, plant)
        rows = unit_gain_rows(plant)
        if self.unit_rows != rows:
            raise ParameterError(f"{type(self).__name__} with unit_rows={self.unit_rows} does "
                                 f"not match the plant {plant.name!r}'s input gains ({rows})")

    def _control(self, xp: Any, plant: Any, xh: tuple, r_k: tuple, r_k1: tuple,
                 p: Any) -> tuple:
        r = self.order
        zeta = plant.flat_flag(xp, xh)
        n_out = len(zeta[0])
        target = []
        for i in range(r):  # (31), the position row too: the polynomial joins the two
            row = []
            for m in range(n_out):
                acc = r_k1[i][m]
                for j in range(r):
                    err = xp.cast(zeta[j][m] - r_k[j][m], f"xi.{j}.{m + 1}")
                    acc = acc + p[f"phi.{i}.{j}"] * err
                row.append(xp.cast(acc, f"target.{i}.{m + 1}"))
            target.append(tuple(row))
        target = tuple(target)
        inputs = [(*(zeta[j][m] for j in range(1, r)),
                   xp.cast(target[0][m] - zeta[0][m], f"steer.step.{m + 1}"),
                   *(target[j][m] for j in range(1, r))) for m in range(n_out)]
        sums: list[Any] = [None] * len(plant.actuated)
        for i in range(self.nodes):
            flag = tuple(
                tuple(xp.cast(_dot(p, f"steer.{i}.{j}", inputs[m],
                                   zeta[0][m] if j == 0 else None), f"steer.flag.{j}.{m + 1}")
                      for m in range(n_out))
                for j in range(r))
            gains = plant.input_gain(xp, plant.state_from_flag(xp, flag))
            for j, g in enumerate(gains):
                if not self.unit_rows[j]:
                    term = p[f"quad.weight.{i}"] * g
                    sums[j] = term if sums[j] is None else sums[j] + term
        x_e = plant.state_from_flag(xp, zeta)
        x_t = plant.state_from_flag(xp, target)
        u = []
        for j, a in enumerate(plant.actuated):
            d = x_t[a] - x_e[a]
            if a in plant.angles:
                d = xp.cast(xp.wrap_angle(d), f"turn.{plant.state_names[a]}")
            if self.unit_rows[j]:
                u.append(xp.cast(d * p["inv_period"], plant.input_names[j]))
            else:
                g_int = xp.cast(sums[j], f"averaging.int_g.{j + 1}")
                u.append(xp.cast(d / g_int, plant.input_names[j]))
        return tuple(u)


def _order(law: Any, plant: Any) -> None:
    """A traced general law is laid out for one flat order ``r``: refuse another plant's."""
    if plant.flat_order != law.order:
        raise ParameterError(f"{type(law).__name__} of order {law.order} cannot control the "
                             f"plant {plant.name!r}, whose flat output has order r = "
                             f"{plant.flat_order}")


def _dot(p: Any, prefix: str, values: tuple, start: Any) -> Any:
    """``start + sum_l p[prefix.l] values[l]`` (no ``start``: the sum alone)."""
    acc = start
    for ell, v in enumerate(values):
        term = p[f"{prefix}.{ell}"] * v
        acc = term if acc is None else acc + term
    return acc
