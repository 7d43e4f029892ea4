"""Running a sweep: chunks of cases through the batched kernels, in-process or on Dask, into
a store that survives interruption (:mod:`sdtrack.experiments.sweep.store`).

Everything is checked before the store is touched: the spec, the output folder, the
scheduler address, and the size (a chunk's memory, the sweep's time, the number of chunks).
An interrupted sweep (Ctrl-C, killed worker or process, full disk) resumes with
``resume=True``: it computes the chunks that are absent or corrupt (checksum or case range
not as in the manifest) and never duplicates a valid one. Every case's numbers depend only
on the spec and its index, so in-process, Dask and resumed runs give bit-identical stores.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sdtrack.config.case import noise_draws
from sdtrack.config.sweep import SweepSpec
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.sweep.store import (
    CHUNK_DIR,
    COUNTER_COLUMNS,
    check_store_for,
    chunk_path,
    describe_chunks,
    new_store,
    open_store,
    repair_manifest_end,
    verify_store,
    write_chunk,
)

__all__ = ["CHUNK_DIR", "check_case", "check_sweep", "chunk_path", "run_chunk", "run_sweep",
           "sweep_size"]

MAX_CHUNKS = 1_000_000
"""Chunks a sweep may have (every grid point is at least one chunk)."""

MAX_SWEEP_SECONDS = 30 * 86400.0
"""Estimated single-core time a sweep may take."""

FIXED_POINT_COST = 4.0
"""Cost of a bit-true fixed-point loop-step relative to a float64 one (an estimate)."""

TIMING_COST = 3.0
"""Cost of a loop-step with timing faults relative to a nominal one (four hold steps instead
of one, an estimate)."""
CHUNK_SECONDS = 0.02
"""Single-core time of a chunk beyond its loop-steps: building its case, starting the run,
writing its file (an estimate: 600 chunks of two short loops take about 12 s of one core)."""

TRUTH_COST = 4.4
"""Cost of a loop-step with a truth apart from the law's model relative to a nominal one
(an estimate: a 20 ms lag truth with its semi-analytic hold runs at 0.23x the nominal loop
on C, benchmarks/bench_truth.py; an RK4 hold costs more)."""

PREDICTIVE_COST_PER_PERIOD = 50.0
"""Cost of a predictive loop-step per period of its horizon relative to a one-step law's
(an estimate: a few microseconds per planned period, benchmarks/bench_predictive.py)."""

_SCHEDULER = re.compile(r"(tcp|tls|ucx|ws|wss|inproc)://[A-Za-z0-9._\-\[\]:]+(:\d{1,5})?/?")


def sweep_size(spec: SweepSpec) -> tuple[float, float]:
    """Estimated memory of one chunk (bytes) and single-core time of the sweep (seconds)."""
    from sdtrack.config.sweep import case_plant
    from sdtrack.validation import run_size

    steps = [max(round(spec.t_end / p), 1) for p in spec.periods()]
    points_per_period = spec.n_points / len(steps)
    loops = min(spec.chunk_size, spec.random.samples)
    plant = case_plant(spec.base)
    nx, nu = plant.n_states, plant.n_inputs
    chunk_bytes, _ = run_size(loops, max(steps), nx, nu)
    fixed = spec.base.arithmetic == "fixed" or "fixed" in spec.grid.get("arithmetic", [])
    factor = FIXED_POINT_COST if fixed else 1.0
    if spec.base.timing is not None or any(a.startswith("timing.") for a in spec.grid):
        factor *= TIMING_COST
    if (spec.base.truth is not None or spec.random.truth
            or any(a.startswith("truth.") for a in spec.grid)):
        factor *= TRUTH_COST
    if "predictive" in spec.law_names():
        factor *= PREDICTIVE_COST_PER_PERIOD * spec.longest_horizon()
    seconds = sum(run_size(spec.random.samples, n, nx, nu)[1] for n in steps)
    return chunk_bytes, seconds * points_per_period * factor + spec.n_chunks * CHUNK_SECONDS


def check_sweep(spec: SweepSpec, store: str | Path, *, resume: bool = False,
                scheduler: str | None = None, workers: int | None = None) -> float:
    """Every check a sweep needs before anything is written; returns its estimated
    single-core time (s).

    Raises
    ------
    ParameterError
        For a malformed scheduler address or worker count, an output folder that cannot be
        written, too many chunks, a chunk too large for memory, or a sweep that would run
        longer than :data:`MAX_SWEEP_SECONDS`; each message gives the estimate and the way out.
    ConfigError
        If ``store`` already holds a sweep (without ``resume``), holds another one, or is a
        folder that is not a store.
    """
    from sdtrack.config.sweep import case_plant
    from sdtrack.validation import (
        check_output_dir,
        check_run_size,
        format_seconds,
    )

    if scheduler is not None and workers is not None:
        raise ParameterError("give --scheduler or --workers, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or not 1 <= workers <= 1024):
        raise ParameterError(f"workers must be an integer in [1, 1024], got {workers!r}")
    if scheduler is not None and (not isinstance(scheduler, str)
                                  or _SCHEDULER.fullmatch(scheduler) is None):
        raise ParameterError(f"scheduler must be a Dask address like tcp://host:8786, got "
                             f"{scheduler!r}")
    _check_trace(spec)
    store = check_output_dir(store, "--out")
    check_store_for(spec, store, resume)
    if spec.n_chunks > MAX_CHUNKS:
        raise ParameterError(
            f"sweep {spec.name!r}: {spec.n_chunks:,} chunks ({spec.n_points:,} grid points x "
            f"{spec.chunks_per_point:,}) exceed the limit of {MAX_CHUNKS:,}; every grid "
            "point is at least one chunk: use fewer grid points (or a larger chunk_size)")
    _, seconds = sweep_size(spec)
    plant = case_plant(spec.base)
    check_run_size(min(spec.chunk_size, spec.random.samples),
                   max(max(round(spec.t_end / p), 1) for p in spec.periods()), plant.n_states,
                   plant.n_inputs,
                   what=f"sweep {spec.name!r}: one chunk",
                   way_out="a smaller chunk_size, a shorter t_end or longer periods")
    if seconds > MAX_SWEEP_SECONDS:
        raise ParameterError(
            f"sweep {spec.name!r}: {spec.n_cases:,} cases would take about "
            f"{format_seconds(seconds)} on one core (limit {format_seconds(MAX_SWEEP_SECONDS)})"
            "; make it smaller: fewer samples or grid points, a shorter t_end or longer "
            "periods")
    return seconds


def _check_trace(spec: SweepSpec) -> None:
    """A timing trace must be readable and fit every period's horizon."""
    timing = spec.base.timing
    if timing is None or timing.trace is None:
        return
    if any(a.startswith("timing.") for a in spec.grid):
        raise ParameterError(f"sweep {spec.name!r}: a timing trace fixes the instants; it "
                             "cannot be combined with timing.* grid axes")
    for period in spec.periods():
        n = max(round(spec.t_end / period), 1)
        try:
            timing.build(period, Path(".")).check(period, n, min(spec.chunk_size,
                                                               spec.random.samples))
        except ParameterError as err:
            raise ParameterError(f"sweep {spec.name!r} at period {period:g} s: {err}") from None


