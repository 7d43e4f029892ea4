"""The host C compiler for the C engine, and its cache of compiled libraries.

A library is named by the hash of its source, the package version, the compiler's identity
and the flags, and kept in the kernel cache folder (:mod:`sdtrack.engine.cache`): an entry
cannot go stale, and a new process loads it instead of compiling.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from functools import cache
from pathlib import Path
from typing import Any

from sdtrack import __version__


def compiler_id(cc: str) -> str:
    """The compiler's first ``--version`` line: part of the cache key."""
    out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=False)
    return (out.stdout or out.stderr).splitlines()[0] if (out.stdout or out.stderr) else cc


@cache
def available() -> bool:
    """Whether a C compiler is on this machine (the C engine can run)."""
    from sdtrack.codegen.build import ToolchainError

    try:
        host_cc()
    except ToolchainError:
        return False
    return True


def preferred_engine(arithmetic: Any) -> str:
    """The engine the commands use: fixed point on the C engine where a C compiler is found
    (the numba kernel's bits, compiled in a fraction of a second instead of several seconds),
    everything else on the numba kernel."""
    return "c" if arithmetic is not None and available() else "numba"


@cache
def host_cc() -> tuple[str, str]:
    """The host C compiler (:func:`sdtrack.codegen.build.find_cc`) and its identity."""
    from sdtrack.codegen.build import find_cc

    cc = find_cc()
    return cc, compiler_id(cc)


def build(files: dict[str, str], main: str, key_text: str, flags: tuple[str, ...]) -> Path:
    """Compile ``main`` (with the other ``files`` beside it) into a cached shared library."""
    from sdtrack.codegen.build import run_tool
    from sdtrack.engine.cache import cache_dir

    cc, ident = host_cc()
    key = hashlib.sha256("\n".join([__version__, ident, *flags, key_text]).encode())
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    lib = folder / f"sdtrack_c_{key.hexdigest()[:24]}.so"
    if not lib.exists():
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            for name, text in files.items():
                (Path(tmp) / name).write_text(text, encoding="utf-8")
            run_tool([cc, *flags, main, "-o", "kernel.so", "-lm"],
                     "compiling the C engine's kernel", Path(tmp))
            os.replace(Path(tmp) / "kernel.so", lib)  # atomic for concurrent processes
    return lib


