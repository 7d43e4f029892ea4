"""The ``sdtrack`` command line: ``reproduce``, ``simulate``, ``convergence``."""

from __future__ import annotations

import gc
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from sdtrack import __version__
from sdtrack.errors import ParameterError, SdtrackError

app = typer.Typer(
    name="sdtrack",
    help="Sampled-data trajectory tracking of differentially flat systems "
    "(the causal estimator-predictor of Léchevin, Rabbath, Tsourdos and White).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts are plain: "[ms]" and "[m]" are units, not markup
)
console = Console(stderr=True, soft_wrap=True)
out_console = Console(soft_wrap=True)


def _out_path(text: str | Path) -> Path:
    """``--out`` as a path; an empty one is refused (``Path("")`` would be the current
    folder)."""
    if isinstance(text, Path):  # the default
        return text
    if not text.strip():
        raise typer.BadParameter(f"must be a folder path, got {text!r}")
    return Path(text)


def _number(option: str, unit: str, integer: bool = False) -> Callable[[Any], float | int]:
    """A parser for a numeric option: an error names the option (``Invalid value for
    '--word'``), its unit and the text given when the text is not a number; the command
    checks the range."""
    kind = "an integer" if integer else "a number"

    def parse(text: Any) -> float | int:
        if not isinstance(text, str):  # the default
            return text
        try:
            return int(text) if integer else float(text)
        except ValueError:
            raise typer.BadParameter(f"must be {kind} ({unit}), got {text!r}") from None

    return parse


def _check_range(option: str, value: float, unit: str, lo: float, hi: float = math.inf,
                 lo_open: bool = True, what: str = "a finite number") -> None:
    """Refuse ``value`` outside ``(lo, hi]`` (``[lo, hi]`` if not ``lo_open``), naming
    ``option``, its unit and the value."""
    above = value > lo if lo_open else value >= lo
    if not (math.isfinite(value) and above and value <= hi):
        if math.isinf(hi):
            allowed = f"{'>' if lo_open else '>='} {lo:g}"
        else:
            allowed = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise ParameterError(f"{option} must be {what} {allowed} ({unit}), got {value!r}")


