"""Reading a sweep store: per-case results, statistics per grid point, plots, Markdown."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from sdtrack.config.sweep import SweepSpec
from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep.store import COUNTER_COLUMNS, read_spec
from sdtrack.run.metrics import WINDOW_COLUMN
from sdtrack.run.plots import save_figure
from sdtrack.run.results import atomic_write_text

ERROR = "max_error_after_2s_m"


def load_results(store: str | Path, partial: bool = False) -> pd.DataFrame:
    """Every stored case, ordered by case index, with the column ``steady_state_from_s``
    beside ``max_error_after_2s_m`` (added from ``spec.json`` for a store written before
    its chunks carried it) and a column per status counter
    (:data:`~sdtrack.experiments.sweep.store.COUNTER_COLUMNS`; a store written before its
    chunks carried them all has its missing counters filled with 0,
    :func:`~sdtrack.experiments.sweep.store.with_counters`).

    Raises
    ------
    ConfigError
        If ``spec.json`` is corrupt, a chunk is corrupt (its checksum or case range is not
        the manifest's; the message names the chunks), or chunks are missing and ``partial``
        is false.
    """
    from sdtrack.experiments.sweep.store import (
        chunk_path,
        describe_chunks,
        verify_store,
        with_counters,
        with_window,
    )

    store = Path(store)
    spec = read_spec(store)
    missing, corrupt = verify_store(spec, store)
    if corrupt:
        raise ConfigError(f"{store}: {len(corrupt)} of {spec.n_chunks} chunks are corrupt "
                          f"({describe_chunks(corrupt)}: checksum or case range not as in the "
                          "manifest); recompute them with `sdtrack sweep SWEEP.toml --out "
                          f"{store} --resume`")
    if missing and not partial:
        raise ConfigError(f"{store}: {len(missing)} of {spec.n_chunks} chunks are missing "
                          f"({describe_chunks(missing)}); finish the sweep with `sdtrack sweep "
                          "... --resume` (or report with --partial)")
    lost = set(missing)
    files = [chunk_path(store, c) for c in range(spec.n_chunks) if c not in lost]
    if not files:
        raise ConfigError(f"{store}: no results yet")
    df = pd.concat([with_counters(with_window(pd.read_parquet(f), spec)) for f in files],
                   ignore_index=True)
    return df.sort_values("case", kind="stable").reset_index(drop=True)


def summarize(df: pd.DataFrame, spec: SweepSpec) -> pd.DataFrame:
    """Statistics of the steady-state error per grid point: count, mean, median, p90, p99,
    max, failure rate (diverged or above the failure threshold), the total of every status
    counter over the point's cases (one column per :data:`sdtrack.laws.status.COUNTERS` name:
    ``qp_capped``, ``averaging_fallback``, ``quadrature_unconverged``, ``overflows``), and
    ``steady_state_from_s``: the start of the window the errors are taken over (the sweep's
    ``steady_state_from``)."""
    keys = ["point", *spec.axes]

    def stats(g: pd.DataFrame) -> pd.Series:
        e = g[ERROR].to_numpy()
        fin = np.isfinite(e)
        q = np.quantile(np.where(fin, e, np.inf), [0.5, 0.9, 0.99], method="higher")
        return pd.Series({
            "cases": len(g),
            "mean_error_m": float(np.mean(e[fin])) if fin.any() else math.inf,
            "median_error_m": q[0], "p90_error_m": q[1], "p99_error_m": q[2],
            "max_error_m": float(np.max(e)),
            "failure_rate": float(np.mean(g["lost_tracking"])),
            **{name: int(g[column].sum()) for name, column in COUNTER_COLUMNS.items()},
            WINDOW_COLUMN: float(spec.steady_state_from),
        })

    out = (df.groupby(keys, sort=True, dropna=False)[df.columns.tolist()]
           .apply(stats).reset_index())
    counts = ["cases", *COUNTER_COLUMNS]  # counts, not measurements: integers in summary.csv
    out[counts] = out[counts].astype("int64")
    return out


def _axis_values(summary: pd.DataFrame, axis: str) -> list[Any]:
    return sorted(summary[axis].unique())


def _heatmap(ax: Any, summary: pd.DataFrame, x: str, y: str, column: str, title: str,
             threshold: float | None, log: bool) -> None:
    xs, ys = _axis_values(summary, x), _axis_values(summary, y)
    grid = np.full((len(ys), len(xs)), np.nan)
    # other grid axes, if any, are reduced to their worst value
    agg = summary.groupby([y, x])[column].max()
    for (yv, xv), v in agg.items():
        grid[ys.index(yv), xs.index(xv)] = v
    shown = np.where(np.isfinite(grid), grid, np.nanmax(grid[np.isfinite(grid)]) * 10
                     if np.isfinite(grid).any() else 1.0)
    from matplotlib.colors import LogNorm

    norm = LogNorm(vmin=max(np.nanmin(shown), 1e-6), vmax=max(np.nanmax(shown), 1e-5)) if log \
        else None
    im = ax.imshow(shown, origin="lower", aspect="auto", norm=norm, cmap="viridis_r",
                   vmin=None if log else 0, vmax=None if log else 1)
    ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs])
    ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(title, fontsize=10)
    for i in range(len(ys)):
        for j in range(len(xs)):
            v = grid[i, j]
            ok = threshold is not None and np.isfinite(v) and v <= threshold
            txt = "inf" if not np.isfinite(v) else f"{v:.2g}"
            ax.text(j, i, txt + (" ✓" if ok else ""), ha="center", va="center", fontsize=7,
                    color="white" if ok else "black")
    plt.colorbar(im, ax=ax)


def report_figures(spec: SweepSpec) -> list[str]:
    """The names (without ``.png``) of the figures :func:`sweep_report` draws for a sweep:
    the heatmap over T x word length, the tracking region over T x the first gain, delay
    or estimator axis, when the grid has those axes, and the error distribution."""
    axes = spec.axes
    names = []
    if "period" in axes and "word_length" in axes:
        names.append("heatmap_period_word_length")
    gains = [a for a in ("k1", "k2", "delay", "estimator") if a in axes]
    if "period" in axes and gains:
        names.append(f"tracking_region_period_{gains[0]}")
    return [*names, "error_distribution"]


def report_steps(spec: SweepSpec) -> int:
    """How many times :func:`sweep_report` calls its ``progress``: once when the store is
    read, once per figure (:func:`report_figures`), once when ``report.md`` is written."""
    return len(report_figures(spec)) + 2


def sweep_report(store: str | Path, out: str | Path | None = None, threshold: float = 0.1,
                 quantile: float = 0.99, partial: bool = False,
                 progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Plots and a Markdown summary of a sweep store.

    Writes into ``out`` (default: the store): ``report.md``, ``summary.csv``, and, when the
    grid has the axes, ``heatmap_period_word_length.png`` (the ``quantile`` of the
    steady-state error over T x word length, cells meeting ``threshold`` marked),
    ``tracking_region_<x>_<y>.png`` (failure rate over T x a gain axis) and
    ``error_distribution.png`` (:func:`report_figures`).

    Parameters
    ----------
    store : path
        A store written by :func:`sdtrack.experiments.sweep.run_sweep`.
    out : path, optional
        The folder to write into (default: the store).
    threshold : float
        The required steady-state error (m), > 0.
    quantile : float
        The share of the cases of a grid point that must meet it, in (0, 1].
    partial : bool
        Report an unfinished sweep (its stored chunks).
    progress : callable, optional
        Called with a short description after each step (:func:`report_steps` times).

    Returns
    -------
    dict
        ``meets`` (the grid points that meet the requirement), ``summary`` (every grid
        point) and ``figures`` (the files drawn).

    Raises
    ------
    ConfigError
        For a ``quantile`` or ``threshold`` out of range, or a store :func:`load_results`
        refuses.
    """
    if not 0 < quantile <= 1:
        raise ConfigError(f"quantile must be in (0, 1], got {quantile}")
    if not (math.isfinite(threshold) and threshold > 0):
        raise ConfigError(f"threshold must be a finite number > 0, got {threshold}")
    step = progress or (lambda _msg: None)
    store = Path(store)
    out = Path(out) if out is not None else store
    spec = read_spec(store)
    df = load_results(store, partial)
    summary = _summary_with_quantile(df, spec, threshold, quantile)
    out.mkdir(parents=True, exist_ok=True)
    summary.to_csv(out / "summary.csv", index=False)
    step(f"read {len(df):,} cases")
    figures = []
    for name in report_figures(spec):
        fig, ax = plt.subplots(figsize=(7, 4.5 if name == "error_distribution" else 5),
                               layout="constrained")
        _draw(name, ax, df, summary, spec, threshold, quantile)
        figures += save_figure(fig, out / name, ("png",))
        step(f"drew {name}.png")
    meets = summary[summary["meets"]]
    atomic_write_text(out / "report.md",
                      _report_text(spec, summary, meets, threshold, quantile))
    step("wrote report.md")
    return {"meets": meets, "summary": summary, "figures": figures}


