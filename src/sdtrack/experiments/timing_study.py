"""Timing faults on the paper's scenario: error against jitter and against latency.

For the SD law as written (29)-(32), the SD law with timestamps
(:mod:`sdtrack.laws.timestamps`) and CT+Hold, at T = 30 ms and 5 ms:

* jitter: sample instants uniform in ``[t_k - f T, t_k + f T]``, every loop its own draw;
  CT+Hold with its one-period delay (the paper's);
* latency: the plant gets ``U_k`` at ``t_k + tau_c`` (deterministic); CT+Hold computes
  without a delay line (``d = 0``), so that ``tau_c -> T`` is the paper's ``d = 1``.

The figure is ``figure7`` of ``sdtrack reproduce``; the rows are ``timing.csv``/``timing.md``.
Errors are the medians over the loops of the steady-state error (after 2 s) on the nominal
grid, and at the actual sample instants.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from sdtrack.experiments.tables import write_csv, write_markdown
from sdtrack.laws import CTHold, DigitalController, EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.plots import panel_figure
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing, TimingTrace

PERIODS = (0.030, 0.005)
JITTER_FRACTIONS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4)
LATENCY_FRACTIONS = (0.0, 0.2, 0.4, 0.6, 0.8, 0.95)
LOOPS = 50
SEED = 2026
LAWS = ("sd", "sd_ts", "cthold")
LABELS = {"sd": "SD as written", "sd_ts": "SD with timestamps", "cthold": "CT+Hold"}
COLUMNS = ("study", "law", "period_s", "fraction", "loops", "median_max_error_after_2s_m",
           "median_max_sample_error_after_2s_m", "diverged_loops")


def law(name: str, latency: bool = False) -> DigitalController:
    """The paper's gains: SD with RK4, with or without timestamps; CT+Hold with its
    one-period delay, or none when the latency is the delay."""
    if name == "cthold":
        return CTHold(14.0, 100.0, delay=0 if latency else 1)
    return EstimatorPredictor(14.0, 100.0, "rk4", timestamps=name == "sd_ts")


def median_errors(controller: DigitalController, period: float, timing: Timing,
                  loops: int) -> dict:
    """Medians over ``loops`` loops of the paper scenario (each its own timing draw)."""
    ref = Sinusoid.paper()
    x0 = np.broadcast_to(ref.initial_state((10.0, 2.0)), (loops, 4))
    n = round(4.0 / period)
    res = simulate(controller, ref, x0, period, n * period, timing=timing)
    grid = res.metrics()["max_error_after_2s_m"]
    at = res.max_sample_error() if res.sample_times is not None else grid
    return {"median_max_error_after_2s_m": float(np.median(grid)),
            "median_max_sample_error_after_2s_m": float(np.median(at)),
            "diverged_loops": int(np.sum(res.diverged))}


@functools.lru_cache(maxsize=4)
def study(loops: int = LOOPS, seed: int = SEED) -> tuple[dict, ...]:
    """Every row of the study (jitter: ``loops`` draws; latency: one loop, no randomness)."""
    rows = []
    for period in PERIODS:
        for name in LAWS:
            for f in JITTER_FRACTIONS:
                t = Timing(jitter=f * period, seed=seed)
                rows.append({"study": "jitter", "law": name, "period_s": period,
                             "fraction": f, "loops": loops,
                             **median_errors(law(name), period, t, loops)})
            rows += latency_rows(name, period)
    return tuple(rows)


def latency_rows(name: str, period: float) -> list[dict]:
    """The latency rows of a law at a period: one loop per latency of
    :data:`LATENCY_FRACTIONS`, all in one batch (a trace of computation times, one row per
    loop: the same bits as one ``Timing(latency=...)`` run each, batch independence)."""
    ref = Sinusoid.paper()
    n = round(4.0 / period)
    fractions = np.asarray(LATENCY_FRACTIONS)
    trace = TimingTrace(np.arange(n + 1) * period,
                        computation_times=np.repeat((fractions * period)[:, None], n + 1, 1))
    x0 = np.broadcast_to(ref.initial_state((10.0, 2.0)), (fractions.size, 4))
    res = simulate(law(name, latency=True), ref, x0, period, n * period,
                   timing=Timing(trace=trace))
    grid = res.metrics()["max_error_after_2s_m"]
    at = res.max_sample_error()
    return [{"study": "latency", "law": name, "period_s": period, "fraction": float(f),
             "loops": 1, "median_max_error_after_2s_m": float(grid[i]),
             "median_max_sample_error_after_2s_m": float(at[i]),
             "diverged_loops": int(res.diverged[i])} for i, f in enumerate(fractions)]


def figure(rows: tuple[dict, ...] | None = None) -> Figure:
    """Error against jitter (top) and against latency (bottom), at 30 ms and 5 ms."""
    rows = study() if rows is None else rows
    fig, axes = panel_figure(2, len(PERIODS), (11, 7))
    for r, (what, xlabel) in enumerate((("jitter", "jitter half-width / T"),
                                        ("latency", "latency tau_c / T"))):
        for c, period in enumerate(PERIODS):
            ax = axes[r, c]
            for name, color in zip(LAWS, ("C0", "C2", "C3"), strict=True):
                sel = [x for x in rows if x["study"] == what and x["law"] == name
                       and x["period_s"] == period]
                y = np.array([x["median_max_error_after_2s_m"] for x in sel])
                ax.semilogy([x["fraction"] for x in sel], np.minimum(y, 1e3), "o-", color=color,
                            label=LABELS[name] + (" (d = 0)" if name == "cthold"
                                                  and what == "latency" else ""))
            ax.set_title(f"{what}, T = {1e3 * period:g} ms")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("steady-state error [m]")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle("Figure 7: timing faults (medians over the loops; 1e3 m: diverged)")
    return fig


def write_tables(out: Path, rows: tuple[dict, ...] | None = None) -> None:
    """``timing.csv`` and ``timing.md`` in ``out``."""
    rows = study() if rows is None else rows
    write_csv(rows, out / "timing.csv", COLUMNS)
    write_markdown(rows, out / "timing.md",
                   "Timing faults on the paper scenario (docs/timing.md)", COLUMNS,
                   notes=f"Jitter: uniform in [-f T, f T], {LOOPS} loops with their own draws "
                         f"(seed {SEED}); latency: U_k reaches the plant at t_k + f T "
                         "(CT+Hold without its delay line). Medians of the steady-state error "
                         "after 2 s on the nominal grid and at the actual sample instants.")
