"""The numbers docs/timing.md quotes are the ones the programs compute (as tests/test_docs.py
does for the other pages): the benchmark's table, the latency rows of the reproduce study,
the worked examples and the example sweep's answer."""

import re
from pathlib import Path

import numpy as np
import pytest
from test_docs import _quoted, assert_quoted

from sdtrack.config.scenario import load_scenario, parse_scenario, run_scenario
from sdtrack.errors import ParameterError
from sdtrack.experiments import timing_study
from sdtrack.experiments.sweep import load_results, load_sweep, run_sweep
from sdtrack.experiments.sweep.report import sweep_report
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing

ROOT = Path(__file__).resolve().parents[1]
DOC = "docs/timing.md"
REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
T, N, LOOPS = 0.03, 133, 400


def _medians(law, timing):
    res = simulate(law, REF, np.broadcast_to(X0, (LOOPS, 4)), T, N * T, timing=timing)
    return np.median(res.metrics()["max_error_after_2s_m"]), np.median(res.max_sample_error())


def test_benchmark_table():
    plain, ts = EstimatorPredictor(), EstimatorPredictor(timestamps=True)
    perfect = float(simulate(plain, REF, X0, T, N * T).metrics()["max_error_after_2s_m"])
    assert_quoted(DOC, r"perfect timing (0\.\d+) m\)", perfect)
    rows = (("jitter uniform \\+-3 ms \\(\\+-10 % of T\\)", 0.1), ("\\+-6 ms \\(\\+-20 %\\)", 0.2),
            ("\\+-10 ms \\(\\+-33 %\\)", 1 / 3))
    for label, f in rows:
        for col, law in ((0, plain), (1, ts)):
            grid, at = _medians(law, Timing(jitter=f * T))
            cell = r"\| ([\d.]+) m \(([\d.]+)x\) "
            m = re.search(rf"\| {label} {cell}{cell}\|", " ".join((ROOT / DOC).read_text().split()))
            assert m, label
            assert float(m.group(1 + 2 * col)) == pytest.approx(grid, abs=5e-5)
            assert float(m.group(2 + 2 * col)) == pytest.approx(grid / perfect, abs=5e-3)
            assert at == pytest.approx(grid, rel=0.01)  # "within 1 %"
    lost = Timing(sample_loss=0.2)
    assert_quoted(DOC, r"samples lost \| ([\d.]+) m \(stale", _medians(plain, lost)[0])
    assert_quoted(DOC, r"\(stale sample read as new\) \| ([\d.]+) m", _medians(ts, lost)[0])


def test_benchmark_seed_ranges():
    ts = EstimatorPredictor(timestamps=True)
    perfect = 0.0670429
    for f, pattern in ((0.2, r"holds ([\d.]+)x to ([\d.]+)x over five seeds"),
                       (0.1, r"At \+-10 % it lies at ([\d.]+)x to ([\d.]+)x")):
        ratios = [_medians(ts, Timing(jitter=f * T, seed=s))[0] / perfect for s in range(5)]
        m = re.search(pattern, " ".join((ROOT / DOC).read_text().split()))
        assert float(m.group(1)) == pytest.approx(min(ratios), abs=5e-3)
        assert float(m.group(2)) == pytest.approx(max(ratios), abs=5e-3)


def test_latency_table_and_worked_example():
    rows = timing_study.study()
    text = " ".join((ROOT / DOC).read_text().split())
    names = {"sd": "SD as written", "sd_ts": "SD with timestamps", "cthold": "CT+Hold"}
    for period in timing_study.PERIODS:
        for law, name in names.items():
            m = re.search(rf"\| {re.escape(name)}, {1e3 * period:g} ms ((\| [\d.]+ )+)\|", text)
            assert m, (law, period)
            quoted = [float(v) for v in m.group(1).split("|")[1:]]
            got = [r["median_max_error_after_2s_m"] for r in rows
                   if r["study"] == "latency" and r["law"] == law and r["period_s"] == period]
            for q, g in zip(quoted, got, strict=True):
                assert q == pytest.approx(g, rel=5e-3)
    sc = load_scenario(ROOT / "examples/paper_latency.toml")
    ts = float(run_scenario(sc, ROOT / "examples").metrics()["max_error_after_2s_m"])
    data = sc.model_dump()
    data["controller"]["timestamps"] = False
    plain = float(run_scenario(parse_scenario(data), ROOT / "examples").metrics()[
        "max_error_after_2s_m"])
    assert_quoted(DOC, r"the error rises from 0.067 m to ([\d.]+) m", plain)
    assert_quoted(DOC, r"to the target at `t_\{k\+1\} \+ 12 ms`: ([\d.]+) m", ts)
    cthold = next(r for r in rows if r["study"] == "latency" and r["law"] == "cthold"
              and r["period_s"] == 0.03 and r["fraction"] == 0.4)
    assert_quoted(DOC, r"CT\+Hold without delay at the same latency: ([\d.]+) m",
                  cthold["median_max_error_after_2s_m"])
    jit = load_scenario(ROOT / "examples/paper_jitter.toml")
    assert_quoted(DOC, r"10 % of samples lost, timestamps\): ([\d.]+) m",
                  float(run_scenario(jit, ROOT / "examples").metrics()["max_error_after_2s_m"]))


def test_drift_up_to_the_quoted_limit_with_the_quoted_jitter_bound():
    """docs/timing.md: any drift up to 1e5 ppm is taken; with a fast clock the jitter must
    stay below half the sample spacing T / (1 + drift) / 2."""
    assert float(_quoted(DOC, r"drift up to \+-(\d+) ppm")) == 1e5
    Timing(drift_ppm=1e5).check(T, N, 1)
    Timing(drift_ppm=-1e5, jitter=0.0149).check(T, N, 1)
    with pytest.raises(ParameterError, match="half the sample spacing"):
        Timing(drift_ppm=1e5, jitter=0.0137).check(T, N, 1)


def test_example_sweep_answer(tmp_path):
    spec = load_sweep(ROOT / "examples/sweep_timing.toml")
    run_sweep(spec, tmp_path / "store")
    sweep_report(tmp_path / "store", threshold=0.1, quantile=0.99)
    df = load_results(tmp_path / "store")
    text = " ".join((ROOT / DOC).read_text().split())
    assert_quoted(DOC, r"`examples/sweep_timing.toml` \((\d+) loops", len(df))
    meets = {}
    for period in spec.grid["period"]:
        m = re.search(rf"\| {1e3 * period:g} ms \| ([\d.]+) m \| ([\d.]+) m \|", text)
        assert m, period
        for col, law in ((1, "sd"), (2, "sd_ts")):
            e = df[(df.period == period) & (df.controller == law)]["max_error_after_2s_m"]
            p99 = float(np.quantile(e, 0.99, method="higher"))  # as sweep-report
            assert float(m.group(col)) == pytest.approx(p99, rel=1e-3)
            meets.setdefault(law, []).append((period, p99 <= 0.1))
    best = {law: max(p for p, ok in v if ok) for law, v in meets.items()}
    assert all(ok for law, v in meets.items() for p, ok in v if p <= best[law])
    assert_quoted(DOC, r"as written needs T <= (\d+) ms", 1e3 * best["sd"])
    assert_quoted(DOC, r"with the board's timestamps T <= (\d+) ms", 1e3 * best["sd_ts"])