def _encode(v: Any) -> Any:
    """A grid value as a table cell: numbers as they are, lists as JSON text."""
    return v if isinstance(v, int | float | str | bool) else json.dumps(v)


@lru_cache(maxsize=64)
def _type_table(base_json: str, t_end: float, spec_json: str = "", point: int = 0):
    """The autoscaled table of a grid point (from its nominal float run: on the grid
    point's truth, saturated at its limits, with the measurement noise its case 0 would
    draw, without the random axes' draws)."""
    from sdtrack.config.case import Case
    from sdtrack.config.sweep import case_plant
    from sdtrack.fixed.formats import autoscale

    base = Case.model_validate_json(base_json)
    plant = case_plant(base)
    ref = base.build_reference()
    truth = (None if base.truth is None
             else _spec_of(spec_json).case_truth(_spec_of(spec_json).grid_point(point)))
    seed = _spec_of(spec_json).seed if spec_json else 0
    ranges = base.signal_ranges(plant, ref, base.build_law(plant), t_end, seed,
                                base.build_timing(), truth)
    return autoscale(ranges, base.word_length, base.margin)


def check_case(base: Any, engine: str, random: Any = None) -> None:
    """Build the law of a case as :func:`run_chunk` does and check what its run asks of it.

    The features are those :func:`sdtrack.run.simulate.simulate` requires of the law
    (:func:`sdtrack.laws.registry.require`: a sweep, a metrics-only run, and timing
    or fixed point when the case has them), and the engine the predictive law runs on.

    Parameters
    ----------
    base : Case
        The case (:meth:`SweepSpec.case_base` of a grid point).
    engine : str
        The sweep's engine.
    random : RandomAxes, optional
        The sweep's random axes (per-loop gains need a law that takes them).

    Raises
    ------
    ParameterError
        From the plant, the law's constructor or the registry, or for the predictive law on
        ``engine = 'numpy'``.
    """
    from sdtrack.config.sweep import case_plant
    from sdtrack.laws.registry import require
    from sdtrack.model.plants.capabilities import capabilities

    plant = case_plant(base)
    per_loop = [k for k in ("k1", "k2") if random is not None and getattr(random, k)]
    if per_loop and "unicycle_states" not in capabilities(plant):
        raise ParameterError(f"random {' and '.join(per_loop)} axes give each loop its own "
                             "gains, which the unicycle's laws take; the general law on "
                             f"{plant.name!r} takes one gain vector per run: use a grid axis")
    if per_loop and getattr(base.controller, "gains", None) is not None:
        raise ParameterError("random k1 and k2 axes with controller.gains: the gains replace "
                             "k1 and k2; give one of them")
    law = base.build_law(plant)
    require(law, "sweep")
    require(law, "metrics")
    if base.timing is not None:
        require(law, "timing")
    if base.arithmetic == "fixed":
        require(law, "fixed")
    if base.truth is not None:
        require(law, "truth")
    if base.controller.kind == "predictive":  # its solver's C, on every engine
        from sdtrack.engine.c_predictive import c_required

        problem = c_required()
        if problem:
            raise ParameterError(problem)


