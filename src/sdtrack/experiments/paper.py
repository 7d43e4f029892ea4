"""The paper's experiment (Section IV): runs, Figures 2-4 and the metrics table.

Reference ``z_d(t) = (50 sin 2t, t)``, ``t in [0, 4] s``; initial position error
``(10, 2)``, speed and heading on the reference; gains ``k1 = 14``, ``k2 = 100``. Runs: the
CT law (27), the SD law (29)-(32) with RK4 at T = 30 ms and 5 ms, CT+Hold (delay 1) at
T = 30 ms and 5 ms. A digital run has ``N = round(4 / T)`` periods (docs/conventions.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.engine.c_build import auto_engine
from sdtrack.errors import ParameterError
from sdtrack.experiments.tables import metrics_row, write_csv, write_markdown
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.fixed.formats import DEFAULT_MARGIN, TypeTable, autoscale, load_type_table
from sdtrack.laws import ContinuousLaw, CTHold, DigitalController, EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.plots import panel_figure, save_figure
from sdtrack.run.results import SimulationResult
from sdtrack.run.simulate import record_ranges, simulate, simulate_continuous

PAPER_T_END = 4.0
PAPER_INITIAL_ERROR = (10.0, 2.0)
PAPER_K1, PAPER_K2 = 14.0, 100.0
CT_OUTPUT_PERIOD = 0.005


def paper_horizon(period: float, t_end: float = PAPER_T_END) -> float:
    """``N T`` with ``N = round(t_end / T)`` (docs/conventions.md): 3.99 s at T = 30 ms."""
    return round(t_end / period) * period


@dataclass(frozen=True)
class RunSpec:
    controller: str  # "ct" | "sd" | "cthold"
    period: float | None
    word_length: int | None = None  # None: float64

    @property
    def tag(self) -> str:
        if self.period is None:
            return "ct"
        tag = f"{self.controller}_T{1e3 * self.period:g}ms"
        return tag if self.word_length is None else f"{tag}_fixed{self.word_length}"


PAPER_RUNS = (
    RunSpec("ct", None),
    RunSpec("sd", 0.030),
    RunSpec("sd", 0.005),
    RunSpec("cthold", 0.030),
    RunSpec("cthold", 0.005),
    RunSpec("sd", 0.030, 16),
    RunSpec("cthold", 0.030, 16),
)


def paper_controller(controller: str) -> DigitalController:
    """The paper's SD law (RK4 estimator) or CT+Hold (delay 1), gains 14 and 100."""
    if controller == "sd":
        return EstimatorPredictor(PAPER_K1, PAPER_K2, estimator="rk4")
    if controller == "cthold":
        return CTHold(PAPER_K1, PAPER_K2, delay=1)
    raise ParameterError(f"controller must be 'sd' or 'cthold', got {controller!r}")


def paper_type_table(controller: str, word_length: int = 16, period: float = 0.030,
                     margin: float = DEFAULT_MARGIN) -> TypeTable:
    """The autoscaled type table of a law on the paper scenario: ranges recorded from its
    own float64 run at ``period``, best precision for ``word_length`` with ``margin``.
    The shipped 16-bit tables (``sdtrack/data/paper_*_16bit.toml``) are these."""
    ref = Sinusoid.paper()
    ranges = record_ranges(paper_controller(controller), ref,
                           ref.initial_state(PAPER_INITIAL_ERROR), period,
                           paper_horizon(period))
    return autoscale(ranges, word_length, margin)


def shipped_type_table(controller: str) -> TypeTable:
    """The default 16-bit table shipped for the paper scenario."""
    path = resources.files("sdtrack") / "data" / f"paper_{controller}_16bit.toml"
    with resources.as_file(path) as p:
        return load_type_table(p)


