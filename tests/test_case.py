"""The case schema (sdtrack.config.case): one model per law kind, and every option of a case
reaches its law in a scenario and in a sweep.

Each run is compared with the law built by its own constructor and run by ``simulate``
directly (none of the configuration code), bit for bit; each option is checked to change
the run (an option that did not reach the law would give the run without it).
"""

from __future__ import annotations

import numpy as np
import pytest

from sdtrack.config.scenario import parse_scenario, run_scenario
from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep import load_results, parse_sweep, run_sweep
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.plants.unicycle import Unicycle
from sdtrack.model.references import REFERENCES
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

T, T_END, STEADY = 0.03, 1.98, 1.0
BASE = {"name": "c", "period": T, "t_end": T_END, "steady_state_from": STEADY,
        "initial_error": [3.0, 1.0], "truth": {"bias": {"x4": 0.5}}}


def _direct(law, limits=None, noise=None):
    ref = REFERENCES["sinusoid"]()
    return simulate(law, ref, ref.initial_state((3.0, 1.0)), T, T_END,
                    truth=perturb(Unicycle(), bias={"x4": 0.5}), input_limits=limits,
                    measurement_noise=noise)


@pytest.mark.parametrize("controller, limits, law", [
    ({"integral": -10.0}, None, EstimatorPredictor(integral=-10.0)),
    ({"integral": -10.0}, (300.0, 3.0),
     EstimatorPredictor(integral=-10.0, input_limits=(300.0, 3.0))),
    ({"integral": -10.0, "anti_windup": False}, (300.0, 3.0),
     EstimatorPredictor(integral=-10.0, input_limits=(300.0, 3.0), anti_windup=False)),
    ({"observer": "constant", "observer_gain": 0.5}, None,
     EstimatorPredictor(observer="constant", observer_gain=0.5)),
    ({"estimator": "rk2", "k1": 10.0}, None, EstimatorPredictor(10.0, 100.0, "rk2")),
])
def test_a_scenario_option_reaches_its_law(controller, limits, law):
    data = {**BASE, "controller": controller}
    if limits is not None:
        data["limits"] = {"u1": limits[0], "u2": limits[1]}
    got = run_scenario(parse_scenario(data))
    want = _direct(law, limits)
    np.testing.assert_array_equal(got.states, want.states)
    plain = _direct(EstimatorPredictor(), limits)
    assert np.max(np.abs(got.states - plain.states)) > 1e-3


def test_scenario_noise_is_the_sweeps_case_zero():
    """``noise_std`` draws loop 0's noise from ``default_rng([seed, 7919, 0])``, as a
    sweep's case 0 of the same seed does (docs/sweeps.md)."""
    data = {**BASE, "noise_std": [0.01, 0.01, 0.002, 0.001], "seed": 3}
    got = run_scenario(parse_scenario(data))
    n = round(T_END / T)
    noise = (np.random.default_rng([3, 7919, 0]).standard_normal((n + 1, 4))
             * np.array([0.01, 0.01, 0.002, 0.001]))
    np.testing.assert_array_equal(got.states, _direct(EstimatorPredictor(), None, noise).states)


def test_a_sweep_axis_into_the_law_options_reaches_the_law(tmp_path):
    """``controller.integral`` as a grid axis: each case is the law with that pole."""
    spec = parse_sweep({"seed": 1, "t_end": T_END, "steady_state_from": STEADY,
                        "chunk_size": 1,
                        "base": {"period": T, "initial_error": [3.0, 1.0],
                                 "truth": {"bias": {"x4": 0.5}}},
                        "grid": {"controller.integral": [-5.0, -10.0]}})
    run_sweep(spec, tmp_path / "s")
    df = load_results(tmp_path / "s")
    ref = REFERENCES["sinusoid"]()
    for _, row in df.iterrows():
        res = simulate(EstimatorPredictor(integral=float(row["controller.integral"])), ref,
                       ref.initial_state((3.0, 1.0)), T, T_END,
                       truth=perturb(Unicycle(), bias={"x4": 0.5}), keep="metrics",
                       steady_state_from=STEADY)
        assert row["max_error_after_2s_m"] == float(res.values["max_error_after_2s_m"])
    assert df["max_error_after_2s_m"].nunique() == 2