OutOption = Annotated[
    Path, typer.Option("--out", "-o", help="Output folder (created if missing).",
                       parser=_out_path)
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
            prog.update(task, description=escape(msg), advance=1)  # silent off a terminal

        yield step


def _fail(err: Exception) -> None:
    console.print(f"[bold red]error:[/bold red] {escape(str(err))}", highlight=False)
    raise typer.Exit(code=2)


def _say(text: str) -> None:
    """Print a plain message on stdout (never parsed as markup)."""
    out_console.print(text, markup=False, highlight=False)


def _note(text: str) -> None:
    console.print(f"[yellow]note:[/yellow] {escape(text)}", highlight=False)


def _show_table(title: str, heads: tuple[str, ...], rows: list[tuple[str, ...]]) -> None:
    """A Rich table on a terminal; a plain Markdown table (nothing cut) when piped."""
    if not out_console.is_terminal:
        lines = [f"{title}", "", "| " + " | ".join(heads) + " |",
                 "|" + "|".join("---" for _ in heads) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        sys.stdout.write("\n".join(lines) + "\n")
        sys.stdout.flush()
        return
    table = Table(title=escape(title))
    for h in heads:
        table.add_column(escape(h), justify="right", overflow="fold")
    for r in rows:
        table.add_row(*(escape(c) for c in r))
    out_console.print(table)


def _cell(v: Any, full: bool = False) -> str:
    """A table cell: 4 significant digits for a number on a terminal; ``full`` (the piped
    Markdown table, read by programs) gives every digit, as the CSV files do."""
    if isinstance(v, float):
        return repr(v) if full else f"{v:.4g}"
    return str(v)


def _error_head(rows: list[dict]) -> tuple[str, bool]:
    """The console head of ``max_error_after_2s_m`` with its real window (``err t>=5s``),
    and whether the rows' windows differ (then each row shows its own)."""
    from sdtrack.run.metrics import STEADY_STATE_FROM, WINDOW_COLUMN, window_label

    windows = {float(r.get(WINDOW_COLUMN, STEADY_STATE_FROM)) for r in rows}
    if len(windows) == 1:
        return f"{window_label(windows.pop())} [m]", False
    return "err t>=from [m]", True


def _show_metrics(rows: list[dict], title: str) -> None:
    from sdtrack.run.metrics import WINDOW_COLUMN

    head, per_row = _error_head(rows)
    cols = ("controller", "period_s", "arithmetic", "max_error_after_2s_m", "rms_error_m",
            "max_abs_u1", "max_abs_u2", "min_speed")
    heads = ("law", "T [s]", "arith", head, "rms err [m]", "max|u1|", "max|u2|", "min V")
    if per_row:
        cols = (*cols[:4], WINDOW_COLUMN, *cols[4:])
        heads = (*heads[:4], "from [s]", *heads[4:])
    if all("bound_ratio" in r for r in rows):  # against the recorded bound
        cols, heads = (*cols, "bound_m", "bound_ratio"), (*heads, "bound [m]", "ratio")
    full = not out_console.is_terminal
    _show_table(title, heads, [tuple(_cell(r[c], full) for c in cols) for r in rows])


def _version(value: bool) -> None:
    if value:
        _say(f"sdtrack {__version__}")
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
    """Reproduce the paper: CT, SD and CT+Hold at T = 30 and 5 ms; Figures 2-8, metrics, runs."""
    from sdtrack.experiments.paper import PAPER_FIGURES, PAPER_RUNS, Workers, summary
    from sdtrack.experiments.paper import reproduce as run_paper
    from sdtrack.run.outdir import staged_output

    try:
        # the workers fork first, before the progress display starts its thread; then the
        # runs, the figures and the predictive study are the steps
        with Workers() as workers, \
                _progress(len(PAPER_RUNS) + len(PAPER_FIGURES) + 1, "paper experiment") as step, \
                staged_output(out) as stage:
            rows = run_paper(stage, step, workers)
    except (SdtrackError, OSError) as err:
        _fail(err)
    _show_metrics(rows, "Paper experiment (float64)")
    _say(summary(rows))
    _say(f"Wrote figures, metrics.csv, metrics.md and runs/ to {out}")


@app.command()
def simulate(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (see examples/).")],
    out: OutOption = Path("results"),
) -> None:
    """Simulate one scenario from a TOML file; write its CSV, metrics and plots."""
    from sdtrack.config.scenario import load_scenario
    from sdtrack.validation import check_output_dir

    try:
        sc = load_scenario(scenario)
        check_output_dir(out)
        with _progress(3, f"scenario {sc.name}") as step:
            row, res, rel = _simulate_scenario(sc, scenario.parent, out, step)
    except (SdtrackError, OSError) as err:
        _fail(err)
    _show_metrics([row], f"Scenario {sc.name}")
    if "bound_m" in row:
        _say(f"against the {row['bound_objective']} bound recorded by `sdtrack bound`: "
             f"{row['bound_ratio']:.3g} x")
    for ev in res.events:
        _note(ev)
    _say(f"Wrote {rel}, {sc.name}.metrics.csv, {sc.name}.metrics.md and {sc.name}.png to {out}")


def _simulate_scenario(sc: Any, base_dir: Path, out: Path,
                       step: Callable[[str], None]) -> tuple[dict, Any, str]:
    """The work of ``simulate``: the run, its metrics row and its files in ``out``
    (``step`` after each of the three)."""
    from sdtrack.config.scenario import run_scenario

    res = run_scenario(sc, base_dir)  # checks the plant, size, table first
    step(f"simulated {sc.name}")
    row, rel = _write_scenario(sc, res, out, step)
    return row, res, rel


def _write_scenario(sc: Any, res: Any, out: Path,
                    step: Callable[[str], None]) -> tuple[dict, str]:
    """The files of ``simulate`` for the run ``res`` of ``sc``: its CSV, metrics and figure in
    ``out`` (``step`` after the metrics and after the files); returns the metrics row and
    the CSV's name."""
    import matplotlib.pyplot as plt

    from sdtrack.experiments.bound_store import BOUND_COLUMNS
    from sdtrack.experiments.tables import (
        METRICS_COLUMNS,
        metrics_row,
        write_csv,
        write_markdown,
    )
    from sdtrack.run.outdir import staged_output
    from sdtrack.run.plots import save_figure

    rel = f"{sc.name}.csv"
    extra = {"estimator": sc.controller.estimator} if sc.controller.kind == "sd" else {}
    if sc.controller.kind == "cthold":
        extra["delay"] = sc.controller.delay
    row = metrics_row(res, rel, sc.steady_state_from, **extra)
    if res.states.ndim == 2:  # one loop: against its bound, if `sdtrack bound` found one
        from sdtrack.experiments.bound import stored_scenario_bound
        from sdtrack.experiments.bound_store import with_bound

        row = with_bound(row, stored_scenario_bound(sc, res.plant, res.references[0],
                                                    res.states[0]))
    columns = METRICS_COLUMNS + (BOUND_COLUMNS if "bound_m" in row else ())
    step(f"metrics of {sc.name}")
    with staged_output(out) as stage:
        res.to_csv(stage / rel)
        write_csv([row], stage / f"{sc.name}.metrics.csv", columns)
        write_markdown([row], stage / f"{sc.name}.metrics.md", f"Scenario {sc.name}",
                       columns)
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        try:
            res.plot("position", ax=axes[0, 0])
            res.plot("error", ax=axes[0, 1])
            res.plot("inputs", ax=axes[1, :])
            axes[0, 0].legend(fontsize=8)
            fig.suptitle(f"Scenario {sc.name}")
            save_figure(fig, stage / sc.name, formats=("png",))  # what the message names
        finally:
            plt.close(fig)
    step(f"wrote {sc.name}")
    return row, rel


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
                     "car, module:Class or file.py:Class): estimator one-step slopes for "
                     "q = 1..5, closed-loop slopes."),
    ] = None,
) -> None:
    """Steady-state error of SD and CT+Hold against T; fitted O(T^2) slope; CSV and plot."""
    from sdtrack.experiments.convergence import DEFAULT_PERIODS, check_periods, convergence_study
    from sdtrack.run.outdir import staged_output
    from sdtrack.validation import check_output_dir

    if plant is not None:
        from sdtrack.experiments.plant_convergence import plant_convergence, plant_scenario

        try:
            name = _load_plant_option(plant).name
            check_output_dir(out)
            runs = 2 * len(plant_scenario(plant).periods)  # SD and CT+Hold at each period
            with _progress(runs, f"convergence of {plant}") as step, \
                    staged_output(out) as stage:
                res = plant_convergence(plant, stage, progress=step)
        except (SdtrackError, OSError) as err:
            _fail(err)
        _show_table(f"Measured orders: {plant}", ("quantity", "method", "expected", "slope"),
                    [(r["quantity"], r["method"], r["expected"], f"{r['slope']:.2f}")
                     for r in res["rows"]])
        _say(f"Wrote convergence_{name}.csv, convergence_{name}.md, convergence_{name}.png "
             f"and convergence_{name}.pdf to {out}")
        return
    try:
        _check_estimator(estimator)
        if periods_ms is None:
            periods = DEFAULT_PERIODS
        else:
            try:
                ms = [float(p) for p in periods_ms.split(",") if p.strip()]
            except ValueError:
                raise ParameterError(
                    f"--periods-ms must be comma-separated numbers (ms), got {periods_ms!r}"
                ) from None
            periods = tuple(check_periods([v / 1000 for v in ms], option="--periods-ms",
                                          unit="ms", given=repr(periods_ms)))
        check_output_dir(out)
        with _progress(2 * len(periods), "convergence") as step, staged_output(out) as stage:
            res = convergence_study(stage, periods, estimator=estimator, progress=step)
    except (SdtrackError, OSError) as err:
        _fail(err)
    _say(f"SD ({estimator}) steady-state error slope: {res['slope']:.3f} "
         "(Proposition 1: 2 for q >= 2)")
    _say(f"Wrote convergence.csv, convergence.md, convergence.png and convergence.pdf to {out}")


