"""Every recorded axis of a sweep reaches its simulation, and every status counter its store.

Each case of a small sweep is built again by hand, from its stored row (the grid axes'
columns, ``initial_error_x/y``, ``k1_value``, ``k2_value``, ``noise_std_value``) and the base
case of the store's ``spec.json``, and run alone through :func:`sdtrack.run.simulate` with the
laws', references' and timing's own constructors (none of the sweep's code): its metrics,
failure flags and counters must be the stored ones bit for bit. The sweep runs each grid
point as one batch with per-loop gain arrays on the engine of its ``engine`` option
(``auto``), the direct run one loop on the same engine; a loop's numbers do not depend on
its batch (every engine computes each loop on its own), so equality is exact. An axis the
sweep records but does not apply gives a case that differs from the hand-built one: every
axis below has a value other than its default (and every counter column a case that counts).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep import load_results, parse_sweep, run_sweep
from sdtrack.experiments.sweep.store import (
    COUNTER_COLUMNS,
    chunk_path,
    read_manifest,
    read_spec,
    write_chunk,
)
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.fixed.formats import autoscale
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.laws.status import COUNTERS
from sdtrack.laws.steering import SteeringSD
from sdtrack.model.references import REFERENCES
from sdtrack.run.simulate import record_ranges, simulate
from sdtrack.run.timing import Timing

NOISE_SEED = 7919
"""The measurement noise of case ``c``: ``default_rng([seed, 7919, c])`` (docs/sweeps.md)."""

COMMON = {"seed": 21, "t_end": 1.2, "steady_state_from": 0.6, "failure_threshold": 0.05,
          "chunk_size": 2}
TIMING_AXES = {"timing.jitter_fraction": [0.1], "timing.latency_fraction": [0.2],
               "timing.sample_loss": [0.05], "timing.actuator_loss": [0.05],
               "timing.overrun_probability": [0.05], "timing.overrun_periods": [1.5],
               "timing.overrun_policy": ["hold"], "timing.drift_ppm": [300.0],
               "timing.seed": [4]}
SWEEPS = {
    # the one-step laws, every axis on the grid (float64, timing faults)
    "sd_grid": {
        "base": {"input_limit": [300.0, 60.0], "timing": {"overrun_periods": 1.2}},
        "grid": {"controller": ["sd", "sd_ts", "cthold"], "estimator": ["rk2"], "delay": [2],
                 "period": [0.025], "k1": [12.0], "k2": [90.0],
                 "noise_std": [[0.01, 0.01, 0.002, 0.001]], "input_limit": [[250.0, 40.0]],
                 "initial_error": [[4.0, -1.5]], "reference.amplitude": [[30.0, 0.0]],
                 "reference.phase": [[0.3, 0.0]], **TIMING_AXES},
        "random": {"samples": 2},
    },
    # bit-true fixed point and the random axes (and the arithmetic, word length, margin)
    "sd_fixed_random": {
        "base": {"arithmetic": "fixed", "margin": 3.0, "timing": {"jitter_fraction": 0.05}},
        "grid": {"arithmetic": ["fixed", "float64"], "controller": ["sd", "cthold"],
                 "word_length": [14], "estimator": ["rk3"], "delay": [0]},
        "random": {"samples": 3, "initial_error": {"distribution": "disk", "radius": 6.0},
                   "k1": {"distribution": "uniform", "low": 10.0, "high": 16.0},
                   "k2": {"distribution": "uniform", "low": 70.0, "high": 120.0},
                   "noise_std": {"distribution": "uniform", "low": 0.0, "high": 0.01}},
    },
    # the steering law's own axes
    "sd_steer": {  # (a slow reference, an error behind it, tight limits: the floor binds)
        "base": {"controller": "sd_steer", "input_limit": [100.0, 20.0]},
        "grid": {"v_min": [0.9], "estimator": ["rk3"], "period": [0.025],
                 "initial_error": [[3.0, -4.0]], "reference.amplitude": [[5.0, 0.0]],
                 "timing.sample_loss": [0.1]},
        "random": {"samples": 2, "k1": {"distribution": "uniform", "low": 10.0, "high": 16.0},
                   "noise_std": {"distribution": "uniform", "low": 0.0, "high": 0.01}},
    },
    # the predictive law, every axis on the grid
    "predictive_grid": {
        "base": {"controller": "predictive"},
        "grid": {"horizon": [3], "qp_passes": [3], "v_min": [0.4], "period": [0.025],
                 "k1": [12.0], "k2": [90.0], "noise_std": [0.005],
                 "input_limit": [[250.0, 45.0]], "initial_error": [[3.0, 1.0]],
                 "reference.amplitude": [[30.0, 0.0]], "timing.jitter_fraction": [0.1],
                 "timing.sample_loss": [0.05], "timing.seed": [2]},
        "random": {"samples": 2},
    },
    # the predictive law and the random axes
    "predictive_random": {
        "base": {"controller": "predictive", "input_limit": [300.0, 50.0], "v_min": 0.5},
        "grid": {"horizon": [2, 3]},
        "random": {"samples": 3, "initial_error": {"distribution": "normal",
                                                   "mean": [0.0, 0.0], "std": 3.0},
                   "k1": {"distribution": "uniform", "low": 10.0, "high": 16.0},
                   "k2": {"distribution": "uniform", "low": 70.0, "high": 120.0},
                   "noise_std": {"distribution": "normal", "mean": 0.0, "std": 0.005}},
    },
}


def _value(row: pd.Series, axis: str) -> Any:
    """A stored grid value (lists are stored as JSON text)."""
    v = row[axis]
    return json.loads(v) if isinstance(v, str) and v.startswith("[") else v


LAW_DEFAULTS = {"estimator": "rk4", "delay": 1, "horizon": 10, "qp_passes": None,
                "k1": 14.0, "k2": 100.0}
"""The law options' defaults, as docs/sweeps.md states them."""


