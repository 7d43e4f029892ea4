"""What a newcomer meets (issue 23): the steady-state window in every label and table, the
run CSV's instants as written, console tables at 4 significant digits, option errors that
name the option, its unit and the value, `sweep` without `--out` refused, and "Wrote"
messages that name exactly the files written."""

import csv
import io
import json
import re
import shutil
import subprocess
import sys
from decimal import Decimal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rich.console import Console
from typer.testing import CliRunner

from sdtrack.cli import main as cli
from sdtrack.cli.main import app
from sdtrack.experiments.sweep import load_results, parse_sweep, run_sweep
from sdtrack.experiments.sweep.store import (
    MANIFEST,
    SPEC,
    chunk_path,
    expected_entry,
    file_sha256,
)
from sdtrack.run.metrics import WINDOW_COLUMN

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CAR = EXAMPLES / "car.toml"  # steady_state_from = 5.0, T = 50 ms, 10 s
WINDOW = 5.0
runner = CliRunner()

TINY_SWEEP = {  # a window that is not the default 2 s
    "name": "tiny_window", "seed": 3, "t_end": 0.9, "steady_state_from": 0.6,
    "chunk_size": 10, "grid": {"period": [0.03, 0.05]},
    "random": {"samples": 20, "initial_error": {"distribution": "disk", "radius": 2.0}},
}

TINY_SWEEP_TOML = """name = "tiny_window"
seed = 3
t_end = 0.9
steady_state_from = 0.6
chunk_size = 10

[grid]
period = [0.03, 0.05]

[random]
samples = 20
initial_error = { distribution = "disk", radius = 2.0 }
"""


SMALL_BOUND = """name = "small_bound"
plant = "unicycle"
period = 0.03
t_end = 0.6
steady_state_from = 0.3
initial_error = [10.0, 2.0]

[controller]
kind = "predictive"
horizon = 5

[limits]
u1 = 400.0
u2 = 60.0
v_min = 0.5

[reference]
type = "sinusoid"
amplitude = [50.0, 0.0]
frequency = [2.0, 0.0]
velocity = [0.0, 1.0]
"""


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _markdown_rows(path: Path) -> list[dict]:
    """The table of a metrics.md as dicts (header row -> cells)."""
    lines = [ln for ln in path.read_text().splitlines() if ln.startswith("|")]
    cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    head, _, *body = cells
    return [dict(zip(head, r, strict=True)) for r in body]