def _check_estimator(estimator: str) -> None:
    """``--estimator`` as a known estimator, or an error naming the option."""
    from sdtrack.model.estimators import TABLEAUS, get_estimator

    try:
        get_estimator(estimator)
    except SdtrackError:
        raise ParameterError(f"--estimator must be one of {[*TABLEAUS, 'exact', 'ideal']}, "
                             f"got {estimator!r}") from None


def _load_plant_option(plant: str) -> Any:
    """``--plant`` loaded, or its error with the option named."""
    from sdtrack.model.plantfile import load_plant

    try:
        return load_plant(plant)
    except SdtrackError as err:
        text = str(err)
        text = ("--" + text) if text.startswith("plant ") else f"--plant {plant!r}: {text}"
        raise ParameterError(text) from None


def _parse_words(words: str) -> list[int]:
    """``"8-32"`` or ``"8,12,16"`` as a list of word lengths within the allowed range."""
    from sdtrack.fixed.fixedtypes import MAX_WORD, MIN_WORD

    bad = ParameterError(f"--words must be a range like 8-32 or a list like 8,12,16; word "
                         f"lengths must be integers in [{MIN_WORD}, {MAX_WORD}] (bits); got "
                         f"{words!r}")
    try:
        if "-" in words:
            lo, hi = (int(w) for w in words.split("-", 1))
            if not MIN_WORD <= lo <= hi <= MAX_WORD:
                raise bad
            return list(range(lo, hi + 1))
        wl = [int(w) for w in words.split(",") if w.strip()]
    except ValueError:
        raise bad from None
    if not wl or not all(MIN_WORD <= w <= MAX_WORD for w in wl):
        raise bad
    return wl