def _flat_base(spec: Any) -> dict[str, Any]:
    """The base case of ``spec`` in the sweep file's short names: the law's options and
    limits as :data:`SWEEPS` writes them (with the documented defaults), the rest (period,
    arithmetic, reference, timing, ...) from the store's spec."""
    raw = SWEEPS[spec.name]["base"]
    base = spec.base.model_dump()
    out = {k: v for k, v in base.items() if k not in ("controller", "limits")}
    out["controller"] = raw.get("controller", "sd")
    for k, default in LAW_DEFAULTS.items():
        out[k] = raw.get(k, default)
    out["v_min"] = raw.get("v_min")
    out["input_limit"] = None if raw.get("input_limit") is None else tuple(raw["input_limit"])
    return out


def _param(row: pd.Series, base: dict[str, Any], name: str) -> Any:
    return _value(row, name) if name in row.index else base[name]


def _table(row: pd.Series, base: dict[str, Any], prefix: str) -> dict[str, Any]:
    """The base case's ``reference`` or ``timing`` table with the row's ``prefix.*`` axes."""
    out = dict(base[prefix] or {})
    out.update({a.split(".", 1)[1]: _value(row, a) for a in row.index
                if a.startswith(prefix + ".")})
    return out


def _timing(cfg: dict[str, Any], period: float, loop_ids: Any) -> Timing | None:
    """The :class:`Timing` of a timing table, by hand (fractions of the period in seconds)."""
    if not cfg:
        return None

    def seconds(name: str, fraction: str) -> float:
        if cfg.get(name) is not None:
            return cfg[name]
        return (cfg.get(fraction) or 0.0) * period

    over = (cfg["overrun_periods"] * period if cfg.get("overrun_periods") is not None
            else cfg.get("overrun_time"))
    over = over if cfg.get("overrun_probability", 0.0) > 0 else None  # (acts on overruns)
    return Timing(jitter=seconds("jitter", "jitter_fraction"),
                  latency=seconds("latency", "latency_fraction"),
                  overrun_probability=cfg.get("overrun_probability", 0.0), overrun_time=over,
                  overrun_policy=cfg.get("overrun_policy", "skip"),
                  sample_loss=cfg.get("sample_loss", 0.0),
                  actuator_loss=cfg.get("actuator_loss", 0.0),
                  drift_ppm=cfg.get("drift_ppm", 0.0), seed=cfg.get("seed", 0),
                  loop_ids=loop_ids)