def _recorded_gains(base: Any, plant: Any) -> tuple[float, float]:
    """The ``(k1, k2)`` a case's law runs with (``gains = [k2, k1]`` on the unicycle), NaN
    where the law's gains are not a pair (``controller.gains`` of another flat order)."""
    from sdtrack.model.plants.capabilities import capabilities

    c = base.controller
    if "unicycle_states" in capabilities(plant) or (c.gains is None and plant.flat_order == 2):
        return c.pair() if "unicycle_states" in capabilities(plant) else (c.k1, c.k2)
    if c.gains is not None and len(c.gains) == 2:
        return c.gains[1], c.gains[0]
    return math.nan, math.nan


def _timing(spec: SweepSpec, base: Any, case_ids: np.ndarray):
    """The cases' timing (None: perfect): draws from ``(timing.seed, seed, case)``."""
    if base.timing is None:
        return None
    from dataclasses import replace

    timing = base.build_timing()
    ids = np.stack([np.full(len(case_ids), spec.seed), case_ids], axis=-1)
    return replace(timing, loop_ids=ids)


def _per_state_noise(spec: SweepSpec) -> bool:
    """Whether some case of ``spec`` has a ``noise_std`` that differs between states (the
    base's or a grid value): its store then has a ``noise_std_value.<state>`` column each."""
    values = [spec.base.noise_std, *spec.grid.get("noise_std", ())]
    return any(np.ndim(v) and len(set(np.ravel(v).tolist())) > 1 for v in values)


@lru_cache(maxsize=4)
def _spec_of(spec_json: str) -> SweepSpec:
    """The spec of a store, validated once per process (its checks visit every grid value:
    once per chunk, a sweep's cost grew with the square of its chunks)."""
    return SweepSpec.model_validate_json(spec_json)


