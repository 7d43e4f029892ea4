"""A causal input-disturbance observer for the SD law, native to its estimator (29).

A real vehicle's inputs are not the law's: an accelerometer or gyro bias, a drag, a wrong
actuator gain add an unknown ``d`` to the input the plant integrates (``x_a' = U + d`` on
the actuated states, ``g1 = I``). The SD law already predicts ``x_hat_k`` from ``y_{k-1}``
and its input; the residual of that prediction is a measurement of ``d``.

At ``t_k`` the law holds ``y_{k-1}`` and its estimate ``x_hat_{k-1}`` of ``x(t_{k-1})``, made
from ``y_{k-2}`` with the input ``S_{k-2} + d_e`` (``S`` the sent input, ``d_e`` the
disturbance it assumed over that period). On the actuated states the residual over one
period measures the mean disturbance over it::

    m_k = d_e + (y_{k-1} - x_hat_{k-1})_a / T        (angle rows wrapped)        (O1)

and the law then predicts and compensates with a disturbance model:

``constant``
    ``d_k = d_{k-1} + g (m_k - d_{k-1})``; the estimate (29) uses ``d_e = d_k`` and the law
    sends ``S_k = U_k - d_k``.                                                    (O2)
``ramp``
    the filtered means ``f_k = f_{k-1} + g (m_k - f_{k-1})`` and their slope
    ``s_k = f_k - f_{k-1}`` extrapolated one period for the estimator, ``d_e = f_k + s_k``,
    and two for the period ``U_k`` acts on: ``S_k = U_k - (f_k + 2 s_k)``.          (O3)

with ``x_hat_k = R_q(y_{k-1}, S_{k-1} + d_e, T)`` (29) and ``U_k`` the law's (30)-(32) from
it. ``g`` in (0, 1] per input (1: the last measurement). The law is not told the loop's
input limits: a saturated input would read as a disturbance and wind the observer up, so an
observer with input limits is refused, and so are timing faults (a lost sample or actuator
message, an overrun or jitter breaks (O1)'s assumption that ``S_{k-1}`` was applied for ``T``
on a fresh sample). Both remove a constant input bias
exactly after two periods; the ramp removes most of a drag. Neither can remove unmodelled
*dynamics* (an actuator lag): the model must include it (:mod:`sdtrack.model.plants.
actuated`). An observer that used ``y_k`` at ``t_k`` would not be causal under the one-period
delay.

The law's state is ``(y_{k-1}, S_{k-1}, x_hat_{k-1,a}, d)`` (constant) or
``(y_{k-1}, S_{k-1}, x_hat_{k-1,a}, f, d_e)`` (ramp); every value is a named signal
(``observer.*``), so the law runs in fixed point and as generated C.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError

MODELS = ("constant", "ramp")

EQUATIONS = {
    "observer.residual": "(y_{k-1} - x_hat_{k-1}) on the actuated states (O1)",
    "observer.mean": "f_k, the filtered measured mean disturbance (O1)-(O3)",
    "observer.disturbance": "d_k, the observer's input disturbance (O2)",
    "observer.estimate_disturbance": "d_e, the disturbance of the estimate (29) (O3)",
    "observer.compensation": "the disturbance U_k is compensated for (O2)-(O3)",
    "observer.zero": "the observer's initial state",
    "observer.estimate": "x_hat_k on the actuated states, kept for (O1) at k + 1",
    "observer_gain": "g, the observer's gain per input (O2)-(O3)",
}
"""What the observer's signals are, for generated C's comments."""


@dataclass(frozen=True)
class Observer:
    """The observer's model and its gain per input (see the module docstring)."""

    model: str
    gain: tuple[float, ...]


def check_observer(model: Any, gain: Any, estimator: Any, timestamps: bool,
                   predict_lost: bool, n_inputs: int) -> Observer | None:
    """The :class:`Observer` a law's arguments ask for, checked (None: no observer)."""
    if model is None:
        if not (_numeric(gain) and np.all(np.asarray(gain, dtype=float) == 1.0)):
            raise ParameterError(f"observer_gain = {gain!r} needs an observer: give "
                                 "observer='constant' or 'ramp' with it")
        return None
    if model not in MODELS:
        raise ParameterError(f"observer must be None or one of {MODELS}, got {model!r}")
    g = np.atleast_1d(np.asarray(gain, dtype=float)) if _numeric(gain) else None
    if g is None or g.ndim != 1 or g.size not in (1, n_inputs):
        raise ParameterError(f"observer_gain must be a number or {n_inputs} numbers in "
                             f"(0, 1], got {gain!r}")
    if not np.all((g > 0) & (g <= 1)):
        raise ParameterError(f"observer_gain must be in (0, 1] (per input), got {gain!r}")
    if getattr(estimator, "lag", 1) == 0:
        raise ParameterError("observer needs a causal estimator: the 'ideal' one reads y_k "
                             "itself and predicts nothing to compare with")
    if timestamps or predict_lost:
        raise ParameterError("observer runs with the law's nominal timing options: give "
                             "timestamps=False and lost_samples=None or 'stale' with it")
    return Observer(model, tuple(float(v) for v in np.broadcast_to(g, (n_inputs,))))