def _law(name: str, p: dict[str, Any], k1: float, k2: float) -> Any:
    if name in ("sd", "sd_ts"):
        return EstimatorPredictor(k1, k2, p["estimator"], timestamps=name == "sd_ts")
    if name == "cthold":
        return CTHold(k1, k2, p["delay"])
    if name == "sd_steer":
        return SteeringSD(p["input_limit"] or (math.inf, math.inf), p["v_min"], k1, k2,
                          p["estimator"])
    assert name == "predictive", name
    return PredictiveSD(p["horizon"], limits=p["input_limit"], v_min=p["v_min"], k1=k1, k2=k2,
                        qp_passes=p["qp_passes"])


def _direct(store: Path, row: pd.Series) -> Any:
    """Case ``row`` of ``store`` built by hand and run alone through ``simulate``."""
    spec = read_spec(store)
    base = _flat_base(spec)
    p = {k: _param(row, base, k) for k in base if k not in ("reference", "timing")}
    period = float(p["period"])
    n = max(round(spec.t_end / period), 1)
    ref_cfg = _table(row, base, "reference")
    ref = REFERENCES[ref_cfg.pop("type")](**ref_cfg)
    timing_cfg = _table(row, base, "timing")
    case = int(row["case"])
    if "noise_std" in row.index:
        std = np.broadcast_to(np.asarray(_value(row, "noise_std"), dtype=float), (4,))
    elif spec.random.noise_std is not None:
        std = np.full(4, row["noise_std_value"])
    else:
        std = np.asarray(p["noise_std"], dtype=float)
    noise = None
    if np.any(std > 0):
        noise = (np.random.default_rng([spec.seed, NOISE_SEED, case])
                 .standard_normal((1, n + 1, 4)) * std)
    arithmetic = None
    if p["arithmetic"] == "fixed":  # types scaled on the grid point's nominal run
        nominal = _law(p["controller"], p, p["k1"], p["k2"])
        ranges = record_ranges(nominal, ref, ref.initial_state(np.asarray(p["initial_error"])),
                               period, n * period,
                               timing=_timing(timing_cfg, period, None))
        arithmetic = FixedPoint(autoscale(ranges, p["word_length"], p["margin"]))
    law = _law(p["controller"], p, float(row["k1_value"]), float(row["k2_value"]))
    x0 = ref.initial_state(np.array([[row["initial_error_x"], row["initial_error_y"]]]))
    return simulate(law, ref, x0, period, n * period, arithmetic=arithmetic,
                    measurement_noise=noise, input_limits=p["input_limit"],
                    timing=_timing(timing_cfg, period, np.array([[spec.seed, case]])),
                    keep="metrics", steady_state_from=spec.steady_state_from,
                    engine=spec.engine)


def _assert_case(store: Path, row: pd.Series) -> None:
    spec = read_spec(store)
    base = _flat_base(spec)
    # the recorded values are the case's: its sample's draws, else its grid point's
    drawn = spec.draws(int(row["point"]), int(row["sample"]), int(row["sample"]) + 1)
    err0 = drawn.get("initial_error", [_param(row, base, "initial_error")])[0]
    assert (row["initial_error_x"], row["initial_error_y"]) == tuple(err0)
    for gain in ("k1", "k2"):
        assert row[f"{gain}_value"] == drawn.get(gain, [_param(row, base, gain)])[0]
    stds = np.broadcast_to(np.asarray(drawn["noise_std"][0] if "noise_std" in drawn
                                      else _param(row, base, "noise_std"), dtype=float), (4,))
    if np.all(stds == stds[0]):  # one for every state
        assert row["noise_std_value"] == stds[0]
    else:  # one per state, each in its column
        assert np.isnan(row["noise_std_value"])
        assert [row[f"noise_std_value.x{j + 1}"] for j in range(4)] == list(stds)
    res = _direct(store, row)
    for k, v in res.values.items():
        assert row[k] == float(v[0]) or (np.isnan(row[k]) and np.isnan(v[0])), \
            (int(row["case"]), k, row[k], float(v[0]))
    assert bool(row["diverged"]) == bool(res.diverged[0])
    lost = bool(res.diverged[0]) or not res.values["max_error_after_2s_m"][0] <= \
        spec.failure_threshold
    assert bool(row["lost_tracking"]) == lost
    for name, column in COUNTER_COLUMNS.items():
        want = int(res.counters[name][0]) if name in res.counters else 0
        assert int(row[column]) == want, (int(row["case"]), name, row[column], want)
    assert row["arithmetic_name"] == res.arithmetic


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("axes")
    out = {}
    for name, sweep in SWEEPS.items():
        run_sweep(parse_sweep({"name": name, **COMMON, **sweep}), root / name)
        out[name] = root / name
    return out


