"""What a plant can give a law, as data: named capabilities, computed once per plant.

A law declares the capabilities it requires of a plant (``requires``, per configuration
where its options change it); :func:`sdtrack.laws.registry.require_plant` checks them
with one message naming the law, the plant, each missing capability and how to provide it.
``docs/architecture.md`` tabulates the requirements (``registry.requirements_table()``).

The capabilities, from what the laws need of the class (1) and the maps (2):

``unicycle_states``
    The plant is the unicycle (25) (a :class:`~sdtrack.model.plants.Unicycle`): the laws written
    on its states, speed ``x3`` and heading ``x4``, in closed form ((27), (29)-(32)).
``unicycle_hold``
    Its hold step is the unicycle's exact ZOH of (25), operation for operation: the
    predictive law's solver predicts with it.
``xp_dynamics``
    ``vector_field(xp)`` written against ``xp``: the hold step compiles and the RK estimators
    (29) trace.
``xp_flag``
    ``flat_flag(xp, x)``: the flag ``[z, ..., z^(r-1)]`` of the state (2) against ``xp``.
``xp_beta``
    ``state_from_flag(xp, flag)``: ``x = beta(flag)`` (2) against ``xp``.
``xp_alpha``
    ``input_from_flag(xp, flag)``: ``u = alpha(flag)`` (2) against ``xp``.
``identity_input_gain``
    The actuated states obey ``x_a' = u`` (``g1 = I``, no drift on them): the averaging law
    (11) is exact from the steering polynomial's endpoints.
``diagonal_input_gain``
    The actuated states obey ``x_a,j' = g_j(x) u_j`` and ``input_gain(xp, x)`` gives the
    ``g_j``: (11) needs only ``int g_j`` along the steering polynomial.
``endpoint_averaging``
    The averaging law (11) is closed form from the steering polynomial's two end states:
    the actuated states obey ``x_a' = u`` (``identity_input_gain``: ``U = (x_a(T) -
    x_a(0)) / T``), or the plant gives its own rule against ``xp``
    (``endpoint_averaging = True`` and ``endpoint_average(xp, x_e, x_t, inv_period)``: the
    plants with first-order actuators, :mod:`sdtrack.model.plants.actuated`).
``input_disturbance``
    An input disturbance ``d`` enters rows ``D`` obeying ``x_D' = v + d`` with ``v`` the same
    along the truth and the law's estimate over a period, so that the residual of the estimate
    is ``T`` times the disturbance's error: the actuated states of a plant with
    ``identity_input_gain`` (``d`` on ``u``), or a plant with first-order actuators on such
    a plant (``d`` at the actuators' output). The input-disturbance observer needs it
    (eqs. (O4)-(O6) of :mod:`sdtrack.laws.observer`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Capability:
    """One plant capability: what it is and how a plant provides it."""

    name: str
    description: str
    provide: str


CAPABILITIES: dict[str, Capability] = {c.name: c for c in (
    Capability("unicycle_states", "the unicycle (25) itself: the law is written for the "
               "unicycle's states (speed x3, heading x4)",
               "use FlatEstimatorPredictor or FlatCTHold (the general method of Section III) "
               "for other plants"),
    Capability("unicycle_hold", "the unicycle's exact ZOH step of (25), operation for "
               "operation (the model the predictive solver predicts with)",
               "use the unicycle with its own dynamics and parameters, or EstimatorPredictor "
               "or SteeringSD, whose estimator runs the plant's own step"),
    Capability("xp_dynamics", "the dynamics (1) written against xp",
               "give vector_field(xp) on component tuples (operators, xp.sin, xp.cos, ...; "
               "parameters through xp.parameter)"),
    Capability("xp_flag", "the flat flag [z, ..., z^(r-1)] of the state (2) written against "
               "xp", "give flat_flag(xp, x)"),
    Capability("xp_beta", "x = beta(flag) (2) written against xp",
               "give state_from_flag(xp, flag)"),
    Capability("xp_alpha", "u = alpha(flag) (2) written against xp",
               "give input_from_flag(xp, flag)"),
    Capability("identity_input_gain", "actuated states obeying x_a' = u (g1 = I, no drift "
               "on them)", "set identity_input_gain = True where that holds"),
    Capability("diagonal_input_gain", "actuated states obeying x_a,j' = g_j(x) u_j (g1 "
               "diagonal, no drift on them) with the g_j given",
               "set diagonal_input_gain = True and give input_gain(xp, x)"),
    Capability("endpoint_averaging", "the averaging law (11) in closed form from the "
               "steering polynomial's end states (x_a' = u, or the plant's own rule)",
               "set identity_input_gain = True where x_a' = u holds, or set "
               "endpoint_averaging = True and give endpoint_average(xp, x_e, x_t, "
               "inv_period)"),
    Capability("input_disturbance", "an input disturbance d entering rows that obey "
               "x_D' = v + d with v known over the period (the observer's residual (O1) is "
               "then T times its error, eq. (O5))",
               "use a plant whose actuated states obey x_a' = u (identity_input_gain = True, "
               "the disturbance on u), or with_actuator_lag(plant, tau) on such a plant (the "
               "disturbance at the actuators' output)"),
)}
"""Every plant capability, by name."""


def _compute(plant: Any) -> frozenset[str]:
    from sdtrack.model.plants.base import FlatPlant
    from sdtrack.model.plants.unicycle import Unicycle

    if not isinstance(plant, FlatPlant):
        return frozenset()
    found = {name for name, method in (("xp_dynamics", "vector_field"),
                                       ("xp_flag", "flat_flag"),
                                       ("xp_beta", "state_from_flag"),
                                       ("xp_alpha", "input_from_flag")) if plant.gives(method)}
    if plant.identity_input_gain:
        found.add("identity_input_gain")
    if plant.diagonal_input_gain and plant.gives("input_gain"):
        found.add("diagonal_input_gain")
    if plant.identity_input_gain or (getattr(plant, "endpoint_averaging", False) is True
                                     and callable(getattr(plant, "endpoint_average", None))):
        found.add("endpoint_averaging")
    from sdtrack.model.plants.actuated import ActuatedPlant

    if plant.identity_input_gain or (isinstance(plant, ActuatedPlant)
                                     and plant.base.identity_input_gain):
        found.add("input_disturbance")
    if isinstance(plant, Unicycle):
        found.add("unicycle_states")
        if is_unicycle_model(plant):
            found.add("unicycle_hold")
    return frozenset(found)


def _hold_key(plant: Any) -> tuple:
    """The plant's traced hold step (instructions and parameters), comparable by value."""
    from sdtrack.ir.program import trace_hold

    program, params = trace_hold(plant)
    if program is None:
        return ()
    return (tuple((i.op, i.args, i.source, i.value) for i in program.instructions),
            program.outputs, params)


@functools.lru_cache(maxsize=16)
def _unicycle_hold_key() -> tuple:
    from sdtrack.model.plants.unicycle import Unicycle

    return _hold_key(Unicycle())


def is_unicycle_model(plant: Any) -> bool:
    """Whether ``plant``'s hold step is the unicycle's (25) exact ZOH, operation for
    operation (the model the predictive kernel is written on): ``unicycle_hold``."""
    from sdtrack.model.plants.unicycle import Unicycle

    if type(plant) is Unicycle:
        return True
    return _hold_key(plant) == _unicycle_hold_key()


@functools.lru_cache(maxsize=256)
def _cached(plant: Any) -> frozenset[str]:
    return _compute(plant)


def capabilities(plant: Any) -> frozenset[str]:
    """The names of :data:`CAPABILITIES` that ``plant`` has, computed once per plant (plants
    are frozen dataclasses, compared by value; one that cannot be hashed is examined again
    each time)."""
    try:
        return _cached(plant)
    except TypeError:
        return _compute(plant)
