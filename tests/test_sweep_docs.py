"""The example sweep of docs/sweeps.md: its table of `examples/sweep_period_wordlength.toml`
and the sentences around it are what `sdtrack sweep` and `sdtrack sweep-report` compute (as
tests/test_docs.py does for the other pages), and README's answer is the same."""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_docs import _quoted, assert_quoted
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.experiments.sweep import load_results
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
DOC = "docs/sweeps.md"
SWEEP = "examples/sweep_period_wordlength.toml"
HEADER = r"\| word length \\ T \|"
runner = CliRunner()


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """The sweep and its report, run as the page says."""
    store = tmp_path_factory.mktemp("sweep_docs") / "store_tw"
    options = _quoted(DOC, r"`sdtrack sweep-report STORE ((?:--\w+ [\d.]+ ?)+)` give").split()
    assert options == ["--threshold", "0.1", "--quantile", "0.99"]
    run = runner.invoke(app, ["sweep", str(ROOT / SWEEP), "--out", str(store)])
    assert run.exit_code == 0, run.output
    report = runner.invoke(app, ["sweep-report", str(store), *options])
    assert report.exit_code == 0, report.output
    summary = pd.read_csv(store / "summary.csv")
    q = {(r.period, r.word_length): r.q for r in summary.rename(
        columns={"q0.99_error_m": "q"}).itertuples()}
    return store, summary, q


def _table():
    lines = (ROOT / DOC).read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if re.match(HEADER, line))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    header, _, *body = rows
    return header[1:], [int(r[0]) for r in body]


def test_table_is_the_sweep(swept):
    _, summary, q = swept
    periods = sorted(summary["period"].unique())
    words = sorted(summary["word_length"].unique(), reverse=True)
    columns, rows = _table()
    assert columns == [f"{1e3 * p:g} ms" for p in periods]  # the whole grid, in order
    assert rows == words
    for w in words:
        for j, p in enumerate(periods):
            assert_quoted(DOC, rf"{HEADER}.*?\| {w} \| (?:[\d.]+ \| ){{{j}}}([\d.]+) \|",
                          q[(p, w)])


def test_sentences_around_the_table(swept):
    store, summary, q = swept
    n_cases = int(_quoted(DOC, r"`examples/sweep_period_wordlength.toml` \((\d[\d ]*) "
                               r"bit-true").replace(" ", ""))
    assert n_cases == summary["cases"].sum() == len(load_results(store))
    meets = {(r.period, r.word_length) for r in summary[summary["meets"]].itertuples()}
    m = re.search(r"(\d+) of the (\d+) pairs meet 10 cm: every period up to (\d+) ms with "
                  r"(\d+) bits or more, and (\d+) to (\d+) ms with (\d+) bits\.",
                  " ".join((ROOT / DOC).read_text().split()))
    assert m
    met, pairs, upto, bits, lo, hi, fewer = (int(g) for g in m.groups())
    assert (met, pairs) == (len(meets), len(summary))
    assert meets == {(p, w) for p, w in q if 1e3 * p <= upto and w >= bits} | {
        (p, w) for p, w in q if lo <= 1e3 * p <= hi and w == fewer}
    # README gives the same answer
    m = re.search(r"answer: every T up to (\d+) ms with (\d+) bits or more, (\d+) to (\d+) ms "
                  r"with (\d+) bits;", " ".join((ROOT / "README.md").read_text().split()))
    assert m and tuple(int(g) for g in m.groups()) == (upto, bits, lo, hi, fewer)
    # nothing at the longest period; there the longest word is the float64 law
    longest = int(_quoted(DOC, r"At (\d+) ms no word length does"))
    assert not any(1e3 * p == longest for p, _ in meets)
    word = int(_quoted(DOC, r"no word length does: (\d+) bits give"))
    key = (longest / 1e3, word)
    assert_quoted(DOC, r"no word length does: \d+ bits give ([\d.]+) m", q[key])
    df = load_results(store)
    cases = df[(df["period"] == key[0]) & (df["word_length"] == word)]
    ref = Sinusoid.paper()
    x0 = ref.initial_state(cases[["initial_error_x", "initial_error_y"]].to_numpy())
    n = round(4.0 / key[0])  # the sweep file's t_end
    e = simulate(EstimatorPredictor(estimator="rk4"), ref, x0, key[0], n * key[0]).metrics()[
        "max_error_after_2s_m"]
    assert_quoted(DOC, r"\d+ bits give ([\d.]+) m, the error of the float64 law",
                  float(np.quantile(e, 0.99, method="higher")))
    assert_quoted(DOC, r"at 5 ms, 14 bits give ([\d.]+) m where", q[(0.005, 14)])
    assert_quoted(DOC, r"where 30 ms gives ([\d.]+) m", q[(0.03, 14)])


def _report_table(report):
    """The lines of the first Markdown table of a report (header, rule, rows)."""
    lines = report.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")),
               len(lines))
    return lines[start:end]


def test_report_has_no_duplicate_quantile_column(swept, tmp_path):
    store, summary, _ = swept
    assert (summary["q0.99_error_m"] == summary["p99_error_m"]).all()
    header = _report_table(store / "report.md")[0]
    assert "p99 [m]" in header and "q0.99_error_m" not in header
    other = runner.invoke(app, ["sweep-report", str(store), "--out", str(tmp_path),
                                "--quantile", "0.9"])
    assert other.exit_code == 0, other.output
    lines = _report_table(tmp_path / "report.md")
    assert "p99 [m]" in lines[0] and "q0.9_error_m" in lines[0]
    assert len({line.count("|") for line in lines}) == 1  # every row has every column
