"""A sweep's grid axes are validated in combination, before anything runs.

The axes a case's law is built from (``controller``, ``arithmetic``, ``estimator``,
``v_min``, ``qp_passes``, ...) act together: values valid alone can make a case that cannot
run (fixed point on the steering law). Every distinct combination of them is built as the
case the sweep runs and checked; the first invalid one is refused as a ``ConfigError`` naming
the axis values that make it invalid, by :func:`parse_sweep` and by ``sdtrack sweep`` (exit
status 2, no store, no traceback). A mixed grid whose combinations are all valid runs, and
``--resume`` of its store is unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.config import sweep as spec_mod
from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep import execute, load_results, parse_sweep
from sdtrack.experiments.sweep.store import chunk_path

runner = CliRunner()

SHORT = {"t_end": 0.6, "steady_state_from": 0.3}
"""A short run: 20 periods of 30 ms."""

LIMITS = [300.0, 50.0]

# (name, sweep dictionary, the message's start after "grid: ", words of its reason)
INVALID: list[tuple[str, dict[str, Any], str, str]] = [
    ("fixed_steering",
     {"grid": {"arithmetic": ["fixed"], "controller": ["sd_steer"]}},
     "controller = 'sd_steer' with arithmetic = 'fixed'", "float64 only"),
    ("fixed_predictive",
     {"grid": {"arithmetic": ["float64", "fixed"], "controller": ["sd", "predictive"]}},
     "controller = 'predictive' with arithmetic = 'fixed'", "double precision only"),
    ("exact_fixed",
     {"grid": {"arithmetic": ["float64", "fixed"], "estimator": ["rk4", "exact"]}},
     "arithmetic = 'fixed' with estimator = 'exact'", "runs in float64 only"),
    ("v_min_mixed_laws",
     {"base": {"controller": "sd_steer", "input_limit": LIMITS},
      "grid": {"controller": ["sd_steer", "cthold"], "v_min": [0.5]}},
     "controller = 'cthold' with v_min = 0.5",
     "v_min is kept by kind = 'predictive' or 'sd_steer'"),
]


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _write_toml(path: Path, data: dict[str, Any]) -> Path:
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for table, values in data.items():
        if isinstance(values, dict):
            lines.append(f"[{table}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def _sweep(data: dict[str, Any], samples: int = 2) -> dict[str, Any]:
    return {**SHORT, "chunk_size": samples, "random": {"samples": samples}, **data}


@pytest.mark.parametrize(("name", "data", "named", "reason"), INVALID,
                         ids=[case[0] for case in INVALID])
def test_invalid_combination_is_refused_by_parse_sweep(name, data, named, reason):
    with pytest.raises(ConfigError) as err:
        parse_sweep(_sweep(data), f"{name}.toml")
    text = str(err.value)
    assert f"grid: {named}: " in text, text
    assert reason in text.split(f"grid: {named}: ", 1)[1], text


GRID_ONLY = [case for case in INVALID if "engine" not in case[1]]


@pytest.mark.parametrize("data", [case[1] for case in GRID_ONLY], ids=[c[0] for c in GRID_ONLY])
def test_each_value_alone_is_valid(data):
    """The refused grids are refused for a combination: every grid value alone (the base
    case's for the other axes) gives a valid sweep."""
    for axis, values in data["grid"].items():
        for v in values:
            assert parse_sweep(_sweep({**data, "grid": {axis: [v]}})).n_points == 1


@pytest.mark.parametrize(("name", "data", "named", "reason"), INVALID,
                         ids=[case[0] for case in INVALID])
def test_invalid_combination_is_refused_by_the_cli(tmp_path, name, data, named, reason):
    sweep = _write_toml(tmp_path / f"{name}.toml", _sweep(data))
    store = tmp_path / "store"
    result = runner.invoke(app, ["sweep", str(sweep), "--out", str(store)])
    assert result.exit_code == 2, result.output
    assert f"grid: {named}: " in result.output, result.output
    assert "Traceback" not in result.output and isinstance(result.exception, SystemExit)
    assert not store.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [sweep.name]  # nothing else written


def test_only_the_axes_that_make_it_invalid_are_named():
    """An axis whose every value fails alike (the estimator here) is not named; the base
    case's law, which no case runs, is not blamed."""
    data = _sweep({"base": {"controller": "sd_steer"},
                   "grid": {"controller": ["sd_steer", "sd"], "estimator": ["rk4", "rk2"],
                            "arithmetic": ["float64", "fixed"], "k1": [10.0, 14.0]}})
    with pytest.raises(ConfigError) as err:
        parse_sweep(data)
    text = str(err.value)
    assert "grid: controller = 'sd_steer' with arithmetic = 'fixed': " in text, text
    assert "estimator =" not in text and "k1 =" not in text


def test_each_distinct_law_combination_is_checked_once(monkeypatch):
    """The law is built once per distinct combination of the law axes (repeated values
    count once), not per grid point or sample."""
    calls: list[tuple[str, str, str]] = []
    check = execute.check_case

    def counting(base: Any, engine: str, random: Any = None) -> None:
        calls.append((base.controller.law_name, base.arithmetic,
                      getattr(base.controller, "estimator", "rk4")))
        check(base, engine, random)

    monkeypatch.setattr(execute, "check_case", counting)
    spec = parse_sweep(_sweep({"grid": {"controller": ["sd", "cthold", "sd"],
                                        "arithmetic": ["float64", "fixed"],
                                        "k1": [10.0, 12.0, 14.0, 16.0],
                                        "period": [0.01, 0.02, 0.03]}}, samples=1000))
    assert spec.n_points == 72 and spec.n_cases == 72_000
    assert sorted(calls) == sorted({(c, a, "rk4") for c in ("sd", "cthold")
                                    for a in ("float64", "fixed")})


def test_too_many_law_combinations_are_refused(monkeypatch):
    monkeypatch.setattr(spec_mod, "MAX_JOINT_LAW_POINTS", 5)
    data = _sweep({"grid": {"controller": ["sd", "cthold", "sd_ts"],
                            "arithmetic": ["float64", "fixed"]}})
    with pytest.raises(ConfigError, match=r"law axes \['controller', 'arithmetic'\] combine "
                                          r"into 6 distinct cases.*at most 5"):
        parse_sweep(data)
    monkeypatch.setattr(spec_mod, "MAX_JOINT_LAW_POINTS", 6)
    assert parse_sweep(data).n_points == 6


@pytest.mark.parametrize("data", [
    # a base law no case runs does not refuse the grid's fixed point
    {"base": {"controller": "sd_steer"},
     "grid": {"controller": ["sd", "cthold"], "arithmetic": ["float64", "fixed"]}},
    # v_min on two laws that keep it, with a base law that does not
    {"base": {"input_limit": LIMITS, "horizon": 3},
     "grid": {"controller": ["sd_steer", "predictive"], "v_min": [0.5, 1.0]}},
    # the reference's combinations with the largest v_min, on a law that keeps it
    {"base": {"input_limit": LIMITS, "horizon": 3},
     "grid": {"controller": ["sd_steer", "predictive"], "v_min": [0.5],
              "reference.amplitude": [[50.0, 0.0], [20.0, 0.0]]}},
    # a law option of one kind on a grid of two: the predictive cases take it, the SD ones
    # have no such option (the store records the value beside every case)
    {"base": {"controller": "predictive", "horizon": 3},
     "grid": {"controller": ["predictive", "sd"], "qp_passes": [10, 40]}},
], ids=["base_law_replaced", "v_min_on_keepers", "v_min_with_reference_axes",
        "qp_passes_on_its_law"])
def test_valid_mixed_grids_are_accepted(data):
    spec = parse_sweep(_sweep(data))
    assert spec.n_points == math.prod(len(v) for v in data["grid"].values())


def test_a_valid_mixed_grid_runs_and_resumes(tmp_path):
    """Three laws in float64 and fixed point (every combination valid) run every case; the
    store resumes with nothing to compute, and a lost chunk comes back bit for bit."""
    data = _sweep({"base": {"controller": "sd_steer", "input_limit": LIMITS},
                   "grid": {"controller": ["sd", "cthold", "sd_ts"],
                            "arithmetic": ["float64", "fixed"], "word_length": [16]}})
    sweep = _write_toml(tmp_path / "mixed.toml", data)
    store = tmp_path / "store"
    result = runner.invoke(app, ["sweep", str(sweep), "--out", str(store)])
    assert result.exit_code == 0, result.output
    assert "12 cases in 6 chunks (6 computed now)" in result.output
    rows = load_results(store)
    assert len(rows) == 12
    pairs = set(zip(rows["controller"], rows["arithmetic"], strict=True))
    assert pairs == {(c, a) for c in ("sd", "cthold", "sd_ts") for a in ("float64", "fixed")}
    fixed = rows["arithmetic"] == "fixed"
    assert not rows.loc[fixed, "arithmetic_name"].eq("float64").any()
    assert rows.loc[~fixed, "arithmetic_name"].eq("float64").all()
    assert rows["rms_error_m"].notna().all() and not rows["diverged"].any()

    resumed = runner.invoke(app, ["sweep", str(sweep), "--out", str(store), "--resume"])
    assert resumed.exit_code == 0 and "(0 computed now)" in resumed.output, resumed.output
    chunk_path(store, 3).unlink()
    again = runner.invoke(app, ["sweep", str(sweep), "--out", str(store), "--resume"])
    assert again.exit_code == 0 and "(1 computed now)" in again.output, again.output
    pd.testing.assert_frame_equal(load_results(store), rows)
