"""Bad inputs an audit of the command line and the API found accepted, or refused late: each
is refused before any work, naming the parameter and its range."""

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.config.scenario import parse_scenario
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.sweep import parse_sweep
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.references import Sinusoid, Spline
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
runner = CliRunner()
BASE = {"period": 0.03, "t_end": 3.99}


@pytest.mark.parametrize("extra, field", [
    ({"period": True}, "period"),  # float(True) ran the scenario at T = 1 s
    ({"period": "0.03"}, "period"),
    ({"initial_error": ["10", "2"]}, "initial_error.0"),
    ({"arithmetic": "fixed", "word_length": 16.0}, "word_length"),
    ({"controller": {"kind": "predictive", "horizon": True}}, "controller.horizon"),
    ({"controller": {"timestamps": "yes"}}, "controller.timestamps"),
    ({"timing": {"jitter": True}}, "timing.jitter"),
    ({"timing": {"seed": True}}, "timing.seed"),
    ({"initial_error": [1e300, 1e300]}, "initial_error.0"),  # NaN inputs from t = 0
    ({"reference": {"type": "sinusoid", "amplitude": [1e300, 0.0]}}, "reference"),
    ({"plant": "curvature_unicycle", "controller": {"gains": []}}, "controller.gains"),
])
def test_scenario_numbers_are_numbers_in_range(extra, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        parse_scenario({**BASE, **extra}, "s")


def test_exact_estimator_in_fixed_point_is_named():
    with pytest.raises(ConfigError, match=r"estimator = 'exact'.*float64 only.*'rk1'"):
        parse_scenario({**BASE, "arithmetic": "fixed", "word_length": 16,
                        "controller": {"estimator": "exact"}}, "s")


@pytest.mark.parametrize("sweep, match", [
    ({"base": {"controller": "cthold"}, "grid": {"delay": [10**9]}}, r"delay.*less than or "
     "equal to 64"),
    ({"t_end": 0.6, "base": {"controller": "predictive", "input_limit": [400.0, 60.0]},
      "grid": {"horizon": [64]}}, r"horizon H = 64 is longer than the run's 20 periods"),
    ({"base": {"controller": "predictive", "input_limit": [400.0, 60.0]},
      "grid": {"v_min": [5.0]}}, r"v_min = 5 m/s is not below the reference's speed"),
    ({"base": {"controller": "sd"}, "grid": {"v_min": [0.5]}},
     r"v_min = 0\.5: limits.v_min is kept by kind = 'predictive' or 'sd_steer' only"),
    ({"grid": {"reference.amplitude": [[float(a), 0.0] for a in range(1, 102)],
               "reference.velocity": [[0.0, float(v)] for v in range(1, 101)]}},
     r"combine into 10,100 cases.*at most 10,000"),
    ({"base": {"noise_std": True}}, "noise_std"),
    ({"chunk_size": True}, "chunk_size"),
    ({"base": {"noise_std": 1e300}}, "noise_std"),
    ({"grid": {"k1": [5e12]}}, "k1: Input should be less than or equal to 1000000000000"),
    # found by tests/test_fuzz.py: a random gain axis was refused mid-run
    ({"random": {"samples": 2, "k1": {"distribution": "uniform", "low": 1.0, "high": 3.6e12}}},
     r"random\.k1\.high.*less than or equal to 1000000000"),
])
def test_sweep_inputs_refused_before_the_store(sweep, match):
    with pytest.raises(ConfigError, match=match):
        parse_sweep({"t_end": 3.99, **sweep}, "sw")


def test_an_empty_sweep_file_is_refused(tmp_path):
    from sdtrack.config.sweep import load_sweep

    (tmp_path / "s.toml").write_text("")
    with pytest.raises(ConfigError, match="the sweep file is empty"):
        load_sweep(tmp_path / "s.toml")


def test_a_chunk_validates_its_spec_once_per_process(monkeypatch):
    """Each chunk validated the whole spec again, which visits every grid value: a sweep's
    cost grew with the square of its chunks (600 chunks: 128 s, now 19 s)."""
    from sdtrack.config.sweep import SweepSpec
    from sdtrack.experiments.sweep import execute

    spec = parse_sweep({"t_end": 0.6, "steady_state_from": 0.3,
                        "grid": {"k1": [10.0, 11.0, 12.0]}}, "sw")
    calls = []
    real = SweepSpec.model_validate_json
    monkeypatch.setattr(SweepSpec, "model_validate_json",
                        classmethod(lambda cls, text: calls.append(1) or real(text)))
    execute._spec_of.cache_clear()
    text = spec.model_dump_json()
    rows = [execute.run_chunk(text, c) for c in range(spec.n_chunks)]
    assert len(rows) == 3 and len(calls) == 1


def test_the_sweep_estimate_counts_its_chunks():
    from sdtrack.experiments.sweep.execute import CHUNK_SECONDS, sweep_size

    spec = parse_sweep({"t_end": 3.99, "grid": {"k1": [float(k) for k in range(1, 1001)],
                                                "k2": [float(k) for k in range(1, 101)]},
                        "random": {"samples": 2}}, "sw")
    assert sweep_size(spec)[1] >= spec.n_chunks * CHUNK_SECONDS  # 1e5 chunks: >= 2000 s


def test_bound_refuses_a_run_too_long_before_any_work(tmp_path):
    text = (EXAMPLES / "predictive.toml").read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith(("period", "t_end"))]
    sc = tmp_path / "long.toml"
    sc.write_text("period = 0.001\nt_end = 100.0\n" + "\n".join(lines) + "\n")
    res = runner.invoke(app, ["bound", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output  # was a traceback: a 149 GiB Jacobian
    assert "100000-period run" in res.output and "at most 1000 periods" in res.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("extra, top, message", [
    ("\n[timing]\njitter_fraction = 0.1\n", "", "remove the [timing] table"),
    ("\n[truth]\nbias = {x4 = 2.0}\n", "", "remove the [truth] table"),
    ("", "noise_std = 0.01\n", "give noise_std = 0"),
])
def test_bound_refuses_what_its_nominal_runs_would_ignore(tmp_path, extra, top, message):
    sc = tmp_path / "timed.toml"
    sc.write_text(top + 'name = "b"\nperiod = 0.03\nt_end = 3.99\n[controller]\nkind = "sd"\n'
                  + extra)
    res = runner.invoke(app, ["bound", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and message in res.output, res.output
    assert not (tmp_path / "o").exists()


def test_an_empty_out_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # Path("") is the current folder: it was written into
    res = runner.invoke(app, ["simulate", str(EXAMPLES / "paper.toml"), "--out", ""])
    assert res.exit_code == 2 and "must be a folder path" in res.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("periods, match", [
    ("5,5", "periods must be distinct"),  # fitted a slope of 0.6 through one point
    ("5,5000", "two periods must lie in the fit range"),
])
def test_convergence_periods_that_give_no_slope(tmp_path, periods, match):
    res = runner.invoke(app, ["convergence", "--periods-ms", periods, "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 2 and match in res.output
    assert not (tmp_path / "o").exists()


def test_wordlength_period_beyond_the_run(tmp_path):
    res = runner.invoke(app, ["wordlength", "--period-ms", "1e6", "--words", "16", "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 2 and "--period-ms must be in (0, 1000]" in res.output


@pytest.mark.parametrize("make", [
    lambda: Timing(jitter=True), lambda: Timing(drift_ppm="5"),
    lambda: EstimatorPredictor(k2="100"), lambda: PredictiveSD(limits=(True, 60.0)),
    lambda: simulate(EstimatorPredictor(), REF, X0, 0.03, 3.99, input_limits=(True, 60.0)),
    lambda: simulate(EstimatorPredictor(), REF, X0, 0.03, 3.99, steady_state_from=True),
    lambda: simulate(EstimatorPredictor(), REF, [10**400, 0.0, 1.0, 0.0], 0.03, 3.99),
])
def test_api_numbers_are_numbers(make):
    with pytest.raises(ParameterError, match=r"must be (a finite number|a number|an array of "
                                             r"numbers|numbers)"):
        make()


def test_api_predictive_v_min_above_the_reference_speed():
    law = PredictiveSD(5, limits=(400.0, 60.0), v_min=5.0)
    with pytest.raises(ParameterError, match="v_min = 5 m/s is not below the reference's"):
        simulate(law, REF, X0, 0.03, 3.99)


def test_a_spline_is_not_read_past_its_last_waypoint():
    ref = Spline(times=(0.0, 1.0, 2.0), waypoints=((0.0, 0.0), (1.0, 0.5), (2.0, 0.0)))
    x0 = ref.initial_state()
    simulate(EstimatorPredictor(), ref, x0, 0.02, 2.0)  # within it
    late = Spline(times=(1.0, 2.0, 3.0), waypoints=((0.0, 0.0), (1.0, 0.5), (2.0, 0.0)))
    with pytest.raises(ParameterError, match=r"\(Spline\) starts at t = 1 s; a run starts"):
        simulate(EstimatorPredictor(), late, x0, 0.02, 2.0)
    with pytest.raises(ParameterError,
                       match=r"\(Spline\) ends at t = 2 s; t_end = 30 s must not exceed"):
        simulate(EstimatorPredictor(), ref, x0, 0.02, 30.0)


def test_an_infinite_constant_has_a_c_literal():
    from sdtrack.ir.emit_c import c_double

    # a steering law without a speed floor has v_min = -inf: "no C literal" before
    assert c_double(-np.inf) == "(-HUGE_VAL)" and c_double(np.inf, single=True) == "HUGE_VALF"
    assert float(c_double(0.1)) == 0.1


def test_numpy_integers_and_bools_are_integers_and_bools():
    # strict types must not refuse what numpy gives (np.int64 is not an int)
    spec = parse_sweep({"t_end": 3.99, "base": {"controller": "cthold"},
                        "grid": {"delay": list(np.arange(1, 4))},
                        "random": {"samples": np.int64(5)}}, "sw")
    assert spec.random.samples == 5 and spec.n_points == 3
    sc = parse_scenario({**BASE, "controller": {"kind": "predictive", "horizon": np.int64(5)}},
                        "s")
    assert sc.controller.horizon == 5
    assert parse_scenario({**BASE, "timing": {"seed": np.int64(3), "jitter_fraction": 0.1}},
                          "s").timing.seed == 3
    assert parse_scenario({**BASE, "controller": {"timestamps": np.bool_(True)}},
                          "s").controller.timestamps is True
    assert parse_sweep({"t_end": 3.99, "base": {"noise_std": np.zeros(4)}},
                       "sw").base.noise_std == (0.0,) * 4


SPLINE = {"type": "spline", "times": [0.0, 1.0, 2.0],
          "waypoints": [[0.0, 0.0], [1.0, 0.5], [2.0, 0.0]]}


def test_a_sweep_on_a_spline_shorter_than_its_run_is_refused_before_the_store():
    with pytest.raises(ConfigError, match="the reference ends at t = 2 s, before t_end = 3 s"):
        parse_sweep({"t_end": 3.0, "steady_state_from": 1.0, "base": {"reference": SPLINE}},
                    "sw")


def test_a_predictive_run_to_a_spline_s_end_is_taken():
    # its last plans preview past the end; that is no reason to refuse the run (nor the
    # bound, which adds a predictive law to any scenario)
    ref = Spline(times=(0.0, 1.0, 2.0), waypoints=((0.0, 0.0), (1.0, 0.5), (2.0, 0.0)))
    res = simulate(PredictiveSD(5), ref, ref.initial_state(), 0.02, 2.0,
                   steady_state_from=1.0)
    assert np.all(np.isfinite(res.states))