@app.command()
def wordlength(
    out: OutOption = Path("results"),
    words: Annotated[str, typer.Option(help="Word lengths: a range A-B or a list A,B,C.")]
    = "8-32",
    period_ms: Annotated[float, typer.Option("--period-ms", help="Sample period [ms].",
                                             parser=_number("--period-ms", "ms"))] = 30.0,
) -> None:
    """Steady-state error of SD and CT+Hold against the fixed-point word length; CSV, plot."""
    from sdtrack.experiments.paper import PAPER_T_END
    from sdtrack.experiments.wordlength import wordlength_study
    from sdtrack.run.outdir import staged_output
    from sdtrack.validation import check_output_dir, check_run_size

    try:
        wl = _parse_words(words)
        _check_range("--period-ms", period_ms, "ms", 0.0)
        period = period_ms / 1000
        if period > PAPER_T_END / 4:
            raise ParameterError(f"--period-ms must be in (0, {1e3 * PAPER_T_END / 4:g}] ms "
                                 f"(the paper's {PAPER_T_END:g} s run needs samples in its "
                                 f"steady-state window), got {period_ms!r}")
        check_run_size(1, max(round(PAPER_T_END / period), 1), 4, 2,
                       what=f"wordlength at T = {period_ms:g} ms",
                       way_out="a longer period (--period-ms)")
        check_output_dir(out)
        with _progress(2 * len(wl), "word length") as step, staged_output(out) as stage:
            rows = wordlength_study(stage, wl, period=period, progress=step)
    except (SdtrackError, OSError) as err:
        _fail(err)
    sd = {r["word_length"]: r["max_error_after_2s_m"] for r in rows if r["controller"] == "sd"}
    best = min(sd.values())
    enough = min((w for w, e in sd.items() if e <= 1.1 * best), default=None)
    _say(f"SD reaches within 10 % of its best steady-state error ({best:.4g} m) "
         f"from {enough} bits")
    _say(f"Wrote wordlength.csv, wordlength.md, wordlength.png and wordlength.pdf to {out}")