@pytest.mark.parametrize("name", list(SWEEPS))
def test_every_recorded_axis_reaches_the_simulation(stores, name):
    """Every case of each sweep equals its hand-built run, bit for bit."""
    store = stores[name]
    df = load_results(store)
    spec = read_spec(store)
    assert len(df) == spec.n_cases
    for axis in spec.axes:  # every axis is recorded
        assert axis in df.columns
    for _, row in df.iterrows():
        _assert_case(store, row)


def test_the_sweeps_cover_every_axis_kind():
    """The sweeps above use every grid axis, every timing field but the trace, both
    reference parameters kinds and every random axis, for the SD and the predictive law."""
    from sdtrack.config.sweep import GRID_AXES, RANDOM_AXES
    from sdtrack.config.timing import TimingConfig

    grid = {a for s in SWEEPS.values() for a in s["grid"]}
    assert set(GRID_AXES) - {"plant", "margin"} <= grid  # (the plant's: tests/test_sweep_plants.py)
    timing = {a.split(".", 1)[1] for a in grid if a.startswith("timing.")}
    # jitter/latency/overrun_time are the fractions' twins in seconds (one of each pair)
    assert set(TimingConfig.model_fields) - timing == {"jitter", "latency", "overrun_time",
                                                       "trace"}
    for law in ("sd", "predictive"):
        sweeps = [s for s in SWEEPS.values()
                  if law in s["grid"].get("controller", [s["base"].get("controller", "sd")])]
        assert {a for s in sweeps for a in RANDOM_AXES if a in s["random"]} == set(RANDOM_AXES)
        assert any(a.startswith("reference.") for s in sweeps for a in s["grid"])
        assert any(a.startswith("timing.") or s["base"].get("timing")
                   for s in sweeps for a in s["grid"])


def test_timing_and_noise_reach_the_simulation(stores):
    """The timing faults and the noise of the grid sweeps do change their cases (a check of
    the hand-built runs themselves: the same case without them differs)."""
    store = stores["sd_grid"]
    row = load_results(store).iloc[0]
    quiet = row.drop([a for a in row.index if a.startswith("timing.") or a == "noise_std"])
    base_run = _direct(store, quiet)
    assert base_run.values["max_error_after_2s_m"][0] != row["max_error_after_2s_m"]