def run(spec: RunSpec, t_end: float = PAPER_T_END) -> SimulationResult:
    """Simulate one of the paper's runs (16-bit runs use the shipped tables)."""
    ref = Sinusoid.paper()
    x0 = ref.initial_state(PAPER_INITIAL_ERROR)
    if spec.period is None:
        return simulate_continuous(ref, x0, paper_horizon(CT_OUTPUT_PERIOD, t_end),
                                   law=ContinuousLaw(PAPER_K1, PAPER_K2),
                                   output_period=CT_OUTPUT_PERIOD, label="CT")
    ctrl = paper_controller(spec.controller)
    name = "SD (proposed)" if spec.controller == "sd" else "CT+Hold"
    label = f"{name}, T = {1e3 * spec.period:g} ms"
    arithmetic = None
    if spec.word_length is not None:
        table = (shipped_type_table(spec.controller) if spec.word_length == 16
                 else paper_type_table(spec.controller, spec.word_length, spec.period))
        arithmetic = FixedPoint(table)
        label += f", {spec.word_length}-bit fixed point"
    return simulate(ctrl, ref, x0, spec.period, paper_horizon(spec.period, t_end),
                    arithmetic=arithmetic, label=label)


def figure2(runs: dict[str, SimulationResult]):
    """Position of the UAV: (a) proposed and (b) CT+Hold, at T = 30 ms."""
    fig, axes = panel_figure(1, 2, (11, 5))
    for ax, key, title in ((axes[0], "sd_T30ms", "(a) proposed SD"),
                           (axes[1], "cthold_T30ms", "(b) CT+Hold")):
        runs["ct"].plot("position", ax=ax, color="0.6", lw=1.0)
        ax.lines[-1].remove()  # keep one reference line
        runs[key].plot("position", ax=ax, color="C0" if key.startswith("sd") else "C3")
        ax.set_title(f"{title}, T = 30 ms")
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle("Figure 2: position of the UAV")
    return fig


def figure3(runs: dict[str, SimulationResult]):
    """Speed and heading: (a) proposed at 30 ms, (b) CT+Hold at 5 ms and 30 ms."""
    fig, axes = panel_figure(2, 2, (11, 7), sharex=True)
    cols = (("(a) proposed SD", ("sd_T30ms",)), ("(b) CT+Hold", ("cthold_T5ms", "cthold_T30ms")))
    for c, (title, keys) in enumerate(cols):
        for r, kind in enumerate(("speed", "heading")):
            ax = axes[r, c]
            runs["ct"].plot(kind, ax=ax, color="0.6", lw=1.0)
            for key in keys:
                runs[key].plot(kind, ax=ax)
            ax.legend(loc="upper right", fontsize=8)
        axes[0, c].set_title(title)
    fig.suptitle("Figure 3: speed and orientation")
    return fig


def figure4(runs: dict[str, SimulationResult]):
    """Discrete-time control signals at T = 30 ms."""
    fig, axes = panel_figure(2, 2, (11, 6), sharex=True)
    for c, (key, title) in enumerate((("sd_T30ms", "(a) proposed SD"),
                                      ("cthold_T30ms", "(b) CT+Hold"))):
        runs[key].plot("inputs", ax=axes[:, c], color="C0" if c == 0 else "C3")
        axes[0, c].set_title(f"{title}, T = 30 ms")
        for ax in axes[:, c]:
            ax.grid(True, alpha=0.3)
    fig.suptitle("Figure 4: discrete-time control signals, T = 30 ms")
    return fig


def figure5(runs: dict[str, SimulationResult]):
    """Position with 16-bit fixed-point laws at T = 30 ms: (a) proposed, (b) CT+Hold."""
    fig, axes = panel_figure(1, 2, (11, 5))
    for ax, ctrl, title in ((axes[0], "sd", "(a) proposed SD"), (axes[1], "cthold",
                                                                 "(b) CT+Hold")):
        runs[f"{ctrl}_T30ms"].plot("position", ax=ax, color="0.65", lw=1.0,
                                   label=runs[f"{ctrl}_T30ms"].label + " (float64)")
        ax.lines[-1].remove()
        runs[f"{ctrl}_T30ms_fixed16"].plot("position", ax=ax,
                                           color="C0" if ctrl == "sd" else "C3")
        ax.set_title(f"{title}, T = 30 ms, 16-bit fixed point")
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle("Figure 5: position of the UAV, 16-bit fixed-point laws")
    return fig


