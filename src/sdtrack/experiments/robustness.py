"""The law on a vehicle it does not model: error against each mismatch (issue 21, Figure 8).

The paper's scenario (``z_d = (50 sin 2t, t)``, initial position error ``(10, 2)`` m) at
``T = 30 ms``, the law designed on the unicycle (1) and the loop integrating a *truth*
(:mod:`sdtrack.model.truth`) that differs from it by one mismatch:

* acceleration bias ``x3' = u1 + b`` (5 and 20 m/s^2), turn-rate bias ``x4' = u2 + b``
  (0.5 and 2 rad/s): ``perturb(Unicycle(), bias=...)``;
* speed drag ``x3' = u1 - x3 / tau`` (10 s and 1 s): ``perturb(Unicycle(), drag=...)``;
* first-order actuator lag on both inputs ``a_i' = (u_i - a_i) / tau`` (5, 10, 20 ms):
  ``perturb(Unicycle(), lag=tau)``, run as ``with_actuator_lag(Unicycle(), tau)`` (the same
  dynamics, its semi-analytic hold: :meth:`Mismatch.truth`).

The laws: the SD law (29)-(32) as written (RK4 estimator, gains 14 and 100); the same with
the causal input-disturbance observer (:mod:`sdtrack.laws.observer`), constant and ramp
models at gain 1; the lag-aware general SD law (lag rows only:
``FlatEstimatorPredictor(gains_from_poles([-7 +- 7.14j, -60]), estimator="exact")`` on the
model ``with_actuator_lag(Unicycle(), tau)``, which is then the truth: the law measures
its whole state, the actuator states ``u1_act``, ``u2_act`` beside the unicycle's);
SD + integral: the law with integral action on the flat error
(:mod:`sdtrack.laws.integral`), the extra pole :data:`INTEGRAL_POLE` (no input limits: the
loop has none); CT+Hold (delay 1) at ``T = 5 ms``, the baseline a user would otherwise pick.

Bias and drag rows (and the nominal row): 8 s runs (``N = round(8 / T)`` periods), max
position error at the samples for ``t >= 4 s``; lag rows: 4 s runs, ``t >= 2 s``. A loop the
engine flags as diverged is ``diverged``; one whose windowed error exceeds
:data:`LOST_M` is ``unstable`` (it has lost the track): neither is shown as a number.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from sdtrack.experiments.tables import write_csv
from sdtrack.laws import CTHold, DigitalController, EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.plants.actuated import with_actuator_lag
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.plots import panel_figure
from sdtrack.run.results import atomic_write_text
from sdtrack.run.simulate import simulate

PERIOD = 0.030
CTHOLD_PERIOD = 0.005
K1, K2 = 14.0, 100.0
INITIAL_ERROR = (10.0, 2.0)
LAG_AWARE_POLES = (-7 + 7.14j, -7 - 7.14j, -60.0)
OBSERVER_GAIN = 1.0
INTEGRAL_POLE = -10.0
"""The integral action's extra pole (1/s) in the column ``sd_integral`` (issue 21's)."""
LOST_M = 10.0
"""A windowed error beyond this (m) is reported as ``unstable``: on a reference of 50 m
amplitude the loop has lost the track (every stable cell of the table is below 4 m)."""

LAWS = ("sd", "sd_observer_constant", "sd_observer_ramp", "sd_integral", "lag_aware",
        "cthold_5ms")
LABELS = {"sd": "SD as written", "sd_observer_constant": "SD + observer, constant",
          "sd_observer_ramp": "SD + observer, ramp", "sd_integral": "SD + integral, pole -10",
          "lag_aware": "lag-aware SD", "cthold_5ms": "CT+Hold, T = 5 ms"}
COLUMNS = ("kind", "value", "unit", "law", "period_s", "t_end_s", "window_from_s",
           "max_error_m", "status")


@dataclass(frozen=True)
class Mismatch:
    """One row: how the truth differs from the unicycle the law is designed on."""

    kind: str  # "nominal" | "acceleration bias" | "turn-rate bias" | "speed drag" | "lag"
    value: float
    unit: str

    @property
    def horizon(self) -> tuple[float, float]:
        """``(t_end, window start)``: 4 s and 2 s for a lag, else 8 s and 4 s."""
        return (4.0, 2.0) if self.kind == "actuator lag" else (8.0, 4.0)

    @property
    def label(self) -> str:
        if self.kind == "nominal":
            return "nothing"
        return f"{self.kind} {self.value:g} {self.unit}"

    def truth(self) -> Any:
        """The truth plant (None: the model itself). A lag's truth is the lagged unicycle
        with its semi-analytic hold, ``with_actuator_lag(Unicycle(), tau)``: the dynamics of
        ``perturb(Unicycle(), lag=tau)``, one kernel for every ``tau`` (benchmarks/
        bench_truth.py: both holds within 1e-9 m of DOP853 per period)."""
        if self.kind == "acceleration bias":
            return perturb(Unicycle(), bias={"x3": self.value})
        if self.kind == "turn-rate bias":
            return perturb(Unicycle(), bias={"x4": self.value})
        if self.kind == "speed drag":
            return perturb(Unicycle(), drag={"x3": self.value})
        if self.kind == "actuator lag":
            return with_actuator_lag(Unicycle(), self.value * 1e-3)
        return None


MISMATCHES = (
    Mismatch("nominal", 0.0, ""),
    Mismatch("acceleration bias", 5.0, "m/s^2"),
    Mismatch("acceleration bias", 20.0, "m/s^2"),
    Mismatch("turn-rate bias", 0.5, "rad/s"),
    Mismatch("turn-rate bias", 2.0, "rad/s"),
    Mismatch("speed drag", 10.0, "s"),
    Mismatch("speed drag", 1.0, "s"),
    Mismatch("actuator lag", 5.0, "ms"),
    Mismatch("actuator lag", 10.0, "ms"),
    Mismatch("actuator lag", 20.0, "ms"),
)


def law(name: str, observer_gain: float = OBSERVER_GAIN) -> DigitalController | Any:
    """The law of column ``name`` (:data:`LAWS`)."""
    if name == "sd":
        return EstimatorPredictor(K1, K2, estimator="rk4")
    if name in ("sd_observer_constant", "sd_observer_ramp"):
        return EstimatorPredictor(K1, K2, estimator="rk4", observer=name.rsplit("_", 1)[1],
                                  observer_gain=observer_gain)
    if name == "sd_integral":
        return EstimatorPredictor(K1, K2, estimator="rk4", integral=INTEGRAL_POLE)
    if name == "cthold_5ms":
        return CTHold(K1, K2, delay=1)
    if name == "lag_aware":
        from sdtrack.laws.flat import FlatEstimatorPredictor, gains_from_poles

        return FlatEstimatorPredictor(gains=gains_from_poles(list(LAG_AWARE_POLES)),
                                      estimator="exact")
    raise ValueError(f"law must be one of {LAWS}, got {name!r}")


def applies(name: str, mismatch: Mismatch) -> bool:
    """The lag-aware law is a lag row's law only (its model is the lagged unicycle)."""
    return name != "lag_aware" or mismatch.kind == "actuator lag"


