"""Steady-state error against the sample period: Proposition 1's O(T^2) claim, measured.

For each period ``T`` the paper scenario is simulated with the SD law and with CT+Hold; the
steady-state error is ``max_{t_k >= 2 s} |z(t_k) - z_d(t_k)|``. The convergence order is the
least-squares slope of ``log(error)`` against ``log(T)`` for the SD law (Proposition 1: 2 for
an estimator of order ``q >= 2``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.experiments.paper import (
    PAPER_INITIAL_ERROR,
    PAPER_K1,
    PAPER_K2,
    PAPER_T_END,
    paper_horizon,
)
from sdtrack.experiments.tables import write_csv, write_markdown
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.metrics import STEADY_STATE_FROM, fit_loglog_slope
from sdtrack.run.plots import save_figure
from sdtrack.run.simulate import simulate

DEFAULT_PERIODS = tuple(
    p / 1000 for p in (1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 35, 40)
)
CONVERGENCE_COLUMNS = ("controller", "estimator", "period_s", "max_error_after_2s_m",
                       "steady_state_from_s", "rms_error_m", "diverged")


def steady_state_errors(
    periods: Sequence[float],
    controller: str = "sd",
    estimator: str = "rk4",
    progress: Callable[[str], None] | None = None,
) -> np.ndarray:
    """Steady-state error of the paper scenario for each period (s)."""
    ref = Sinusoid.paper()
    x0 = ref.initial_state(PAPER_INITIAL_ERROR)
    out = []
    for t in periods:
        if progress:
            progress(f"{controller} T = {1e3 * t:g} ms")
        if controller == "sd":
            ctrl = EstimatorPredictor(PAPER_K1, PAPER_K2, estimator=estimator)
        elif controller == "cthold":
            ctrl = CTHold(PAPER_K1, PAPER_K2, delay=1)
        else:
            raise ParameterError(f"controller must be 'sd' or 'cthold', got {controller!r}")
        res = simulate(ctrl, ref, x0, t, paper_horizon(t))
        out.append(float(res.metrics()["max_error_after_2s_m"]))
    return np.asarray(out)


def check_periods(
    periods: Sequence[float],
    fit_range: tuple[float, float] = (0.001, 0.040),
    option: str = "periods",
    unit: str = "s",
    given: str | None = None,
) -> np.ndarray:
    """The sample periods of a convergence study, sorted, or an error naming ``option``.

    Parameters
    ----------
    periods : sequence of float
        The periods (s).
    fit_range : (float, float)
        The periods (s) the slope is fitted over: at least two must lie in it.
    option, unit : str
        How the caller names the periods and their unit in messages (``"--periods-ms"``,
        ``"ms"`` for the command line; ``"s"`` or ``"ms"``).
    given : str, optional
        The value as the caller gave it, echoed in messages (default: the periods in
        ``unit``).

    Returns
    -------
    array
        The periods (s), sorted.

    Raises
    ------
    ParameterError
        Fewer than two periods, a period not finite or not > 0, two equal periods, fewer
        than two in ``fit_range``, or one longer than half the steady-state window of the
        paper's run.
    """
    scale = {"s": 1.0, "ms": 1e3}[unit]
    values = np.asarray(periods, float).ravel()
    shown = given if given is not None else repr([float(f"{scale * p:.12g}") for p in values])
    got = f"got {shown}" + (f" {unit}" if given is None else "")
    if values.size < 2 or np.any(~np.isfinite(values)) or np.any(values <= 0):
        raise ParameterError(f"{option} must be at least two finite periods > 0 ({unit}), "
                             f"{got}")
    values = np.sort(values)
    if np.unique(values).size != values.size:
        raise ParameterError(f"{option}: periods must be distinct (a slope needs two), {got}")
    fit = values[(values >= fit_range[0] - 1e-12) & (values <= fit_range[1] + 1e-12)]
    if np.unique(fit).size < 2:
        raise ParameterError(f"{option}: at least two periods must lie in the fit range "
                             f"[{scale * fit_range[0]:g}, {scale * fit_range[1]:g}] {unit}, "
                             f"{got}")
    longest = (PAPER_T_END - STEADY_STATE_FROM) / 2
    if values[-1] > longest:
        raise ParameterError(f"{option}: periods must be at most {scale * longest:g} {unit} "
                             f"(two samples in the steady-state window after "
                             f"{STEADY_STATE_FROM:g} s of the {PAPER_T_END:g} s run), {got}")
    return values


def convergence_study(
    out: Path,
    periods: Sequence[float] = DEFAULT_PERIODS,
    estimator: str = "rk4",
    fit_range: tuple[float, float] = (0.001, 0.040),
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run the study; write ``convergence.csv``, ``convergence.md`` and
    ``convergence.{png,pdf}`` into ``out``. Returns the fitted slope and the rows.

    The periods are checked by :func:`check_periods`. The slope is fitted on the periods
    within ``fit_range`` (default: 1 ms ... 40 ms). At
    1 ms the SD error (~7e-5 m) is still ten times the CT loop's own residual transient at
    t = 2 s (~7e-6 m), so it does not bias the fit.
    """
    from sdtrack.validation import check_run_size

    periods = check_periods(periods, fit_range)
    for t in periods:
        check_run_size(1, max(round(PAPER_T_END / t), 1), 4, 2,
                       what=f"convergence at T = {t:g} s",
                       way_out="longer sample periods (--periods-ms)")
    out = Path(out)
    sd = steady_state_errors(periods, "sd", estimator, progress)
    ch = steady_state_errors(periods, "cthold", progress=progress)
    sel = (periods >= fit_range[0] - 1e-12) & (periods <= fit_range[1] + 1e-12)
    slope = fit_loglog_slope(periods[sel], sd[sel])
    rows = []
    for name, errs in (("sd", sd), ("cthold", ch)):
        for t, e in zip(periods, errs, strict=True):
            rows.append({"controller": name, "estimator": estimator if name == "sd" else "",
                         "period_s": float(t), "max_error_after_2s_m": float(e),
                         "steady_state_from_s": STEADY_STATE_FROM,
                         "diverged": not np.isfinite(e)})
    write_csv(rows, out / "convergence.csv", (*CONVERGENCE_COLUMNS[:5], "diverged"))
    write_markdown(
        rows, out / "convergence.md", "Steady-state error against the sample period",
        CONVERGENCE_COLUMNS[:5],
        notes=f"Fitted log-log slope of the SD error over T in [{fit_range[0] * 1e3:g}, "
              f"{fit_range[1] * 1e3:g}] ms: **{slope:.3f}** (Proposition 1: 2).",
    )
    fig, ax = plt.subplots(figsize=(6.5, 5))
    ax.loglog(periods * 1e3, sd, "o-", label=f"SD ({estimator}), slope {slope:.2f}")
    ax.loglog(periods * 1e3, np.where(np.isfinite(ch), ch, np.nan), "s-", color="C3",
              label="CT+Hold (delay 1)")
    c = sd[sel][-1] / periods[sel][-1] ** 2
    ax.loglog(periods * 1e3, c * periods**2, "k:", lw=1, label="O(T²)")
    ax.set_xlabel("sample period T [ms]")
    ax.set_ylabel(f"max error for t ≥ {STEADY_STATE_FROM:g} s [m]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Steady-state tracking error against T")
    save_figure(fig, out / "convergence")
    return {"slope": slope, "rows": rows}
