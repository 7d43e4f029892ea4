"""Timing faults at the boundary: each refusal names the parameter and its range, before
any work or file (issue 11, "Bad input"); the scenario, sweep and trace-file front ends."""

import numpy as np
import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.config.scenario import load_scenario, parse_scenario, run_scenario
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.sweep import parse_sweep
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.flat import FlatEstimatorPredictor
from sdtrack.model.plants import CurvatureUnicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing, TimingTrace, read_trace

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
T, N = 0.03, 20
runner = CliRunner()
SCENARIO = "period = 0.03\nt_end = 0.6\nsteady_state_from = 0.3\n"


def _run(timing):
    return simulate(EstimatorPredictor(), REF, X0, T, N * T, timing=timing)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"jitter": 0.015}, r"timing.jitter = 0.015 s must be < T/2 = 0.015 s.*reorders"),
    ({"jitter": 0.02}, r"timing.jitter .* < T/2"),
    ({"latency": 0.03}, r"timing.latency = 0.03 s must lie in \[0, T\) = \[0, 0.03\) s"),
    ({"overrun_probability": 0.1, "overrun_time": 0.02}, r"timing.overrun_time .* \[T, 10 T\]"),
    ({"overrun_probability": 0.1, "overrun_time": 0.31}, r"timing.overrun_time .* \[T, 10 T\]"),
    ({"drift_ppm": 1e5, "jitter": 0.014}, r"timing.jitter = 0.014 s must be < half the sample "
                                          r"spacing.*0.0136364 s with timing.drift_ppm = 100000"),
])
def test_period_dependent_limits_refused_before_work(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        _run(Timing(**kwargs))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"latency": -0.001}, r"timing.latency must be a number in \[0, inf\)"),
    ({"jitter": float("nan")}, r"timing.jitter must be a number"),
    ({"sample_loss": 1.0}, r"timing.sample_loss must be a number in \[0, 1\), got 1.0"),
    ({"actuator_loss": -0.1}, r"timing.actuator_loss must be a number in \[0, 1\)"),
    ({"overrun_probability": 1.0}, r"timing.overrun_probability must be a number in \[0, 1\)"),
    ({"overrun_probability": 0.2}, r"timing.overrun_time .* is needed"),
    ({"drift_ppm": 1.5e5}, r"timing.drift_ppm must be a number in \[-100000, 100000\] ppm"),
    ({"overrun_policy": "queue"}, r"timing.overrun_policy must be one of \('skip', 'hold', "
                                  r"'abort'\)"),
    ({"seed": -1}, r"timing.seed must be an integer"),
])
def test_out_of_range_timing_refused(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        Timing(**kwargs)


def test_traces_that_do_not_fit_the_horizon_are_refused():
    k = np.arange(N + 1) * T
    with pytest.raises(ParameterError, match=r"22 sample instants; the horizon needs N \+ 1 = 21"):
        _run(Timing(trace=TimingTrace(np.arange(N + 2) * T)))
    swapped = k.copy()
    swapped[[5, 6]] = swapped[[6, 5]]
    with pytest.raises(ParameterError, match=r"strictly increasing; loop 0: t_6"):
        _run(Timing(trace=TimingTrace(swapped)))
    far = k.copy()
    far[7] += 0.016
    with pytest.raises(ParameterError, match=r"sample 7 lies 0.016 s from its nominal instant"):
        _run(Timing(trace=TimingTrace(far)))
    with pytest.raises(ParameterError, match=r"trace sample_lost must hold 0/1"):
        TimingTrace(k, sample_lost=np.full(N + 1, 0.5))
    with pytest.raises(ParameterError, match=r"has 3 rows of loops; the batch has 2"):
        simulate(EstimatorPredictor(), REF, np.broadcast_to(X0, (2, 4)), T, N * T,
                 timing=Timing(trace=TimingTrace(np.tile(k, (3, 1)))))
    with pytest.raises(ParameterError, match=r"timing.jitter and a trace"):
        Timing(jitter=0.001, trace=TimingTrace(k))


def test_timing_needs_a_timing_object_and_timestamps_a_traced_law():
    """The general law with its adaptive quadrature an extern runs the faults (it used to be
    refused them); its timestamps need the traced law."""
    ref = Sinusoid(amplitude=(5.0, 0.0), frequency=(1.0, 0.0), velocity=(0.0, 2.0))
    plant = CurvatureUnicycle()
    x0 = plant.beta(ref.derivatives(0.0)[:2][None])[0]
    jittered = simulate(FlatEstimatorPredictor(), ref, x0, T, N * T, plant=plant,
                        timing=Timing(jitter=0.1 * T, seed=2))
    nominal = simulate(FlatEstimatorPredictor(), ref, x0, T, N * T, plant=plant)
    assert np.max(np.abs(jittered.states - nominal.states)) > 1e-6
    with pytest.raises(ParameterError, match=r"timestamps need the traced general SD law: .* "
                                             r"does not run with timestamps"):
        simulate(FlatEstimatorPredictor(timestamps=True), ref, x0, T, N * T, plant=plant)
    with pytest.raises(ParameterError, match=r"timing must be a sdtrack\.run\.timing\.Timing"):
        _run({"jitter": 0.001})
    with pytest.raises(ParameterError, match="lost_samples must be one of"):
        EstimatorPredictor(lost_samples="drop")
    with pytest.raises(ParameterError, match="timestamps must be True or False"):
        EstimatorPredictor(timestamps="yes")


# ---- trace files ----------------------------------------------------------------------------

def test_trace_csv_round_trip_and_refusals(tmp_path):
    k = np.arange(N + 1) * T
    rows = ["sample_time,computation_time,sample_lost"]
    rows += [f"{float(t)!r},0.001,{int(i == 4)}" for i, t in enumerate(k + 0.001)]
    (tmp_path / "t.csv").write_text("\n".join(rows) + "\n")
    tr = read_trace(tmp_path / "t.csv")
    np.testing.assert_array_equal(tr.sample_times, k + 0.001)
    assert tr.sample_lost[4] and tr.sample_lost.sum() == 1 and tr.actuator_lost is None
    (tmp_path / "bad.csv").write_text("time\n0.0\n")
    with pytest.raises(ConfigError, match=r"needs the column sample_time"):
        read_trace(tmp_path / "bad.csv")
    (tmp_path / "nan.csv").write_text("sample_time\n0.0\nx\n")
    with pytest.raises(ConfigError, match=r"line 3: sample_time = 'x' is not a number"):
        read_trace(tmp_path / "nan.csv")
    with pytest.raises(ConfigError, match="cannot read the timing trace"):
        read_trace(tmp_path / "missing.csv")


# ---- scenario files -------------------------------------------------------------------------

@pytest.mark.parametrize(("table", "message"), [
    ("jitter_fraction = 0.5", r"timing.jitter_fraction: Input should be less than 0.5"),
    ("jitter = 0.02", r"timing.jitter = 0.02 s must be < T/2 = 0.015 s"),
    ("latency_fraction = 1.0", r"timing.latency_fraction: Input should be less than 1"),
    ("latency = 0.05", r"timing.latency = 0.05 s must lie in \[0, T\)"),
    ("sample_loss = 1.0", r"timing.sample_loss: Input should be less than 1"),
    ("actuator_loss = -0.5", r"timing.actuator_loss: Input should be greater than or equal"),
    ("drift_ppm = 2e5", r"timing.drift_ppm: Input should be less than or equal to 100000"),
    ("overrun_probability = 0.1", r"needs overrun_periods"),
    ("jitter = 0.001\njitter_fraction = 0.1", r"give jitter \(s\) or jitter_fraction"),
    ("jiter = 0.001", r"timing.jiter: Extra inputs are not permitted"),
])
def test_scenario_timing_table_refusals(table, message):
    with pytest.raises(ConfigError, match=message):
        parse_scenario({**_toml(SCENARIO), "timing": _toml(table)})


def _toml(text):
    import tomllib

    return tomllib.loads(text)


def test_scenario_trace_is_checked_against_the_horizon(tmp_path):
    (tmp_path / "short.csv").write_text("sample_time\n" + "\n".join(
        repr(float(t)) for t in np.arange(10) * T) + "\n")
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO + '[timing]\ntrace = "short.csv"\n')
    with pytest.raises(ConfigError, match=r"10 sample instants; the horizon needs N \+ 1 = 21"):
        run_scenario(load_scenario(sc), tmp_path)
    res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "N + 1 = 21" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_scenario_timing_applies_to_digital_laws_only():
    with pytest.raises(ConfigError, match=r"controller 'ct' .* does not support timing faults"):
        parse_scenario({**_toml(SCENARIO), "controller": {"kind": "ct"},
                        "timing": {"jitter": 0.001}})
    with pytest.raises(ConfigError, match=r"controller.timestamps: Extra inputs are not "
                                          r"permitted"):
        parse_scenario({**_toml(SCENARIO), "controller": {"kind": "cthold", "timestamps": True}})
    with pytest.raises(ConfigError, match=r"controller.lost_samples: Extra inputs are not "
                                          r"permitted"):
        parse_scenario({**_toml(SCENARIO), "controller": {"kind": "cthold",
                                                          "lost_samples": "predict"}})


