"""The proposed sampled-data law: estimator (29), target (31), averaging law (32).

At step ``k`` (docs/conventions.md)::

    x_hat_k = y_0 (k = 0),   x_hat_k = R_q(y_{k-1}, U_{k-1}, T) (k >= 1)          (29)
    e       = (x_hat3 cos x_hat4, x_hat3 sin x_hat4)                               (29)
    xi      = [x_hat_{1,2} - z_d(t_k);  e - z_d'(t_k)]                             (30)
    [z^t; t] = [z_d(t_{k+1}); z_d'(t_{k+1})] + e^{A_d T} xi                         (31)
    U_k     = (1/T) (|t| - |e|,  wrap(atan2(t) - atan2(e)))                        (32)

``A_d = [[0, I], [-k2 I, -k1 I]]`` is the error dynamics of the linearizing law (28), so
``e^{A_d T} = Phi (x) I_2`` with the 2x2 ``Phi = expm([[0, 1], [-k2, -k1]] T)``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.laws import integral as itg
from sdtrack.laws import observer as obs
from sdtrack.laws import timestamps as ts
from sdtrack.laws.contract import DigitalController, gain_array
from sdtrack.laws.registry import require_plant
from sdtrack.laws.transition import error_transition_2x2
from sdtrack.model.estimators import Estimator, get_estimator
from sdtrack.validation import positive_finite


@functools.lru_cache(maxsize=1024)
def _error_transition_scalar(k1: float, k2: float, period: float) -> np.ndarray:
    return error_transition_2x2(k1, k2, period)


def error_transition(k1: Any, k2: Any, period: float) -> np.ndarray:
    """``Phi = expm([[0, 1], [-k2, -k1]] T)`` (eq. 31), shape ``broadcast(k1, k2).shape +
    (2, 2)``: in closed form, elementwise (:func:`sdtrack.laws.transition.error_transition_2x2`),
    so that a sweep's per-loop gains cost what shared ones do; remembered for scalar gains
    (the same numbers), so that repeated runs of one configuration pay it once."""
    period = positive_finite("period", period)
    if np.ndim(k1) == 0 and np.ndim(k2) == 0:
        return _error_transition_scalar(float(k1), float(k2), period).copy()
    return error_transition_2x2(k1, k2, period)


def averaging_law(xp: Any, xh: tuple, r_k: tuple, r_k1: tuple, p: Any,
                  phi: tuple | None = None, inv_period: Any = None,
                  target: Callable[[list], tuple] | None = None) -> tuple:
    """Steps 2-4 of the law at ``k`` from the estimate ``x_hat_k``: flat velocity (29),
    error ``xi`` (30), target (31) and averaging law (32).

    ``phi = (Phi21, Phi22)`` and ``inv_period`` default to the parameters of ``e^{A_d T}``
    and ``1/T``; a timestamp-aware law gives those of the actual time left
    (:mod:`sdtrack.laws.timestamps`) and ``r_k`` at the sample's instant. ``target``, given
    the error ``[(xi_p1, xi_p2), (xi_v1, xi_v2)]``, gives the target velocity in place of
    (31) (the integral action's (I3), :mod:`sdtrack.laws.integral`)."""
    c = xp.cast(xp.cos(xh[3]), "cos_heading")
    s = xp.cast(xp.sin(xh[3]), "sin_heading")
    e1 = xp.cast(xh[2] * c, "flat_velocity.1")
    e2 = xp.cast(xh[2] * s, "flat_velocity.2")
    xi_p1 = xp.cast(xh[0] - r_k[0][0], "xi.position.1")
    xi_p2 = xp.cast(xh[1] - r_k[0][1], "xi.position.2")
    xi_v1 = xp.cast(e1 - r_k[1][0], "xi.velocity.1")
    xi_v2 = xp.cast(e2 - r_k[1][1], "xi.velocity.2")
    phi21, phi22 = (p["phi21"], p["phi22"]) if phi is None else phi
    inv_period = p["inv_period"] if inv_period is None else inv_period
    if target is not None:
        t1, t2 = target([(xi_p1, xi_p2), (xi_v1, xi_v2)])
    else:
        t1 = xp.cast(r_k1[1][0] + phi21 * xi_p1 + phi22 * xi_v1, "target_velocity.1")
        t2 = xp.cast(r_k1[1][1] + phi21 * xi_p2 + phi22 * xi_v2, "target_velocity.2")
    speed_t = xp.cast(xp.sqrt(t1 * t1 + t2 * t2), "target_speed")
    speed_e = xp.cast(xp.sqrt(e1 * e1 + e2 * e2), "estimated_speed")
    heading_t = xp.cast(xp.atan2(t2, t1), "target_heading")
    heading_e = xp.cast(xp.atan2(e2, e1), "estimated_heading")
    turn = xp.cast(xp.wrap_angle(heading_t - heading_e), "heading_change")
    u1 = xp.cast((speed_t - speed_e) * inv_period, "u1")
    u2 = xp.cast(turn * inv_period, "u2")
    return (u1, u2)


class EstimatorPredictor(DigitalController):
    """The paper's causal estimator-predictor law (29)-(32).

    The state is ``(y_{k-1}, U_{k-1})``: at step ``k`` the estimate is
    ``x_hat_k = R_q(y_{k-1}, U_{k-1}, T)`` (29), computed during the previous period, and
    ``y_k`` is kept for the next step; at ``k = 0``, ``x_hat_0 = y_0``.

    Parameters
    ----------
    k1, k2 : float or array
        Gains of the linearized error dynamics (28) (times the 2x2 identity).
    estimator : str or Estimator
        ``"rk1"`` ... ``"rk5"`` (one explicit RK step; paper: ``"rk4"``), ``"exact"``
        (closed-form ZOH step) or ``"ideal"`` (``x_hat_k = y_k``, non-causal).
    timestamps : bool
        Use the board's timestamps (:mod:`sdtrack.laws.timestamps`): the estimator
        (29) integrates over the measured interval (``U_{k-2}`` until the measured write of
        ``U_{k-1}``, then ``U_{k-1}``) and predicts to the expected write of ``U_k``;
        (30)-(32) use the reference there and the actual time left to the next nominal
        instant; on a lost sample the estimator predicts from its previous estimate. The
        state is ``(m_{k-1}, U_{k-1}, U_{k-2})``.
    lost_samples : {"stale", "predict"}, optional
        What the law does with a lost sample (:mod:`sdtrack.run.timing`): ``"stale"`` reads the
        previous sample as if it were new (the law as written), ``"predict"`` keeps its own
        estimate ``x_hat_k`` instead, so that the next estimate predicts from it. Default:
        ``"predict"`` with ``timestamps``, else ``"stale"``. With ``"predict"`` the state is
        ``(m_{k-1}, U_{k-1})``, ``m`` the sample or, where it was lost, the estimate.
    observer : {None, "constant", "ramp"}
        A causal input-disturbance observer (:mod:`sdtrack.laws.observer`): the law
        measures, from the residual of its own last estimate, the mean disturbance on each
        input over the last period, and compensates it (a constant or a linearly
        extrapolated model). Default None: the law as written.
    observer_gain : float or (float, float)
        The observer's gain per input, in (0, 1] (1: the last measurement; smaller: a
        low-pass filter of the measurements).
    integral : float, optional
        Integral action on the flat error (:mod:`sdtrack.laws.integral`): the extra pole
        ``p_I < 0`` (1/s) of each flat output's error dynamics, ``(s - p_I)(s^2 + k1 s +
        k2)`` (I1); the target (31) becomes (I3) with the integral ``sigma_k`` of the
        measured position error the law keeps (I4). Default None: the law as written.
    input_limits : (float, float), optional
        With ``integral``: the actuator limits ``(L_1, L_2)`` (finite, > 0). The law sends
        ``sat(U_k)`` itself, estimates with it, and holds the integral while an input
        saturates (I4)-(I5). Give the loop the same limits.
    anti_windup : bool
        With ``input_limits``: hold the integral under saturation (I5) (default True;
        False integrates regardless, for comparison).
    """

    name = "sd"
    requires = frozenset({"unicycle_states"})
    equations = {  # noqa: RUF012 - read-only class data
        "period": "the sample period T (29)",
        "inv_period": "1/T (32)",
        "phi21": "Phi_21 of e^{A_d T} (31)",
        "phi22": "Phi_22 of e^{A_d T} (31)",
        "cos_heading": "cos x_hat4 (29)",
        "sin_heading": "sin x_hat4 (29)",
        "flat_velocity": "e = x_hat3 (cos x_hat4, sin x_hat4) (29)",
        "xi": "xi, the flat-output error (30)",
        "target_velocity": "t, the target flat velocity (31)",
        "target_speed": "|t| (32)",
        "estimated_speed": "|e| (32)",
        "target_heading": "atan2(t) (32)",
        "estimated_heading": "atan2(e) (32)",
        "heading_change": "wrap(atan2(t) - atan2(e)) (32)",
        "u1": "U_k1 = (|t| - |e|) / T (32)",
        "u2": "U_k2 = wrap(atan2(t) - atan2(e)) / T (32)",
        **obs.EQUATIONS,
        **itg.EQUATIONS,
    }

    def __init__(self, k1: Any = 14.0, k2: Any = 100.0, estimator: str | Estimator = "rk4",
                 timestamps: bool = False, lost_samples: str | None = None,
                 observer: str | None = None, observer_gain: Any = 1.0,
                 integral: float | None = None, input_limits: Any = None,
                 anti_windup: bool = True):
        self.k1 = gain_array("k1", k1)
        self.k2 = gain_array("k2", k2)
        self.estimator = get_estimator(estimator)
        self.timestamps, self.predict_lost = ts.timing_options(timestamps, lost_samples)
        self.observer = obs.check_observer(observer, observer_gain, self.estimator,
                                           self.timestamps, self.predict_lost, 2)
        self.integral = itg.check_integral(integral, input_limits, anti_windup,
                                           self.timestamps, self.observer)
        if self.integral is not None and self.integral.limits is not None and len(
                self.integral.limits) != 2:
            raise ParameterError(f"input_limits must be 2 numbers > 0 (L_1, L_2), got "
                                 f"{input_limits!r}")
        self.param_names = ("period", "inv_period", "phi21", "phi22") + (
            ("k1", "k2") if timestamps else ()) + obs.param_names(self.observer) + (
            itg.param_names(self.integral, 2, 2))
        self.timing_inputs = ts.timing_inputs(self.timestamps, self.predict_lost)
        if self.integral is not None:
            self.equations = {**EstimatorPredictor.equations,
                              "target_velocity": "t, the target flat velocity (I3)"}
        if timestamps:
            self.name = "sd_ts"

    @property
    def structure(self) -> tuple:
        return ("sd", self.estimator.structure, *self.timing_inputs,
                *(("predict",) if self.predict_lost else ()), *obs.structure(self.observer),
                *itg.structure(self.integral))

    def gains(self) -> tuple[np.ndarray, ...]:
        return (self.k1, self.k2)

    def params(self, period: float) -> dict[str, np.ndarray]:
        """``T``, ``1/T`` and the second row ``(Phi21, Phi22)`` of ``e^{A_d T}`` (31)."""
        phi = error_transition(self.k1, self.k2, period)
        t = np.full(phi.shape[:-2], period)
        out = {"period": t, "inv_period": 1.0 / t, "phi21": phi[..., 1, 0],
               "phi22": phi[..., 1, 1]}
        if self.timestamps:
            out.update(k1=self.k1, k2=self.k2)
        out.update(obs.params(self.observer))
        if self.integral is not None:
            chain = np.stack(np.broadcast_arrays(self.k2, self.k1), -1)
            out.update(itg.params(self.integral, chain, 2, period))
        return out

    def supports(self, plant: Any) -> None:
        """The unicycle (25): the law is written on its speed ``x3`` and heading ``x4``."""
        require_plant(self, plant)

    def _control(self, xp: Any, xh: tuple, ref_now: tuple, ref_next: tuple, p: Any) -> tuple:
        if not self.timestamps:
            return averaging_law(xp, xh, ref_now, ref_next, p)
        o = ts.offset(xp, p)
        r_s = ts.reference_at(xp, ref_now, ts.actuation_offset(xp, o, p), 2)
        r_t = ts.reference_at(xp, ref_next, p["timing.delay"], 2, "target")
        rows = ts.transition_rows(xp, {1: [p["phi21"], p["phi22"]]}, [p["k2"], p["k1"]], -o)
        return averaging_law(xp, xh, r_s, r_t, p, tuple(rows[1]), ts.inverse_remaining(xp, p))

    def init(self, xp, plant, y, ref_now, ref_next, p):
        control = lambda xh: self._control(xp, xh, ref_now, ref_next, p)  # noqa: E731
        if self.observer is not None:
            return obs.observer_init(self.observer, xp, plant, y, control)
        if self.integral is not None:
            return itg.law_init(self, xp, plant, y, ref_now, ref_next, p, self._with_target(
                xp, ref_now, ref_next, p), "target_velocity.{m}")
        return ts.sd_init(self, xp, plant, y, control)

    def step(self, xp, plant, state, y, ref_now, ref_next, p):
        control = lambda xh: self._control(xp, xh, ref_now, ref_next, p)  # noqa: E731
        if self.observer is not None:
            return obs.observer_step(self.observer, self.estimator, xp, plant, state, y, p,
                                     control)
        if self.integral is not None:
            return itg.law_step(self, xp, plant, state, y, ref_now, ref_next, p,
                                self._with_target(xp, ref_now, ref_next, p),
                                "target_velocity.{m}")
        return ts.sd_step(self, xp, plant, state, y, p, control)

    @staticmethod
    def _with_target(xp: Any, ref_now: tuple, ref_next: tuple, p: Any) -> Callable:
        """(30)-(32) with the target velocity (I3) of the integral action."""
        return lambda xh, rows: averaging_law(xp, xh, ref_now, ref_next, p,
                                              target=lambda xi: rows(xi)[0])

    def __repr__(self) -> str:
        extra = (", timestamps=True" if self.timestamps else "") + (
            ", lost_samples='predict'" if self.predict_lost and not self.timestamps else "") + (
            f", observer={self.observer.model!r}, observer_gain={self.observer.gain}"
            if self.observer is not None else "") + (
            f", integral={self.integral.pole}" if self.integral is not None else "") + (
            f", input_limits={self.integral.limits}"
            if self.integral is not None and self.integral.limits is not None else "") + (
            ", anti_windup=False" if self.integral is not None and not
            self.integral.anti_windup else "")
        return (f"EstimatorPredictor(k1={self.k1}, k2={self.k2}, "
                f"estimator={self.estimator.name!r}{extra})")
