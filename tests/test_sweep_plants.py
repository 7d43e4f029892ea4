"""Sweeps over any plant of the case schema (issue 20: a sweep is a base case plus axes that
are paths into it): the general method's SD law on the curvature unicycle and on the
unicycle with first-order actuators, with ``plant_parameters.*``, ``controller.*`` and truth
axes.

Each stored case is built again by hand from its row (the plant's class with its
parameters, the general law's constructor, ``x(0) = beta`` of the reference's flag plus the
error on the position states, the truth by :func:`sdtrack.model.truth.perturb`) and run
alone through :func:`sdtrack.run.simulate.simulate`: its metrics must be the stored ones bit
for bit (a loop's numbers do not depend on its batch). An axis recorded but not applied
gives a different case: every axis has two values whose runs differ.
"""

from __future__ import annotations

import numpy as np
import pytest

from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep import load_results, parse_sweep, run_sweep
from sdtrack.laws.flat import FlatEstimatorPredictor, gains_from_poles
from sdtrack.model.plants.actuated import ActuatedUnicycle
from sdtrack.model.plants.curvature import CurvatureUnicycle
from sdtrack.model.references import REFERENCES
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

COMMON = {"seed": 5, "t_end": 0.9, "steady_state_from": 0.45, "chunk_size": 2}
LAG_GAINS = list(gains_from_poles([-7 + 7.14j, -7 - 7.14j, -60]))


def _x0(plant, ref, err):
    """``x(0)``: the plant's ``beta`` of the reference's flag at 0, the error added to its
    position states."""
    x0 = plant.beta(ref.derivatives(0.0)[: plant.flat_order][None])
    x0[:, list(plant.position_states)] += np.asarray(err)
    return x0


def _check(df, build):
    """Every stored row equals ``build(row)``'s run alone, and the axes change the runs."""
    for _, row in df.iterrows():
        law, plant, truth = build(row)
        ref = REFERENCES["sinusoid"]()
        x0 = _x0(plant, ref, [row["initial_error_x"], row["initial_error_y"]])
        res = simulate(law, ref, x0, 0.03, COMMON["t_end"], plant=plant, truth=truth,
                       keep="metrics", steady_state_from=COMMON["steady_state_from"])
        for k, v in res.values.items():
            assert row[k] == float(v[0]), (int(row["case"]), k, row[k], float(v[0]))
    assert df["max_error_after_2s_m"].nunique() == len(df)


def test_a_general_law_sweep_applies_its_gain_and_plant_axes(tmp_path):
    """The curvature unicycle's general SD law (adaptive quadrature) with a ``k1`` axis
    (its gains ``(k2, k1)``) and a ``plant_parameters`` axis."""
    spec = parse_sweep({**COMMON, "base": {"plant": "curvature_unicycle", "period": 0.03},
                        "grid": {"k1": [10.0, 16.0]},
                        "random": {"samples": 2, "initial_error": {"distribution": "disk",
                                                                   "radius": 2.0}}})
    run_sweep(spec, tmp_path / "s")
    df = load_results(tmp_path / "s")
    assert len(df) == 4

    def build(row):
        return (FlatEstimatorPredictor(gains=[100.0, float(row["k1"])]), CurvatureUnicycle(),
                None)

    _check(df, build)


def test_a_lag_aware_sweep_applies_the_lag_and_the_truth(tmp_path):
    """The lag-aware SD law on ``unicycle_lag`` (a ``plant_parameters.tau`` axis: the law's
    model) driving a truth with a turn-rate bias (a ``truth.bias.x4`` axis)."""
    spec = parse_sweep({**COMMON, "base": {"plant": "unicycle_lag", "period": 0.03,
                                           "initial_error": [1.0, -0.5],
                                           "controller": {"estimator": "exact",
                                                          "gains": LAG_GAINS}},
                        "grid": {"plant_parameters.tau": [0.01, 0.02],
                                 "truth.bias.x4": [0.0, 0.5]}})
    run_sweep(spec, tmp_path / "s")
    df = load_results(tmp_path / "s")
    assert len(df) == 4

    def build(row):
        plant = ActuatedUnicycle(tau=float(row["plant_parameters.tau"]))
        truth = perturb(plant, bias={"x4": float(row["truth.bias.x4"])})
        return FlatEstimatorPredictor(gains=LAG_GAINS, estimator="exact"), plant, truth

    _check(df, build)


@pytest.mark.parametrize("sweep, match", [
    ({"base": {"plant": "car"}, "grid": {"k1": [10.0]}}, None),  # r = 3: k1 is not its gain
    ({"base": {"plant": "curvature_unicycle"},
      "random": {"samples": 2, "k1": {"distribution": "uniform", "low": 10.0, "high": 12.0}}},
     r"random k1 axes give each loop its own gains, which the unicycle's laws take"),
    ({"base": {"plant": "unicycle_lag"}, "grid": {"plant_parameters.tau": [-0.01]}},
     r"tau"),
    ({"base": {"plant": "car", "noise_std": [0.1, 0.1]}}, r"noise_std must be one number or 6"),
    ({"grid": {"controller.horizon": [3]}}, r"'controller.horizon' is used by controller "
                                            r"'predictive'"),
    ({"grid": {"controller.k9": [3]}}, r"unknown grid axis 'controller.k9'"),
    ({"grid": {"k1": [10.0], "controller.k1": [12.0]}}, r"both set controller.k1"),
    ({"base": {"k1": 10.0, "controller": {"kind": "sd", "delay": 2}}},
     r"controller.delay: Extra inputs are not permitted"),
])
def test_bad_plant_sweeps_are_refused_before_work(sweep, match):
    if match is None:  # the car's flat order is 3: its gains are controller.gains
        match = r"k1"
    with pytest.raises(ConfigError, match=match):
        parse_sweep({**COMMON, **sweep})


def test_the_lag_mismatch_sweep_gives_the_answer_docs_robustness_md_quotes(tmp_path):
    """examples/sweep_lag_mismatch.toml: the lag-aware law with each loop's vehicle lagging
    by its own tau in 7-13 ms (its model 10 ms), 1000 loops. Its summary is the answer
    docs/robustness.md quotes, which is also the first row of the table there, measured by
    another construction of the vehicle (the unicycle with a lag, not the lag model with a
    parameter error; sdtrack.experiments.lag_observer): issue 21's target, 99 % of loops
    <= 0.25 m."""
    import csv
    import re
    from pathlib import Path

    from typer.testing import CliRunner

    from sdtrack.cli.main import app

    root = Path(__file__).resolve().parents[1]
    r = CliRunner().invoke(app, ["sweep", str(root / "examples" / "sweep_lag_mismatch.toml"),
                                 "--out", str(tmp_path / "store")])
    assert r.exit_code == 0, r.output
    row = next(csv.DictReader(open(tmp_path / "store" / "summary.csv")))
    doc = (root / "docs" / "robustness.md").read_text()
    quoted = re.search(r"99th\s+percentile \*\*([0-9.]+)\*\* m and median \*\*([0-9.]+)\*\* m",
                       doc)
    assert quoted, "docs/robustness.md no longer quotes the sweep's answer"
    assert float(row["failure_rate"]) == 0.0
    assert f"{float(row['p99_error_m']):.3f}" == quoted.group(1)
    assert f"{float(row['median_error_m']):.3f}" == quoted.group(2)
    table = re.search(r"\| lag-aware SD \| ([0-9.]+) m \| ([0-9.]+) m \|", doc)
    assert table and table.groups() == quoted.groups()
    assert float(quoted.group(1)) <= 0.25
