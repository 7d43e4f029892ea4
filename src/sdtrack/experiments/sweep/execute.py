"""Running a sweep: chunks of cases through the batched kernels, in-process or on Dask, into
a store that survives interruption.

Store layout (a folder)::

    spec.json                  the sweep as validated, its fingerprint, sizes, sdtrack version
    chunks/part-000000.parquet one file per chunk: every case's parameters and metrics
    summary.csv, summary.parquet   statistics per grid point, once every chunk is in

A chunk file is written to a temporary name and renamed into place, so it is either complete
or absent: an interrupted sweep (Ctrl-C, killed worker or process) resumes with
``resume=True`` by computing the absent chunks only, and never duplicates a finished one.
Every case's numbers depend only on the spec and its index, so in-process and Dask runs give
bit-identical stores.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sdtrack import __version__
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.sweep.spec import SweepSpec

CHUNK_DIR = "chunks"


def chunk_path(store: Path, chunk: int) -> Path:
    return Path(store) / CHUNK_DIR / f"part-{chunk:06d}.parquet"


def _encode(v: Any) -> Any:
    """A grid value as a table cell: numbers as they are, lists as JSON text."""
    return v if isinstance(v, int | float | str | bool) else json.dumps(v)


@lru_cache(maxsize=64)
def _type_table(base_json: str, t_end: float):
    """The autoscaled table of a grid point (from its nominal float run)."""
    from sdtrack.arith.formats import autoscale
    from sdtrack.experiments.sweep.spec import BaseCase
    from sdtrack.scenario import build_reference
    from sdtrack.simulate import record_ranges

    base = BaseCase.model_validate_json(base_json)
    ref = build_reference(base.reference)
    ranges = record_ranges(_controller(base, base.k1, base.k2), ref,
                           ref.initial_state(base.initial_error), base.period, t_end)
    return autoscale(ranges, base.word_length, base.margin)


def _controller(base: Any, k1: Any, k2: Any):
    from sdtrack.controllers import CTHold, EstimatorPredictor

    if base.controller == "sd":
        return EstimatorPredictor(k1, k2, base.estimator)
    return CTHold(k1, k2, base.delay)


def run_chunk(spec_json: str, chunk: int) -> pd.DataFrame:
    """Simulate one chunk of a sweep; one row per case (parameters and metrics).

    A pure function of ``(spec, chunk)``: the same inputs give the same bits on any machine
    process or worker.
    """
    from sdtrack.arith.fixed import FixedPoint
    from sdtrack.scenario import build_reference
    from sdtrack.simulate import simulate

    spec = SweepSpec.model_validate_json(spec_json)
    point_index, lo, hi = spec.chunks()[chunk]
    point = spec.grid_points()[point_index]
    base = spec.case_base(point)
    draws = {k: v[lo:hi] for k, v in spec.draws(point_index).items()}
    n = hi - lo
    ref = build_reference(base.reference)
    err0 = draws.get("initial_error", np.broadcast_to(base.initial_error, (n, 2)))
    k1 = draws.get("k1", np.full(n, base.k1))
    k2 = draws.get("k2", np.full(n, base.k2))
    n_steps = max(round(spec.t_end / base.period), 1)
    t_end = n_steps * base.period
    case_ids = point_index * spec.random.samples + np.arange(lo, hi)
    std = (np.repeat(draws["noise_std"][:, None], 4, axis=1) if "noise_std" in draws
           else np.broadcast_to(base.noise_std, (n, 4)))
    noise = None
    if np.any(std > 0):
        noise = np.stack([
            np.random.default_rng([spec.seed, 7919, int(c)]).standard_normal((n_steps + 1, 4))
            for c in case_ids
        ]) * std[:, None, :]
    arithmetic = None
    if base.arithmetic == "fixed":
        arithmetic = FixedPoint(_type_table(base.model_dump_json(), t_end))
    res = simulate(_controller(base, k1, k2), ref, ref.initial_state(err0), base.period, t_end,
                   arithmetic=arithmetic, measurement_noise=noise,
                   input_limits=base.input_limit)
    metrics = res.metrics(spec.steady_state_from)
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
    table["noise_std_value"] = std[:, 0]
    for k, v in metrics.items():
        table[k] = np.asarray(v, dtype=float)
    table["diverged"] = res.diverged
    table["lost_tracking"] = res.diverged | ~(metrics["max_error_after_2s_m"]
                                              <= spec.failure_threshold)
    table["overflow_count"] = (np.sum([v for v in res.overflow_counts.values()], axis=0)
                               if res.overflow_counts else np.zeros(n, dtype=np.int64))
    table["arithmetic_name"] = [res.arithmetic] * n
    return pd.DataFrame(table)


def _write_chunk(store: Path, chunk: int, df: pd.DataFrame) -> None:
    path = chunk_path(store, chunk)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)


def init_store(spec: SweepSpec, store: Path, resume: bool) -> None:
    """Create the store, or check that the one to resume was made from this spec."""
    store = Path(store)
    meta_path = store / "spec.json"
    if meta_path.exists():
        if not resume:
            raise ConfigError(f"{store} already holds a sweep; continue it with --resume or "
                              "choose another --out")
        meta = json.loads(meta_path.read_text())
        if meta.get("fingerprint") != spec.fingerprint():
            raise ConfigError(f"{store} was made from a different sweep (fingerprint "
                              f"{meta.get('fingerprint', '?')[:12]}...); resume needs the same "
                              "sweep file")
    else:
        if store.exists() and any(store.iterdir()):
            raise ConfigError(f"{store} exists and is not an sdtrack sweep store")
        (store / CHUNK_DIR).mkdir(parents=True, exist_ok=True)
        meta = {"fingerprint": spec.fingerprint(), "spec": spec.model_dump(mode="json"),
                "n_cases": spec.n_cases, "n_chunks": len(spec.chunks()),
                "sdtrack_version": __version__}
        tmp = meta_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2))
        os.replace(tmp, meta_path)
    for leftover in (store / CHUNK_DIR).glob(".*.tmp"):
        leftover.unlink(missing_ok=True)  # a chunk that was being written when interrupted


def missing_chunks(spec: SweepSpec, store: Path) -> list[int]:
    return [c for c in range(len(spec.chunks())) if not chunk_path(store, c).exists()]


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
        Continue an interrupted sweep: compute only the chunks not yet stored.
    scheduler : str, optional
        Address of a Dask distributed scheduler (its workers need sdtrack installed).
    workers : int, optional
        Start a local Dask cluster of this many single-threaded worker processes.
    progress : callable, optional
        Called as ``progress(done_chunks, total_chunks)``.

    Returns
    -------
    dict with ``n_cases``, ``n_chunks``, ``computed`` (chunks computed by this call).
    """
    if scheduler is not None and workers is not None:
        raise ParameterError("give --scheduler or --workers, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ParameterError(f"workers must be an integer >= 1, got {workers!r}")
    store = Path(store)
    init_store(spec, store, resume)
    todo = missing_chunks(spec, store)
    total = len(spec.chunks())
    done = total - len(todo)
    if progress:
        progress(done, total)
    spec_json = spec.model_dump_json()
    if scheduler is None and workers is None:
        for c in todo:
            _write_chunk(store, c, run_chunk(spec_json, c))
            done += 1
            if progress:
                progress(done, total)
    else:
        done = _run_dask(spec, spec_json, store, todo, scheduler, workers, progress, done, total)
    from sdtrack.experiments.sweep.report import load_results, summarize

    summary = summarize(load_results(store), spec)
    summary.to_csv(store / ".summary.csv.tmp", index=False)
    os.replace(store / ".summary.csv.tmp", store / "summary.csv")
    summary.to_parquet(store / ".summary.parquet.tmp", index=False)
    os.replace(store / ".summary.parquet.tmp", store / "summary.parquet")
    return {"n_cases": spec.n_cases, "n_chunks": total, "computed": len(todo)}


def _run_dask(spec, spec_json, store, todo, scheduler, workers, progress, done, total) -> int:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is not None:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    futures = []
    try:
        futures = [client.submit(run_chunk, spec_json, c, key=f"sdtrack-chunk-{c}-"
                                 f"{spec.fingerprint()[:12]}", retries=2) for c in todo]
        chunk_of = {f.key: c for f, c in zip(futures, todo, strict=True)}
        for fut in as_completed(futures):
            _write_chunk(store, chunk_of[fut.key], fut.result())
            done += 1
            if progress:
                progress(done, total)
    finally:
        for f in futures:
            f.cancel()
        client.close()
        if cluster is not None:
            cluster.close()
    return done