def figure6(runs: dict[str, SimulationResult]):
    """Speed and heading with 16-bit fixed-point laws at T = 30 ms."""
    fig, axes = panel_figure(2, 2, (11, 7), sharex=True)
    for c, (ctrl, title) in enumerate((("sd", "(a) proposed SD"), ("cthold", "(b) CT+Hold"))):
        for r, kind in enumerate(("speed", "heading")):
            ax = axes[r, c]
            runs["ct"].plot(kind, ax=ax, color="0.6", lw=1.0)
            runs[f"{ctrl}_T30ms_fixed16"].plot(kind, ax=ax, color="C0" if c == 0 else "C3")
            ax.legend(loc="upper right", fontsize=8)
        axes[0, c].set_title(f"{title}, T = 30 ms, 16 bits")
    fig.suptitle("Figure 6: speed and orientation, 16-bit fixed-point laws")
    return fig


def figure7(runs: dict[str, SimulationResult]):
    """Timing faults: error against jitter and against latency, SD (with and without
    timestamps) and CT+Hold at 30 ms and 5 ms (:mod:`sdtrack.experiments.timing_study`)."""
    from sdtrack.experiments import timing_study

    return timing_study.figure()


def figure8(runs: dict[str, SimulationResult]):
    """Mismatch between the truth and the law's model: error against each mismatch
    (:mod:`sdtrack.experiments.robustness`)."""
    from sdtrack.experiments import robustness

    return robustness.figure()


PAPER_FIGURES = {"figure2": figure2, "figure3": figure3, "figure4": figure4,
                 "figure5": figure5, "figure6": figure6, "figure7": figure7,
                 "figure8": figure8}


def draw_figure(name: str, runs: dict[str, SimulationResult], out: Path) -> str:
    """Draw the figure ``name`` of ``runs`` and save it as ``out/name.{png,pdf}``."""
    save_figure(PAPER_FIGURES[name](runs), out / name)
    return name


def draw_timing_figure(rows: tuple[dict, ...], out: Path) -> str:
    """Figure 7 of the timing study's ``rows``."""
    from sdtrack.experiments import timing_study

    save_figure(timing_study.figure(rows), out / "figure7")
    return "figure7"


def timing_study_figure(out: Path) -> tuple[dict, ...]:
    """The timing study's rows, with its Figure 7 drawn into ``out`` (one job for a worker:
    the figure starts as soon as the rows exist)."""
    from sdtrack.experiments import timing_study

    rows = timing_study.study()
    draw_timing_figure(rows, out)
    return rows


def robustness_figure(out: Path) -> tuple[dict, ...]:
    """The robustness table's rows, with its Figure 8 drawn into ``out`` (one job for a
    worker, as :func:`timing_study_figure`)."""
    from sdtrack.experiments import robustness

    rows = robustness.study()
    save_figure(robustness.figure(rows), out / "figure8")
    return rows


FIGURE_RUNS = {"figure2": ("ct", "sd_T30ms", "cthold_T30ms"),
               "figure3": ("ct", "sd_T30ms", "cthold_T5ms", "cthold_T30ms"),
               "figure4": ("sd_T30ms", "cthold_T30ms"),
               "figure5": ("sd_T30ms", "cthold_T30ms", "sd_T30ms_fixed16",
                           "cthold_T30ms_fixed16"),
               "figure6": ("ct", "sd_T30ms_fixed16", "cthold_T30ms_fixed16")}
"""The runs each of Figures 2-6 draws (what a worker process is sent)."""


@dataclass
class _Job:
    """One job of :class:`Workers`: its future in the pool (None: run here)."""

    future: Any
    fn: Callable
    args: tuple

    def result(self) -> Any:
        if self.future is not None:
            from concurrent.futures.process import BrokenProcessPool

            try:
                return self.future.result()
            except (BrokenProcessPool, OSError):  # the worker died: run it here
                pass
        return self.fn(*self.args)

    def settle(self) -> None:
        """Cancel the job if it has not started, else wait for it to end (its outcome
        ignored): on a failure, no worker may still write into the output folder when the
        caller removes it."""
        if self.future is not None and not self.future.cancel():
            from concurrent.futures import wait

            wait([self.future])


PRELOAD = ("scipy.linalg", "scipy.integrate", "matplotlib.backends.backend_agg",
           "matplotlib.backends.backend_pdf")
"""Modules the workers' jobs import (the CT run's DOP853, the figures' PNG and PDF writers):
imported before the fork, so that the workers inherit them instead of each importing them
again (about 0.2 s of one core per worker)."""