def _summary_with_quantile(df: pd.DataFrame, spec: SweepSpec, threshold: float,
                           quantile: float) -> pd.DataFrame:
    """:func:`summarize` with the ``quantile``'s column and whether it meets ``threshold``."""
    summary = summarize(df, spec)
    qcol = f"q{quantile:g}_error_m"
    qs = df.groupby("point")[ERROR].apply(
        lambda e: float(np.quantile(np.where(np.isfinite(e), e, np.inf), quantile,
                                    method="higher")))
    summary[qcol] = summary["point"].map(qs)
    summary["meets"] = summary[qcol] <= threshold
    return summary


def _draw(name: str, ax: Any, df: pd.DataFrame, summary: pd.DataFrame, spec: SweepSpec,
          threshold: float, quantile: float) -> None:
    """Draw the figure ``name`` (one of :func:`report_figures`) on ``ax``."""
    if name == "heatmap_period_word_length":
        _heatmap(ax, summary, "period", "word_length", f"q{quantile:g}_error_m",
                 f"{quantile:.0%} quantile of the max error for t >= "
                 f"{spec.steady_state_from:g} s [m]; ✓: <= {threshold:g}",
                 threshold, log=True)
    elif name.startswith("tracking_region_period_"):
        _heatmap(ax, summary, "period", name.removeprefix("tracking_region_period_"),
                 "failure_rate",
                 f"failure rate (lost tracking: > {spec.failure_threshold:g} m or diverged)",
                 None, log=False)
    else:
        _distribution(ax, df, spec, threshold)