def test_cli_refuses_bad_timing_in_one_line(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO + "[timing]\nlatency = 0.04\n")
    res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "timing.latency = 0.04 s must lie in [0, T)" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "o").exists()


# ---- sweeps ---------------------------------------------------------------------------------

SWEEP = {"name": "t", "seed": 1, "t_end": 0.6, "steady_state_from": 0.3, "chunk_size": 10,
         "base": {"timing": {"jitter_fraction": 0.1}},
         "grid": {"period": [0.01, 0.03]}, "random": {"samples": 4}}


def test_sweep_timing_axes_are_checked_with_every_period(tmp_path):
    bad = {**SWEEP, "base": {}, "grid": {"period": [0.01, 0.03],
                                         "timing.jitter": [0.001, 0.006]}}
    with pytest.raises(ConfigError, match=r"grid point \{'period': 0.01, 'timing.jitter': "
                                          r"0.006\}: timing.jitter = 0.006 s must be < T/2"):
        parse_sweep(bad)
    with pytest.raises(ConfigError, match=r"give jitter \(s\) or jitter_fraction, not both"):
        parse_sweep({**SWEEP, "grid": {"timing.jitter": [0.001]}})
    with pytest.raises(ConfigError, match=r"unknown grid axis 'timing.jiter'"):
        parse_sweep({**SWEEP, "grid": {"timing.jiter": [0.1]}})
    with pytest.raises(ConfigError, match=r"controller: Input should be 'sd', 'sd_ts', "
                                          r"'cthold', 'predictive' or 'sd_steer'"):
        parse_sweep({**SWEEP, "grid": {"controller": ["sd_timestamps"]}})
    with pytest.raises(ConfigError, match="cannot read the timing trace"):
        parse_sweep({**SWEEP, "base": {"timing": {"trace": str(tmp_path / "none.csv")}}})
    assert not (tmp_path / "store").exists()
