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

**The general SD law (Section III).** On a plant of the class (1),
``x_a' = f_a(x) + g1(x) u``, an input disturbance ``u -> u + d`` makes the residual of an
estimate made with ``u + d_e`` from the same sample::

    (y_{k-1} - x_hat_{k-1})_a = int_{t_{k-2}}^{t_{k-1}} [f_a(x) - f_a(x_hat)
                                 + g1(x) (u + d) - g1(x_hat) (u + d_e)] dt               (O4)

a function of ``d - d_e`` through both trajectories. It is ``T (d - d_e)`` exactly for a
``d`` constant over the period, so that (O1) measures ``d`` and (O2)-(O3) compensate it,
where the rows ``D`` the disturbance enters obey::

    x_D' = v + d,      v the same along the truth and the estimate over the period      (O5)

which holds in two cases of the class (1):

* ``g1 = I`` and no drift on the actuated states (``identity_input_gain``: the unicycle,
  the car): ``D`` = the actuated states, ``v = u``, ``d`` an input disturbance on ``u``;
* first-order actuators (A1) (:mod:`sdtrack.model.plants.actuated`) on such a plant, the
  disturbance at the actuators' output, where the vehicle receives its input (an
  acceleration or turn-rate bias, a drag): ``D`` = the driven plant's actuated states (for the
  lagged unicycle the speed and heading, ``theta' = w + d``), ``v = a`` the actuator states,
  measured, whose trajectory over the period follows from ``a(t_{k-1})`` and ``S_{k-1}``
  alone (``d`` does not enter it). The actuator rows themselves are no residual rows: ``d``
  does not reach them, and there ``g1 = diag(1 / tau)`` with the drift ``-a / tau``.

In the second case ``a~ = a + d`` is the input the vehicle receives, and ``(x, a~)`` obeys the
law's model (A1) exactly with the input ``u + d`` (``a~' = (u + d - a~) / tau``, ``x_D' = a~``).
So the estimate (29) is made in those coordinates, and the law's target (31) and averaging
(11) run on it as on any estimate::

    x_hat_k = R_q(y_{k-1} + P d_e, S_{k-1} + d_e, T),      S_k = U_k - d_comp            (O6)

with ``P`` adding ``d_e`` to the actuator states (``P = 0`` in the first case, where (O6) is
(29) with the disturbance as above) and ``d_comp`` the compensation of (O2)-(O3); the
residual (O1) is taken on ``D``, whose rows (O6) leaves unshifted. The plants where (O5)
holds have the capability ``input_disturbance``
(:mod:`sdtrack.model.plants.capabilities`); elsewhere (``g1`` state-dependent, as on the
curvature unicycle, or a drift on the rows) the residual is not ``T (d - d_e)`` and the law
refuses the observer with the registry's one message. The law is
:class:`~sdtrack.laws.flat.EndpointSD` (what ``FlatEstimatorPredictor(observer=...)``
traces to on those plants), so the observer runs compiled, in fixed point and as generated
C there as well.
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
    "observer.estimate": "x_hat_k on the disturbed rows D, kept for (O1) at k + 1 (O5)",
    "observer.shifted": "an actuator state of y_{k-1} + P d_e, the estimate's start (O6)",
    "observer_gain": "g, the observer's gain per input (O2)-(O3)",
}
"""What the observer's signals are, for generated C's comments."""


@dataclass(frozen=True)
class Observer:
    """The observer's model and its gain per input (see the module docstring)."""

    model: str
    gain: tuple[float, ...]


REQUIRES = frozenset({"input_disturbance"})
"""The plant capability the observer needs beside its law's: (O5) on the disturbed rows."""