def run_chunk(spec_json: str, chunk: int) -> pd.DataFrame:
    """Simulate one chunk of a sweep; one row per case (parameters and metrics).

    Beside the metrics, a row holds every counter of the run's status channel
    (:data:`sdtrack.laws.status.COUNTERS`), one column each, named by
    :data:`~sdtrack.experiments.sweep.store.COUNTER_COLUMNS`: the case's own
    ``result.counters[name]`` (0 where the law never counts it).

    A pure function of ``(spec, chunk)``: the same inputs give the same bits on any machine
    process or worker.
    """
    from sdtrack.config.sweep import case_plant
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.run.simulate import simulate

    spec = _spec_of(spec_json)
    point_index, lo, hi = spec.chunk(chunk)
    point = spec.grid_point(point_index)
    base = spec.case_base(point)
    plant = case_plant(base)
    draws = spec.draws(point_index, lo, hi)
    n = hi - lo
    ref = base.build_reference()
    err0 = draws.get("initial_error", np.broadcast_to(base.initial_error, (n, 2)))
    x0 = (base.initial_states(plant, ref, err0) if "initial_error" in draws
          else np.repeat(base.initial_states(plant, ref)[None], n, axis=0))
    gains = {k: draws.get(k) for k in ("k1", "k2")}
    k1, k2 = _recorded_gains(base, plant)
    k1 = draws.get("k1", np.full(n, k1))
    k2 = draws.get("k2", np.full(n, k2))
    n_steps = max(round(spec.t_end / base.period), 1)
    t_end = n_steps * base.period
    case_ids = point_index * spec.random.samples + np.arange(lo, hi)
    std = np.broadcast_to(np.asarray(base.noise_std, dtype=float), (n, plant.n_states))
    if "noise_std" in draws:
        std = np.repeat(draws["noise_std"][:, None], plant.n_states, axis=1)
    noise = noise_draws(std, n_steps, spec.seed, case_ids)
    arithmetic = None
    if base.arithmetic == "fixed":
        arithmetic = FixedPoint(_type_table(base.model_dump_json(), t_end, spec_json,
                                            point_index), base.cordic_iterations,
                                base.on_overflow)
    truths = {a: draws[a] for a in sorted(spec.random.truth)}

    def run(rows: np.ndarray, truth: Any) -> Any:
        law = base.build_law(plant, *(None if g is None else g[rows]
                                      for g in gains.values()))
        return simulate(law, ref, x0[rows], base.period, t_end, plant=plant,
                        arithmetic=arithmetic,
                        measurement_noise=None if noise is None else noise[rows],
                        input_limits=base.input_limits(),
                        timing=_timing(spec, base, case_ids[rows]), keep="metrics",
                        steady_state_from=spec.steady_state_from, engine=spec.engine,
                        truth=truth)

    if not truths:
        rows = np.arange(n)
        res = run(rows, spec.case_truth(point))
        metrics, diverged = res.values, res.diverged  # folded in the loop: no trajectory
        counters = {k: np.asarray(v, dtype=np.int64).reshape(n) for k, v in res.counters.items()}
        arithmetic_name = res.arithmetic
    else:
        metrics, diverged, counters, arithmetic_name = _run_truth_groups(
            spec, point, truths, n, run)
    table: dict[str, Any] = {
        "case": case_ids,
        "point": np.full(n, point_index),
        "sample": np.arange(lo, hi),
    }
    for axis, v in point.items():
        table[axis] = [_encode(v)] * n
    table["initial_error_x"] = err0[:, 0]
    table["initial_error_y"] = err0[:, 1]
    table["k1_value"] = k1
    table["k2_value"] = k2
    one = np.all(std == std[:, :1], axis=1)  # one standard deviation for every state
    table["noise_std_value"] = np.where(one, std[:, 0], np.nan)
    if _per_state_noise(spec):  # the same columns in every chunk of the store
        for j, name in enumerate(plant.state_names):
            table[f"noise_std_value.{name}"] = std[:, j]
    for k, v in metrics.items():
        table[k] = np.asarray(v, dtype=float)
    for axis, v in truths.items():
        table[f"{axis}_value"] = v
    table["diverged"] = diverged
    table["lost_tracking"] = diverged | ~(metrics["max_error_after_2s_m"]
                                          <= spec.failure_threshold)
    for name, column in COUNTER_COLUMNS.items():  # the status channel, every counter
        table[column] = counters[name] if name in counters else np.zeros(n, dtype=np.int64)
    table["arithmetic_name"] = [arithmetic_name] * n
    return pd.DataFrame(table)