@app.command()
def autoscale(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (digital law).")],
    word: Annotated[int | None, typer.Option(
        help="Word length of every signal [bits] (2-32; default: the scenario's word_length, "
             "else 16).", parser=_number("--word", "bits", integer=True))] = None,
    margin: Annotated[float | None, typer.Option(
        help="Head-room factor (>= 1; default: the scenario's margin, 2 unless it says).",
        parser=_number("--margin", "a factor"))] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Type table TOML to write.",
                                      parser=_out_path)]
    = Path("types.toml"),
) -> None:
    """Record every signal's range in a float64 run of a scenario; write a type table."""
    from sdtrack.config.scenario import check_scenario, load_scenario, scenario_timing
    from sdtrack.errors import ConfigError
    from sdtrack.fixed.fixedtypes import MAX_WORD, MIN_WORD
    from sdtrack.fixed.formats import autoscale as make_table
    from sdtrack.fixed.formats import check_margin
    from sdtrack.validation import check_output_file

    try:
        if word is not None:
            _check_range("--word", word, "bits", MIN_WORD, MAX_WORD, lo_open=False,
                         what="an integer")
        if margin is not None:
            _check_range("--margin", margin, "a head-room factor", 1.0, lo_open=False)
        sc = load_scenario(scenario)
        word = word if word is not None else (sc.word_length or 16)
        margin = margin if margin is not None else sc.margin
        try:
            check_margin(margin, word)
        except ParameterError as err:
            raise ParameterError(f"--margin: {err}") from None
        check_output_file(out)
        c = sc.controller
        if c.kind == "ct":
            raise ConfigError(f"{scenario}: autoscale needs a digital law (sd or cthold)")
        with _progress(2, f"recording the ranges of {sc.name} (float64 run)") as step:
            plant, ref, _ = check_scenario(sc, scenario.parent)
            ranges = sc.signal_ranges(plant, ref, sc.build_law(plant), sc.t_end, sc.seed,
                                      scenario_timing(sc, scenario.parent),
                                      sc.build_truth(plant))  # the run digital_run scales
            step(f"writing the {word}-bit table")
            table = make_table(ranges, word, margin)
            table.save(out)
            step(f"wrote {out.name}")
    except (ConfigError, ParameterError, OSError) as err:
        _fail(err)
    except SdtrackError as err:  # e.g. a reference at rest: the flatness maps are singular
        _fail(ConfigError(f"{scenario}: {err}"))
    _say(f"Wrote a {word}-bit table of {len(table)} signals to {out}")


@app.command()
def sweep(
    sweep_file: Annotated[Path, typer.Argument(metavar="SWEEP.toml",
                                               help="Sweep TOML file (see examples/).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Store folder (created; "
                                             "required).", parser=_out_path)] = None,
    resume: Annotated[bool, typer.Option(help="Continue an interrupted sweep: compute only "
                                         "the chunks not yet stored.")] = False,
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address "
                                                  "(tcp://host:8786).")] = None,
    workers: Annotated[int | None, typer.Option(help="Run on a local Dask cluster of N "
                                                "worker processes.",
                                                parser=_number("--workers", "worker processes",
                                                               integer=True))] = None,
) -> None:
    """Run a sweep (grid and Monte Carlo over closed loops) into a resumable store."""
    from rich.progress import TimeRemainingColumn

    from sdtrack.experiments.sweep import load_sweep, run_sweep
    from sdtrack.experiments.sweep.execute import check_sweep
    from sdtrack.validation import format_seconds

    try:
        if out is None:
            raise ParameterError("--out is required: the folder of the sweep store to create "
                                 f"(e.g. `sdtrack sweep {sweep_file} --out sweep_store`)")
        if workers is not None:
            _check_range("--workers", workers, "worker processes", 1, 1024, lo_open=False,
                         what="an integer")
        spec = load_sweep(sweep_file)
        try:
            seconds = check_sweep(spec, out, resume=resume, scheduler=scheduler,
                                  workers=workers)
        except ParameterError as err:  # name the options as the command line spells them
            text = str(err)
            if text.startswith(("scheduler ", "workers ")):
                raise ParameterError(f"--{text}") from None
            raise
        if not resume:
            _note(f"{spec.n_cases:,} cases in {spec.n_chunks:,} chunks; about "
                  f"{format_seconds(seconds)} on one core")
        with Progress(SpinnerColumn(), TextColumn("[bold]sweep"), BarColumn(),
                      TextColumn("{task.completed}/{task.total} chunks"), TimeElapsedColumn(),
                      TextColumn("ETA"), TimeRemainingColumn(), console=console,
                      transient=True, disable=not console.is_terminal) as prog:
            task = prog.add_task("sweep", total=spec.n_chunks)

            def step(done: int, total: int) -> None:
                prog.update(task, completed=done)  # silent off a terminal

            info = run_sweep(spec, out, resume=resume, scheduler=scheduler, workers=workers,
                             progress=step)
    except KeyboardInterrupt:
        console.print(f"interrupted: finished chunks are kept in {out}; continue with "
                      f"`sdtrack sweep {sweep_file} --out {out} --resume`", markup=False,
                      highlight=False)
        raise typer.Exit(code=130) from None
    except (SdtrackError, OSError) as err:
        _fail(err)
    _say(f"{info['n_cases']} cases in {info['n_chunks']} chunks ({info['computed']} computed "
         f"now) stored in {out}; summary.csv written. Next: sdtrack sweep-report {out}")


