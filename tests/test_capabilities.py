"""Capabilities as data: what each law requires of a plant, one check, one message.

The law x plant-capability table of ``docs/architecture.md`` is ``requirements_table()``;
every cell is run on the shipped plants and on a plant defined on numpy arrays only: a law
whose required capabilities the plant has accepts it, and one that lacks any is refused with
the registry's one message naming the law, the plant, the capability and how to provide it.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from sdtrack.errors import ParameterError
from sdtrack.experiments.paper import shipped_type_table
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.laws.flat import (
    EndpointSD,
    FlatCTHold,
    FlatEstimatorPredictor,
    LinearizingCTHold,
    QuadratureSD,
)
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.laws.registry import (
    plant_refusal,
    requirement_rows,
    requirements_table,
    traced_refusal,
)
from sdtrack.laws.steering import SteeringSD
from sdtrack.model.plants import CurvatureUnicycle, KinematicCar, Unicycle
from sdtrack.model.plants.capabilities import CAPABILITIES, capabilities
from sdtrack.model.references import FigureEight
from sdtrack.run.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
from my_plant import DraggedUnicycle  # noqa: E402  (a plant on numpy arrays only)


@dataclass(frozen=True)
class FastUnicycle(Unicycle):
    """The unicycle's states with another hold step: twice the speed's effect."""

    def vector_field(self, xp):
        inner = Unicycle().vector_field(xp)
        return xp.function(lambda x, u: tuple(2.0 * v for v in inner(x, u)))

    def zoh_step(self, xp):
        return None


PLANTS = {"unicycle": Unicycle(), "curvature_unicycle": CurvatureUnicycle(),
          "car": KinematicCar(), "dragged_unicycle": DraggedUnicycle(),
          "fast_unicycle": FastUnicycle()}
ALL_XP = {"xp_dynamics", "xp_flag", "xp_beta", "xp_alpha"}
EXPECTED = {
    "unicycle": {"unicycle_states", "unicycle_hold", "identity_input_gain",
                 "endpoint_averaging", "input_disturbance", *ALL_XP},
    "curvature_unicycle": {"diagonal_input_gain", *ALL_XP},
    "car": {"identity_input_gain", "endpoint_averaging", "input_disturbance", *ALL_XP},
    "dragged_unicycle": set(),
    "fast_unicycle": {"unicycle_states", "identity_input_gain", "endpoint_averaging",
                      "input_disturbance", *ALL_XP},
}


class ObservedEndpointSD(EndpointSD):
    """The table's row of EndpointSD with the observer (its requirements the law's and the
    observer's); the law itself is ``EndpointSD(..., observer=...)``."""

    requires = EndpointSD.requires | frozenset({"input_disturbance"})


def _law(cls, plant):
    """One instance of a law class of the table, for ``plant``'s flat order."""
    r = plant.flat_order
    chain = np.array([100.0, 14.0] if r == 2 else [125.0, 75.0, 15.0])
    if cls is EndpointSD:
        return EndpointSD(chain, "rk4", r)
    if cls is ObservedEndpointSD:
        return EndpointSD(chain, "rk4", r, observer="constant")
    if cls is QuadratureSD:
        return QuadratureSD(chain, "rk4", r, 8, (True, False))
    if cls is LinearizingCTHold:
        return LinearizingCTHold(chain, 1, r)
    if cls is SteeringSD:
        return SteeringSD((400.0, 60.0), 0.5)
    if cls is PredictiveSD:
        return PredictiveSD(3)
    return cls()


ROW_CLASSES = [EstimatorPredictor, SteeringSD, PredictiveSD, CTHold, FlatEstimatorPredictor,
               EndpointSD, ObservedEndpointSD, QuadratureSD, FlatCTHold, LinearizingCTHold]


def test_the_docs_table_is_the_registry():
    text = (ROOT / "docs" / "architecture.md").read_text()
    assert requirements_table() in text, ("docs/architecture.md: regenerate the law x "
                                          "plant-capability table (requirements_table())")


def test_the_table_rows_are_the_law_classes_declarations():
    rows = requirement_rows()
    assert [req for _, _, req in rows] == [cls.requires for cls in ROW_CLASSES]
    for _, _, req in rows:
        assert req <= set(CAPABILITIES)


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_capabilities_of_each_plant(name):
    assert capabilities(PLANTS[name]) == EXPECTED[name]