@pytest.mark.parametrize("controller, match", [
    ({"kind": "cthold", "estimator": "rk2"}, r"controller.estimator: Extra inputs"),
    ({"kind": "sd", "delay": 2}, r"controller.delay: Extra inputs"),
    ({"kind": "predictive", "timestamps": True}, r"controller.timestamps: Extra inputs"),
    ({"integral": 1.0}, r"controller.integral: Input should be less than 0"),
    ({"anti_windup": False}, r"controller.anti_windup = false needs controller.integral"),
    ({"kind": "nope"}, r"controller.kind: Input should be 'sd', 'cthold', 'ct', 'predictive' "
                         r"or 'sd_steer'"),
])
def test_an_option_the_law_kind_does_not_have_is_refused(controller, match):
    with pytest.raises(ConfigError, match=match):
        parse_scenario({**BASE, "controller": controller})


def test_k1_on_a_plant_of_another_flat_order_is_refused():
    with pytest.raises(ConfigError, match=r"controller.k1: k1 and k2 are the gains of a plant "
                                          r"of flat order 2, and 'car' has r = 3"):
        run_scenario(parse_scenario({"name": "car", "plant": "car", "period": 0.05,
                                     "t_end": 1.0, "steady_state_from": 0.5,
                                     "controller": {"k1": 20.0}}))


def test_the_lag_aware_observer_example_meets_issue_21s_target():
    """examples/lag_aware_observer.toml: lag 10 ms and a turn-rate bias of 0.5 rad/s, the
    lag-aware SD law with the observer <= 0.15 m for t >= 2 s (issue 21; 0.090 m measured,
    the lag-only error), and 1.02 m without the observer."""
    from pathlib import Path

    from sdtrack.config.scenario import load_scenario

    path = Path(__file__).parents[1] / "examples" / "lag_aware_observer.toml"
    sc = load_scenario(path)
    err = float(run_scenario(sc, path.parent).metrics()["max_error_after_2s_m"])
    assert err <= 0.15 and abs(err - 0.090) < 0.0005
    data = sc.model_dump(exclude_none=True)
    data["controller"].pop("observer")
    data["controller"].pop("observer_gain")
    alone = float(run_scenario(parse_scenario(data), path.parent).metrics()[
        "max_error_after_2s_m"])
    assert abs(alone - 1.024) < 0.005


def test_gains_on_the_unicycle_are_its_k2_and_k1():
    """``gains = [c_0, c_1]`` on the unicycle's laws is ``k2 = c_0``, ``k1 = c_1`` (it was
    silently ignored), and beside ``k1`` it is refused."""
    got = run_scenario(parse_scenario({**BASE, "controller": {"gains": [90.0, 12.0]}}))
    want = _direct(EstimatorPredictor(12.0, 90.0))
    np.testing.assert_array_equal(got.states, want.states)
    for kind in ("cthold", "predictive"):
        with pytest.raises(ConfigError, match=r"controller.k1 with controller.gains"):
            run_scenario(parse_scenario({**{k: v for k, v in BASE.items() if k != "truth"},
                                         "controller": {"kind": kind, "gains": [90.0, 12.0],
                                                        "k1": 10.0}}))
    with pytest.raises(ConfigError, match=r"gains = \[c_0, c_1\] = \[k2, k1\]; got 3"):
        run_scenario(parse_scenario({**BASE, "controller": {"gains": [1.0, 2.0, 3.0]}}))


SHORT = {"seed": 3, "t_end": 0.6, "steady_state_from": 0.3, "chunk_size": 2}


def _sweep_rows(tmp_path, data):
    run_sweep(parse_sweep({**SHORT, **data}), tmp_path / "s")
    return load_results(tmp_path / "s")


def test_a_law_option_axis_before_the_kind_axis_reaches_its_law(tmp_path):
    """``horizon`` listed before ``controller``: each predictive case plans its own H."""
    from sdtrack.laws.predictive import PredictiveSD

    df = _sweep_rows(tmp_path, {"grid": {"horizon": [2, 5], "controller": ["sd", "predictive"]}})
    ref = REFERENCES["sinusoid"]()
    x0 = ref.initial_state(np.array([[10.0, 2.0]]))
    for _, row in df[df["controller"] == "predictive"].iterrows():
        res = simulate(PredictiveSD(int(row["horizon"])), ref, x0, T, 0.6, keep="metrics",
                       steady_state_from=0.3)
        assert row["rms_error_m"] == float(res.values["rms_error_m"][0])
    assert df[df["controller"] == "predictive"]["rms_error_m"].nunique() == 2