def _run_truth_groups(spec: SweepSpec, point: dict[str, Any], truths: dict[str, np.ndarray],
                      n: int, run: Callable[[np.ndarray, Any], Any]) -> tuple:
    """Run a chunk whose loops draw their own truth parameters as one call of
    ``run(rows, truth)``: each distinct draw's truth is built and checked as a case's
    (:meth:`~sdtrack.config.sweep.SweepSpec.case_truth`), and the loops' values are given to
    the one truth as arrays, one value per loop (:func:`~sdtrack.model.truth.perturb`).
    Truths that differ beyond the values that may be per loop (:func:`_per_loop_truth`)
    run as one call per distinct draw, the results put back in the chunk's order.

    Every truth of a sweep integrates with one RK4 step
    (:meth:`~sdtrack.config.sweep.SweepSpec.fastest_time_constant`), so its loops share
    one compiled kernel; their parameters are runtime data.

    Returns
    -------
    tuple
        ``(metrics, diverged, counters, arithmetic name)``, one entry per loop.
    """
    values = np.stack(list(truths.values()), axis=-1)
    groups, which = np.unique(values, axis=0, return_inverse=True)
    which = np.asarray(which).reshape(n)
    built = [spec.case_truth(point, dict(zip(truths, row, strict=True))) for row in groups]
    stacked = _per_loop_truth([built[g] for g in which])
    if stacked is not _UNSTACKABLE:
        res = run(np.arange(n), stacked)
        metrics = {k: np.asarray(v, dtype=float).reshape(n) for k, v in res.values.items()}
        counters = {k: np.asarray(v, dtype=np.int64).reshape(n)
                    for k, v in res.counters.items()}
        return metrics, np.asarray(res.diverged).reshape(n), counters, res.arithmetic
    # a truth axis the per-loop arrays cannot carry (parameters, dead_time, disturbance,
    # measurement_bias): the loops with the same values as one call each
    metrics = {}
    diverged = np.zeros(n, dtype=bool)
    counters = {}
    name = ""
    for g, truth in enumerate(built):
        rows = np.flatnonzero(which == g)
        res = run(rows, truth)
        for k, v in res.values.items():
            metrics.setdefault(k, np.full(n, np.nan))[rows] = np.asarray(v, dtype=float)
        diverged[rows] = np.asarray(res.diverged).reshape(len(rows))
        for k, v in res.counters.items():
            counters.setdefault(k, np.zeros(n, dtype=np.int64))[rows] = (
                np.asarray(v, dtype=np.int64).reshape(len(rows)))
        name = res.arithmetic
    return metrics, diverged, counters, name


_UNSTACKABLE = object()
"""What :func:`_per_loop_truth` returns for truths that differ beyond the per-loop values."""


def _per_loop_truth(truths: list[Any]) -> Any:
    """One :class:`~sdtrack.model.truth.Perturbed` whose values are ``truths``' loop by
    loop: a field the truths share is kept; in a per-loop table
    (:data:`~sdtrack.model.truth.PER_LOOP`: bias, drag, lag, gain, input_bias, rate_limit)
    of ``(name, value)`` pairs with the same names in every truth, a value that differs
    becomes an array of one per loop. :data:`_UNSTACKABLE` when the truths differ in
    anything else (``parameters``, ``dead_time``, a disturbance, a measurement bias, or
    which names a table holds): those run as one call per distinct truth."""
    from dataclasses import fields, replace

    from sdtrack.model.truth import PER_LOOP

    first = truths[0]
    if first is None:
        return None
    change: dict[str, Any] = {}
    for f in fields(first):
        column = [getattr(t, f.name) for t in truths]
        if all(c is column[0] or c == column[0] for c in column):
            continue
        if f.name not in PER_LOOP:
            return _UNSTACKABLE
        names = [tuple(name for name, _ in c) for c in column]
        if any(nm != names[0] for nm in names):
            return _UNSTACKABLE
        values = {name: np.array([dict(c)[name] for c in column]) for name in names[0]}
        for v in values.values():
            v.setflags(write=False)  # as perturb's per-loop arrays
        change[f.name] = tuple((name, float(v[0]) if (v == v[0]).all() else v)
                               for name, v in values.items())
    return replace(first, **change)


