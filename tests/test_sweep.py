"""Sweeps: validation, determinism across chunking and schedulers, resume after a crash."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep import load_results, load_sweep, parse_sweep, run_sweep
from sdtrack.experiments.sweep.execute import chunk_path
from sdtrack.experiments.sweep.report import sweep_report

SMALL = {
    "name": "small",
    "seed": 3,
    "t_end": 2.4,
    "steady_state_from": 1.2,
    "chunk_size": 40,
    "grid": {"period": [0.01, 0.03], "word_length": [12, 16]},
    "base": {"arithmetic": "fixed", "margin": 4.0},
    "random": {"samples": 100, "initial_error": {"distribution": "disk", "radius": 10.0},
               "k1": {"distribution": "uniform", "low": 12.0, "high": 16.0}},
}
SWEEP_TOML = '''
name = "crash"
seed = 5
t_end = 2.4
steady_state_from = 1.2
chunk_size = 500

[grid]
period = [0.005, 0.01, 0.02, 0.03]

[random]
samples = 5000
initial_error = { distribution = "disk", radius = 10.0 }
'''


def _frame(store):
    return load_results(store)


def test_sweep_runs_and_reports(tmp_path):
    spec = parse_sweep(SMALL)
    info = run_sweep(spec, tmp_path / "s")
    assert info == {"n_cases": 400, "n_chunks": 12, "computed": 12}
    df = _frame(tmp_path / "s")
    assert len(df) == 400 and df["case"].tolist() == list(range(400))
    radius = np.hypot(df["initial_error_x"], df["initial_error_y"])
    assert radius.max() <= 10.0 and (df["k1_value"].between(12, 16)).all()
    rep = sweep_report(tmp_path / "s", threshold=0.1, quantile=0.99)
    manual = df.groupby(["period", "word_length"])["max_error_after_2s_m"].quantile(
        0.99, interpolation="higher")
    expected = {k for k, v in manual.items() if v <= 0.1}
    assert {(r.period, r.word_length) for r in rep["meets"].itertuples()} == expected
    assert (tmp_path / "s" / "heatmap_period_word_length.png").exists()
    assert (tmp_path / "s" / "report.md").read_text().count("\n|") >= 5
    import csv

    rows = list(csv.DictReader(open(tmp_path / "s" / "summary.csv", encoding="utf-8")))
    assert sum(int(r["cases"]) for r in rows) == 400  # counts written as integers
    assert all(r["overflows"].isdigit() for r in rows)


def test_cases_do_not_depend_on_chunking(tmp_path):
    a = run_sweep(parse_sweep({**SMALL, "chunk_size": 7}), tmp_path / "a")
    b = run_sweep(parse_sweep({**SMALL, "chunk_size": 100}), tmp_path / "b")
    assert a["n_chunks"] != b["n_chunks"]
    pd.testing.assert_frame_equal(_frame(tmp_path / "a"), _frame(tmp_path / "b"))


def test_noise_and_saturation_axes(tmp_path):
    spec = parse_sweep({"t_end": 2.4, "steady_state_from": 1.2, "chunk_size": 10,
                        "grid": {"noise_std": [0.0, 0.05]},
                        "base": {"input_limit": [300.0, 50.0]},
                        "random": {"samples": 10}})
    run_sweep(spec, tmp_path / "n")
    df = _frame(tmp_path / "n")
    quiet, noisy = (g["max_error_after_2s_m"] for _, g in df.groupby("noise_std"))
    assert quiet.nunique() == 1  # same initial error, no noise: identical loops
    assert noisy.nunique() == 10 and noisy.mean() > quiet.mean()
    assert (df["max_abs_u1"] <= 300.0).all()


def test_local_dask_cluster_equals_in_process(tmp_path):
    spec = parse_sweep({**SMALL, "grid": {"period": [0.01, 0.03]}})
    run_sweep(spec, tmp_path / "local")
    run_sweep(spec, tmp_path / "dask", workers=2)
    pd.testing.assert_frame_equal(_frame(tmp_path / "local"), _frame(tmp_path / "dask"))


def test_store_protection(tmp_path):
    spec = parse_sweep({**SMALL, "grid": {"period": [0.03]}, "random": {"samples": 20}})
    run_sweep(spec, tmp_path / "s")
    with pytest.raises(ConfigError, match="already holds a sweep; continue it with --resume"):
        run_sweep(spec, tmp_path / "s")
    other = parse_sweep({**SMALL, "seed": 99, "grid": {"period": [0.03]},
                         "random": {"samples": 20}})
    with pytest.raises(ConfigError, match="made from a different sweep"):
        run_sweep(other, tmp_path / "s", resume=True)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("x")
    with pytest.raises(ConfigError, match="not an sdtrack sweep store"):
        run_sweep(spec, tmp_path / "junk")


def test_resume_recomputes_only_missing_chunks(tmp_path):
    spec = parse_sweep({**SMALL, "grid": {"period": [0.03]}})
    full = tmp_path / "full"
    run_sweep(spec, full)
    part = tmp_path / "part"
    run_sweep(spec, part)
    chunk_path(part, 1).unlink()
    stamp = chunk_path(part, 0).stat().st_mtime_ns
    (part / "chunks" / ".part-000001.parquet.123.tmp").write_bytes(b"half a chunk")
    with pytest.raises(ConfigError, match="1 of 3 chunks are missing"):
        load_results(part)
    info = run_sweep(spec, part, resume=True)
    assert info["computed"] == 1
    assert chunk_path(part, 0).stat().st_mtime_ns == stamp
    assert not list((part / "chunks").glob(".*.tmp"))
    pd.testing.assert_frame_equal(_frame(full), _frame(part))


def test_resume_after_killed_process(tmp_path):
    """SIGKILL the CLI mid-sweep, resume: the store equals an uninterrupted run's."""
    sweep = tmp_path / "crash.toml"
    sweep.write_text(SWEEP_TOML)
    store = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "sdtrack.cli.main", "sweep", str(sweep),
                             "--out", str(store)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list((store / "chunks").glob("part-*.parquet")):
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list((store / "chunks").glob("part-*.parquet")))
    assert 1 <= done < 40, done
    result = subprocess.run([sys.executable, "-m", "sdtrack.cli.main", "sweep", str(sweep), "--out",
                             str(store), "--resume"], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr
    reference = tmp_path / "reference"
    run_sweep(load_sweep(sweep), reference)
    pd.testing.assert_frame_equal(_frame(store), _frame(reference))


@pytest.mark.parametrize(
    "patch, match",
    [
        ({"grid": {"perod": [0.01]}}, r"unknown grid axis 'perod'"),
        ({"grid": {"period": []}}, "non-empty list"),
        ({"grid": {"period": [0.01, -0.02]}}, r"grid point \{'period': -0.02\}.*greater than 0"),
        ({"grid": {"word_length": [40]}}, r"word_length.*less than or equal to 32"),
        ({"random": {"k1": {"distribution": "disk", "radius": 1}}}, "disk' is for"),
        ({"random": {"k1": {"distribution": "uniform", "low": 3}}}, r"needs \['high'\]"),
        ({"random": {"samples": 0}}, r"random\.samples"),
        ({"base": {"controller": "pid"}}, r"base\.controller"),
        ({"steady_state_from": 5.0}, "must lie before"),
        ({"chunk_size": 0}, "chunk_size"),
        ({"colour": "red"}, "colour: Extra inputs"),
    ],
)
def test_invalid_sweeps(patch, match):
    with pytest.raises(ConfigError, match=match):
        parse_sweep({**SMALL, **patch}, "s.toml")


def test_malformed_sweep_file(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[grid\nperiod = 1")
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_sweep(p)


def test_example_sweeps_are_valid():
    for p in sorted(Path(__file__).resolve().parents[1].glob("examples/sweep_*.toml")):
        assert load_sweep(p).n_cases > 0


def test_reference_and_controller_axes(tmp_path):
    spec = parse_sweep({"t_end": 2.4, "steady_state_from": 1.2, "chunk_size": 4,
                        "grid": {"reference.amplitude": [[10.0, 0.0], [50.0, 0.0]],
                                 "controller": ["sd", "cthold"]},
                        "base": {"period": 0.03},
                        "random": {"samples": 4}})
    run_sweep(spec, tmp_path / "r")
    df = _frame(tmp_path / "r")
    assert set(df["reference.amplitude"]) == {"[10.0, 0.0]", "[50.0, 0.0]"}
    err = df.groupby(["controller", "reference.amplitude"])["max_error_after_2s_m"].max()
    assert err[("sd", "[50.0, 0.0]")] < 0.1 < err[("cthold", "[50.0, 0.0]")]
    assert err[("sd", "[10.0, 0.0]")] < err[("sd", "[50.0, 0.0]")]


def test_sweep_engine_option(tmp_path):
    """``engine`` picks the engine of every chunk: the numpy reference and C give the same
    bits; c-vector (libmvec) stays within 1e-10 m of them on these contractive loops;
    another name (the removed numba too) is refused by the file's validation, naming the
    field."""
    base = {**SMALL, "grid": {"period": [0.01, 0.03]}, "base": {}}
    frames = {}
    for engine in ("numpy", "c", "c-vector"):
        run_sweep(parse_sweep({**base, "engine": engine}), tmp_path / engine)
        frames[engine] = _frame(tmp_path / engine)
    err = "max_error_after_2s_m"
    np.testing.assert_array_equal(frames["numpy"][err], frames["c"][err])
    np.testing.assert_allclose(frames["c-vector"][err], frames["c"][err], rtol=0, atol=1e-10)
    from sdtrack.errors import ConfigError

    for bad in ("gpu", "numba"):
        with pytest.raises(ConfigError, match=r"engine: Input should be 'auto', 'numpy', 'c' or "
                                              rf"'c-vector' \(got '{bad}'\)"):
            parse_sweep({**base, "engine": bad})
