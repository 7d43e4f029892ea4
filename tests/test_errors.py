"""Bad input gets a clear error naming the parameter and the allowed range."""

import numpy as np
import pytest

from sdtrack.config.scenario import load_scenario, parse_scenario
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate, simulate_continuous

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))


@pytest.mark.parametrize("period", [0.0, -0.03, np.nan, np.inf, "fast"])
def test_bad_period(period):
    with pytest.raises(ParameterError, match=r"period must be a finite number > 0"):
        simulate(EstimatorPredictor(), REF, X0, period, 1.0)


def test_horizon_not_a_multiple_of_the_period():
    with pytest.raises(ParameterError, match=r"multiple of the period.*3\.99 s and 4\.02 s"):
        simulate(EstimatorPredictor(), REF, X0, 0.03, 4.0)


@pytest.mark.parametrize("t_end", [0.0, -1.0, np.nan])
def test_bad_horizon(t_end):
    with pytest.raises(ParameterError, match="t_end"):
        simulate(EstimatorPredictor(), REF, X0, 0.03, t_end)


def test_nan_initial_state():
    x0 = X0.copy()
    x0[2] = np.nan
    with pytest.raises(ParameterError, match=r"x0 must be finite.*index \(2,\)"):
        simulate(EstimatorPredictor(), REF, x0, 0.03, 0.3)


def test_wrong_state_shape():
    with pytest.raises(ParameterError, match=r"x0 must have shape \(\.\.\., 4\)"):
        simulate(EstimatorPredictor(), REF, X0[:3], 0.03, 0.3)


@pytest.mark.parametrize("gain", [0.0, -1.0, np.nan, 1e13, 1e300, True, "14", [14.0, True]])
def test_bad_gains(gain):
    # a bool or a string is not a gain (float(True) is 1.0); 1e300 made e^{A_d T} NaN
    with pytest.raises(ParameterError, match=r"k1 must be (a number )?in \(0, 1e\+12\]"):
        EstimatorPredictor(k1=gain)


@pytest.mark.parametrize("value", [True, "0.03", np.bool_(True), None])
def test_a_bool_or_a_string_is_not_a_period(value):
    with pytest.raises(ParameterError, match="period must be a finite number > 0"):
        simulate(EstimatorPredictor(), REF, X0, value, 0.3)


@pytest.mark.parametrize("x0", [["1", "2", "3", "4"], [True, 0.0, 1.0, 0.0]])
def test_a_bool_or_a_string_is_not_a_state(x0):
    with pytest.raises(ParameterError, match="x0 must be an array of numbers"):
        simulate(EstimatorPredictor(), REF, x0, 0.03, 0.3)


def test_bad_delay_and_estimator():
    for bad in (-1, 1.5, 65, 10**17):  # the delay line is compiled state: at most 64
        with pytest.raises(ParameterError, match=r"delay must be an integer in \[0, 64\]"):
            CTHold(delay=bad)
    with pytest.raises(ParameterError, match="estimator must be one of"):
        EstimatorPredictor(estimator="rk7")


def test_unknown_controller_object():
    with pytest.raises(ParameterError, match="controller must be a digital law"):
        simulate("pid", REF, X0, 0.03, 0.3)


def test_batch_shapes_that_do_not_broadcast():
    with pytest.raises(ParameterError, match="do not broadcast"):
        simulate(EstimatorPredictor(k1=np.ones(3) * 14), REF, np.tile(X0, (2, 1)), 0.03, 0.3)


def test_reference_type_checked():
    with pytest.raises(ParameterError, match="reference must be a Reference"):
        simulate(EstimatorPredictor(), "sin", X0, 0.03, 0.3)


def test_steady_state_window_after_horizon():
    res = simulate(EstimatorPredictor(), REF, X0, 0.03, 0.3)
    with pytest.raises(ParameterError, match="steady_state_from"):
        res.metrics()


def test_divergence_is_reported_not_nan():
    """Start at rest: the CT law's heading rate divides by the speed (singular at rest)."""
    x0 = X0.copy()
    x0[2] = 0.0
    res = simulate(CTHold(), REF, x0, 0.03, 2.1)
    assert res.diverged
    assert any("diverged" in e for e in res.events)
    m = res.metrics()
    assert not any(np.isnan(v) for v in m.values())
    assert np.isinf(m["max_error_after_2s_m"])


def test_ct_tolerance_checked():
    with pytest.raises(ParameterError, match="rtol"):
        simulate_continuous(REF, X0, 0.5, rtol=-1)


# ---- scenario files ----------------------------------------------------------------------

GOOD = {"period": 0.03, "t_end": 3.99, "initial_error": [10, 2]}


@pytest.mark.parametrize(
    "patch, match",
    [
        ({"period": -0.03}, r"period: Input should be greater than 0"),
        ({"period": float("nan")}, r"period: Input should be a finite number"),
        ({"t_end": 4.0}, r"t_end.*multiple of the period.*3\.99 s and 4\.02 s"),
        ({"controller": {"kind": "pid"}}, r"controller\.kind: Input should be 'sd', 'cthold'"),
        ({"controller": {"estimator": "rk9"}}, r"controller\.estimator.*must be one of"),
        ({"controller": {"k2": 0}}, r"controller\.k2: Input should be greater than 0"),
        ({"reference": {"type": "spiral"}}, r"reference.*'sinusoid'"),
        ({"plant": "boat"}, r"plant.*plant must be one of \['car', 'curvature_unicycle'"),
        ({"perod": 0.01}, r"perod: Extra inputs are not permitted"),
        ({"arithmetic": "fixed"}, r"exactly one of word_length"),
        ({"arithmetic": "fixed", "word_length": 40}, r"word_length: Input should be less"),
        ({"word_length": 16}, r"need arithmetic = 'fixed'"),
        ({"arithmetic": "fixed", "word_length": 16, "controller": {"kind": "ct"}},
         r"controller 'ct' \(the continuous-time law \(27\)\) does not support bit-true "
         r"fixed point \(arithmetic = 'fixed'\): it is not sampled"),
        ({"arithmetic": "double"}, r"arithmetic: Input should be 'float64' or 'fixed'"),
        ({"plant": "curvature_unicycle", "controller": {"nodes": 1}},
         r"controller\.nodes.*must be an integer in \[2, 200\]"),
        ({"plant": "curvature_unicycle", "controller": {"nodes": "8"}},
         r"controller\.nodes.*must be an integer in \[2, 200\]"),
        ({"plant": "curvature_unicycle", "controller": {"kind": "cthold", "nodes": 8}},
         r"controller\.nodes: Extra inputs are not permitted"),
        ({"controller": {"nodes": 8}}, r"plants other than the unicycle"),
    ],
)
def test_bad_scenarios(patch, match):
    with pytest.raises(ConfigError, match=match):
        parse_scenario({**GOOD, **patch}, "s.toml")


def test_malformed_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("period = 0.03\nt_end = [1,\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: malformed TOML"):
        load_scenario(p)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read scenario file"):
        load_scenario(tmp_path / "nope.toml")
