"""Sweeps and Monte Carlo over the truth's parameters (issue 21): the ``[base.truth]``
table, ``truth.*`` grid and random axes, refused before any work when a value cannot be
a truth's, and every recorded value the one its loop ran on (the case rebuilt from the
row by the public API, :func:`sdtrack.model.truth.perturb`, and run by ``simulate``)."""

from dataclasses import replace

import numpy as np
import pytest

from sdtrack.config.case import SinusoidConfig, build_reference
from sdtrack.config.sweep import parse_sweep
from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep.execute import run_chunk
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.plants.unicycle import Unicycle
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

T = 0.03


def _spec(**over):
    data = {"name": "truth", "seed": 5, "t_end": 1.2, "steady_state_from": 0.6,
            "chunk_size": 3, "engine": "numpy",
            "base": {"controller": "sd", "period": T, "truth": {"lag": 0.05}},
            "grid": {"truth": {"bias": {"x4": [0.0, 0.5]}}},
            "random": {"samples": 4,
                       "truth": {"lag": {"u1": {"distribution": "uniform", "low": 0.04,
                                                "high": 0.06}},
                                 "drag": {"x3": {"distribution": "uniform", "low": 5.0,
                                                 "high": 10.0}}}}}
    data.update(over)
    return parse_sweep(data)


def test_axes_are_read_from_dotted_tables():
    spec = _spec()
    assert spec.axes == ("truth.bias.x4",)
    assert sorted(spec.random.truth) == ["truth.drag.x3", "truth.lag.u1"]
    # the same spec through its JSON (what every chunk and worker reads)
    assert type(spec).model_validate_json(spec.model_dump_json()) == spec
    assert spec.fastest_time_constant() == 0.04


@pytest.mark.parametrize(("grid", "random", "needle"), [
    ({"truth.lag": [0.01, 0.0]}, {}, "truth.lag"),
    ({"truth.lag.u2": [-0.01]}, {}, "-0.01"),
    ({"truth.drag.x3": [0.0]}, {}, "truth.drag.x3"),
    ({}, {"truth.lag": {"distribution": "uniform", "low": 0.0, "high": 0.01}},
     "truth.lag: a time constant must be > 0 s; uniform needs low > 0, got low = 0.0"),
    ({}, {"truth.lag": {"distribution": "normal", "mean": 0.01, "std": 0.003}},
     "truth.lag: a time constant must be > 0 s"),
    ({"truth.lag.u3": [0.01]}, {}, "truth.lag: unknown name 'u3'"),
    ({"truth.bias.x9": [1.0]}, {}, "truth.bias: unknown name 'x9'"),
    ({"truth.lag": [0.01], "truth.lag.u1": [0.02]}, {}, "replace each other"),
    ({"truth.lag": [1e-5]}, {}, "too fast for the sample period"),
])
def test_bad_truth_axes_are_refused_before_work(grid, random, needle):
    base = {"controller": "sd", "period": T}
    with pytest.raises(ConfigError) as err:
        parse_sweep({"base": base, "grid": grid, "random": {"samples": 2, **random}})
    assert needle in str(err.value)
    if grid:  # the axis is named with the value refused
        assert next(iter(grid)) in str(err.value)


def test_every_recorded_truth_value_reaches_its_loop():
    """Each row, rebuilt from its recorded truth values alone and run by ``simulate``,
    gives the row's error to 1e-12 m: the same arithmetic on the same loop (a loop's result
    does not depend on the batch it runs in), so any recorded value that did not reach its
    loop shows (a 1e-3 change of a lag moves the error by far more: asserted)."""
    spec = _spec()
    ref = build_reference(SinusoidConfig(type="sinusoid"))
    model = Unicycle()
    law = EstimatorPredictor(14.0, 100.0, "rk4")

    def direct(row, lag_u1):
        truth = perturb(model, bias={"x4": float(row["truth.bias.x4"])},
                        drag={"x3": float(row["truth.drag.x3_value"])},
                        lag={"u1": lag_u1, "u2": 0.05})
        # the sweep's truths share the RK4 step of its fastest time constant (0.04 s)
        truth = replace(truth, fastest=0.04)
        x0 = ref.initial_state((row["initial_error_x"], row["initial_error_y"]))
        res = simulate(law, ref, x0, T, spec.t_end, truth=truth, keep="metrics",
                       steady_state_from=spec.steady_state_from, engine="numpy")
        return float(res.values["max_error_after_2s_m"])

    rows = [r for c in range(spec.n_chunks)
            for r in run_chunk(spec.model_dump_json(), c).to_dict("records")]
    assert len(rows) == spec.n_cases
    assert sorted({r["truth.bias.x4"] for r in rows}) == [0.0, 0.5]
    for row in rows:
        assert 0.04 <= row["truth.lag.u1_value"] <= 0.06
        assert 5.0 <= row["truth.drag.x3_value"] <= 10.0
        e = direct(row, float(row["truth.lag.u1_value"]))
        assert abs(e - row["max_error_after_2s_m"]) <= 1e-12
    moved = abs(direct(rows[0], float(rows[0]["truth.lag.u1_value"]) + 1e-3)
                - rows[0]["max_error_after_2s_m"])
    assert moved > 1e-6


