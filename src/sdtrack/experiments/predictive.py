"""The predictive law's experiment: the laws under actuator limits, error against H and T.

The paper's scenario (reference ``(50 sin 2t, t)``, initial error ``(10, 2)``, ``t_end`` =
``N T`` with ``N = round(4 / T)``); limit pairs ``|u| <= (400, 60), (200, 40), (400, 30)``
with ``V >= 0.5 m/s`` for the predictive law (P1). Used by ``sdtrack reproduce`` (table and
figure, without the bound: seconds) and ``benchmarks/bench_predictive.py`` (with it).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sdtrack.experiments.paper import PAPER_INITIAL_ERROR, paper_horizon
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.references import Sinusoid
from sdtrack.run.plots import save_figure
from sdtrack.run.simulate import simulate

LIMIT_SETS = (None, (400.0, 60.0), (200.0, 40.0), (400.0, 30.0))
V_MIN = 0.5
HORIZONS = tuple(range(1, 11))
PERIODS = (0.01, 0.02, 0.03, 0.04, 0.05, 0.06)
DEFAULT_H = 10


def paper_reference() -> Sinusoid:
    return Sinusoid(amplitude=(50.0, 0.0), frequency=(2.0, 0.0), velocity=(0.0, 1.0))


def limits_label(lim) -> str:
    return "none" if lim is None else f"|u| <= ({lim[0]:g}, {lim[1]:g}), V >= {V_MIN:g}"


def laws(lim, horizon: int = DEFAULT_H) -> dict:
    """The laws compared: SD (29)-(32) and CT+Hold saturated, the SD law steering within the
    limits (:mod:`sdtrack.laws.steering`), and (P1) planning within them."""
    from sdtrack.laws.steering import SteeringSD

    return {"sd (29)-(32), saturated": EstimatorPredictor(),
            "ct+hold d=1, saturated": CTHold(),
            "sd, constraint-aware steering": SteeringSD(
                (math.inf, math.inf) if lim is None else lim,
                None if lim is None else V_MIN),
            f"predictive H={horizon}": PredictiveSD(
                horizon, limits=lim, v_min=None if lim is None else V_MIN),
            # the same limits, no speed floor: what the feasibility study measured
            f"predictive H={horizon}, no speed floor": PredictiveSD(horizon, limits=lim)}


def error(law, lim, period: float, x0=None) -> float:
    """Max error for t >= 2 s of one law in the paper's scenario."""
    ref = paper_reference()
    x0 = ref.initial_state(PAPER_INITIAL_ERROR) if x0 is None else x0
    with np.errstate(all="ignore"):
        res = simulate(law, ref, x0, period, paper_horizon(period), input_limits=lim,
                       keep="metrics")
    return float(res.values["max_error_after_2s_m"])


def limits_table(period: float = 0.03, horizon: int = DEFAULT_H,
                 bounds: dict | None = None) -> list[dict]:
    """One row per law, one column per limit set: the error (and, given ``bounds`` by limit
    label, the bound and the ratio)."""
    rows = []
    names = list(laws(None, horizon))
    for name in names:
        row = {"law": name, "period_s": period}
        for lim in LIMIT_SETS:
            law = laws(lim, horizon)[name]
            e = error(law, lim, period)
            key = limits_label(lim)
            row[key] = e
            if bounds and key in bounds:
                # the bounds keep V >= V_MIN: no ratio for a planner that is not held to it
                held = lim is None or getattr(law, "v_min", V_MIN) is not None
                row[f"{key} bound"] = bounds[key]
                row[f"{key} ratio"] = e / bounds[key] if held else math.nan
        rows.append(row)
    return rows


def shipped_bounds() -> dict:
    """The best bounds found for the table's problems at T = 30 ms, shipped with the package
    (``sdtrack/data/paper_bounds.toml``, printed by ``benchmarks/bench_predictive.py``), by
    limit label: so that the table has its bounds on a machine that never ran one."""
    import tomllib
    from importlib import resources

    text = (resources.files("sdtrack") / "data" / "paper_bounds.toml").read_text("utf-8")
    out: dict = {}
    for entry in tomllib.loads(text)["bound"]:
        key = entry["limits"]
        out[key] = min(out.get(key, math.inf), float(entry["bound_m"]))
    return out


