"""The sweep store on disk: its layout, its manifest and its verification.

Layout (a folder)::

    spec.json                  the sweep as validated, its fingerprint, sizes, sdtrack version,
                               the steady-state window of its metrics (steady_state_from_s)
    manifest.jsonl             one line per stored chunk: its index, case range, rows, SHA-256
    chunks/part-000000.parquet one file per chunk: every case's parameters and metrics
    summary.csv, summary.parquet   statistics per grid point, once every chunk is in

Every case row carries ``steady_state_from_s`` beside ``max_error_after_2s_m``: the start (s)
of the window that metric was taken over (the sweep's ``steady_state_from``; the metric keeps
its historical name whatever the window). Stores written before that column existed lack it
in their chunks; :func:`with_window` adds it from their ``spec.json`` when they are read.

Every case row also carries the counters of its run's status channel
(:data:`sdtrack.laws.status.COUNTERS`), one integer column per counter, named by
:data:`COUNTER_COLUMNS`: the counter's own name, except ``overflows``, stored as
``overflow_count`` (its name in the stores written before the other counters were).
Stores written before carry only ``overflow_count``; :func:`with_counters` adds the other
columns, filled with 0, when they are read.

A chunk is written to a temporary name, renamed into place, then recorded in the manifest
(appended, one line). A chunk file is *valid* when the manifest's last line for it matches
the file's checksum and its case range: a truncated, overwritten or swapped chunk, or one
whose manifest line was never written (the process was killed in between), is *corrupt*.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from sdtrack import __version__
from sdtrack.config.sweep import SweepSpec
from sdtrack.errors import ConfigError
from sdtrack.laws.status import COUNTERS
from sdtrack.run.metrics import WINDOW_COLUMN

CHUNK_DIR = "chunks"
MANIFEST = "manifest.jsonl"
SPEC = "spec.json"
COUNTER_COLUMNS: dict[str, str] = {
    name: "overflow_count" if name == "overflows" else name for name in COUNTERS}
"""The case column of every status counter (:data:`sdtrack.laws.status.COUNTERS`), in its order."""


def chunk_path(store: str | Path, chunk: int) -> Path:
    """The file of chunk ``chunk``."""
    return Path(store) / CHUNK_DIR / f"part-{chunk:06d}.parquet"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_meta(store: str | Path) -> dict[str, Any]:
    """The contents of ``spec.json``.

    Raises
    ------
    ConfigError
        If the store has no ``spec.json`` or it is unreadable or corrupt.
    """
    path = Path(store) / SPEC
    if not path.is_file():
        raise ConfigError(f"{store} is not an sdtrack sweep store (no {SPEC})")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(meta, dict) or not isinstance(meta.get("spec"), dict):
            raise ValueError("no 'spec' object")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read it ({err.strerror or err})") from None
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError, the check above
        raise ConfigError(f"{path} is corrupt ({err}); the store cannot be used: delete it "
                          "and run the sweep again") from None
    return meta


def read_spec(store: str | Path) -> SweepSpec:
    """The sweep a store was made from (see :func:`read_meta` for the errors)."""
    from pydantic import ValidationError

    meta = read_meta(store)
    spec = dict(meta["spec"])
    if spec.get("engine") == "numba":  # a store of a version with the numba engine: the
        spec["engine"] = "auto"  # C engine gives its bits, and reading needs no engine
    try:
        return SweepSpec.model_validate(spec)
    except ValidationError as err:
        raise ConfigError(f"{Path(store) / SPEC} is corrupt (its sweep does not validate: "
                          f"{err.error_count()} error(s)); the store cannot be used: delete "
                          "it and run the sweep again") from None


def new_store(spec: SweepSpec, store: Path) -> None:
    """Create an empty store for ``spec`` (the folder must be absent or empty).

    ``spec.json`` comes first (written to a temporary name and renamed), so that a store
    killed while being created is either resumable or still looks empty.
    """
    store.mkdir(parents=True, exist_ok=True)
    meta = {"fingerprint": spec.fingerprint(), "spec": spec.model_dump(mode="json"),
            "n_cases": spec.n_cases, "n_chunks": spec.n_chunks,
            WINDOW_COLUMN: float(spec.steady_state_from),
            "sdtrack_version": __version__}
    tmp = store / f".{SPEC}.tmp"
    tmp.write_text(json.dumps(meta, indent=2), encoding="utf-8")
    os.replace(tmp, store / SPEC)
    open_store(store)


def open_store(store: Path) -> None:
    """Make sure the chunk folder and the manifest exist (a store killed right after its
    ``spec.json`` was written lacks them)."""
    (store / CHUNK_DIR).mkdir(exist_ok=True)
    (store / MANIFEST).touch()


def check_store_for(spec: SweepSpec, store: Path, resume: bool) -> bool:
    """Check, without changing anything, that ``store`` may receive ``spec``.

    Returns True if the store exists (and is to be resumed), False if it is to be created.

    Raises
    ------
    ConfigError
        If the store holds a sweep and ``resume`` is false, holds another sweep, is corrupt,
        or is a non-empty folder that is not a store.
    """
    if (store / SPEC).exists():
        if not resume:
            raise ConfigError(f"{store} already holds a sweep; continue it with --resume or "
                              "choose another --out")
        meta = read_meta(store)
        if meta.get("fingerprint") != spec.fingerprint():
            raise ConfigError(f"{store} was made from a different sweep (or another sdtrack "
                              f"version; fingerprint {str(meta.get('fingerprint', '?'))[:12]}"
                              "...); resume needs the same sweep file")
        return True
    if store.exists() and (not store.is_dir()
                           or any(p.name != f".{SPEC}.tmp" for p in store.iterdir())):
        raise ConfigError(f"{store} exists and is not an sdtrack sweep store")
    return False  # absent, empty, or left by a kill before its spec.json was in place


def read_manifest(store: Path) -> dict[int, dict[str, Any]]:
    """Chunk -> its last manifest entry; lines that do not parse (torn) are ignored."""
    out: dict[int, dict[str, Any]] = {}
    try:
        text = (Path(store) / MANIFEST).read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return out
    for line in text.splitlines():
        try:
            entry = json.loads(line)
            out[int(entry["chunk"])] = entry
        except (ValueError, KeyError, TypeError):
            continue
    return out


def repair_manifest_end(store: Path) -> None:
    """End the manifest with a newline, so that a line torn by a kill stays alone."""
    path = Path(store) / MANIFEST
    if not path.exists():
        path.touch()
        return
    with open(path, "rb+") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() > 0:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                fh.write(b"\n")


def expected_entry(spec: SweepSpec, chunk: int) -> dict[str, int]:
    """The case range and row count chunk ``chunk`` must hold."""
    point, lo, hi = spec.chunk(chunk)
    first = point * spec.random.samples + lo
    return {"chunk": chunk, "first_case": first, "end_case": first + hi - lo, "rows": hi - lo}


def with_window(df: Any, spec: SweepSpec) -> Any:
    """``df`` with the column ``steady_state_from_s`` (the sweep's ``steady_state_from``)
    right after ``max_error_after_2s_m``; ``df`` itself if it has the column already.

    Parameters
    ----------
    df : pandas.DataFrame
        Case rows of a sweep (a chunk, or every chunk of a store).
    spec : SweepSpec
        The sweep they come from.

    Returns
    -------
    pandas.DataFrame
        A copy with the column, or ``df``.
    """
    if WINDOW_COLUMN in df.columns:
        return df
    df = df.copy()
    at = (df.columns.get_loc("max_error_after_2s_m") + 1
          if "max_error_after_2s_m" in df.columns else len(df.columns))
    df.insert(at, WINDOW_COLUMN, float(spec.steady_state_from))
    return df


def with_counters(df: Any) -> Any:
    """``df`` with a column for every status counter (:data:`COUNTER_COLUMNS`); ``df``
    itself if it has them all.

    A store written before its chunks carried every counter has ``overflow_count`` only:
    the missing counters' columns are added, filled with 0, each where a new chunk has it
    (:data:`COUNTER_COLUMNS`' order, before ``overflow_count``). A 0 there means *not
    recorded*: such a store's predictive cases may have had QP stops at the default pass
    limit that nobody counted (the SD, CT+Hold and steering laws count none of these).

    Parameters
    ----------
    df : pandas.DataFrame
        Case rows of a sweep (a chunk, or every chunk of a store).

    Returns
    -------
    pandas.DataFrame
        A copy with the columns, or ``df``.
    """
    columns = list(COUNTER_COLUMNS.values())
    missing = [c for c in columns if c not in df.columns]
    if not missing:
        return df
    df = df.copy()
    for column in missing:
        after = [c for c in columns[columns.index(column) + 1:] if c in df.columns]
        at = df.columns.get_loc(after[0]) if after else len(df.columns)
        df.insert(at, column, 0)  # int64
    return df


def write_chunk(spec: SweepSpec, store: Path, chunk: int, df: Any) -> None:
    """Store a chunk's frame (with its window column, :func:`with_window`): temporary file,
    rename, manifest line."""
    df = with_window(df, spec)
    path = chunk_path(store, chunk)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        df.to_parquet(tmp, index=False)
        digest = file_sha256(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    line = json.dumps({**expected_entry(spec, chunk), "sha256": digest}) + "\n"
    with open(Path(store) / MANIFEST, "a", encoding="utf-8") as fh:
        fh.write(line)


def verify_store(spec: SweepSpec, store: Path) -> tuple[list[int], list[int]]:
    """``(missing, corrupt)`` chunk indices of a store (see the module docstring)."""
    store = Path(store)
    manifest = read_manifest(store)
    try:
        present = set(os.listdir(store / CHUNK_DIR))
    except FileNotFoundError:
        present = set()
    missing, corrupt = [], []
    for c in range(spec.n_chunks):
        path = chunk_path(store, c)
        if path.name not in present:
            missing.append(c)
            continue
        entry = manifest.get(c)
        want = expected_entry(spec, c)
        try:
            ok = (entry is not None and all(entry.get(k) == v for k, v in want.items())
                  and entry.get("sha256") == file_sha256(path))
        except OSError:  # not a readable file
            ok = False
        if not ok:
            corrupt.append(c)
    return missing, corrupt


def describe_chunks(chunks: list[int], limit: int = 10) -> str:
    """``"part-000003, part-000007 (and 5 more)"``."""
    names = ", ".join(chunk_path(".", c).stem for c in chunks[:limit])
    return names + (f" (and {len(chunks) - limit} more)" if len(chunks) > limit else "")
