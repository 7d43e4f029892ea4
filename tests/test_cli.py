"""The command line end to end (through typer's runner and as a subprocess)."""

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from independent import simulate_sd
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.experiments.paper import draw_figure as _draw_figure

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
runner = CliRunner()

REQUIRED = ("controller,period_s,arithmetic,rms_error_m,max_error_after_2s_m,final_error_m,"
            "max_abs_u1,max_abs_u2,min_speed,trajectory_file").split(",")


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    result = runner.invoke(app, ["reproduce", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, result.output


def test_reproduce_writes_everything(reproduced):
    out, _ = reproduced
    for name in ("figure2", "figure3", "figure4", "figure5", "figure6"):
        for ext in ("png", "pdf"):
            assert (out / f"{name}.{ext}").stat().st_size > 1000
    rows = _rows(out / "metrics.csv")
    assert set(REQUIRED) <= set(rows[0])
    assert {(r["controller"], r["period_s"], r["arithmetic"]) for r in rows} == {
        ("ct", "", "float64"), ("sd", "0.03", "float64"), ("sd", "0.005", "float64"),
        ("cthold", "0.03", "float64"), ("cthold", "0.005", "float64"),
        ("sd", "0.03", "fixed16"), ("cthold", "0.03", "fixed16")}
    fixed = [r for r in rows if r["arithmetic"] == "fixed16"]
    assert all(r["overflow_count"].isdigit() for r in fixed)
    md = (out / "metrics.md").read_text()
    assert md.count("\n| ") == len(rows) + 1


def test_reproduce_metrics_show_the_paper_result(reproduced):
    out, output = reproduced
    by = {(r["controller"], r["period_s"], r["arithmetic"]): r
          for r in _rows(out / "metrics.csv")}
    assert float(by[("sd", "0.03", "float64")]["max_error_after_2s_m"]) <= 0.07
    assert float(by[("cthold", "0.03", "float64")]["max_error_after_2s_m"]) > 1.0
    sd16 = float(by[("sd", "0.03", "fixed16")]["max_error_after_2s_m"])
    assert sd16 <= 0.1
    assert sd16 < float(by[("cthold", "0.03", "fixed16")]["max_error_after_2s_m"])
    assert "does not track" in output


def test_run_csv_conventions(reproduced):
    """Row k: t_k, x(t_k), U_k (empty in the last row), z_d(t_k); the SD run re-simulated
    by the independent implementation from its CSV's first row gives the same inputs."""
    out, _ = reproduced
    by = {(r["controller"], r["period_s"]): r for r in _rows(out / "metrics.csv")
          if r["arithmetic"] == "float64"}
    rows = _rows(out / by[("sd", "0.03")]["trajectory_file"])
    assert list(rows[0]) == ["t", "x1", "x2", "x3", "x4", "u1", "u2", "xd1", "xd2"]
    assert len(rows) == 134
    assert rows[-1]["u1"] == "" and rows[-2]["u1"] != ""
    t = np.array([float(r["t"]) for r in rows])
    np.testing.assert_allclose(np.diff(t), 0.03, rtol=1e-9)
    from sdtrack.model.references import Sinusoid

    x0 = [float(rows[0][c]) for c in ("x1", "x2", "x3", "x4")]
    _, us = simulate_sd(Sinusoid.paper(), x0, 0.03, 10)
    got = np.array([[float(r["u1"]), float(r["u2"])] for r in rows[:10]])
    np.testing.assert_allclose(got, us, rtol=1e-8)
    ct = _rows(out / by[("ct", "")]["trajectory_file"])
    np.testing.assert_allclose(float(ct[1]["t"]) - float(ct[0]["t"]), 0.005)


@pytest.mark.parametrize(
    "example", sorted(p.name for p in EXAMPLES.glob("*.toml") if not p.name.startswith("sweep_"))
)
def test_simulate_examples(tmp_path, example):
    result = runner.invoke(app, ["simulate", str(EXAMPLES / example), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    csvs = list(tmp_path.glob("*.metrics.csv"))
    assert len(csvs) == 1
    row = _rows(csvs[0])[0]
    assert float(row["max_error_after_2s_m"]) < 0.5
    assert (tmp_path / row["trajectory_file"]).exists()


def test_convergence_command(tmp_path):
    result = runner.invoke(app, ["convergence", "--out", str(tmp_path),
                                 "--periods-ms", "2,4,8,16,32"])
    assert result.exit_code == 0, result.output
    rows = _rows(tmp_path / "convergence.csv")
    assert {"controller", "period_s", "max_error_after_2s_m"} <= set(rows[0])
    assert len(rows) == 10
    slope = float(result.output.split("slope:")[1].split()[0])
    assert 1.8 <= slope <= 2.2
    assert (tmp_path / "convergence.png").exists()


def test_wordlength_command(tmp_path):
    result = runner.invoke(app, ["wordlength", "--out", str(tmp_path), "--words", "10,16,24"])
    assert result.exit_code == 0, result.output
    rows = _rows(tmp_path / "wordlength.csv")
    assert {"controller", "word_length", "max_error_after_2s_m"} <= set(rows[0])
    sd = {int(r["word_length"]): float(r["max_error_after_2s_m"]) for r in rows
          if r["controller"] == "sd"}
    assert sd[24] < sd[10] and sd[16] <= 0.1
    assert (tmp_path / "wordlength.png").exists()


def test_autoscale_command_writes_a_usable_table(tmp_path):
    table = tmp_path / "types.toml"
    result = runner.invoke(app, ["autoscale", str(EXAMPLES / "paper.toml"), "--word", "20",
                                 "--out", str(table)])
    assert result.exit_code == 0, result.output
    scenario = tmp_path / "s.toml"
    text = (EXAMPLES / "paper.toml").read_text()
    scenario.write_text(text.replace('name = "paper_sd_T30ms"',
                                     'name = "s"\narithmetic = "fixed"\ntype_table = "types.toml"'))
    result = runner.invoke(app, ["simulate", str(scenario), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    row = _rows(tmp_path / "s.metrics.csv")[0]
    assert row["arithmetic"] == "fixed20" and float(row["max_error_after_2s_m"]) < 0.07


@pytest.mark.parametrize(
    "args, match",
    [
        (["convergence", "--periods-ms", "2,x"], "--periods-ms must be"),
        (["convergence", "--periods-ms", "2,-4"],
         "--periods-ms must be at least two finite periods > 0 (ms), got '2,-4'"),
        (["convergence", "--estimator", "rk9"], "estimator must be one of"),
        (["simulate", "missing.toml"], "cannot read scenario file"),
        (["wordlength", "--words", "8-x"], "--words must be"),
        (["wordlength", "--words", "1,16"], "word lengths must be integers in [2, 32]"),
    ],
)
def test_cli_errors_are_clear(tmp_path, args, match):
    result = runner.invoke(app, [*args, "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert match in result.output
    assert "Traceback" not in result.output


def test_cli_bad_scenario(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('period = 0\nt_end = 1\n[controller]\nkind = "lqr"\n')
    result = runner.invoke(app, ["simulate", str(bad), "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "period: Input should be greater than 0" in result.output
    assert "controller.kind" in result.output


@pytest.mark.parametrize(
    "cmd",
    [[], ["reproduce"], ["simulate"], ["convergence"], ["wordlength"], ["autoscale"],
     ["sweep"], ["sweep-report"]],
)
def test_help_everywhere(cmd):
    result = subprocess.run([sys.executable, "-m", "sdtrack.cli.main", *cmd, "--help"],
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0 and "Usage" in result.stdout


@pytest.mark.parametrize("example", ["paper_jitter.toml", "predictive.toml", "car.toml",
                                     "curvature_unicycle_fixed16.toml"])
def test_runs_never_import_numba(tmp_path, example):
    """numba is no dependency: a timed run (the scheduler's C twin), the predictive law (its
    C loop), the car's general law and an autoscaled fixed-point run (its ranges recorded by
    the numpy reference engine, which calls libm through engine/c/libm.c) run with numba
    made impossible to import."""
    from sdtrack.engine.c_build import available

    if not available():
        pytest.skip("no C compiler: the predictive law needs one")
    fake = tmp_path / "fake" / "numba"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("numba was imported")\n')
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(fake.parent), *filter(None, [os.environ.get("PYTHONPATH")])])}
    env.pop("SDTRACK_ENGINE", None)
    res = subprocess.run([sys.executable, "-m", "sdtrack.cli.main", "simulate",
                          str(EXAMPLES / example), "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, check=False, env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "numba was imported" not in res.stdout + res.stderr


def test_sweep_commands(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text('t_end = 2.4\nsteady_state_from = 1.2\nchunk_size = 5\n'
                     '[grid]\nperiod = [0.01, 0.03]\n[random]\nsamples = 10\n'
                     'initial_error = { distribution = "disk", radius = 5.0 }\n')
    store = tmp_path / "store"
    result = runner.invoke(app, ["sweep", str(sweep), "--out", str(store)])
    assert result.exit_code == 0, result.output
    assert "20 cases in 4 chunks" in result.output
    again = runner.invoke(app, ["sweep", str(sweep), "--out", str(store)])
    assert again.exit_code == 2 and "--resume" in again.output
    resumed = runner.invoke(app, ["sweep", str(sweep), "--out", str(store), "--resume"])
    assert resumed.exit_code == 0 and "(0 computed now)" in resumed.output
    report = runner.invoke(app, ["sweep-report", str(store), "--threshold", "0.1"])
    assert report.exit_code == 0, report.output
    assert "grid points keep the steady-state error" in report.output
    assert (store / "report.md").exists() and (store / "error_distribution.png").exists()
    bad = runner.invoke(app, ["sweep", str(sweep), "--out", str(tmp_path / "x"),
                              "--workers", "2", "--scheduler", "tcp://h:1"])
    assert bad.exit_code == 2 and "not both" in bad.output
    bad = runner.invoke(app, ["sweep-report", str(tmp_path)])
    assert bad.exit_code == 2 and "not an sdtrack sweep store" in bad.output


def test_reproduce_shows_the_predictive_law(reproduced):
    """Issue 12's table and figure: the predictive law within 2 cm under |u| <= (400, 60),
    V >= 0.5, where the saturated SD law misses by more than 0.3 m."""
    out, _ = reproduced
    assert (out / "figure_predictive.png").stat().st_size > 1000
    md = (out / "predictive.md").read_text()
    lines = [line for line in md.splitlines() if line.startswith("| ")]
    cells = [[c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)[1:-1]]
             for line in lines]
    head = cells[0]
    col = head.index("|u| <= (400, 60), V >= 0.5")
    rows = {c[0]: c for c in cells[1:]}
    assert float(rows["predictive H=10"][col]) <= 0.02
    assert float(rows["sd (29)-(32), saturated"][col]) > 0.3
    bound = float(rows["predictive H=10"][head.index("|u| <= (400, 60), V >= 0.5 bound")])
    assert 0.005 < bound < 0.02  # the shipped bound, on a machine that never computed one


_MAIN_PID = os.getpid()


def _figure_killed_in_a_worker(name, runs, out):
    """Figure 4 kills the worker process drawing it (module level: jobs are pickled)."""
    import signal

    if name == "figure4" and os.getpid() != _MAIN_PID:
        (out / "killed-a-worker").touch()  # the evidence that a worker did die
        os.kill(os.getpid(), signal.SIGKILL)
    return _draw_figure(name, runs, out)


@pytest.mark.skipif(not sys.platform.startswith("linux") or (os.cpu_count() or 1) < 2,
                    reason="reproduce uses worker processes on Linux with two cores or more")
def test_reproduce_survives_a_killed_worker(tmp_path, monkeypatch):
    """A figure worker killed mid-draw (the OOM killer, say) breaks the pool: every job it
    had is drawn again in the main process, and every figure is written."""
    from sdtrack.experiments import paper

    monkeypatch.setattr(paper, "draw_figure", _figure_killed_in_a_worker)
    paper.reproduce(tmp_path)
    assert (tmp_path / "killed-a-worker").exists()
    names = {p.stem for p in tmp_path.glob("figure*.png")}
    assert names == {*paper.PAPER_FIGURES, "figure_predictive"}
    assert all((tmp_path / f"{n}.pdf").stat().st_size > 0 for n in names)