def test_truths_that_differ_in_values_trace_once_and_run_their_own_values():
    """A truth traced after another of the same structure (the memoized program with its own
    parameter values) gives the bits of the same truth traced afresh."""
    from sdtrack.ir import program

    ref = build_reference(SinusoidConfig(type="sinusoid"))
    x0 = ref.initial_state((10.0, 2.0))
    law = EstimatorPredictor(14.0, 100.0, "rk4")

    def run(lag, bias):
        truth = perturb(Unicycle(), lag=lag, bias={"x4": bias})
        return simulate(law, ref, x0, T, 0.6, truth=truth, engine="numpy").states

    program._TRACED.clear()
    fresh = run(0.05, 0.3)
    program._TRACED.clear()
    run(0.0499, -0.2)  # traces the structure (29 RK4 steps) with other values
    reused = run(0.05, 0.3)
    assert len(program._TRACED) == 1
    assert np.array_equal(fresh, reused)
    assert not np.array_equal(fresh, run(0.0499, -0.2))


def test_the_example_sweep_gives_the_answer_docs_sweeps_md_quotes(tmp_path):
    """examples/sweep_truth.toml, 1000 loops each with its own lag and turn-rate bias: the
    share under 10 cm, the median and the 99th percentile that docs/sweeps.md quotes."""
    import csv
    import re
    from pathlib import Path

    from typer.testing import CliRunner

    from sdtrack.cli.main import app

    root = Path(__file__).resolve().parents[1]
    r = CliRunner().invoke(app, ["sweep", str(root / "examples" / "sweep_truth.toml"),
                                 "--out", str(tmp_path / "store")])
    assert r.exit_code == 0, r.output
    row = next(csv.DictReader(open(tmp_path / "store" / "summary.csv")))
    doc = (root / "docs" / "sweeps.md").read_text()
    quoted = re.search(r"median error is \*\*([0-9.]+) m\*\*\s+and the 99th percentile "
                       r"\*\*([0-9.]+) m\*\*", doc)
    assert quoted, "docs/sweeps.md no longer quotes the example's answer"
    assert float(row["failure_rate"]) == 1.0 and "**none**" in doc
    assert f"{float(row['median_error_m']):.2f}" == quoted.group(1)
    assert f"{float(row['p99_error_m']):.2f}" == quoted.group(2)


def test_a_predictive_sweep_runs_every_recorded_truth():
    """The predictive law's sweep over truths (it used to be refused): each row, rebuilt from
    its recorded values and run by ``simulate``, gives the row's error to 1e-12 m."""
    from sdtrack.laws.predictive import PredictiveSD

    spec = parse_sweep({
        "name": "truth", "seed": 5, "t_end": 1.2, "steady_state_from": 0.6, "chunk_size": 2,
        "base": {"controller": "predictive", "period": T, "horizon": 5,
                 "truth": {"lag": 0.01}},
        "random": {"samples": 4,
                   "truth": {"bias": {"x4": {"distribution": "uniform", "low": -0.5,
                                             "high": 0.5}}}}})
    ref = build_reference(SinusoidConfig(type="sinusoid"))
    rows = [r for c in range(spec.n_chunks)
            for r in run_chunk(spec.model_dump_json(), c).to_dict("records")]
    assert len(rows) == 4 and len({r["truth.bias.x4_value"] for r in rows}) == 4
    for row in rows:
        truth = perturb(Unicycle(), lag=0.01, bias={"x4": float(row["truth.bias.x4_value"])})
        x0 = ref.initial_state((row["initial_error_x"], row["initial_error_y"]))
        res = simulate(PredictiveSD(5), ref, x0, T, spec.t_end, truth=truth, keep="metrics",
                       steady_state_from=spec.steady_state_from)
        assert abs(float(res.values["max_error_after_2s_m"])
                   - row["max_error_after_2s_m"]) <= 1e-12
