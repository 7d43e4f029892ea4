"""Constraint-aware steering for the one-step SD law: the paper's first extension.

The law (29)-(32) steers the flat velocity from the estimate ``e`` to the target ``t`` of (31)
in one period with ``U_k = ((|t| - |e|)/T, wrap(atan2 t - atan2 e)/T)``; saturating that
afterwards keeps asking for the full speed ``|t|`` while the heading lags, and leaves the
estimator (29) with an input the plant never received. Here the steering trajectory is
chosen within the limits instead (docs/predictive.md)::

    dtheta = clip(wrap(atan2 t - atan2 e), -L_2 T, L_2 T)            the reachable turn
    V_end  = clip(|t| cos(wrap(atan2 t - atan2 e) - dtheta),          the target velocity
                  max(|e| - L_1 T, V_min), |e| + L_1 T)               projected on the new
    U_k    = ((V_end - |e|) / T, dtheta / T)                          heading, within limits

``V_end e^{i(atan2 e + dtheta)}`` is the end-of-period flat velocity reachable within
``|u_1| <= L_1``, ``|u_2| <= L_2``, ``V >= V_min`` that is closest to ``t`` (for a
reachable heading the closest speed is the projection of ``t`` on it). The speed is affine
over the period, so ``V >= V_min`` at its end holds over it (from a start above ``V_min``).
The law keeps the input it applied as its state: the estimator (29) is told.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.laws.sd import EstimatorPredictor


def _clip(xp: Any, v: Any, lo: Any, hi: Any) -> Any:
    v = xp.where(v < lo, lo, v)
    return xp.where(v > hi, hi, v)


def steering_law(xp: Any, xh: tuple, r_k: tuple, r_k1: tuple, p: Any) -> tuple:
    """The steering above from the estimate ``x_hat_k`` (targets (30)-(31) as the SD law's)."""
    c = xp.cast(xp.cos(xh[3]), "cos_heading")
    s = xp.cast(xp.sin(xh[3]), "sin_heading")
    e1 = xp.cast(xh[2] * c, "flat_velocity.1")
    e2 = xp.cast(xh[2] * s, "flat_velocity.2")
    phi21, phi22 = p["phi21"], p["phi22"]
    t1 = xp.cast(r_k1[1][0] + phi21 * (xh[0] - r_k[0][0]) + phi22 * (e1 - r_k[1][0]),
                 "target_velocity.1")
    t2 = xp.cast(r_k1[1][1] + phi21 * (xh[1] - r_k[0][1]) + phi22 * (e2 - r_k[1][1]),
                 "target_velocity.2")
    speed_t = xp.cast(xp.sqrt(t1 * t1 + t2 * t2), "target_speed")
    speed_e = xp.cast(xp.sqrt(e1 * e1 + e2 * e2), "estimated_speed")
    turn = xp.cast(xp.wrap_angle(xp.atan2(t2, t1) - xp.atan2(e2, e1)), "heading_change")
    max_turn = p["max_turn"]
    turn_c = xp.cast(_clip(xp, turn, -max_turn, max_turn), "steer.turn")
    v_end = speed_t * xp.cos(turn - turn_c)
    low = speed_e - p["max_speed_change"]
    low = xp.where(low < p["v_min"], p["v_min"], low)
    v_end = xp.cast(_clip(xp, v_end, low, speed_e + p["max_speed_change"]), "steer.speed")
    return (xp.cast((v_end - speed_e) * p["inv_period"], "u1"),
            xp.cast(turn_c * p["inv_period"], "u2"))


class SteeringSD(EstimatorPredictor):
    """The SD law (29)-(31) with the constraint-aware steering above in place of (32).

    Parameters
    ----------
    limits : (float, float)
        ``(L_1, L_2)``, > 0 (inf: none).
    v_min : float, optional
        The speed kept at the end of every period (from a start at or above it).
    k1, k2, estimator
        As :class:`~sdtrack.laws.EstimatorPredictor`.
    """

    name = "sd_steer"
    param_names = ("period", "inv_period", "phi21", "phi22", "max_turn", "max_speed_change",
                   "v_min")

    def __init__(self, limits: Any = (math.inf, math.inf), v_min: float | None = None,
                 k1: Any = 14.0, k2: Any = 100.0, estimator: str = "exact"):
        super().__init__(k1, k2, estimator)
        self.param_names = type(self).param_names  # the base law sets its own per instance
        self.name = type(self).name
        from sdtrack.laws.predictive import _limit

        if np.ndim(limits) != 1 or len(limits) != 2:
            raise ParameterError(f"limits must be a pair (L1, L2) of numbers > 0, got "
                                 f"{limits!r}")
        self.limits = (_limit("limits.u1", limits[0]), _limit("limits.u2", limits[1]))
        if v_min is not None and not (isinstance(v_min, int | float) and math.isfinite(v_min)):
            raise ParameterError(f"v_min must be a finite number (m/s) or None, got {v_min!r}")
        self.v_min = v_min

    @property
    def structure(self) -> tuple:
        return ("sd_steer", self.estimator.structure)

    def params(self, period: float) -> dict[str, np.ndarray]:
        p = super().params(period)
        shape = np.shape(p["period"])
        p["max_turn"] = np.full(shape, self.limits[1] * period)
        p["max_speed_change"] = np.full(shape, self.limits[0] * period)
        p["v_min"] = np.full(shape, -math.inf if self.v_min is None else float(self.v_min))
        return p

    def init(self, xp, plant, y, ref_now, ref_next, p):
        u = steering_law(xp, y, ref_now, ref_next, p)
        return u, (*y, *u)

    def step(self, xp, plant, state, y, ref_now, ref_next, p):
        n = plant.n_states
        xh = y if self.estimator.lag == 0 else self.estimator.build(xp, plant)(
            state[:n], state[n:], p["period"])
        u = steering_law(xp, xh, ref_now, ref_next, p)
        return u, (*y, *u)

    def __repr__(self) -> str:
        return f"SteeringSD(limits={self.limits}, v_min={self.v_min}, k1={self.k1}, k2={self.k2})"