class Workers:
    """Work handed to other processes where that pays: on Linux with two cores or more, a
    pool of forked workers (a figure is about half a second of text layout and encoding,
    the CT run a DOP853 integration, and they are independent of each other); elsewhere
    each job runs at once, in this process. Use as a context manager; ``submit(fn, *args)``
    returns a job whose ``result()`` is ``fn(*args)``: if the pool breaks (a worker killed),
    the job runs again here instead."""

    def __init__(self) -> None:
        import gc
        import os
        import sys

        self.pool = None
        self.frozen = False
        self.jobs: list[_Job] = []
        if (os.cpu_count() or 1) >= 2 and sys.platform.startswith("linux"):
            import importlib
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            for name in PRELOAD:  # once here, not once in each worker
                importlib.import_module(name)
            # What is imported so far outlives the pool: out of the collector's way while the
            # pool works, it is not walked by every full collection, in this process and in
            # the workers, and forked pages stay shared (the use gc.freeze's documentation
            # gives: freeze right before a fork). Unfrozen on exit.
            gc.freeze()
            self.frozen = True

            self.pool = ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork"))
            try:  # fork both workers now, before this process starts any thread
                self.pool.submit(int).result()
            except (OSError, RuntimeError):  # no fork here (limits of a container): no pool
                self.pool.shutdown(wait=False, cancel_futures=True)
                self.pool = None

    def submit(self, fn: Callable, *args) -> _Job:
        fut = None
        if self.pool is not None:
            from concurrent.futures.process import BrokenProcessPool

            try:
                fut = self.pool.submit(fn, *args)
            except (BrokenProcessPool, OSError):
                fut = None
        job = _Job(fut, fn, args)
        self.jobs.append(job)
        return job

    def settle(self) -> None:
        """:meth:`_Job.settle` every job submitted so far."""
        for job in self.jobs:
            job.settle()

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, *exc) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=exc[0] is None, cancel_futures=exc[0] is not None)
        if self.frozen:  # back to the collector (a library caller's process goes on)
            import gc

            gc.unfreeze()


def _prebuild_c():
    """Start compiling every C library ``reproduce`` needs, one compiler per core (each
    takes a fraction of a second; one after the other they would add seconds)."""
    from sdtrack.engine import c_kernel, c_predictive, c_schedule
    from sdtrack.experiments import predictive, timing_study
    from sdtrack.laws.predictive import PredictiveSD
    from sdtrack.laws.steering import SteeringSD

    laws = [paper_controller("sd"), paper_controller("cthold"), timing_study.law("sd_ts"),
            timing_study.law("cthold", True),
            SteeringSD(predictive.LIMIT_SETS[1], predictive.V_MIN)]
    laws += [PredictiveSD(h) for h in predictive.HORIZONS]  # one program per horizon
    jobs: list = [(law, Unicycle(), None) for law in laws]
    jobs += [(paper_controller(c), Unicycle(), FixedPoint(shipped_type_table(c)))
             for c in ("sd", "cthold")]
    return c_kernel.prebuild([c_predictive.solver_library, c_schedule.library, *jobs])


