"""All-or-nothing output folders: a command writes into a staging folder, and its files
move into ``--out`` only once everything has been written.

A command that fails (bad input found late, a full disk, Ctrl-C) leaves ``--out`` as it was:
the staging folder is removed, and so is ``--out`` itself (with any parent) if the command
created it. Only SIGKILL can leave a hidden ``.sdtrack-staging-*`` folder behind.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sdtrack.validation import check_output_dir

STAGING_PREFIX = ".sdtrack-staging-"


def _make_dirs(path: Path) -> list[Path]:
    """Create ``path`` and missing parents; return those created, outermost first."""
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for d in reversed(missing):
        d.mkdir()
    return list(reversed(missing))


def _commit(stage: Path, out: Path) -> None:
    for src in sorted(p for p in stage.rglob("*") if not p.is_dir()):
        dst = out / src.relative_to(stage)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)


@contextmanager
def staged_output(out: str | os.PathLike) -> Iterator[Path]:
    """A staging folder whose files replace their namesakes in ``out`` on success.

    Parameters
    ----------
    out : path
        The output folder (created if missing; checked first with
        :func:`sdtrack.validation.check_output_dir`).

    Yields
    ------
    Path
        The folder to write into (hidden, inside ``out``).
    """
    out = check_output_dir(out)
    created = _make_dirs(out)
    stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    try:
        yield stage
        _commit(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        for d in reversed(created):
            try:
                d.rmdir()
            except OSError:
                break
        raise
    shutil.rmtree(stage, ignore_errors=True)