def recorded_bounds(period: float = 0.03) -> dict:
    """The bounds of the table's problems, by limit label: the lowest of those recorded on
    this machine (:mod:`sdtrack.experiments.bound_store`: computed by ``sdtrack bound`` or
    ``benchmarks/bench_predictive.py``) and, at 30 ms, the shipped ones
    (:func:`shipped_bounds`)."""
    from sdtrack.experiments.bound_store import lookup
    from sdtrack.run.metrics import STEADY_STATE_FROM

    ref = paper_reference()
    x0 = ref.initial_state(PAPER_INITIAL_ERROR)
    out = dict(shipped_bounds()) if period == 0.03 else {}
    for lim in LIMIT_SETS:
        b = lookup(ref, x0, period, paper_horizon(period), lim,
                   None if lim is None else V_MIN, STEADY_STATE_FROM)
        key = limits_label(lim)
        if b is not None:
            out[key] = min(out.get(key, math.inf), b["bound_m"])
    return out


def horizon_period_grid(lim=(400.0, 60.0), horizons=HORIZONS, periods=PERIODS) -> np.ndarray:
    """The predictive law's error against ``H`` (rows) and ``T`` (columns) under ``lim``."""
    out = np.empty((len(horizons), len(periods)))
    for i, h in enumerate(horizons):
        for j, t in enumerate(periods):
            if round(paper_horizon(t) / t) < h:
                out[i, j] = math.nan
                continue
            out[i, j] = error(PredictiveSD(h, limits=lim, v_min=V_MIN), lim, t)
    return out


def figure(grid: np.ndarray, path: Path, lim=(400.0, 60.0), horizons=HORIZONS,
           periods=PERIODS) -> Path:
    """Error against H for each T (log scale), with the 2 cm target."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    try:
        for j, t in enumerate(periods):
            ax.semilogy(horizons, np.minimum(grid[:, j], 1e3), "o-", label=f"T = {1e3 * t:g} ms")
        ax.axhline(0.02, color="k", ls="--", lw=0.8, label="2 cm")
        ax.set_xlabel("horizon H [periods]")
        ax.set_ylabel("max error, t >= 2 s [m]")
        ax.set_title(f"Predictive SD law (P1), {limits_label(lim)}")
        ax.legend(fontsize=8, ncol=2)
        return save_figure(fig, path)
    finally:
        plt.close(fig)


def smallest_tracking_horizon(grid: np.ndarray, target: float = 0.02,
                              horizons=HORIZONS) -> list[int | None]:
    """Per period: the smallest ``H`` from which every larger one meets ``target``."""
    out = []
    for j in range(grid.shape[1]):
        ok = grid[:, j] <= target
        h = None
        for i in range(len(horizons) - 1, -1, -1):
            if not ok[i]:
                break
            h = horizons[i]
        out.append(h)
    return out


def write_outputs(out: Path, progress=None, bounds: dict | None = None) -> list[dict]:
    """``predictive.md`` (the laws under limits at T = 30 ms, and the error against H and T)
    and ``figure_predictive.{png,pdf}`` into ``out``; returns the table's rows (with the
    bound and ratio of each limit set whose bound is recorded, or given in ``bounds``)."""
    from sdtrack.run.results import atomic_write_text

    if progress:
        progress("predictive law under limits")
    rows = limits_table(bounds=recorded_bounds() if bounds is None else bounds)
    grid = horizon_period_grid()
    figure(grid, Path(out) / "figure_predictive")
    smallest = smallest_tracking_horizon(grid)
    heads = [k for k in rows[0] if k not in ("law", "period_s")]
    lines = ["# The predictive SD law (P1) under actuator limits", "",
             "Paper scenario, T = 30 ms; max error for t >= 2 s [m]. The SD and CT+Hold laws "
             "are saturated after the fact; (P1) plans within the limits and V >= 0.5 m/s.",
             "", "| law | " + " | ".join(h.replace("|", "\\|") for h in heads) + " |",
             "|---" * (len(heads) + 1) + "|"]
    lines += ["| " + r["law"] + " | " + " | ".join(
        "-" if math.isnan(r[h]) else f"{r[h]:.4g}" for h in heads) + " |" for r in rows]
    lines += ["", "The row without a speed floor keeps the limits on u only (it may slow down "
              "and reverse, as the laws of the issue's feasibility study did); its ratio to "
              "the bounds, which keep V >= 0.5 m/s, is not shown."]
    lines += ["", f"Error of (P1) against H (rows) and T (columns), {limits_label(LIMIT_SETS[1])}:",
              "", "| H | " + " | ".join(f"T = {1e3 * t:g} ms" for t in PERIODS) + " |",
              "|---" * (len(PERIODS) + 1) + "|"]
    lines += [f"| {h} | " + " | ".join(f"{v:.4g}" for v in grid[i]) + " |"
              for i, h in enumerate(HORIZONS)]
    lines += ["", "Smallest H from which every longer horizon keeps 2 cm: "
              + ", ".join(f"T = {1e3 * t:g} ms: {h if h else 'none <= 10'}"
                          for t, h in zip(PERIODS, smallest, strict=True)), ""]
    atomic_write_text(Path(out) / "predictive.md", "\n".join(lines))
    return rows