def _numeric(value: Any) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return not isinstance(value, str | bool)


def structure(ob: Observer | None) -> tuple:
    return () if ob is None else ("observer", ob.model)


def param_names(ob: Observer | None) -> tuple[str, ...]:
    return () if ob is None else tuple(f"observer_gain{i + 1}" for i in range(len(ob.gain)))


def params(ob: Observer | None) -> dict[str, np.ndarray]:
    return {} if ob is None else {f"observer_gain{i + 1}": np.asarray(g)
                                  for i, g in enumerate(ob.gain)}


def _zeros(xp: Any, what: str, count: int) -> tuple:
    return tuple(xp.cast(xp.constant(0.0, "observer.zero"), f"observer.{what}.{i + 1}")
                 for i in range(count))


def observer_init(ob: Observer, xp: Any, plant: Any, y: tuple, control: Any) -> tuple:
    """``U_0 = control(y_0)`` (nothing measured yet); the state with ``x_hat_0 = y_0`` and
    every disturbance 0."""
    m = plant.n_inputs
    u = control(y)
    xa = tuple(xp.cast(y[j], f"observer.estimate.{i + 1}") for i, j in enumerate(plant.actuated))
    if ob.model == "constant":
        return u, (*y, *u, *xa, *_zeros(xp, "disturbance", m))
    return u, (*y, *u, *xa, *_zeros(xp, "mean", m), *_zeros(xp, "estimate_disturbance", m))


def observer_step(ob: Observer, estimator: Any, xp: Any, plant: Any, state: tuple, y: tuple,
                  p: Any, control: Any) -> tuple:
    """``(S_k, state)`` at ``k >= 1``: (O1), the model's update, the estimate (29) with the
    disturbance, the law's ``U_k`` and the compensated ``S_k`` (module docstring)."""
    n, m = plant.n_states, plant.n_inputs
    y_prev, s_prev = state[:n], state[n:n + m]
    xa_prev, rest = state[n + m:n + 2 * m], state[n + 2 * m:]
    angles = set(getattr(plant, "angles", ()))
    gains = [p[f"observer_gain{i + 1}"] for i in range(m)]
    inv_t = p["inv_period"]
    residual = []
    for i, j in enumerate(plant.actuated):
        r = y_prev[j] - xa_prev[i]
        residual.append(xp.cast(xp.wrap_angle(r) if j in angles else r,
                                f"observer.residual.{i + 1}"))
    if ob.model == "constant":
        d = tuple(xp.cast(rest[i] + gains[i] * (residual[i] * inv_t),
                          f"observer.disturbance.{i + 1}") for i in range(m))
        d_est = d_comp = d
        keep: tuple = d
    else:
        f_prev, d_used = rest[:m], rest[m:2 * m]
        f = tuple(xp.cast(f_prev[i] + gains[i] * (d_used[i] + residual[i] * inv_t
                                                  - f_prev[i]), f"observer.mean.{i + 1}")
                  for i in range(m))
        d_est = tuple(xp.cast(f[i] + (f[i] - f_prev[i]), f"observer.estimate_disturbance."
                              f"{i + 1}") for i in range(m))
        d_comp = tuple(xp.cast(f[i] + 2.0 * (f[i] - f_prev[i]), f"observer.compensation."
                               f"{i + 1}") for i in range(m))
        keep = (*f, *d_est)
    u_est = tuple(s_prev[i] + d_est[i] for i in range(m))
    xh = estimator.build(xp, plant)(y_prev, u_est, p["period"])
    u = control(xh)
    sent = tuple(xp.cast(u[i] - d_comp[i], plant.input_names[i]) for i in range(m))
    xa = tuple(xp.cast(xh[j], f"observer.estimate.{i + 1}")
               for i, j in enumerate(plant.actuated))
    return sent, (*y, *sent, *xa, *keep)
