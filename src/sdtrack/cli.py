"""The ``sdtrack`` command line: ``reproduce``, ``simulate``, ``convergence``."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from sdtrack import __version__
from sdtrack.errors import SdtrackError

app = typer.Typer(
    name="sdtrack",
    help="Sampled-data trajectory tracking of differentially flat systems "
    "(the causal estimator-predictor of Léchevin, Rabbath, Tsourdos and White).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console(stderr=True, soft_wrap=True)
out_console = Console(soft_wrap=True)

OutOption = Annotated[
    Path, typer.Option("--out", "-o", help="Output folder (created if missing).")
]


@contextmanager
def _progress(total: int, what: str) -> Iterator[Callable[[str], None]]:
    with Progress(
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    ) as prog:
        task = prog.add_task(what, total=total)

        def step(msg: str) -> None:
            prog.update(task, description=msg, advance=1)  # silent when not a terminal

        yield step


def _fail(err: Exception) -> None:
    console.print(f"[bold red]error:[/bold red] {err}", highlight=False)
    raise typer.Exit(code=2)


def _metrics_table(rows: list[dict], title: str) -> Table:
    table = Table(title=title)
    cols = ("controller", "period_s", "arithmetic", "max_error_after_2s_m", "rms_error_m",
            "max_abs_u1", "max_abs_u2", "min_speed")
    heads = ("law", "T [s]", "arith", "err t>=2s [m]", "rms err [m]", "max|u1|", "max|u2|",
             "min V")
    for h in heads:
        table.add_column(h, justify="right")
    for r in rows:
        table.add_row(*(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    return table


def _version(value: bool) -> None:
    if value:
        out_console.print(f"sdtrack {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Show version.")
    ] = False,
) -> None:
    """Sampled-data trajectory tracking of differentially flat systems."""


@app.command()
def reproduce(out: OutOption = Path("results")) -> None:
    """Reproduce the paper: CT, SD and CT+Hold at T = 30 and 5 ms; Figures 2-4, metrics, runs."""
    from sdtrack.experiments.paper import PAPER_FIGURES, PAPER_RUNS, summary
    from sdtrack.experiments.paper import reproduce as run_paper

    try:
        with _progress(len(PAPER_RUNS) + len(PAPER_FIGURES), "paper experiment") as step:
            rows = run_paper(out, step)
    except (SdtrackError, OSError) as err:
        _fail(err)
    out_console.print(_metrics_table(rows, "Paper experiment (float64)"))
    out_console.print(summary(rows))
    out_console.print(f"Wrote figures, metrics.csv, metrics.md and runs/ to {out}")


@app.command()
def simulate(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (see examples/).")],
    out: OutOption = Path("results"),
) -> None:
    """Simulate one scenario from a TOML file; write its CSV, metrics and plots."""
    import matplotlib.pyplot as plt

    from sdtrack.experiments.tables import metrics_row, write_csv, write_markdown
    from sdtrack.plots import save_figure
    from sdtrack.scenario import load_scenario, run_scenario

    try:
        sc = load_scenario(scenario)
        res = run_scenario(sc, scenario.parent)
        rel = f"{sc.name}.csv"
        res.to_csv(out / rel)
        extra = {"estimator": sc.controller.estimator} if sc.controller.kind == "sd" else {}
        if sc.controller.kind == "cthold":
            extra["delay"] = sc.controller.delay
        row = metrics_row(res, rel, sc.steady_state_from, **extra)
        write_csv([row], out / f"{sc.name}.metrics.csv")
        write_markdown([row], out / f"{sc.name}.metrics.md", f"Scenario {sc.name}")
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        res.plot("position", ax=axes[0, 0])
        res.plot("error", ax=axes[0, 1])
        res.plot("inputs", ax=axes[1, :])
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"Scenario {sc.name}")
        save_figure(fig, out / sc.name)
    except (SdtrackError, OSError) as err:
        _fail(err)
    out_console.print(_metrics_table([row], f"Scenario {sc.name}"))
    for ev in res.events:
        console.print(f"[yellow]note:[/yellow] {ev}")
    out_console.print(
        f"Wrote {rel}, {sc.name}.metrics.csv, {sc.name}.metrics.md and {sc.name}.png to {out}"
    )


@app.command()
def convergence(
    out: OutOption = Path("results"),
    estimator: Annotated[
        str, typer.Option(help="SD estimator: rk1..rk5, exact or ideal.")
    ] = "rk4",
    periods_ms: Annotated[
        str | None,
        typer.Option("--periods-ms", help="Comma-separated sample periods in ms "
                     "(default 1 ... 40 ms)."),
    ] = None,
    plant: Annotated[
        str | None,
        typer.Option(help="Measure a plant's orders instead (unicycle, curvature_unicycle, "
                     "car): estimator one-step slopes for q = 1..5, closed-loop slopes."),
    ] = None,
) -> None:
    """Steady-state error of SD and CT+Hold against T; fitted O(T^2) slope; CSV and plot."""
    from sdtrack.errors import ParameterError
    from sdtrack.estimators import get_estimator
    from sdtrack.experiments.convergence import DEFAULT_PERIODS, convergence_study

    if plant is not None:
        from sdtrack.experiments.plant_convergence import plant_convergence
        from sdtrack.systems import get_plant

        try:
            get_plant(plant)
            with _progress(10, f"convergence of {plant}") as step:
                res = plant_convergence(plant, out, progress=step)
        except (SdtrackError, OSError) as err:
            _fail(err)
        table = Table(title=f"Measured orders: {plant}")
        for h in ("quantity", "method", "expected", "slope"):
            table.add_column(h)
        for r in res["rows"]:
            table.add_row(r["quantity"], r["method"], r["expected"], f"{r['slope']:.2f}")
        out_console.print(table)
        name = get_plant(plant).name
        out_console.print(f"Wrote convergence_{name}.csv, .md and .png to {out}")
        return
    try:
        get_estimator(estimator)
        if periods_ms is None:
            periods = DEFAULT_PERIODS
        else:
            try:
                periods = tuple(float(p) / 1000 for p in periods_ms.split(",") if p.strip())
            except ValueError:
                raise ParameterError(
                    f"--periods-ms must be comma-separated numbers (ms), got {periods_ms!r}"
                ) from None
        with _progress(2 * len(periods), "convergence") as step:
            res = convergence_study(out, periods, estimator=estimator, progress=step)
    except (SdtrackError, OSError) as err:
        _fail(err)
    out_console.print(
        f"SD ({estimator}) steady-state error slope: {res['slope']:.3f} "
        "(Proposition 1: 2 for q >= 2)"
    )
    out_console.print(f"Wrote convergence.csv, convergence.md and convergence.png to {out}")


@app.command()
def wordlength(
    out: OutOption = Path("results"),
    words: Annotated[str, typer.Option(help="Word lengths: a range A-B or a list A,B,C.")]
    = "8-32",
    period_ms: Annotated[float, typer.Option("--period-ms", help="Sample period [ms].")] = 30.0,
) -> None:
    """Steady-state error of SD and CT+Hold against the fixed-point word length; CSV, plot."""
    from sdtrack.errors import ParameterError
    from sdtrack.experiments.wordlength import wordlength_study
    from sdtrack.validation import positive_finite

    try:
        try:
            if "-" in words:
                lo, hi = (int(w) for w in words.split("-", 1))
                wl = list(range(lo, hi + 1))
            else:
                wl = [int(w) for w in words.split(",") if w.strip()]
        except ValueError:
            raise ParameterError(
                f"--words must be a range like 8-32 or a list like 8,12,16; got {words!r}"
            ) from None
        period = positive_finite("--period-ms", period_ms) / 1000
        with _progress(2 * len(wl), "word length") as step:
            rows = wordlength_study(out, wl, period=period, progress=step)
    except (SdtrackError, OSError) as err:
        _fail(err)
    sd = {r["word_length"]: r["max_error_after_2s_m"] for r in rows if r["controller"] == "sd"}
    best = min(sd.values())
    enough = min((w for w, e in sd.items() if e <= 1.1 * best), default=None)
    out_console.print(f"SD reaches within 10 % of its best steady-state error ({best:.4g} m) "
                      f"from {enough} bits")
    out_console.print(f"Wrote wordlength.csv, wordlength.md and wordlength.png to {out}")


@app.command()
def autoscale(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (digital law).")],
    word: Annotated[int, typer.Option(help="Word length of every signal (2-32).")] = 16,
    margin: Annotated[float, typer.Option(help="Head-room factor (>= 1).")] = 2.0,
    out: Annotated[Path, typer.Option("--out", "-o", help="Type table TOML to write.")]
    = Path("types.toml"),
) -> None:
    """Record every signal's range in a float64 run of a scenario; write a type table."""
    from sdtrack.arith.formats import autoscale as make_table
    from sdtrack.controllers import CTHold, EstimatorPredictor
    from sdtrack.errors import ConfigError
    from sdtrack.scenario import build_reference, load_scenario
    from sdtrack.simulate import record_ranges

    try:
        sc = load_scenario(scenario)
        c = sc.controller
        if c.kind == "ct":
            raise ConfigError(f"{scenario}: autoscale needs a digital law (sd or cthold)")
        ctrl = (EstimatorPredictor(c.k1, c.k2, c.estimator) if c.kind == "sd"
                else CTHold(c.k1, c.k2, c.delay))
        ref = build_reference(sc.reference)
        x0 = (list(sc.initial_state) if sc.initial_state is not None
              else ref.initial_state(sc.initial_error))
        table = make_table(record_ranges(ctrl, ref, x0, sc.period, sc.t_end), word, margin)
        table.save(out)
    except (SdtrackError, OSError) as err:
        _fail(err)
    out_console.print(f"Wrote a {word}-bit table of {len(table)} signals to {out}")