def run_sweep(
    spec: SweepSpec,
    store: str | Path,
    *,
    resume: bool = False,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) a sweep into ``store``.

    Parameters
    ----------
    spec : SweepSpec
    store : path
        The store folder (created; must not hold another sweep).
    resume : bool
        Continue an interrupted sweep: compute only the chunks absent or corrupt.
    scheduler : str, optional
        Address of a Dask distributed scheduler (its workers need sdtrack installed).
    workers : int, optional
        Start a local Dask cluster of this many single-threaded worker processes.
    progress : callable, optional
        Called as ``progress(done_chunks, total_chunks)``.

    Returns
    -------
    dict with ``n_cases``, ``n_chunks``, ``computed`` (chunks computed by this call).

    Raises
    ------
    ParameterError, ConfigError
        From :func:`check_sweep`, before anything is written.
    """
    store = Path(store)
    check_sweep(spec, store, resume=resume, scheduler=scheduler, workers=workers)
    client, cluster = _connect(scheduler, workers) if (scheduler or workers) else (None, None)
    try:
        if check_store_for(spec, store, resume):
            open_store(store)
            repair_manifest_end(store)
            for leftover in (store / CHUNK_DIR).glob(".*.tmp"):
                leftover.unlink(missing_ok=True)  # a chunk being written when interrupted
        else:
            new_store(spec, store)
        missing, corrupt = verify_store(spec, store)
        for c in corrupt:
            chunk_path(store, c).unlink()
        todo = sorted(missing + corrupt)
        total = spec.n_chunks
        done = total - len(todo)
        if progress:
            progress(done, total)
        spec_json = spec.model_dump_json()
        if client is None:
            for c in todo:
                write_chunk(spec, store, c, run_chunk(spec_json, c))
                done += 1
                if progress:
                    progress(done, total)
        else:
            _run_dask(client, spec, spec_json, store, todo, progress, done, total)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    missing, corrupt = verify_store(spec, store)
    if missing or corrupt:
        raise ConfigError(f"{store}: chunks {describe_chunks(missing + corrupt)} were not "
                          "stored intact; run the sweep again with --resume")
    from sdtrack.experiments.sweep.report import load_results, summarize

    summary = summarize(load_results(store), spec)
    summary.to_csv(store / ".summary.csv.tmp", index=False)
    os.replace(store / ".summary.csv.tmp", store / "summary.csv")
    summary.to_parquet(store / ".summary.parquet.tmp", index=False)
    os.replace(store / ".summary.parquet.tmp", store / "summary.parquet")
    return {"n_cases": spec.n_cases, "n_chunks": total, "computed": len(todo)}


def _connect(scheduler: str | None, workers: int | None) -> tuple[Any, Any]:
    """A Dask client (and the local cluster it runs on, if any)."""
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=10), None
        except (OSError, TimeoutError, ValueError, TypeError) as err:
            raise ParameterError(f"scheduler {scheduler!r}: cannot connect ({err})") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster), cluster


def _run_dask(client, spec, spec_json, store, todo, progress, done, total) -> int:
    from dask.distributed import as_completed

    futures = []
    try:
        futures = [client.submit(run_chunk, spec_json, c, key=f"sdtrack-chunk-{c}-"
                                 f"{spec.fingerprint()[:12]}", retries=2) for c in todo]
        chunk_of = {f.key: c for f, c in zip(futures, todo, strict=True)}
        for fut in as_completed(futures):
            write_chunk(spec, store, chunk_of[fut.key], fut.result())
            done += 1
            if progress:
                progress(done, total)
    finally:
        for f in futures:
            f.cancel()
    return done
