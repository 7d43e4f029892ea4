"""Every command that fails leaves ``--out`` as it was (issue 10): refused inputs, and
failures late in the work (a full disk while writing a figure, a run that fails halfway).

A sweep that fails *while running* keeps its finished chunks on purpose (``--resume``); a
sweep refused before it starts leaves ``--out`` as it was.
"""

import errno
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.experiments.sweep import parse_sweep, run_sweep

runner = CliRunner()
SHORT = "period = 0.03\nt_end = 0.6\nsteady_state_from = 0.3\n"


def _snapshot(root: Path) -> dict[str, bytes] | None:
    if not root.exists():
        return None
    return {str(p.relative_to(root)): (b"<dir>" if p.is_dir() else p.read_bytes())
            for p in sorted(root.rglob("*"))}


def _full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.fixture(params=["absent", "existing"])
def out(request, tmp_path):
    """``--out`` absent (nested two levels deep), or a folder holding earlier results."""
    if request.param == "absent":
        return tmp_path / "new" / "out"
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    (out / "old.csv").write_text("earlier results\n")
    (out / "runs" / "keep.csv").write_text("1,2\n")
    return out


@pytest.fixture
def files(tmp_path):
    good = tmp_path / "s.toml"
    good.write_text(SHORT)
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT + "colour = 'red'\n")
    late = tmp_path / "late.toml"  # steady state from t_end: once found only after simulating
    late.write_text(SHORT.replace("0.3", "0.6"))
    sweep = tmp_path / "w.toml"
    sweep.write_text('t_end = 0.6\nsteady_state_from = 0.3\n[random]\nsamples = 2\n'
                     'k1 = { distribution = "normal", mean = 14.0, std = 1.0 }\n')
    return {"good": good, "bad": bad, "late": late, "sweep": sweep}


def _fails_cleanly(args: list[str], out: Path) -> None:
    before = _snapshot(out)
    parents = _snapshot(out.parent.parent)
    res = runner.invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert any(line.startswith("error: ") for line in res.output.splitlines()), res.output
    assert _snapshot(out) == before
    if before is None:
        assert _snapshot(out.parent.parent) == parents  # no parent folder was left either


@pytest.mark.parametrize("case", ["bad", "late", "missing"])
def test_simulate_refused(out, files, case):
    path = files[case] if case in files else files["good"].with_name("nope.toml")
    _fails_cleanly(["simulate", str(path)], out)


def test_simulate_full_disk_at_the_figure(out, files, monkeypatch):
    import sdtrack.run.plots

    monkeypatch.setattr(sdtrack.run.plots, "save_figure", _full_disk)
    _fails_cleanly(["simulate", str(files["good"])], out)


def test_reproduce_failing_halfway(out, monkeypatch):
    import sdtrack.experiments.paper as paper

    real, calls = paper.run, []

    def run(spec):
        calls.append(spec)
        if len(calls) == 2:  # the first run's CSV is already written by then
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(spec)

    monkeypatch.setattr(paper, "run", run)
    _fails_cleanly(["reproduce"], out)
    assert len(calls) == 2


def _slow_study(out):
    """A worker's job that writes into the output folder late (as Figure 7 does)."""
    import time

    time.sleep(1.0)
    Path(out).mkdir(parents=True, exist_ok=True)  # as save_figure does
    (Path(out) / "late.txt").write_text("written by a worker\n")
    return ()


def test_reproduce_failing_while_a_worker_writes(out, monkeypatch):
    """A run fails while a worker still draws: the workers' jobs end before the staging
    folder goes, so nothing appears afterwards (a worker's late write would recreate it)."""
    import time

    import sdtrack.experiments.paper as paper

    real, calls = paper.run, []

    def run(spec):
        calls.append(spec)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(spec)

    monkeypatch.setattr(paper, "run", run)
    monkeypatch.setattr(paper, "timing_study_figure", _slow_study)
    root = out.parent.parent
    _fails_cleanly(["reproduce"], out)
    time.sleep(1.5)
    assert not [p for p in root.rglob("*") if p.name == "late.txt" or "staging" in p.name]


@pytest.mark.parametrize("args", [["--periods-ms", "2,x"], ["--estimator", "rk9"],
                                  ["--periods-ms", "1e-9,40"], ["--plant", "nope.py:X"]])
def test_convergence_refused(out, args):
    _fails_cleanly(["convergence", *args], out)


def test_convergence_full_disk_at_the_figure(out, monkeypatch):
    import sdtrack.experiments.convergence as conv

    monkeypatch.setattr(conv, "save_figure", _full_disk)
    _fails_cleanly(["convergence", "--periods-ms", "20,40"], out)


@pytest.mark.parametrize("args", [["--words", "8-x"], ["--words", "1-40"],
                                  ["--period-ms", "-1"], ["--period-ms", "1e-9"]])
def test_wordlength_refused(out, args):
    _fails_cleanly(["wordlength", *args], out)


def test_wordlength_full_disk_at_the_figure(out, monkeypatch):
    import sdtrack.experiments.wordlength as wl

    monkeypatch.setattr(wl, "save_figure", _full_disk)
    _fails_cleanly(["wordlength", "--words", "8,9"], out)


def test_autoscale_refused_keeps_the_table(tmp_path, files):
    table = tmp_path / "types.toml"
    table.write_text("# my table\n")
    for scenario in (files["bad"], tmp_path / "nope.toml"):
        res = runner.invoke(app, ["autoscale", str(scenario), "--out", str(table)])
        assert res.exit_code == 2 and table.read_text() == "# my table\n"
    res = runner.invoke(app, ["autoscale", str(files["good"]), "--out", str(tmp_path)])
    assert res.exit_code == 2 and "is a folder" in res.output


def test_sweep_refused(out, files):
    _fails_cleanly(["sweep", str(files["sweep"])], out)
    _fails_cleanly(["sweep", str(files["sweep"]), "--workers", "0"], out)


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    store = tmp_path_factory.mktemp("store") / "s"
    run_sweep(parse_sweep({"t_end": 0.6, "steady_state_from": 0.3, "chunk_size": 2,
                           "grid": {"period": [0.03, 0.05]}, "random": {"samples": 4}}), store)
    return store


def test_sweep_report_refused_or_failing(out, small_store, tmp_path, monkeypatch):
    store = tmp_path / "copy"
    shutil.copytree(small_store, store)
    import sdtrack.experiments.sweep.report as report

    monkeypatch.setattr(report, "save_figure", _full_disk)
    _fails_cleanly(["sweep-report", str(store)], out)
    monkeypatch.undo()
    (store / "chunks" / "part-000001.parquet").write_bytes(b"garbage")
    _fails_cleanly(["sweep-report", str(store)], out)
    _fails_cleanly(["sweep-report", str(store / "nope")], out)
