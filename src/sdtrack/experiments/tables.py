"""Metric tables: one row per run, written as CSV and as Markdown."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sdtrack.run.metrics import METRIC_NAMES, STEADY_STATE_FROM, WINDOW_COLUMN
from sdtrack.run.results import SimulationResult, atomic_write_text


def with_window(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` with :data:`~sdtrack.run.metrics.WINDOW_COLUMN` right after
    ``max_error_after_2s_m`` (the window that metric was taken over)."""
    out: list[str] = []
    for n in names:
        out.append(n)
        if n == "max_error_after_2s_m":
            out.append(WINDOW_COLUMN)
    return tuple(out)


METRICS_COLUMNS = (
    "controller",
    "period_s",
    "arithmetic",
    *with_window(METRIC_NAMES),
    "trajectory_file",
    "estimator",
    "delay",
    "diverged",
    "max_intersample_error_after_2s_m",
    "overflow_count",
    "overflow_signals",
)


def metrics_row(
    result: SimulationResult,
    trajectory_file: str = "",
    steady_state_from: float = STEADY_STATE_FROM,
    **extra: Any,
) -> dict:
    """One table row for a single-loop result (``period_s`` is empty for the CT loop).

    ``max_error_after_2s_m`` is the max error for ``t_k >= steady_state_from``, and
    ``steady_state_from_s`` says that window's start (the name keeps its historical 2 s).
    Sampled-data rows also get ``max_intersample_error_after_2s_m``: the steady-state error
    on a grid of 10 points per period between the samples (exact ZOH step); ``inf`` for a
    diverged loop; empty for a run with timing faults (its hold intervals are not the
    nominal periods: see its ``sample_errors``).
    """
    m = result.metrics(steady_state_from)
    row: dict[str, Any] = {
        "controller": result.controller,
        "period_s": "" if result.period is None else result.period,
        "arithmetic": result.arithmetic,
        **{k: float(v) for k, v in m.items()},
        WINDOW_COLUMN: float(steady_state_from),
        "trajectory_file": trajectory_file,
        "diverged": bool(result.diverged),
    }
    if result.overflow_counts:
        totals = {k: int(v.sum()) for k, v in result.overflow_counts.items()}
        row["overflow_count"] = sum(totals.values())
        row["overflow_signals"] = ";".join(f"{k}:{v}" for k, v in sorted(totals.items()) if v)
    if result.period is not None and result.references and result.sample_times is None:
        # a diverged loop's error is inf between the samples too; integrating its hold
        # intervals (plants without an exact step) can take minutes
        row["max_intersample_error_after_2s_m"] = math.inf if bool(result.diverged) else float(
            result.intersample_max_error(steady_state_from)
        )
    row.update(extra)
    return row


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    return str(v)


def write_csv(rows: Sequence[dict], path: Path, columns: Sequence[str] = METRICS_COLUMNS) -> Path:
    """Write rows as CSV (atomically); missing values are empty."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r.get(c, "")) for c in columns])
    return atomic_write_text(path, buf.getvalue())


def _md(v: Any) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "inf" if v > 0 else "-inf"
        return f"{v:.4g}"
    return str(v)


def markdown_table(rows: Sequence[dict], columns: Sequence[str] = METRICS_COLUMNS) -> str:
    """The same rows as a GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_md(r.get(c, "")) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def write_markdown(rows: Sequence[dict], path: Path, title: str,
                   columns: Sequence[str] = METRICS_COLUMNS, notes: str = "") -> Path:
    text = f"# {title}\n\n{markdown_table(rows, columns)}"
    if notes:
        text += f"\n{notes}\n"
    return atomic_write_text(path, text)