@app.command()
def sweep(
    sweep_file: Annotated[Path, typer.Argument(metavar="SWEEP.toml",
                                               help="Sweep TOML file (see examples/).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Store folder (created).")] = Path(
        "sweep_store"),
    resume: Annotated[bool, typer.Option(help="Continue an interrupted sweep: compute only "
                                         "the chunks not yet stored.")] = False,
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address "
                                                  "(tcp://host:8786).")] = None,
    workers: Annotated[int | None, typer.Option(help="Run on a local Dask cluster of N "
                                                "worker processes.")] = None,
) -> None:
    """Run a sweep (grid and Monte Carlo over closed loops) into a resumable store."""
    from rich.progress import TimeRemainingColumn

    from sdtrack.experiments.sweep import load_sweep, run_sweep

    try:
        spec = load_sweep(sweep_file)
        with Progress(SpinnerColumn(), TextColumn("[bold]sweep"), BarColumn(),
                      TextColumn("{task.completed}/{task.total} chunks"), TimeElapsedColumn(),
                      TextColumn("ETA"), TimeRemainingColumn(), console=console,
                      disable=not console.is_terminal) as prog:
            task = prog.add_task("sweep", total=len(spec.chunks()))

            def step(done: int, total: int) -> None:
                prog.update(task, completed=done)
                if not console.is_terminal and done < total and done % max(total // 10, 1) == 0:
                    console.print(f"[dim]... {done}/{total} chunks[/dim]")

            info = run_sweep(spec, out, resume=resume, scheduler=scheduler, workers=workers,
                             progress=step)
    except KeyboardInterrupt:
        console.print(f"interrupted: finished chunks are kept in {out}; continue with "
                      f"`sdtrack sweep {sweep_file} --out {out} --resume`")
        raise typer.Exit(code=130) from None
    except (SdtrackError, OSError) as err:
        _fail(err)
    out_console.print(f"{info['n_cases']} cases in {info['n_chunks']} chunks "
                      f"({info['computed']} computed now) stored in {out}; "
                      f"summary.csv written. Next: sdtrack sweep-report {out}")


@app.command("sweep-report")
def sweep_report_command(
    store: Annotated[Path, typer.Argument(help="Store folder written by `sdtrack sweep`.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for the report "
                                             "(default: the store).")] = None,
    threshold: Annotated[float, typer.Option(help="Required steady-state error [m].")] = 0.1,
    quantile: Annotated[float, typer.Option(help="Share of cases that must meet it.")] = 0.99,
    partial: Annotated[bool, typer.Option(help="Report an unfinished sweep.")] = False,
) -> None:
    """Heatmaps, tracking regions, error distributions and a Markdown summary of a sweep."""
    from sdtrack.experiments.sweep import sweep_report

    try:
        res = sweep_report(store, out, threshold=threshold, quantile=quantile, partial=partial)
    except (SdtrackError, OSError) as err:
        _fail(err)
    meets = res["meets"]
    out_console.print(f"{len(meets)} of {len(res['summary'])} grid points keep the "
                      f"steady-state error <= {threshold:g} m for {quantile:.0%} of the cases")
    out_console.print(f"Wrote report.md, summary.csv and {len(res['figures'])} figures to "
                      f"{out or store}")


def main() -> None:
    """Console-script entry point."""
    from sdtrack.engine.run import COMPILE_NOTICE

    if console.is_terminal:  # a spinner on stderr while a kernel compiles the first time
        COMPILE_NOTICE.append(lambda msg: console.status(msg))
    try:
        app()
    except KeyboardInterrupt:
        console.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