def run_cell(controller: Any, mismatch: Mismatch, period: float = PERIOD,
             lag_model: float | None = None) -> dict:
    """One loop of the scenario on ``mismatch``'s truth: ``max_error_m`` (None unless
    ``status`` is ``ok``). ``lag_model`` (s): the law's model is
    ``with_actuator_lag(Unicycle(), lag_model)`` (it measures the actuator states)."""
    ref = Sinusoid.paper()
    t_end, start = mismatch.horizon
    plant = Unicycle()
    x0 = ref.initial_state(INITIAL_ERROR)
    truth = mismatch.truth()
    if lag_model is not None:  # the law's model is the truth: no separate truth
        plant = with_actuator_lag(Unicycle(), lag_model)
        x0 = plant.beta(ref.derivatives(0.0)[:3][None])[0]
        x0[:2] += INITIAL_ERROR
    res = simulate(controller, ref, x0, period, round(t_end / period) * period, plant=plant,
                   truth=None if lag_model is not None else truth, keep="metrics",
                   steady_state_from=start)
    return _row(mismatch, period, float(res.metrics()["max_error_after_2s_m"]),
                bool(np.any(res.diverged)))


GROUPS = (("nominal", "acceleration bias", "turn-rate bias"), ("speed drag",),
          ("actuator lag",))
"""The rows a law runs as one batch (one kernel): each loop its own truth parameters."""


def group_truth(mismatches: tuple[Mismatch, ...]) -> Any:
    """One truth for a batch of rows of one group, a loop per row (:func:`perturb` with
    per-loop values): the biases (0 on the nominal row: the exact hold with ``u + 0``, the
    model's own bits), the drags, or the lags (the semi-analytic hold of
    :meth:`Mismatch.truth`, ``tau`` a runtime value per loop)."""
    kinds = {m.kind for m in mismatches}
    if kinds == {"speed drag"}:
        return perturb(Unicycle(), drag={"x3": np.array([m.value for m in mismatches])})
    if kinds == {"actuator lag"}:
        return perturb(Unicycle(), lag=np.array([m.value * 1e-3 for m in mismatches]))
    return perturb(Unicycle(), bias={
        state: np.array([m.value if m.kind == kind else 0.0 for m in mismatches])
        for state, kind in (("x3", "acceleration bias"), ("x4", "turn-rate bias"))})