def _written(output: str) -> tuple[list[str], Path]:
    """The file names and the folder of a "Wrote a, b and c (what) to OUT" message."""
    line = next(ln for ln in output.splitlines() if ln.startswith("Wrote "))
    names, folder = re.fullmatch(r"Wrote (.+) to (\S+)", line).groups()
    names = re.sub(r" \([^)]*\)", "", names)
    return re.split(r", | and ", names), Path(folder)


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def car_run(tmp_path_factory):
    """`sdtrack simulate examples/car.toml`, piped (as a program reads it)."""
    out = tmp_path_factory.mktemp("car")
    res = runner.invoke(app, ["simulate", str(CAR), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res


def test_console_head_names_the_scenario_window(car_run):
    _, res = car_run
    assert f"err t>={WINDOW:g}s [m]" in res.stdout
    assert "t>=2s" not in res.stdout  # the default window's label appears nowhere
    assert res.stderr == ""  # no progress display, no note, when piped


def test_csv_and_markdown_carry_the_window_beside_the_metric(car_run):
    out, _ = car_run
    stem = "car_sd_T50ms"
    for row in (_rows(out / f"{stem}.metrics.csv")[0],
                _markdown_rows(out / f"{stem}.metrics.md")[0]):
        keys = list(row)
        assert keys[keys.index("max_error_after_2s_m") + 1] == WINDOW_COLUMN
        assert float(row[WINDOW_COLUMN]) == WINDOW


def test_metric_is_the_max_error_over_its_window(car_run):
    """Recomputed from the run CSV alone: the max of |z - z_d| over the rows with t >= 5 s
    (t is written as read, so 5.0 is exactly the window's first sample). The CSV holds
    every state in full precision (repr), so the two maxima of the same doubles agree to a
    few ulp (rtol 1e-12); the max over t >= 2 s is far larger (the transient), so a metric
    taken over the wrong window fails."""
    out, _ = car_run
    stem = "car_sd_T50ms"
    with open(out / f"{stem}.csv", newline="") as fh:
        head = next(csv.reader(fh))
    data = np.loadtxt(out / f"{stem}.csv", delimiter=",", skiprows=1,
                      usecols=[0, 1, 2, head.index("xd1"), head.index("xd2")])
    t, x1, x2, xd1, xd2 = data.T  # states first: the position (flat output) is x1, x2
    err = np.hypot(x1 - xd1, x2 - xd2)
    row = _rows(out / f"{stem}.metrics.csv")[0]
    got = float(row["max_error_after_2s_m"])
    assert got == pytest.approx(np.max(err[t >= WINDOW]), rel=1e-12, abs=0.0)
    assert np.max(err[t >= 2.0]) > 10 * got


def test_run_csv_instants_read_as_written(tmp_path):
    """Row k of the run CSV holds t_k = k T as the decimal k x 0.03 reads (``3.99``, not the
    float product's ``3.9899999999999998``): the cell is the shortest text of the double
    nearest that decimal."""
    out = tmp_path / "o"
    res = runner.invoke(app, ["simulate", str(EXAMPLES / "paper.toml"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    with open(out / "paper_sd_T30ms.csv", newline="") as fh:
        cells = [r[0] for r in list(csv.reader(fh))[1:]]
    assert len(cells) == 134 and cells[133] == "3.99"
    for k, cell in enumerate(cells):
        assert cell == repr(float(Decimal(k) * Decimal("0.03"))), k


def _significant_digits(cell: str) -> int:
    """``"0.0004184"`` -> 4, ``"3.96"`` -> 3, ``"1.2e-05"`` -> 2 (as ``:g`` writes them)."""
    return len(cell.lower().split("e")[0].lstrip("-").replace(".", "").lstrip("0"))


def test_console_table_shows_four_significant_digits(car_run, tmp_path, monkeypatch):
    """On a terminal each number is the CSV's full-precision value to 4 significant digits:
    at most 4 digits, within half a unit of the 4th (relative 5e-4)."""
    monkeypatch.setattr(cli, "out_console", Console(force_terminal=True, width=250,
                                                    soft_wrap=True, color_system=None))
    res = runner.invoke(app, ["simulate", str(CAR), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    csv_row = _rows(tmp_path / "o" / "car_sd_T50ms.metrics.csv")[0]
    line = next(ln for ln in res.stdout.splitlines() if "float64" in ln)
    cells = [c.strip() for c in re.split(r"[│┃|]", line) if c.strip()]
    assert cells[:3] == ["sd", "0.05", "float64"]
    columns = ("max_error_after_2s_m", "rms_error_m", "max_abs_u1", "max_abs_u2",
               "min_speed")
    assert len(cells) == 3 + len(columns)
    for cell, column in zip(cells[3:], columns, strict=True):
        full = float(csv_row[column])
        assert _significant_digits(cell) <= 4 and cell != repr(full), (column, cell)
        assert float(cell) == pytest.approx(full, rel=5e-4), column


def test_periods_option_error_names_option_unit_and_value(tmp_path):
    res = runner.invoke(app, ["convergence", "--periods-ms", "1,-2", "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "--periods-ms" in res.output and "(ms)" in res.output and "'1,-2'" in res.output
    assert "(s)" not in res.output
    assert not (tmp_path / "o").exists()


def test_sweep_without_out_is_refused_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["sweep", str(EXAMPLES / "sweep_gains.toml")])
    assert res.exit_code == 2
    assert "--out is required" in res.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args", [
    ["simulate", str(CAR)],
    ["convergence", "--periods-ms", "10,20"],
    ["convergence", "--plant", "car"],
    ["wordlength", "--words", "12,16"],
    ["bound", "small_bound.toml"],
    ["codegen", str(EXAMPLES / "paper_fixed16.toml")],
    ["sil", str(EXAMPLES / "paper_fixed16.toml")],
], ids=["simulate", "convergence", "plant", "wordlength", "bound", "codegen", "sil"])
def test_wrote_names_exactly_the_files_written(args, tmp_path, monkeypatch):
    if args[0] == "sil" and shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("SIL compiles the generated C: no C compiler")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "small_bound.toml").write_text(SMALL_BOUND)
    out = tmp_path / "o"
    res = runner.invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    names, folder = _written(res.stdout)
    assert folder == out
    assert set(names) == _files(out)


def test_sweep_report_wrote_counts_its_figures(tmp_path):
    store = tmp_path / "s"
    run_sweep(parse_sweep(TINY_SWEEP), store)
    before = _files(store)
    res = runner.invoke(app, ["sweep-report", str(store), "--out", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    assert f"t >= {TINY_SWEEP['steady_state_from']:g} s" in res.stdout
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("Wrote "))
    n_figures = int(re.search(r"and (\d+) figures", line)[1])
    written = _files(tmp_path / "r")
    assert {"report.md", "summary.csv"} <= written
    assert len({Path(f).stem for f in written - {"report.md", "summary.csv"}}) == n_figures
    assert _files(store) == before  # --out elsewhere: the store is left as it was


def test_sweep_store_names_its_window(tmp_path):
    """Every case row of a store carries the window beside the metric, as does spec.json;
    a store written before the column existed (its chunks lack it) still reads, with the
    column filled in from its spec."""
    spec = parse_sweep(TINY_SWEEP)
    store = tmp_path / "s"
    run_sweep(spec, store)
    meta = json.loads((store / SPEC).read_text())
    assert meta[WINDOW_COLUMN] == TINY_SWEEP["steady_state_from"]
    chunk = pd.read_parquet(chunk_path(store, 0))
    cols = list(chunk.columns)
    assert cols[cols.index("max_error_after_2s_m") + 1] == WINDOW_COLUMN
    assert (chunk[WINDOW_COLUMN] == TINY_SWEEP["steady_state_from"]).all()
    summary = pd.read_csv(store / "summary.csv")
    assert (summary[WINDOW_COLUMN] == TINY_SWEEP["steady_state_from"]).all()
    new = load_results(store)

    # the store as an earlier version wrote it: no column in the chunks nor in spec.json
    del meta[WINDOW_COLUMN]
    (store / SPEC).write_text(json.dumps(meta))
    lines = []
    for c in range(spec.n_chunks):
        path = chunk_path(store, c)
        pd.read_parquet(path).drop(columns=WINDOW_COLUMN).to_parquet(path, index=False)
        lines.append(json.dumps({**expected_entry(spec, c), "sha256": file_sha256(path)}))
    (store / MANIFEST).write_text("\n".join(lines) + "\n")
    old = load_results(store)
    pd.testing.assert_frame_equal(old, new)




def _on_a_terminal(monkeypatch) -> io.StringIO:
    """Make the CLI's stderr console a terminal writing into the returned buffer."""
    buf = io.StringIO()
    monkeypatch.setattr(cli, "console", Console(file=buf, force_terminal=True, width=200,
                                                color_system=None))
    return buf


@pytest.mark.parametrize(("args", "total"), [
    (["simulate", str(CAR)], 3),
    (["autoscale", str(EXAMPLES / "paper.toml")], 2),
    (["convergence", "--periods-ms", "10,20"], 4),
    (["convergence", "--plant", "car"], 8),
    (["wordlength", "--words", "12,16"], 4),
    (["bound", "small_bound.toml"], 6),
    (["sweep", "tiny.toml"], 4),
    (["sweep-report", "store"], 3),
    (["codegen", str(EXAMPLES / "paper_fixed16.toml")], 3),
    (["sil", str(EXAMPLES / "paper.toml")], 3),
], ids=["simulate", "autoscale", "convergence", "plant", "wordlength", "bound", "sweep",
        "report", "codegen", "sil"])
def test_progress_on_a_terminal_counts_every_step(args, total, tmp_path, monkeypatch):
    """On a terminal a command shows done/total and the elapsed time; the count ends at its
    total: no step is missed, none counted twice. (Off a terminal nothing is shown:
    test_console_head_names_the_scenario_window.)"""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "small_bound.toml").write_text(SMALL_BOUND)
    (tmp_path / "tiny.toml").write_text(TINY_SWEEP_TOML)
    if args[0] == "sweep-report":
        run_sweep(parse_sweep(TINY_SWEEP), tmp_path / "store")
    out = ["--out", "types.toml"] if args[0] == "autoscale" else ["--out", "o"]
    buf = _on_a_terminal(monkeypatch)
    res = runner.invoke(app, [*args, *out])
    assert res.exit_code == 0, res.output
    # the count column, then the elapsed time (h:mm:ss)
    counts = {(int(a), int(b)) for a, b in re.findall(
        r"(\d+)/(\d+)(?: chunks)? +\d:\d\d:\d\d", buf.getvalue())}
    assert {b for _, b in counts} == {total}
    assert max(a for a, _ in counts) == total


def test_blas_runs_on_one_thread_unless_the_user_chose():
    """`sdtrack bound` spent most of its time in OpenBLAS's threads waiting for each other
    on a loaded machine (README, Performance): the console script sets one BLAS thread,
    unless a thread variable is already set."""
    env: dict[str, str] = {}
    assert cli.single_threaded_blas(env)
    assert env == {"OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    for var in cli.BLAS_THREAD_VARIABLES:
        env = {var: "2"}
        assert not cli.single_threaded_blas(env) and env == {var: "2"}


def test_the_cli_module_does_not_import_numpy():
    """The variables take effect only before numpy loads its BLAS: importing the CLI (what
    the console script does before calling main) must not import numpy."""
    code = "import sys, sdtrack.cli.main; print('numpy' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, check=True)
    assert proc.stdout.strip() == "False"
