"""The ``[truth]`` table's new perturbations (sdtrack.config.truth): a scenario file gives the
truth :func:`sdtrack.model.truth.perturb` builds from the same values, the loop runs it, a
sweep's ``[base.truth]`` survives its dump and reload, and a bad table is refused naming the
field."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from sdtrack.config.scenario import check_scenario, digital_run, parse_scenario, run_scenario
from sdtrack.config.truth import TruthConfig
from sdtrack.errors import ConfigError
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.plants import KinematicCar, Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

SCENARIO = """
name = "perturbed"
plant = "unicycle"
period = 0.03
t_end = 0.9
initial_error = [10.0, 2.0]
steady_state_from = 0.3

[controller]
kind = "sd"
estimator = "rk4"

[reference]
type = "sinusoid"
amplitude = [50.0, 0.0]
frequency = [2.0, 0.0]
velocity = [0.0, 1.0]

[truth]
gain = {u1 = -0.1}
input_bias = {u2 = 0.02}
bias = {x3 = 0.25}
measurement_bias = {x4 = 0.01}

[truth.disturbance.x3]
constant = 0.5
gust = {rms = 0.3, band = [0.1, 2.0], seed = 7, components = 4}

[truth.disturbance.x4]
sine = [{amplitude = 0.2, frequency = 0.5}, {amplitude = 0.1, frequency = 1.5, phase = 1.0}]
"""

EXPECTED = dict(
    gain={"u1": -0.1}, input_bias={"u2": 0.02}, bias={"x3": 0.25},
    measurement_bias={"x4": 0.01},
    disturbance={"x3": {"constant": 0.5, "gust": {"rms": 0.3, "band": [0.1, 2.0], "seed": 7,
                                                 "components": 4}},
                 "x4": {"sine": [{"amplitude": 0.2, "frequency": 0.5},
                                 {"amplitude": 0.1, "frequency": 1.5, "phase": 1.0}]}})


def test_a_scenario_truth_table_is_the_truth_perturb_builds_and_the_loop_runs():
    """The table gives the dataclass perturb(...) gives from the same values (the constant
    disturbance folded into the bias: x3' = u1 + 0.75 + gust), and run_scenario's states
    are simulate(truth=...)'s, bit for bit."""
    sc = parse_scenario(tomllib.loads(SCENARIO))
    truth = digital_run(sc).truth
    mine = perturb(Unicycle(), **EXPECTED)
    assert truth == mine
    assert truth.bias == (("x3", 0.75),)
    assert len(truth.waves) == 2 + 4 and truth.state_names[-1] == "t"
    res = run_scenario(sc)
    ref = Sinusoid.paper()
    want = simulate(EstimatorPredictor(estimator="rk4"), ref, ref.initial_state((10.0, 2.0)),
                    0.03, 0.9, truth=mine)
    np.testing.assert_array_equal(res.states, want.states)


def test_a_parameter_error_in_a_car_scenario():
    cfg = TruthConfig.model_validate({"parameters": {"wheelbase": 2.8}})
    truth = cfg.build(KinematicCar())
    assert truth.base == KinematicCar(wheelbase=2.8)


def test_a_rate_limit_table_and_its_initial_applied_input():
    cfg = TruthConfig.model_validate({"rate_limit": {"u2": 500.0},
                                      "initial": {"u2_applied": 0.5}})
    truth = cfg.build(Unicycle())
    assert truth == perturb(Unicycle(), rate_limit={"u2": 500.0}, initial={"u2_applied": 0.5})
    assert truth.state_names[-1] == "u2_applied"


def test_a_sweep_base_truth_survives_its_dump_and_reload():
    """A sweep rebuilds each case's truth from ``TruthConfig.model_dump()`` (and records it
    as JSON): both reload to the same table and the same truth."""
    cfg = TruthConfig.model_validate(tomllib.loads(SCENARIO)["truth"])
    for mode in ("python", "json"):
        again = TruthConfig.model_validate(cfg.model_dump(mode=mode))
        assert again == cfg
        assert again.build(Unicycle()) == cfg.build(Unicycle())


@pytest.mark.parametrize("truth, message", [
    ({"gain": {"u1": -1.0}}, r"truth.gain.u1: Input should be greater than -1"),
    ({"gain": {"v": 0.1}}, r"truth.gain: unknown name 'v'; allowed: \['u1', 'u2'\]"),
    ({"input_bias": {"u1": "lots"}}, r"truth.input_bias.u1"),
    ({"measurement_bias": {"speed": 0.1}}, r"truth.measurement_bias: unknown name 'speed'"),
    ({"parameters": {"mass": 3.0}}, r"truth.parameters: unknown field 'mass' of the model "
                                    r"'unicycle'; allowed: \['singular_speed'\]"),
    ({"disturbance": {"x3": {"sine": {"amplitude": 1.0, "frequency": 0.0}}}},
     r"truth.disturbance.x3.sine.frequency: Input should be greater than 0"),
    ({"disturbance": {"x3": {"gust": {"rms": 1.0, "band": [2.0, 1.0]}}}},
     r"truth.disturbance.x3.gust.band must be \[f_lo, f_hi\] with 0 < f_lo < f_hi"),
    ({"disturbance": {"x3": {"gust": {"rms": 1.0, "band": [0.1, 1.0], "components": 300}}}},
     r"truth.disturbance.x3.gust.components: Input should be less than or equal to 256"),
    ({"disturbance": {"x3": {"wind": 1.0}}}, r"truth.disturbance.x3.wind: Extra inputs"),
    ({"disturbance": {"q": {"constant": 1.0}}}, r"truth.disturbance: unknown state 'q'"),
    ({"rate_limit": {"u1": 0.0}}, r"truth.rate_limit.u1: Input should be greater than 0"),
    ({"rate_limit": {"x1": 1.0}}, r"truth.rate_limit: unknown name 'x1'"),
    ({"dead_time": 0.0}, r"truth.dead_time: Input should be greater than 0"),
    ({"wind": 0.01}, r"truth.wind: Extra inputs are not permitted"),
])
def test_a_bad_truth_table_is_refused_naming_the_field(truth, message):
    body = {"name": "x", "period": 0.03, "t_end": 0.3, "steady_state_from": 0.1,
            "truth": truth}
    with pytest.raises(ConfigError, match=message):
        check_scenario(parse_scenario(body))


def test_a_scenario_dead_time_beyond_its_horizon_is_refused_before_the_loop():
    """The scenario's checks do not know the horizon's use by the truth; simulate() refuses
    it before any work, and the scenario runner names the scenario."""
    body = {"name": "late", "period": 0.03, "t_end": 0.3, "steady_state_from": 0.1,
            "truth": {"dead_time": 0.3}}
    with pytest.raises(ConfigError, match=r"scenario 'late': truth: dead_time = 0.3 s is "
                                          r"beyond the horizon t_end = 0.3 s"):
        run_scenario(parse_scenario(body))