def _row(mismatch: Mismatch, period: float, err: float, diverged: bool) -> dict:
    """A cell of the table: the mismatch, the run's horizon and window, its steady-state
    error and status (``ok``, ``unstable`` beyond :data:`LOST_M`, ``diverged``)."""
    t_end, start = mismatch.horizon
    status = ("diverged" if diverged or not np.isfinite(err)
              else "unstable" if err > LOST_M else "ok")
    return {"kind": mismatch.kind, "value": mismatch.value, "unit": mismatch.unit,
            "period_s": period, "t_end_s": t_end, "window_from_s": start,
            "max_error_m": err if status == "ok" else None, "status": status}


def run_group(controller: Any, mismatches: tuple[Mismatch, ...],
              period: float = PERIOD) -> list[dict]:
    """The rows of one group (:data:`GROUPS`, one horizon) in one ``simulate`` call, a loop
    per row on :func:`group_truth`: each row what :func:`run_cell` gives it alone."""
    ref = Sinusoid.paper()
    t_end, start = mismatches[0].horizon
    x0 = np.repeat(ref.initial_state(INITIAL_ERROR)[None], len(mismatches), axis=0)
    res = simulate(controller, ref, x0, period, round(t_end / period) * period,
                   truth=group_truth(mismatches), keep="metrics", steady_state_from=start)
    errs = np.asarray(res.metrics()["max_error_after_2s_m"], dtype=float)
    return [_row(m, period, float(err), bool(diverged))
            for m, err, diverged in zip(mismatches, errs, np.asarray(res.diverged), strict=True)]