def check_observer(model: Any, gain: Any, estimator: Any, timestamps: bool,
                   predict_lost: bool, n_inputs: int | None) -> Observer | None:
    """The :class:`Observer` a law's arguments ask for, checked (None: no observer).

    ``n_inputs`` None (a general law, whose plant is not known yet): the gain is one number
    or one per input, as given; :func:`check_plant` checks its length on the plant."""
    if model is None:
        if not (_numeric(gain) and np.all(np.asarray(gain, dtype=float) == 1.0)):
            raise ParameterError(f"observer_gain = {gain!r} needs an observer: give "
                                 "observer='constant' or 'ramp' with it")
        return None
    if model not in MODELS:
        raise ParameterError(f"observer must be None or one of {MODELS}, got {model!r}")
    g = np.atleast_1d(np.asarray(gain, dtype=float)) if _numeric(gain) else None
    count = "one per input" if n_inputs is None else f"{n_inputs} numbers"
    if g is None or g.ndim != 1 or g.size not in (1, n_inputs or g.size) or g.size == 0:
        raise ParameterError(f"observer_gain must be a number or {count} in "
                             f"(0, 1], got {gain!r}")
    if not np.all((g > 0) & (g <= 1)):
        raise ParameterError(f"observer_gain must be in (0, 1] (per input), got {gain!r}")
    if getattr(estimator, "lag", 1) == 0:
        raise ParameterError("observer needs a causal estimator: the 'ideal' one reads y_k "
                             "itself and predicts nothing to compare with")
    if timestamps or predict_lost:
        raise ParameterError("observer runs with the law's nominal timing options: give "
                             "timestamps=False and lost_samples=None or 'stale' with it")
    return Observer(model, tuple(float(v) for v in np.broadcast_to(g, (n_inputs or g.size,))))


def check_plant(ob: Observer | None, law: Any, plant: Any) -> None:
    """Refuse ``plant`` to ``law`` with an observer where (O5) does not hold (the registry's
    message for the capability ``input_disturbance``), or where the observer's gains are
    neither one nor one per input of the plant."""
    if ob is None:
        return
    from sdtrack.laws.registry import require_plant

    require_plant(law, plant, REQUIRES, f"{type(law).__name__} with an observer")
    m = plant.n_inputs
    if len(ob.gain) not in (1, m):
        raise ParameterError(f"observer_gain must be a number or {m} numbers in (0, 1] for "
                             f"the plant {plant.name!r} ({m} inputs), got {ob.gain!r}")


def rows(plant: Any) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """``(D, P)`` of (O5)-(O6): the states the residual (O1) is taken on, one per input, and
    the actuator states (O6) shifts by ``d_e`` (none on a plant without actuators)."""
    from sdtrack.model.plants.actuated import ActuatedPlant

    if isinstance(plant, ActuatedPlant):
        return tuple(plant.base.actuated), tuple(plant.actuated)
    return tuple(plant.actuated), ()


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
    """The gains as the parameters ``observer_gain<i>`` (one shared, or one per input)."""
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
    xa = tuple(xp.cast(y[j], f"observer.estimate.{i + 1}") for i, j in enumerate(rows(plant)[0]))
    if ob.model == "constant":
        return u, (*y, *u, *xa, *_zeros(xp, "disturbance", m))
    return u, (*y, *u, *xa, *_zeros(xp, "mean", m), *_zeros(xp, "estimate_disturbance", m))


def observer_step(ob: Observer, estimator: Any, xp: Any, plant: Any, state: tuple, y: tuple,
                  p: Any, control: Any) -> tuple:
    """``(S_k, state)`` at ``k >= 1``: (O1) on the rows ``D``, the model's update, the
    estimate (29)/(O6) with the disturbance, the law's ``U_k`` and the compensated ``S_k``
    (module docstring)."""
    n, m = plant.n_states, plant.n_inputs
    observed, shifted = rows(plant)
    y_prev, s_prev = state[:n], state[n:n + m]
    xa_prev, rest = state[n + m:n + 2 * m], state[n + 2 * m:]
    angles = set(getattr(plant, "angles", ()))
    gains = [p[f"observer_gain{min(i, len(ob.gain) - 1) + 1}"] for i in range(m)]
    inv_t = p["inv_period"]
    residual = []
    for i, j in enumerate(observed):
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
    start = list(y_prev)
    for i, j in enumerate(shifted):  # (O6): the actuator states in the coordinates a + d
        start[j] = xp.cast(y_prev[j] + d_est[i], f"observer.shifted.{i + 1}")
    xh = estimator.build(xp, plant)(tuple(start), u_est, p["period"])
    u = control(xh)
    sent = tuple(xp.cast(u[i] - d_comp[i], plant.input_names[i]) for i in range(m))
    xa = tuple(xp.cast(xh[j], f"observer.estimate.{i + 1}")
               for i, j in enumerate(observed))
    return sent, (*y, *sent, *xa, *keep)
