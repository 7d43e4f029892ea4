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
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack import __version__


def compiler_id(cc: tuple[str, ...]) -> str:
    """The compiler's first ``--version`` line (with the command, which tells ``zig cc``
    from the clang it wraps): part of the cache key."""
    out = subprocess.run([*cc, "--version"], capture_output=True, text=True, check=False)
    text = (out.stdout or out.stderr).strip()
    return " ".join([*(Path(c).name for c in cc), text.splitlines()[0] if text else ""])


_PROBE = "#include <math.h>\n#include <stdint.h>\nint64_t f(double x) { return (int64_t)sin(x); }\n"


@cache
def available() -> bool:
    """Whether a working C compiler is on this machine: found, and compiling a file that
    includes the C library's headers."""
    from sdtrack.engine.compiler import ToolchainError

    try:
        cc, _ = host_cc()
    except ToolchainError:
        return False
    with tempfile.TemporaryDirectory(prefix="sdtrack-probe-") as tmp:
        (Path(tmp) / "probe.c").write_text(_PROBE, encoding="utf-8")
        try:
            proc = subprocess.run([*cc, "-std=c99", "-c", "probe.c", "-o", "probe.o"], cwd=tmp,
                                  capture_output=True, timeout=60, check=False)
        except (OSError, subprocess.TimeoutExpired):
            return False
    return proc.returncode == 0


ENGINE_VAR = "SDTRACK_ENGINE"
COMPILE_NOTICE: list[Callable[[str], Any]] = []
"""A front end (the CLI) may push a factory of a status display (a context manager) shown
while a C library compiles for the first time."""
PARALLEL_FROM = 4096
"""Batches of at least this many loops run on every core (one thread per slice)."""


def auto_engine() -> str:
    """What ``engine="auto"`` (the default) runs: the C engine (``"c"``) where a C compiler
    works (the system's ``cc``, or ``zig cc`` from the ziglang wheel), else the numpy
    reference engine (``"numpy"``, the same bits). ``$SDTRACK_ENGINE`` (``c`` or ``numpy``)
    overrides the choice; with ``c`` a loop the C engine cannot build is an error, not a
    fallback."""
    choice = os.environ.get(ENGINE_VAR, "")
    if choice and choice not in ("numpy", "c"):
        from sdtrack.errors import ParameterError

        raise ParameterError(f"${ENGINE_VAR} must be 'c' or 'numpy' (or unset), got {choice!r}")
    if choice == "numpy":
        return "numpy"
    return "c" if choice == "c" or available() else "numpy"


def batch_rows(a: Any, lo: int, hi: int) -> Any:
    """Rows ``lo:hi`` of a per-loop array, or its one shared row."""
    return a[lo:hi] if a.shape[0] > 1 else a


def run_sliced(run: Callable[[int, int], None], n_loops: int, threads: int) -> None:
    """``run(lo, hi)`` over ``threads`` slices of the batch at once (a compiled loop called
    through ctypes releases the GIL; the loops are independent, so the bits do not change),
    or over the whole batch when ``threads`` is 1."""
    threads = max(1, min(int(threads), n_loops))
    if threads == 1:
        run(0, n_loops)
        return
    from concurrent.futures import ThreadPoolExecutor

    cuts = np.linspace(0, n_loops, threads + 1).astype(int)
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(run, cuts[:-1], cuts[1:]))


@cache
def native_target() -> str:
    """What ``-march=native`` means here (gcc's resolved ``-march``, else the machine): part
    of the key of a library built for this CPU, so a shared cache never hands it to
    another."""
    import platform

    cc, _ = host_cc()
    try:
        out = subprocess.run([*cc, "-march=native", "-Q", "--help=target"], capture_output=True,
                             text=True, timeout=60, check=False).stdout
    except (OSError, subprocess.TimeoutExpired):
        out = ""
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0] == "-march=":
            return parts[1]
    return f"{platform.machine()} {platform.processor()}"


@cache
def host_cc() -> tuple[tuple[str, ...], str]:
    """The host C compiler's command (:func:`sdtrack.engine.compiler.find_cc`) and its
    identity."""
    from sdtrack.engine.compiler import find_cc

    cc = find_cc()
    return cc, compiler_id(cc)


@cache
def is_gcc() -> bool:
    """Whether the host C compiler is GCC (its ``--version`` names the Free Software
    Foundation; clang and ``zig cc`` do not): GCC-only flags are given to it alone."""
    cc, _ = host_cc()
    try:
        out = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=60,
                             check=False)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return "Free Software Foundation" in (out.stdout or "") and "clang" not in out.stdout


_NOTICE_LOCK = threading.Lock()


@contextmanager
def _compile_notice() -> Iterator[None]:
    """The front end's notice while a library compiles (one at a time: compilers running
    side by side on other threads show none)."""
    if not COMPILE_NOTICE or not _NOTICE_LOCK.acquire(blocking=False):
        yield
        return
    try:
        with COMPILE_NOTICE[-1]("compiling a C kernel (first use on this machine; cached "
                                "afterwards)"):
            yield
    finally:
        _NOTICE_LOCK.release()


def build(files: dict[str, str], main: str, key_text: str, flags: tuple[str, ...],
          libs: tuple[Path, ...] = ()) -> Path:
    """Compile ``main`` (with the other ``files`` beside it) into a cached shared library,
    named by its content (and given that name as its ``SONAME``). ``libs``: libraries of the
    kernel cache it links (:func:`build`'s own), found beside it when it is loaded."""
    from sdtrack.engine.cache import cache_dir
    from sdtrack.engine.compiler import run_tool

    cc, ident = host_cc()
    key = hashlib.sha256("\n".join([__version__, ident, *flags, key_text,
                                     *(lib.name for lib in libs)]).encode())
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    lib = folder / f"sdtrack_c_{key.hexdigest()[:24]}.so"
    if not lib.exists():
        link = [f"-L{folder}", *(f"-l:{dep.name}" for dep in libs),
                "-Wl,-rpath,$ORIGIN"] if libs else []
        with _compile_notice(), tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            for name, text in files.items():
                (Path(tmp) / name).write_text(text, encoding="utf-8")
            run_tool([*cc, *flags, main, "-o", "kernel.so", f"-Wl,-soname,{lib.name}", *link,
                      "-lm"], "compiling the C engine's kernel", Path(tmp))
            os.replace(Path(tmp) / "kernel.so", lib)  # atomic for concurrent processes
    return lib




PORTABLE_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared")
"""Flags of a packaged C file with no machine-specific code (IEEE order, no fast-math)."""


def packaged_library(name: str, flags: tuple[str, ...] = PORTABLE_FLAGS,
                     native: bool = False, includes: tuple[str, ...] = ()) -> Path:
    """The C file ``sdtrack/engine/c/<name>`` compiled once into the kernel cache, with the
    files of that folder it includes (``includes``, part of the key); ``native``
    keys it by this CPU too (what ``-march=native`` means here)."""
    files = {n: packaged_source(n) for n in (name, *includes)}
    key = "\n".join(files[n] for n in (name, *includes))
    return build(files, name, key + (native_target() if native else ""), flags)


def packaged_source(name: str) -> str:
    """The text of the packaged C file ``sdtrack/engine/c/<name>``."""
    from importlib import resources

    return resources.files("sdtrack.engine").joinpath("c", name).read_text(encoding="utf-8")