@pytest.mark.parametrize("name", sorted(PLANTS))
@pytest.mark.parametrize("cls", ROW_CLASSES, ids=lambda c: c.__name__)
def test_every_cell_accepts_or_refuses_with_the_one_message(cls, name):
    plant = PLANTS[name]
    law = _law(cls, plant)
    missing = cls.requires - capabilities(plant)
    if not missing:
        law.supports(plant)  # no refusal for the capabilities it declares
        return
    message = plant_refusal(type(law).__name__, plant, cls.requires)
    assert message is not None and f"the plant {plant.name!r} ({type(plant).__name__})" in message
    for cap in missing:
        assert repr(cap) in message and CAPABILITIES[cap].provide in message
    with pytest.raises(ParameterError, match=re.escape(message)):
        law.supports(plant)


def test_a_refused_law_names_the_law_the_plant_the_capability_and_the_way_out():
    with pytest.raises(ParameterError, match=r"EstimatorPredictor cannot control the plant "
                                             r"'car' \(KinematicCar\): it requires the plant "
                                             r"capability 'unicycle_states'.* is written for "
                                             r"the unicycle"
                                             r".*use FlatEstimatorPredictor or FlatCTHold"):
        EstimatorPredictor().supports(KinematicCar())
    # the predictive law on the unicycle's states with another hold step: only the hold
    with pytest.raises(ParameterError, match=r"PredictiveSD cannot control the plant "
                                             r"'unicycle' \(FastUnicycle\): it requires the "
                                             r"plant capability 'unicycle_hold'"):
        PredictiveSD(3).supports(FastUnicycle())
    with pytest.raises(ParameterError, match=r"EndpointSD cannot control the plant "
                                             r"'dragged_unicycle' \(DraggedUnicycle\): it "
                                             r"requires the plant capabilities "
                                             r"'xp_dynamics'.*'xp_flag'.*"
                                             r"give flat_flag\(xp, x\).*'xp_beta'.*"
                                             r"'endpoint_averaging'"):
        _law(EndpointSD, DraggedUnicycle()).supports(DraggedUnicycle())


def test_a_plant_on_numpy_arrays_runs_the_numpy_laws_and_is_refused_the_traced_ones():
    plant, ref = DraggedUnicycle(), FigureEight(size=20.0, angular_rate=0.4)
    x0 = plant.beta(ref.derivatives(0.0)[:2][None])[0]
    law = FlatEstimatorPredictor(gains=(9.0, 6.0))
    assert law.traced(plant) is None
    why = traced_refusal(law, plant)
    assert "'xp_flag'" in why and "give flat_flag(xp, x)" in why
    res = simulate(law, ref, x0, 0.05, 2.0, plant=plant)
    assert np.all(np.isfinite(res.states))
    with pytest.raises(ParameterError, match=r"fixed point needs the traced law: .*"
                                             r"'xp_flag'"):
        simulate(law, ref, x0, 0.05, 2.0, plant=plant,
                 arithmetic=FixedPoint(shipped_type_table("sd")))
    with pytest.raises(ParameterError, match=r"timestamps need the traced general SD law: "
                                             r".*'xp_dynamics'"):
        simulate(FlatEstimatorPredictor(gains=(9.0, 6.0), timestamps=True), ref, x0, 0.05,
                 2.0, plant=plant)
    cthold = FlatCTHold(gains=(9.0, 6.0))
    assert cthold.traced(plant) is None
    assert "LinearizingCTHold" in traced_refusal(cthold, plant)


def test_the_traced_general_laws_are_chosen_from_the_capabilities():
    law = FlatEstimatorPredictor()
    assert isinstance(law.traced(KinematicCar()), EndpointSD)
    assert isinstance(law.traced(Unicycle()), EndpointSD)
    assert law.traced(CurvatureUnicycle()) is None
    assert "give nodes=N" in law.traced_refusal(CurvatureUnicycle())
    assert isinstance(FlatEstimatorPredictor(nodes=8).traced(CurvatureUnicycle()),
                      QuadratureSD)
    assert "give no nodes" in FlatEstimatorPredictor(nodes=8).traced_refusal(Unicycle())
    assert traced_refusal(EstimatorPredictor(), Unicycle()) is None  # a traced law itself
    assert isinstance(FlatCTHold().traced(CurvatureUnicycle()), LinearizingCTHold)


def test_capabilities_are_computed_once_per_plant(monkeypatch):
    import sdtrack.model.plants.capabilities as caps

    calls = []
    real = caps._compute
    monkeypatch.setattr(caps, "_compute", lambda p: calls.append(p) or real(p))
    caps._cached.cache_clear()
    for _ in range(3):
        caps.capabilities(KinematicCar(wheelbase=3.1))
    assert len(calls) == 1
    caps._cached.cache_clear()
