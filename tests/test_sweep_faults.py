"""Fault injection for sweep stores (issue 10): SIGKILL at random instants, truncated,
swapped and deleted chunks, a torn manifest, a full disk. After each, ``--resume`` must end
with a store identical to an uninterrupted run's, or refuse clearly.

The kills hit forked copies of this process, whose kernels are already compiled, so that 20
kills take seconds rather than 20 fresh compilations.
"""

import errno
import os
import random
import shutil
import signal
import time
from pathlib import Path

import pandas as pd
import pytest

from sdtrack.errors import ConfigError
from sdtrack.experiments.sweep import load_results, parse_sweep, run_sweep
from sdtrack.experiments.sweep import store as store_mod
from sdtrack.experiments.sweep.store import MANIFEST, chunk_path

SPEC = {
    "name": "faults", "seed": 11, "t_end": 0.6, "steady_state_from": 0.3, "chunk_size": 5,
    "grid": {"period": [0.03, 0.05]},
    "random": {"samples": 60, "initial_error": {"distribution": "disk", "radius": 5.0},
               "k1": {"distribution": "uniform", "low": 10.0, "high": 18.0}},
}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run, and how long it took."""
    spec = parse_sweep(SPEC)
    store = tmp_path_factory.mktemp("ref") / "s"
    run_sweep(spec, store)  # compiles the kernel in this process (the forks inherit it)
    shutil.rmtree(store)
    t0 = time.perf_counter()
    run_sweep(spec, store)
    return store, time.perf_counter() - t0


def assert_identical(store: Path, ref: Path) -> None:
    spec = parse_sweep(SPEC)
    for c in range(spec.n_chunks):
        assert chunk_path(store, c).read_bytes() == chunk_path(ref, c).read_bytes(), c
    assert not list((store / "chunks").glob(".*"))  # no temporary leftovers
    assert (store / "summary.csv").read_bytes() == (ref / "summary.csv").read_bytes()
    pd.testing.assert_frame_equal(load_results(store), load_results(ref))


def _resume_in_child(store: Path, first: bool) -> None:
    code = 1
    try:
        run_sweep(parse_sweep(SPEC), store, resume=not first)
        code = 0
    finally:
        os._exit(code)  # 1: the resume raised (a store the kill left unusable)


def _chunks(store: Path) -> int:
    return len(list((store / "chunks").glob("part-*.parquet"))) if store.exists() else -1


def test_sigkill_at_20_random_instants(reference, tmp_path):
    """Half the kills come at a random instant after the child stored a new chunk (so the
    sweep progresses even on a loaded machine), half at a random instant after its start."""
    ref, seconds = reference
    store = tmp_path / "s"
    rng = random.Random(2026)
    states = set()
    for i in range(20):
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            _resume_in_child(store, first=(i == 0))
        status = None
        if i % 2:
            target, deadline = _chunks(store) + 1, time.time() + 60
            while _chunks(store) < target and time.time() < deadline:
                done, st = os.waitpid(pid, os.WNOHANG)
                if done:
                    status = st
                    break
                time.sleep(0.002)
        if status is None:
            time.sleep(rng.uniform(0.0, 0.3 * seconds))
            os.kill(pid, signal.SIGKILL)
            status = os.waitpid(pid, 0)[1]
        assert os.WIFSIGNALED(status) or os.WEXITSTATUS(status) == 0, (i, status)
        states.add(_chunks(store))
    n = parse_sweep(SPEC).n_chunks
    assert any(0 < k < n for k in states), states  # some kills landed mid-sweep
    run_sweep(parse_sweep(SPEC), store, resume=True)
    assert_identical(store, ref)


def test_damaged_chunks_and_manifest(reference, tmp_path):
    ref, _ = reference
    spec = parse_sweep(SPEC)
    rng = random.Random(7)
    for trial in range(4):
        store = tmp_path / f"s{trial}"
        shutil.copytree(ref, store)
        a, b, c, d = rng.sample(range(spec.n_chunks), 4)
        size = chunk_path(store, a).stat().st_size
        with open(chunk_path(store, a), "r+b") as fh:
            fh.truncate(rng.randrange(size))
        shutil.copy(chunk_path(store, b), chunk_path(store, c))  # a swapped-in copy
        chunk_path(store, d).unlink()
        with open(store / MANIFEST, "a") as fh:
            fh.write('{"chunk": 3, "sha2')  # a torn line
        with pytest.raises(ConfigError, match=f"part-{min(a, c):06d}"):
            load_results(store)
        info = run_sweep(spec, store, resume=True)
        assert info["computed"] == 3
        assert_identical(store, ref)


def test_full_disk_while_writing_a_chunk_or_the_manifest(reference, tmp_path, monkeypatch):
    ref, _ = reference
    spec = parse_sweep(SPEC)
    real_to_parquet = pd.DataFrame.to_parquet
    real_open = open
    calls = {"n": 0}

    def parquet_half_then_full(self, path, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 7:
            real_to_parquet(self, path, *args, **kwargs)
            with real_open(path, "r+b") as fh:
                fh.truncate(os.path.getsize(path) // 2)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_to_parquet(self, path, *args, **kwargs)

    class TornAppend:
        def __init__(self, path, mode, **kw):
            self.fh = real_open(path, mode, **kw)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, text):
            self.fh.write(text[: len(text) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")

    def open_full_on_append(path, mode="r", **kw):
        if "a" in mode and calls["n"] >= 12:
            return TornAppend(path, mode, **kw)
        return real_open(path, mode, **kw)

    store = tmp_path / "s"
    monkeypatch.setattr(pd.DataFrame, "to_parquet", parquet_half_then_full)
    with pytest.raises(OSError, match="No space left"):
        run_sweep(spec, store)
    monkeypatch.setattr(store_mod, "open", open_full_on_append, raising=False)
    with pytest.raises(OSError, match="No space left"):
        run_sweep(spec, store, resume=True)
    monkeypatch.undo()
    with pytest.raises(ConfigError, match=r"chunks are corrupt \(part-0000"):
        load_results(store)  # the chunk whose manifest line was torn
    run_sweep(spec, store, resume=True)
    assert_identical(store, ref)


def test_resume_of_another_sweep_is_refused(reference, tmp_path):
    ref, _ = reference
    store = tmp_path / "s"
    shutil.copytree(ref, store)
    before = {p: p.read_bytes() for p in store.rglob("*") if p.is_file()}
    with pytest.raises(ConfigError, match="different sweep"):
        run_sweep(parse_sweep({**SPEC, "seed": 12}), store, resume=True)
    assert {p: p.read_bytes() for p in store.rglob("*") if p.is_file()} == before


def test_killed_while_creating_the_store(reference, tmp_path):
    """A kill before spec.json was renamed into place leaves only its temporary file: the
    next run starts the store afresh; a kill right after leaves no chunks folder or
    manifest: the resume makes them."""
    ref, _ = reference
    store = tmp_path / "s"
    store.mkdir()
    (store / ".spec.json.tmp").write_text('{"fingerprint": "abc')
    run_sweep(parse_sweep(SPEC), store)
    assert_identical(store, ref)
    shutil.rmtree(store / "chunks")
    (store / MANIFEST).unlink()
    run_sweep(parse_sweep(SPEC), store, resume=True)
    assert_identical(store, ref)