@functools.lru_cache(maxsize=2)
def study(observer_gain: float = OBSERVER_GAIN) -> tuple[dict, ...]:
    """Every cell of the table: one row per (mismatch, law) that applies, in the order of
    :data:`MISMATCHES` then :data:`LAWS`. A law runs each group of rows (:data:`GROUPS`) as
    one batch, a kernel per group; the lag-aware law a call per lag (its model's ``tau`` is
    the row's). The batches run on a thread per core: on an empty kernel cache their
    kernels compile side by side (the compiler is a process of its own)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    def batch(name: str, rows: tuple[Mismatch, ...]) -> list[dict]:
        period = CTHOLD_PERIOD if name == "cthold_5ms" else PERIOD
        if name == "lag_aware":
            return [run_cell(law(name, observer_gain), m, period, m.value * 1e-3)
                    for m in rows]
        return run_group(law(name, observer_gain), rows, period)

    batches = [(name, rows) for name in LAWS for kinds in GROUPS
               if (rows := tuple(m for m in MISMATCHES if m.kind in kinds and applies(name, m)))]
    with ThreadPoolExecutor(max(1, os.cpu_count() or 1)) as pool:
        done = list(pool.map(lambda job: batch(*job), batches))
    cells = {(m, name): row for (name, rows), out in zip(batches, done, strict=True)
             for m, row in zip(rows, out, strict=True)}
    return tuple({"law": name, **cells[m, name]} for m in MISMATCHES for name in LAWS
                 if (m, name) in cells)


def cell_text(row: dict | None) -> str:
    """A table cell: the error in metres to 3 decimals, ``diverged``/``unstable``, or ``-``
    where the law does not apply."""
    if row is None:
        return "-"
    return f"{row['max_error_m']:.3f}" if row["status"] == "ok" else row["status"]


def markdown(rows: tuple[dict, ...]) -> str:
    """The wide table: a row per mismatch, a column per law (errors in m)."""
    by = {(r["kind"], r["value"], r["law"]): r for r in rows}
    lines = ["| truth differs from the law's model by | " + " | ".join(LABELS[n] for n in LAWS)
             + " |", "|---|" + "---|" * len(LAWS)]
    for m in MISMATCHES:
        cells = [cell_text(by.get((m.kind, m.value, n))) for n in LAWS]
        lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


NOTES = ("Paper scenario (z_d = (50 sin 2t, t), initial error (10, 2) m), T = 30 ms "
         "(CT+Hold: 5 ms). Max position error at the samples: nominal, bias and drag rows "
         "over t >= 4 s of 8 s runs; lag rows over t >= 2 s of 4 s runs. Observer gain 1. "
         "Lag-aware SD: poles (-7 +- 7.14j, -60), `exact` estimator, model "
         "with_actuator_lag(Unicycle(), tau), measuring the actuator states too. "
         f"SD + integral: extra pole {INTEGRAL_POLE:g} 1/s. "
         f"`unstable`: error beyond {LOST_M:g} m; `diverged`: the loop's state left the "
         "engine's bounds. See docs/robustness.md.")


def write_tables(out: Path, rows: tuple[dict, ...] | None = None) -> None:
    """``robustness.csv`` and ``robustness.md`` in ``out``."""
    rows = study() if rows is None else rows
    write_csv(rows, Path(out) / "robustness.csv", COLUMNS)
    atomic_write_text(Path(out) / "robustness.md",
                      f"# Error against each mismatch (m)\n\n{markdown(rows)}\n{NOTES}\n")


PANELS = (("acceleration bias", "acceleration bias b [m/s^2]"),
          ("turn-rate bias", "turn-rate bias b [rad/s]"),
          ("speed drag", "drag rate 1 / tau [1/s]"),
          ("actuator lag", "actuator lag tau [ms]"))


def figure(rows: tuple[dict, ...] | None = None) -> Figure:
    """Figure 8: error against each mismatch, a panel per kind, a line per law; an
    unstable or diverged loop is a cross near the panel's top edge (one height per law),
    not a number."""
    rows = study() if rows is None else rows
    fig, axes = panel_figure(2, 2, (11, 7))
    colors = dict(zip(LAWS, ("C0", "C1", "C2", "C5", "C4", "C3"), strict=True))
    for ax, (kind, xlabel) in zip(axes.ravel(), PANELS, strict=True):
        top = 20.0
        for i, name in enumerate(LAWS):
            sel = [r for r in rows if r["law"] == name
                   and (r["kind"] == kind or (r["kind"] == "nominal" and kind != "actuator lag"))]
            if not sel:
                continue
            x = np.array([1.0 / r["value"] if kind == "speed drag" and r["kind"] == kind
                          else r["value"] for r in sel])
            ok = np.array([r["status"] == "ok" for r in sel])
            y = np.array([r["max_error_m"] if r["status"] == "ok" else np.nan for r in sel])
            order = np.argsort(x)
            ax.semilogy(x[order], y[order], "o-", color=colors[name], label=LABELS[name])
            if not ok.all():
                ax.plot(x[~ok], np.full((~ok).sum(), top / 1.5 ** i), "x", color=colors[name],
                        ms=9, mew=2)  # one height per law: crosses do not hide each other
        ax.set_ylim(1e-2, top)
        ax.set_title(kind)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("max position error [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="lower right" if kind == "actuator lag" else "best")
    fig.suptitle("Figure 8: error against each mismatch, T = 30 ms "
                 "(x at the top: unstable or diverged)")
    return fig


EXAMPLE_LAG = 0.015
EXAMPLE_PERIODS = (0.030, 0.020, 0.010)
EXAMPLE_GAINS = (0.25, 0.5, 1.0)


def lag_example(tau: float = EXAMPLE_LAG) -> tuple[dict, ...]:
    """docs/robustness.md's worked example: a robot whose motors lag ``tau`` (s). The lag
    row's run (4 s, ``t >= 2 s``) for the SD law as written, with the constant observer at
    each gain of :data:`EXAMPLE_GAINS`, and the lag-aware SD law, at each period of
    :data:`EXAMPLE_PERIODS`; CT+Hold at 5 ms beside them."""
    m = Mismatch("actuator lag", 1e3 * tau, "ms")
    rows = []
    for period in EXAMPLE_PERIODS:
        cells = [("sd", None, law("sd"), None)]
        cells += [("sd_observer_constant", g, law("sd_observer_constant", g), None)
                  for g in EXAMPLE_GAINS]
        cells.append(("lag_aware", None, law("lag_aware"), tau))
        for name, gain, controller, lag in cells:
            rows.append({"law": name, "observer_gain": gain,
                         **run_cell(controller, m, period, lag)})
    rows.append({"law": "cthold_5ms", "observer_gain": None,
                 **run_cell(law("cthold_5ms"), m, CTHOLD_PERIOD)})
    return tuple(rows)


def example_markdown(rows: tuple[dict, ...]) -> str:
    """The worked example's table: a row per law, a column per period (errors in m)."""
    periods = sorted({r["period_s"] for r in rows if r["law"] != "cthold_5ms"}, reverse=True)
    lines = ["| law | " + " | ".join(f"T = {1e3 * p:g} ms" for p in periods) + " |",
             "|---|" + "---|" * len(periods)]
    keys = dict.fromkeys((r["law"], r["observer_gain"]) for r in rows
                         if r["law"] != "cthold_5ms")
    for name, gain in keys:
        label = LABELS[name] + ("" if gain is None else f", gain {gain:g}")
        cells = [cell_text(next(r for r in rows if r["law"] == name
                                and r["observer_gain"] == gain and r["period_s"] == p))
                 for p in periods]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    ct = next(r for r in rows if r["law"] == "cthold_5ms")
    lines.append(f"| CT+Hold at its own T = 5 ms | {cell_text(ct)} | | |")
    return "\n".join(lines) + "\n"