def reproduce(out: Path, progress: Callable[[str], None] | None = None,
              workers: Workers | None = None) -> list[dict]:
    """Run the paper's experiment and write everything into ``out``.

    Writes ``figure2.{png,pdf}`` ... ``figure7.*``, ``metrics.csv``, ``metrics.md``,
    ``runs/<tag>.csv`` (one per run), the timing-fault table ``timing.csv``/``timing.md``, the
    mismatch table ``robustness.csv``/``robustness.md`` (Figure 8, docs/robustness.md) and
    the predictive law's ``predictive.md`` and ``figure_predictive.*``. Returns the metric
    rows.

    The work is a pipeline over two processes (:class:`Workers`; given, or made here): the
    CT run starts in a worker, each figure is handed to one as soon as its runs exist, and
    this process goes on with the digital runs, the timing study and the predictive study
    meanwhile. A caller that starts threads (a progress display) makes the workers first:
    they fork when made.
    """
    from contextlib import ExitStack

    from sdtrack.engine.c_predictive import c_required
    from sdtrack.experiments import predictive, robustness, timing_study

    problem = c_required()  # before any work or file: the predictive study needs C
    if problem:
        raise ParameterError(f"sdtrack reproduce runs the predictive law's study "
                             f"(docs/predictive.md): {problem}")
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    runs: dict[str, SimulationResult] = {}
    rows: dict[str, dict] = {}
    figures = []

    def note(what: str) -> None:
        if progress:
            progress(what)

    def keep(spec: RunSpec, res: SimulationResult) -> None:
        runs[spec.tag] = res
        rel = f"runs/{spec.tag}.csv"
        res.to_csv(out / rel)
        extra: dict = {"estimator": "rk4"} if spec.controller == "sd" else (
            {"delay": 1} if spec.controller == "cthold" else {})
        rows[spec.tag] = metrics_row(res, rel, **extra)
        note(f"simulated {spec.tag}")

    with ExitStack() as stack:  # on the way out: the workers joined
        if workers is None:
            workers = stack.enter_context(Workers())
        pool = workers

        def settle_on_error(kind, *_) -> bool:  # a failure: no job may go on writing into out
            if kind is not None:
                pool.settle()
            return False

        stack.push(settle_on_error)
        ct = workers.submit(run, PAPER_RUNS[0])
        if auto_engine() == "c":  # what is missing compiled now, one compiler per core, so
            _prebuild_c().shutdown(wait=True)  # that no two processes build one library
        study = workers.submit(timing_study_figure, out)
        mismatch = workers.submit(robustness_figure, out)
        for spec in PAPER_RUNS[1:]:
            keep(spec, run(spec))
        drawn: set[str] = set()

        def draw_ready() -> None:  # every figure whose runs exist, to a worker
            for name, needs in FIGURE_RUNS.items():
                if name not in drawn and all(k in runs for k in needs):
                    drawn.add(name)
                    figures.append(workers.submit(draw_figure, name,
                                                  {k: runs[k] for k in needs}, out))

        draw_ready()  # those without the CT run, while a worker integrates it
        keep(PAPER_RUNS[0], ct.result())
        draw_ready()
        write_csv([rows[s.tag] for s in PAPER_RUNS], out / "metrics.csv")
        write_markdown(
            [rows[s.tag] for s in PAPER_RUNS],
            out / "metrics.md",
            "Paper experiment: z_d = (50 sin 2t, t), initial error (10, 2) m, k1 = 14, k2 = 100",
            notes=(
                "Errors are |z(t_k) - z_d(t_k)| at the sampling instants (CT: every 5 ms); "
                "`max_error_after_2s_m` is the steady-state figure. CT+Hold has a one-period "
                "delay; SD uses one RK4 step as estimator. `fixed16` rows run the laws bit-true "
                "in 16-bit fixed point (shipped type tables, autoscaled from the float runs); "
                "`overflow_count` is the number of saturated values."
            ),
        )
        # issue 12, beyond the paper; its figure drawn here while the workers draw theirs
        predictive.write_outputs(out, progress)
        timing_study.write_tables(out, study.result())
        note("wrote figure7")
        robustness.write_tables(out, mismatch.result())
        note("wrote figure8")
        for fut in figures:
            note(f"wrote {fut.result()}")
    return [rows[s.tag] for s in PAPER_RUNS]


def summary(rows: list[dict]) -> str:
    """A short plain-text verdict on the paper's claims."""
    by = {(r["controller"], r["period_s"]): r for r in rows if r["arithmetic"] == "float64"}
    fx = {r["controller"]: r["max_error_after_2s_m"] for r in rows
          if r["arithmetic"] != "float64"}
    sd = by[("sd", 0.030)]["max_error_after_2s_m"]
    ch = by[("cthold", 0.030)]["max_error_after_2s_m"]
    ch5 = by[("cthold", 0.005)]["max_error_after_2s_m"]
    return (
        f"SD at 30 ms: steady-state error {sd:.3f} m; CT+Hold at 30 ms: "
        f"{ch if np.isfinite(ch) else float('inf'):.3g} m "
        f"({'does not track' if ch > 1.0 else 'tracks'}); CT+Hold at 5 ms: {ch5:.3f} m; "
        f"16-bit fixed point at 30 ms: SD {fx.get('sd', float('nan')):.3f} m, "
        f"CT+Hold {fx.get('cthold', float('nan')):.3g} m"
    )
