"""Options an audit found accepted and then dropped, or acted on wrongly, without a word:
each now reaches the run (checked against a run that gives it by other means), or is refused
before any work, naming the option."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.config.scenario import digital_run, parse_scenario
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.sweep import load_results, parse_sweep, run_sweep
from sdtrack.fixed.formats import autoscale
from sdtrack.ir import FLOAT64
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.plants.actuated import with_actuator_lag
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
T = 0.03
BASE = {"period": T, "t_end": 3.99}
SWEEP = {"name": "w", "seed": 1, "t_end": 1.5, "steady_state_from": 1.0}
runner = CliRunner()


# ---- refused before any work, naming the option ------------------------------------------


@pytest.mark.parametrize("sweep, match", [
    # a random gain replaced the grid's values written with the gain's full path
    ({"grid": {"controller.k1": [5.0, 30.0]},
      "random": {"samples": 2, "k1": {"distribution": "uniform", "low": 10.0, "high": 20.0}}},
     r"\['k1'\] are both grid and random axes"),
    # the controller axis' 'sd' dropped the base law's timestamps
    ({"base": {"timing": {"jitter_fraction": 0.2},
               "controller": {"kind": "sd", "timestamps": True}},
      "grid": {"controller": ["sd", "cthold"]}}, r"its 'sd' cases would drop the timestamps"),
    # initial_state fixes x(0): an initial_error axis beside it did nothing
    ({"base": {"initial_state": [0.0, 0.0, 1.0, 0.0]},
      "grid": {"initial_error": [[10.0, 2.0], [0.0, 0.0]]}}, r"initial_error axis with base "
     r"initial_state"),
    ({"base": {"initial_state": [0.0, 0.0, 1.0, 0.0]},
      "random": {"samples": 2, "initial_error": {"distribution": "disk", "radius": 1.0}}},
     r"initial_error axis with base initial_state"),
    # timing options that act on faults the cases do not have
    ({"grid": {"timing.overrun_policy": ["skip", "abort"]}},
     r"timing.overrun_policy acts in no case of this sweep"),
    ({"grid": {"timing.overrun_periods": [1.5, 5.0]}}, r"timing.overrun_periods acts in no "
     "case"),
    ({"grid": {"timing.seed": [1, 2]}}, r"timing.seed acts in no case.*draws the timing "
     "faults"),
    # a float64 sweep's word length
    ({"base": {"word_length": 12}}, r"base word_length: fixed-point options"),
    # a column of the store holds one type: the chunk's parquet failed after the store existed
    ({"grid": {"noise_std": [0.01, [0.01, 0.02, 0.0, 0.0]]}}, r"grid axis 'noise_std' mixes "
     "numbers and lists"),
    # the horizon is a whole number of periods: 2.1 s at 0.4 s runs 2.0 s
    ({"t_end": 2.1, "steady_state_from": 2.05, "base": {"period": 0.4}},
     r"steady_state_from = 2.05 s lies after the horizon of the cases at period = 0.4 s"),
])
def test_sweep_options_that_would_not_act_are_refused_before_the_store(sweep, match):
    with pytest.raises(ConfigError, match=match):
        parse_sweep({**SWEEP, **sweep}, "sw")


def test_an_overrun_policy_acts_beside_an_overrun_axis_that_holds_0():
    spec = parse_sweep({**SWEEP, "base": {"timing": {"overrun_periods": 1.5}},
                        "grid": {"timing.overrun_probability": [0.0, 0.2],
                                 "timing.overrun_policy": ["skip", "abort"]}}, "sw")
    assert spec.n_points == 4


def test_the_axes_sd_and_sd_ts_beside_a_base_with_timestamps_are_kept():
    spec = parse_sweep({**SWEEP, "base": {"timing": {"jitter_fraction": 0.2},
                                          "controller": {"kind": "sd", "timestamps": True}},
                        "grid": {"controller": ["sd", "sd_ts"]}}, "sw")
    assert [spec.case_base(p).controller.timestamps for p in spec.grid_points()] == [False,
                                                                                      True]


def test_a_timing_trace_axis_is_read_relative_to_the_sweep_file_before_the_store(tmp_path):
    from sdtrack.config.sweep import load_sweep

    (tmp_path / "s.toml").write_text('name = "w"\nt_end = 1.5\nsteady_state_from = 1.0\n'
                                     '[grid]\n"timing.trace" = ["missing.csv"]\n')
    with pytest.raises(ConfigError, match=r"missing\.csv: cannot read the timing trace"):
        load_sweep(tmp_path / "s.toml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


@pytest.mark.parametrize("extra, match", [
    ({"initial_state": [0.0, 0.0, 1.0, 0.0], "initial_error": [10.0, 2.0]},
     r"initial_error with initial_state"),
    ({"arithmetic": "fixed", "word_length": 16, "margin": 1e5},
     r"margin must be a number in \[1, 16384\] for 16-bit types"),
    ({"timing": {"overrun_periods": 2.0}}, r"timing.overrun_periods acts on overruns"),
    ({"timing": {"overrun_policy": "abort"}}, r"timing.overrun_policy acts on overruns"),
    ({"timing": {"seed": 3}}, r"timing.seed draws the timing faults"),
    ({"plant": "car", "controller": {"kind": "predictive"}}, r"PredictiveSD cannot control "
     r"the plant 'car'.*unicycle_states"),
])
def test_scenario_options_that_would_not_act_are_refused(extra, match):
    with pytest.raises(ConfigError, match=match):
        sc = parse_scenario({**BASE, **extra}, "s")
        digital_run(sc)  # (the law's plant is checked when it is built)


@pytest.mark.parametrize("kwargs, match", [
    ({"seed": 3}, r"seed draws noise_std's measurement noise, and no noise_std is given"),
    ({"noise_std": -0.1}, r"noise_std must be >= 0"),
    ({"timing": {"overrun_time": 0.04}}, r"timing.overrun_time acts on overruns"),
    ({"timing": {"overrun_policy": "abort"}}, r"timing.overrun_policy = 'abort' acts on "
     "overruns"),
    ({"steady_state_from": 5.0}, r"steady_state_from = 5.0 s lies after the horizon"),
])
def test_simulate_refuses_options_that_would_not_act(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        if "timing" in kwargs:
            kwargs = {"timing": Timing(**kwargs["timing"])}
        simulate(EstimatorPredictor(), REF, X0, T, 3.99, **kwargs)


def test_autoscale_refuses_a_margin_that_leaves_no_bits():
    with pytest.raises(ParameterError, match=r"margin must be a number in \[1, 16384\]"):
        autoscale({"a": (0.0, 1.0)}, 16, 1e5)
    assert autoscale({"a": (0.0, 1.0)}, 16, 16384.0)["a"].word_length == 16


@pytest.mark.parametrize("command", ["sil", "pil"])
def test_sil_and_pil_refuse_measurement_noise_they_would_drop(tmp_path, command):
    (tmp_path / "s.toml").write_text('period = 0.03\nt_end = 3.99\nnoise_std = 0.5\n')
    res = runner.invoke(app, [command, str(tmp_path / "s.toml"), "--out",
                              str(tmp_path / "out")])
    assert res.exit_code == 2
    assert f"noise_std: sdtrack {command} runs the generated C" in res.output
    assert not (tmp_path / "out").exists()


# ---- what is given acts ----------------------------------------------------------------------


def test_a_full_result_keeps_its_steady_state_window():
    """``steady_state_from`` of a full run is its metrics' window: the same numbers as a
    metrics-only run of the same window, and as the window given to metrics() afterwards."""
    full = simulate(EstimatorPredictor(), REF, X0, T, 3.99, steady_state_from=0.5)
    only = simulate(EstimatorPredictor(), REF, X0, T, 3.99, steady_state_from=0.5,
                    keep="metrics")
    default = simulate(EstimatorPredictor(), REF, X0, T, 3.99)
    for key, value in only.values.items():
        assert full.metrics()[key] == pytest.approx(float(value), rel=1e-12, abs=0.0), key
    assert full.metrics() == default.metrics(0.5)
    assert full.metrics()["max_error_after_2s_m"] > 5 * default.metrics()[
        "max_error_after_2s_m"]  # the transient's 0.40 m against the steady 0.067 m
    short = simulate(EstimatorPredictor(), REF, X0, T, 0.99)  # default window: no check
    assert short.steady_state_from == 2.0


def test_scalar_noise_std_is_every_states():
    a = simulate(EstimatorPredictor(), REF, X0, T, 3.99, noise_std=0.05, seed=4)
    b = simulate(EstimatorPredictor(), REF, X0, T, 3.99, noise_std=np.full(4, 0.05), seed=4)
    np.testing.assert_array_equal(a.states, b.states)


def test_fixed_point_tables_are_scaled_on_the_saturated_loop():
    """The autoscaled table records the run that is simulated: with [limits] the saturated
    loop (its signals differ from the free loop's), so a 16-bit run with on_overflow =
    'error' meets no overflow."""
    sc = parse_scenario({**BASE, "arithmetic": "fixed", "word_length": 16,
                         "on_overflow": "error", "limits": {"u1": 100.0, "u2": 20.0}}, "s")
    run = digital_run(sc)
    res = run.simulate()  # raised "overflow in signal 'xi.velocity.2' at step k = 25" before
    assert np.all(np.abs(res.inputs) <= [100.0, 20.0])
    assert sum(int(np.sum(v)) for v in res.overflow_counts.values()) == 0


def test_per_state_noise_has_its_columns_in_every_chunk(tmp_path):
    spec = parse_sweep({**SWEEP, "chunk_size": 2, "random": {"samples": 2},
                        "grid": {"noise_std": [[0.01, 0.01, 0.01, 0.01],
                                               [0.01, 0.02, 0.0, 0.0]]}}, "sw")
    run_sweep(spec, tmp_path / "store")
    rows = load_results(tmp_path / "store").sort_values("case")
    np.testing.assert_array_equal(rows["noise_std_value"], [0.01, 0.01, np.nan, np.nan])
    np.testing.assert_array_equal(rows["noise_std_value.x2"], [0.01, 0.01, 0.02, 0.02])


def test_an_overrun_policy_on_a_trace_without_computation_times_is_refused_before_the_store(
        tmp_path):
    from sdtrack.config.sweep import load_sweep

    (tmp_path / "trace.csv").write_text("sample_time\n" + "".join(
        f"{k * 0.03 + 0.001 * (k % 2):.6f}\n" for k in range(51)))
    (tmp_path / "s.toml").write_text('name = "w"\nt_end = 1.5\nsteady_state_from = 1.0\n'
                                     '[base]\ncontroller = "sd_ts"\n'
                                     'timing = { trace = "trace.csv", overrun_policy = "hold" }\n')
    with pytest.raises(ConfigError, match=r"timing.overrun_policy acts in no case"):
        load_sweep(tmp_path / "s.toml")


def test_per_state_noise_is_stored_per_state(tmp_path):
    spec = parse_sweep({**SWEEP, "base": {"noise_std": [0.0, 0.0, 0.0, 0.05]},
                        "random": {"samples": 2}}, "sw")
    run_sweep(spec, tmp_path / "store")
    rows = load_results(tmp_path / "store")
    assert rows["noise_std_value"].isna().all()
    np.testing.assert_array_equal(rows["noise_std_value.x4"], [0.05, 0.05])
    np.testing.assert_array_equal(rows["noise_std_value.x1"], [0.0, 0.0])


def test_codegen_says_the_limits_are_the_actuators(tmp_path):
    (tmp_path / "s.toml").write_text('period = 0.03\nt_end = 3.99\n[limits]\nu1 = 300.0\n'
                                     'u2 = 60.0\n')
    res = runner.invoke(app, ["codegen", str(tmp_path / "s.toml"), "--out",
                              str(tmp_path / "c")])
    assert res.exit_code == 0, res.output
    readme = (tmp_path / "c" / "README.md").read_text()
    a, w = Unicycle().input_names
    assert f"## Actuator limits\n\nThe scenario's [limits] (|{a}| <= 300, |{w}| <= 60)" in readme
    assert "sdtrack_step does not saturate its outputs" in readme


# ---- a lag much faster than the period ---------------------------------------------------


def _lag_oracle(x, u, tau, h):
    """The lagged unicycle's state after holding ``u`` for ``h``: the closed forms of the
    speed and heading with ``numpy.exp``, the position by adaptive quadrature (scipy's
    QUADPACK), independent of the hold's Gauss rule and of its exponential."""
    def e(s):
        return np.exp(-s / tau)

    def v(s):
        return x[2] + u[0] * s - tau * (x[4] - u[0]) * (e(s) - 1.0)

    def th(s):
        return x[3] + u[1] * s - tau * (x[5] - u[1]) * (e(s) - 1.0)

    pts = [min(tau * k, h) for k in (1.0, 5.0, 20.0, 50.0)]
    east = quad(lambda s: v(s) * math.cos(th(s)), 0.0, h, points=pts, epsabs=1e-13,
                epsrel=1e-13, limit=500)[0]
    north = quad(lambda s: v(s) * math.sin(th(s)), 0.0, h, points=pts, epsabs=1e-13,
                 epsrel=1e-13, limit=500)[0]
    return np.array([x[0] + east, x[1] + north, v(h), th(h)])


@pytest.mark.parametrize("tau", [1e-3, 2.8e-4, 1e-4, 1e-5, 1e-6, 1e-9])
def test_the_semi_analytic_hold_stays_finite_and_close_for_fast_lags(rng, tau):
    """The hold's mirrored nodes divided by ``1 + m(s)``, which is 0 once ``e^{-s/tau}``
    falls below 1e-16 (tau < T / 80 at T = 30 ms): NaN states, a run reported diverged. Now
    finite, and within 1e-5 m of an independent integration (the 16-point rule's own error
    on the fast transient: 2.7e-6 m measured at tau = 1e-4 s, 5.4e-8 m at 2.8e-4 s)."""
    step = with_actuator_lag(Unicycle(), tau).hold(FLOAT64)
    for _ in range(10):
        x = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(1, 50),
                      rng.uniform(-3, 3), rng.uniform(-400, 400), rng.uniform(-30, 30)])
        u = np.array([rng.uniform(-400, 400), rng.uniform(-30, 30)])
        got = np.array(step(tuple(x), tuple(u), T), dtype=float)
        assert np.all(np.isfinite(got))
        np.testing.assert_allclose(got[:4], _lag_oracle(x, u, tau, T), rtol=0, atol=1e-5)
        np.testing.assert_allclose(got[4:], u + (x[4:] - u) * np.exp(-T / tau), rtol=1e-12,
                                   atol=1e-9)


def test_a_fast_lag_truth_tracks():
    res = simulate(EstimatorPredictor(), REF, X0, T, 3.99, truth=perturb(Unicycle(),
                                                                          lag=2.8e-4))
    assert not res.diverged and not any("diverged" in e for e in res.events)
    assert res.metrics()["max_error_after_2s_m"] < 0.2