@app.command("sweep-report")
def sweep_report_command(
    store: Annotated[Path, typer.Argument(help="Store folder written by `sdtrack sweep`.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder for the report "
                                             "(default: the store).", parser=_out_path)] = None,
    threshold: Annotated[float, typer.Option(help="Required steady-state error [m].",
                                             parser=_number("--threshold", "m"))] = 0.1,
    quantile: Annotated[float, typer.Option(
        help="Share of cases that must meet it (0-1].",
        parser=_number("--quantile", "a share of the cases"))] = 0.99,
    partial: Annotated[bool, typer.Option(help="Report an unfinished sweep.")] = False,
) -> None:
    """Heatmaps, tracking regions, error distributions and a Markdown summary of a sweep."""
    from sdtrack.experiments.sweep import sweep_report
    from sdtrack.experiments.sweep.report import report_steps
    from sdtrack.experiments.sweep.store import read_spec
    from sdtrack.run.outdir import staged_output

    try:
        _check_range("--threshold", threshold, "m", 0.0)
        _check_range("--quantile", quantile, "a share of the cases", 0.0, 1.0)
        spec = read_spec(store)
        with _progress(report_steps(spec), f"reading the {spec.n_cases:,} cases") as step, \
                staged_output(out if out is not None else store) as stage:
            res = sweep_report(store, stage, threshold=threshold, quantile=quantile,
                               partial=partial, progress=step)
    except (SdtrackError, OSError) as err:
        _fail(err)
    meets = res["meets"]
    _say(f"{len(meets)} of {len(res['summary'])} grid points keep the steady-state error "
         f"(max for t >= {spec.steady_state_from:g} s) <= {threshold:g} m for "
         f"{quantile:.0%} of the cases")
    _say(f"Wrote report.md, summary.csv and {len(res['figures'])} figures to {out or store}")