def test_a_sweeps_fixed_point_options_and_gains_reach_the_run(tmp_path):
    """``cordic_iterations`` and ``gains = [k2, k1]`` of a sweep's base: the run is the law
    with those gains in that arithmetic (built here from the fixed-point module's own
    constructors), and the store records the gains the law ran with."""
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale
    from sdtrack.run.simulate import record_ranges

    df = _sweep_rows(tmp_path, {"base": {"arithmetic": "fixed", "word_length": 16,
                                         "cordic_iterations": 6,
                                         "controller": {"gains": [90.0, 12.0]}}})
    ref = REFERENCES["sinusoid"]()
    x0 = ref.initial_state(np.array([[10.0, 2.0]]))
    law = EstimatorPredictor(12.0, 90.0)
    fx = FixedPoint(autoscale(record_ranges(law, ref, x0[0], T, 0.6), 16, 2.0), 6)
    res = simulate(law, ref, x0, T, 0.6, arithmetic=fx, keep="metrics", steady_state_from=0.3)
    row = df.iloc[0]
    assert row["rms_error_m"] == float(res.values["rms_error_m"][0])
    assert (row["k1_value"], row["k2_value"]) == (12.0, 90.0)
    default = simulate(law, ref, x0, T, 0.6, keep="metrics", steady_state_from=0.3,
                       arithmetic=FixedPoint(fx.table))
    assert row["rms_error_m"] != float(default.values["rms_error_m"][0])


def test_a_sweeps_initial_state_is_every_loops(tmp_path):
    state = [1.0, -2.0, 3.0, 0.4]
    df = _sweep_rows(tmp_path, {"base": {"initial_state": state}})
    ref = REFERENCES["sinusoid"]()
    res = simulate(EstimatorPredictor(), ref, np.array([state]), T, 0.6, keep="metrics",
                   steady_state_from=0.3)
    assert df.iloc[0]["rms_error_m"] == float(res.values["rms_error_m"][0])


@pytest.mark.parametrize("data, match", [
    ({"grid": {"truth.dead_time": [1.5]}}, r"dead_time = 1.5 s is beyond the horizon"),
    ({"base": {"k1": 10.0, "controller": {"k1": 12.0}}}, r"give k1 or controller.k1, not both"),
    ({"base": {"input_limit": [400.0, 60.0], "limits": {"u1": 100.0}}},
     r"give input_limit or limits.u1 and limits.u2, not both"),
    ({"law_options": {"foo": 1}}, r"law_options \['foo'\]"),
    ({"grid": {"plant": ["unicycle", "car"], "noise_std": [[0.0, 0.0, 0.0, 0.01]]}},
     r"noise_std must be one number or 6"),
    ({"grid": {"margin": [1.0, 8.0]}}, r"grid axis 'margin' is used by arithmetic = 'fixed'"),
    ({"base": {"controller": {"kind": "sd", "integral": -10.0}},
      "grid": {"timing.sample_loss": [0.0, 0.2]}},
     r"grid point \{'timing.sample_loss': 0.2\}: controller.integral with timing.sample_loss"),
    ({"base": {"cordic_iterations": 3, "on_overflow": "error"}},
     r"base cordic_iterations, on_overflow: fixed-point options"),
])
def test_sweeps_refuse_before_work(tmp_path, data, match):
    with pytest.raises(ConfigError, match=match):
        parse_sweep({**SHORT, **data})


@pytest.mark.parametrize("patch, match", [
    ({"cordic_iterations": 6}, r"cordic_iterations: fixed-point options"),
    ({"on_overflow": "error"}, r"on_overflow: fixed-point options"),
    ({"arithmetic": "fixed", "type_table": "t.toml", "margin": 3.0}, r"margin is the autoscaled"),
    ({"controller": {"integral": -10.0, "anti_windup": False}},
     r"anti_windup = false needs controller.integral .* and \[limits\]"),
    ({"controller": {"integral": -10.0}, "limits": {"u1": 50.0}},
     r"controller.integral with \[limits\] needs every input's limit .* give limits.u2"),
    ({"controller": {"integral": -10.0}, "timing": {"sample_loss": 0.2}},
     r"controller.integral with timing.sample_loss > 0 needs controller.lost_samples"),
])
def test_options_that_would_do_nothing_are_refused(patch, match):
    with pytest.raises(ConfigError, match=match):
        parse_scenario({**BASE, **patch})
