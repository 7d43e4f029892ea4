"""Issue 21's targets on the robustness table (sdtrack.experiments.robustness), and
docs/robustness.md's tables read back against the module's output.

The targets are the issue's (paper scenario, T = 30 ms; bias and drag rows 8 s runs, max
error for t >= 4 s; lag rows 4 s runs, t >= 2 s): SD + observer within 1.05x of its own
nominal error on every input bias; the ramp model on a speed drag <= 0.12 m (1 s) and
<= 0.065 m (10 s); the lag-aware law <= 0.13 / 0.13 / 0.2 m at lags of 5 / 10 / 20 ms.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from doc_tables import doc_rows

from sdtrack.experiments import robustness

DOC = Path(__file__).resolve().parents[1] / "docs" / "robustness.md"
BIAS_KINDS = ("acceleration bias", "turn-rate bias")


@pytest.fixture(scope="module")
def cells():
    return {(r["kind"], r["value"], r["law"]): r for r in robustness.study()}


@pytest.mark.parametrize("law, index", [("sd", 4), ("sd_integral", 8)])
def test_a_batched_row_is_the_row_run_alone(cells, law, index):
    """study() runs a group of rows as one batch, each loop its own truth values
    (:func:`robustness.group_truth`); a row alone (:func:`robustness.run_cell`, its own
    truth: a scalar bias, the lagged unicycle as the truth plant) gives the same bits."""
    m = robustness.MISMATCHES[index]
    alone = robustness.run_cell(robustness.law(law), m)
    batched = cells[m.kind, m.value, law]
    assert (alone["status"], alone["max_error_m"]) == (batched["status"],
                                                       batched["max_error_m"])


def _error(cells, kind, value, law):
    row = cells[kind, value, law]
    assert row["status"] == "ok", (kind, value, law, row["status"])
    return row["max_error_m"]


@pytest.mark.parametrize("observer", ["sd_observer_constant", "sd_observer_ramp"])
def test_the_observer_removes_every_input_bias_to_1_05x_its_nominal_error(cells, observer):
    nominal = _error(cells, "nominal", 0.0, observer)
    written = _error(cells, "nominal", 0.0, "sd")
    for m in robustness.MISMATCHES:
        if m.kind in BIAS_KINDS:
            assert _error(cells, m.kind, m.value, observer) <= 1.05 * nominal, m.label
            # the mismatch acts: the law as written is 2-60x its nominal error there
            assert _error(cells, m.kind, m.value, "sd") >= 1.9 * written, m.label


def test_the_ramp_model_meets_the_drag_targets(cells):
    assert _error(cells, "speed drag", 1.0, "sd_observer_ramp") <= 0.12
    assert _error(cells, "speed drag", 10.0, "sd_observer_ramp") <= 0.065


def test_the_lag_aware_law_meets_the_lag_targets_where_the_law_as_written_does_not(cells):
    for tau, target in ((5.0, 0.13), (10.0, 0.13), (20.0, 0.2)):
        assert _error(cells, "actuator lag", tau, "lag_aware") <= target
        assert _error(cells, "actuator lag", tau, "sd") > 2 * target
        # the ramp observer cannot remove a lag (unmodelled dynamics): it loses the track
        assert cells["actuator lag", tau, "sd_observer_ramp"]["status"] != "ok"


def test_docs_robustness_quotes_the_module_s_table(cells):
    text = DOC.read_text()
    header = "| truth differs from the law's model by |"
    quoted = doc_rows(text, header)
    assert text[text.index(header):].splitlines()[0].strip("| ").split(" | ")[1:] == [
        robustness.LABELS[n] for n in robustness.LAWS]
    assert set(quoted) == {m.label for m in robustness.MISMATCHES}
    for m in robustness.MISMATCHES:
        got = [robustness.cell_text(cells.get((m.kind, m.value, n))) for n in robustness.LAWS]
        assert quoted[m.label] == got, m.label


def test_docs_robustness_quotes_the_worked_example():
    text = DOC.read_text()
    expected = doc_rows(robustness.example_markdown(robustness.lag_example()), "| law |")
    assert doc_rows(text, "| law | T = 30 ms |") == expected
    for number in re.findall(r"\*\*(\d+\.\d{3}) m\*\*", text):  # figures quoted in the text
        assert any(number in cells for cells in expected.values()), number