def _distribution(ax: Any, df: pd.DataFrame, spec: SweepSpec, threshold: float) -> None:
    """Histograms of the steady-state error of the first 12 grid points."""
    e = df[ERROR].to_numpy()
    finite = np.isfinite(e) & (e > 0)
    lo = np.log10(e[finite].min()) if finite.any() else -3
    hi = np.log10(e[finite].max()) if finite.any() else 0
    bins = np.logspace(lo - 0.05, hi + 0.05, 40)
    for p, g in df.groupby("point"):
        label = ", ".join(f"{a}={g[a].iloc[0]}" for a in spec.axes) or "all cases"
        v = g[ERROR].to_numpy()
        ax.hist(v[np.isfinite(v)], bins=bins, histtype="step", label=label)
        if p >= 11:
            break
    ax.set_xscale("log")
    ax.axvline(threshold, color="k", ls=":", lw=1)
    ax.set_xlabel(f"max error for t >= {spec.steady_state_from:g} s (steady_state_from) [m]")
    ax.set_ylabel("cases")
    ax.set_title("Distribution of the steady-state error (first 12 grid points)")
    if len(df["point"].unique()) <= 12:
        ax.legend(fontsize=7)


def _report_text(spec: SweepSpec, summary: pd.DataFrame, meets: pd.DataFrame,
                 threshold: float, quantile: float) -> str:
    """The text of ``report.md``: its table has the ``overflows`` total per grid point, and
    the total of every other status counter that is nonzero in some grid point (the whole
    channel is in ``summary.csv``)."""
    axes = spec.axes
    counters = [c for c in COUNTER_COLUMNS if c == "overflows" or summary[c].any()]
    # The p99 column is the requested quantile when it is 0.99 (the same np.quantile call):
    # the quantile's own column only for another quantile.
    qcols = [] if quantile == 0.99 else [f"q{quantile:g}_error_m"]
    lines = [
        f"# Sweep {spec.name}",
        "",
        f"{spec.n_cases} cases ({spec.n_points} grid points x {spec.random.samples} samples), "
        f"seed {spec.seed}, horizon {spec.t_end:g} s, steady state from "
        f"{spec.steady_state_from:g} s.",
        "",
        f"The steady-state error is `max_error_after_2s_m`: the max error for t >= "
        f"{spec.steady_state_from:g} s (column `{WINDOW_COLUMN}` of summary.csv).",
        "",
        f"**Grid points whose {quantile:.0%} quantile of the steady-state error is <= "
        f"{threshold:g} m:** "
        + (", ".join("(" + ", ".join(f"{a}={r[a]}" for a in axes) + ")"
                     for _, r in meets.iterrows()) if len(meets) else "none"),
        "",
        "| " + " | ".join([*axes, "cases", "mean [m]", "median [m]", "p99 [m]", *qcols,
                          "failure rate", *counters, "meets"]) + " |",
        "|" + "---|" * (len(axes) + 6 + len(qcols) + len(counters)),
    ]
    for _, r in summary.iterrows():
        cells = [str(r[a]) for a in axes] + [
            str(int(r["cases"])), f"{r['mean_error_m']:.4g}", f"{r['median_error_m']:.4g}",
            f"{r['p99_error_m']:.4g}", *(f"{r[c]:.4g}" for c in qcols),
            f"{r['failure_rate']:.3f}", *(str(int(r[c])) for c in counters),
            "yes" if r["meets"] else "no"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