def test_predictive_qp_stops_are_stored_and_summed(tmp_path):
    """A predictive sweep with a tiny ``qp_passes`` stores nonzero ``qp_capped``, each case's
    the count of the same case run alone; the summary totals it per grid point, the report
    shows it, and the other counters are there (0: these laws do not count them)."""
    spec = parse_sweep({**COMMON, "chunk_size": 3,
                        "base": {"controller": "predictive", "horizon": 4,
                                 "input_limit": [200.0, 40.0], "v_min": 0.5},
                        "grid": {"qp_passes": [1, 1000]},
                        "random": {"samples": 3, "initial_error": {"distribution": "disk",
                                                                   "radius": 10.0}}})
    store = tmp_path / "qp"
    run_sweep(spec, store)
    df = load_results(store)
    assert [c for c in df.columns if c in COUNTER_COLUMNS.values()] == \
        list(COUNTER_COLUMNS.values())
    capped = df.loc[df["qp_passes"] == 1, "qp_capped"]
    assert (capped > 0).all()
    for _, row in df.iterrows():
        law = PredictiveSD(4, limits=(200.0, 40.0), v_min=0.5, k1=14.0, k2=100.0,
                           qp_passes=int(row["qp_passes"]))
        ref = REFERENCES["sinusoid"]()
        x0 = ref.initial_state(np.array([[row["initial_error_x"], row["initial_error_y"]]]))
        res = simulate(law, ref, x0, 0.03, 1.2, keep="metrics", steady_state_from=0.6)
        assert int(row["qp_capped"]) == int(res.counters["qp_capped"][0])
        assert row["max_error_after_2s_m"] == res.values["max_error_after_2s_m"][0]
    summary = pd.read_csv(store / "summary.csv")
    assert set(COUNTERS) <= set(summary.columns)
    totals = df.groupby("qp_passes")["qp_capped"].sum()
    assert summary.set_index("qp_passes")["qp_capped"].to_dict() == totals.to_dict()
    assert (summary[["averaging_fallback", "quadrature_unconverged", "overflows"]] == 0).all(
        axis=None)
    from sdtrack.experiments.sweep.report import sweep_report

    sweep_report(store, threshold=0.1)
    table = [line for line in (store / "report.md").read_text().splitlines()
             if line.startswith("|")]
    header = [c.strip() for c in table[0].strip("|").split("|")]
    assert header.index("qp_capped") < header.index("overflows")
    assert "averaging_fallback" not in header  # zero everywhere: in summary.csv only
    capped_cells = {r.split("|")[1].strip(): r.split("|")[header.index("qp_capped") + 1].strip()
                    for r in table[2:]}
    assert capped_cells == {str(k): str(v) for k, v in totals.items()}


def test_a_store_without_the_counters_still_loads(tmp_path):
    """A store whose chunks carry ``overflow_count`` only (written before the other
    counters were stored) loads with the missing counters 0, in a new store's columns."""
    spec = parse_sweep({**COMMON, "base": {"arithmetic": "fixed", "word_length": 10},
                        "random": {"samples": 4, "initial_error": {"distribution": "disk",
                                                                   "radius": 30.0}}})
    new, old = tmp_path / "new", tmp_path / "old"
    run_sweep(spec, new)
    run_sweep(spec, old)
    dropped = [c for c in COUNTER_COLUMNS.values() if c != "overflow_count"]
    for c in range(spec.n_chunks):  # rewrite every chunk as an older sdtrack wrote it
        write_chunk(spec, old, c, pd.read_parquet(chunk_path(old, c)).drop(columns=dropped))
        assert not set(dropped) & set(pd.read_parquet(chunk_path(old, c)).columns)
    assert len(read_manifest(old)) == spec.n_chunks
    a, b = load_results(new), load_results(old)
    assert a["overflow_count"].sum() > 0  # the one counter old stores had is kept
    pd.testing.assert_frame_equal(a, b)  # the others were 0 here: the same frame


@pytest.mark.parametrize(
    "sweep, match",
    [
        ({"grid": {"k1": [10.0, 20.0]},
          "random": {"samples": 2, "k1": {"distribution": "uniform", "low": 12.0,
                                          "high": 16.0}}},
         r"\['k1'\] are both grid and random axes"),
        ({"grid": {"initial_error": [[1.0, 1.0]]},
          "random": {"samples": 2, "initial_error": {"distribution": "disk", "radius": 1.0}}},
         r"\['initial_error'\] are both grid and random axes"),
        ({"grid": {"word_length": [10, 12]}}, r"'word_length' is used by arithmetic = 'fixed'"),
        ({"grid": {"delay": [1, 2]}}, r"'delay' is used by controller 'cthold'"),
        ({"base": {"controller": "cthold"}, "grid": {"estimator": ["rk1", "rk2"]}},
         r"'estimator' is used by controller 'sd'"),
        ({"grid": {"horizon": [2, 3]}}, r"'horizon' is used by controller 'predictive'"),
        ({"grid": {"qp_passes": [1]}}, r"'qp_passes' is used by controller 'predictive'"),
    ],
)
def test_an_axis_that_would_not_reach_the_simulation_is_refused(sweep, match):
    with pytest.raises(ConfigError, match=match):
        parse_sweep({**COMMON, **sweep})