@app.command()
def bound(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file (unicycle).")],
    objective: Annotated[str, typer.Option(
        help="ls: least squares at 4 points per period; max: the max error over those "
             "points for t >= steady_state_from (p-norm continuation and an epigraph "
             "step, from the ls optimum).")] = "ls",
    out: OutOption = Path("results"),
) -> None:
    """The yardstick: the best ZOH input sequence found with full preview, within the
    scenario's limits; the laws' errors against it (bound_ratio)."""
    from sdtrack.config.scenario import load_scenario
    from sdtrack.experiments.bound import OBJECTIVES, scenario_bound, scenario_bound_steps
    from sdtrack.experiments.bound_store import BOUND_COLUMNS
    from sdtrack.experiments.tables import METRICS_COLUMNS, write_csv
    from sdtrack.run.outdir import staged_output
    from sdtrack.validation import check_output_dir

    try:
        if objective not in OBJECTIVES:
            raise ParameterError(f"--objective must be one of {list(OBJECTIVES)}, got "
                                 f"{objective!r}")
        sc = load_scenario(scenario)
        check_output_dir(out)
        with _progress(scenario_bound_steps(sc, objective), f"bound ({objective})") as step:
            result, rows = scenario_bound(sc, scenario.parent, objective, progress=step)
        with staged_output(out) as stage:
            write_csv(rows, stage / f"{sc.name}.bound.csv",
                      (*METRICS_COLUMNS, *BOUND_COLUMNS))
    except (SdtrackError, OSError) as err:
        _fail(err)
    b = result.as_row()
    _say(f"bound ({objective}): {b['bound_m']:.6g} m (max error for t >= "
         f"{sc.steady_state_from:g} s; best of {b['starts']} starts, {b['converged_starts']} "
         f"converged, spread {b['spread_m']:.3g} m); {b['status']}")
    _say("a yardstick (the best sequence found, a local optimum), not a proof")
    _show_table(f"Scenario {sc.name}: laws against the bound",
                ("law", _error_head(rows)[0], "bound [m]", "ratio", "max|u1|", "max|u2|",
                 "min V"),
                [(r["controller"], f"{r['max_error_after_2s_m']:.4g}", f"{r['bound_m']:.4g}",
                  f"{r['bound_ratio']:.3g}", f"{r['max_abs_u1']:.4g}",
                  f"{r['max_abs_u2']:.4g}", f"{r['min_speed']:.4g}") for r in rows])
    _say(f"Wrote {sc.name}.bound.csv to {out}")


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "MKL_NUM_THREADS",
                         "BLIS_NUM_THREADS", "OMP_NUM_THREADS")
"""The environment variables that set the thread count of numpy's and scipy's BLAS."""


def single_threaded_blas(environ: dict[str, str] | None = None) -> bool:
    """Run BLAS and LAPACK on one thread unless the user chose a thread count.

    Sets ``OPENBLAS_NUM_THREADS`` and ``MKL_NUM_THREADS`` to 1 in ``environ`` (default
    ``os.environ``) when none of :data:`BLAS_THREAD_VARIABLES` is set; it takes effect only
    before numpy is first imported, so the console script calls it first. No command needs
    threaded BLAS: the loops run in sdtrack's own kernels, parallel over loops where they
    are (the C engine's threads, which these variables leave alone). Threaded
    BLAS cost ``sdtrack bound`` most of its time: its ``least_squares`` takes an SVD of a
    dense 1463 x 266 Jacobian per iteration, and OpenBLAS's threads (one per core) wait for
    each other whenever another process holds a core (README, Performance).

    Parameters
    ----------
    environ : dict, optional
        The environment to change (default ``os.environ``).

    Returns
    -------
    bool
        Whether it set the variables (False: the user's choice stands).
    """
    import os

    env = os.environ if environ is None else environ
    if any(env.get(v) for v in BLAS_THREAD_VARIABLES):
        return False
    env["OPENBLAS_NUM_THREADS"] = env["MKL_NUM_THREADS"] = "1"
    return True


from sdtrack.cli import codegen as cli_codegen  # noqa: E402, F401 - registers codegen, sil and pil
from sdtrack.cli.ros import ros_app  # noqa: E402 - `sdtrack ros ...` (the extra 'ros')

app.add_typer(ros_app, name="ros")


def main() -> None:
    """Console-script entry point."""
    single_threaded_blas()  # before numpy is imported (the next import brings it in)
    from sdtrack.engine.c_build import COMPILE_NOTICE

    if console.is_terminal:  # a spinner on stderr while a kernel compiles the first time
        COMPILE_NOTICE.append(lambda msg: console.status(msg))
    try:
        app()
    except KeyboardInterrupt:
        console.print("interrupted")
        sys.exit(130)
    finally:
        # The process ends here: the interpreter's last garbage collections need not walk
        # the hundreds of thousands of objects that numpy, scipy and matplotlib made
        # (a noticeable part of a warm run's wall time). Moved to gc's permanent
        # generation, they are freed with the process.
        gc.freeze()


if __name__ == "__main__":
    main()
