"""Compiling kernels in a background process while the foreground works on something else.

A kernel is compiled once per machine (then loaded from the disk cache, see
:mod:`sdtrack.engine.cache`), but that first compilation takes seconds. A command that knows
which numba kernels it will need later (``sdtrack reproduce`` without a C compiler: its
16-bit fixed-point kernels)
starts :func:`prefetch` with them: a child process runs each configuration for one period,
which compiles and caches its kernel on the other core, and the foreground
:meth:`Prefetch.wait`\\ s for it just before the first run that needs one, then loads it. The
kernels are the same either way, so the results are too.

Run as ``python -m sdtrack.engine.prefetch`` with a pickled job list on stdin.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from typing import Any

from sdtrack.engine import cache


def is_compiled(name: str) -> bool:
    """Whether the kernel ``name`` was compiled into the cache before (a marker file)."""
    return (cache.cache_dir() / f"{name}.compiled").exists()


def mark_compiled(name: str) -> None:
    """Record that the kernel ``name`` has been compiled into the cache (best effort)."""
    try:
        (cache.cache_dir() / f"{name}.compiled").touch()
    except OSError:
        pass


class Prefetch:
    """A running prefetch (or none): use as a context manager, call :meth:`wait`."""

    def __init__(self, proc: subprocess.Popen | None) -> None:
        self.proc = proc

    def wait(self, timeout: float = 600.0) -> None:
        """Block until the child is done; on any failure the foreground compiles itself."""
        if self.proc is None:
            return
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc = None

    def __enter__(self) -> Prefetch:
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


def prefetch(jobs: list[tuple[Any, Any, Any]]) -> Prefetch:
    """Compile the kernels of ``jobs`` (``(controller, plant, arithmetic)``) in a child
    process, unless they are cached already or the machine has a single core."""
    from sdtrack.engine import codegen
    from sdtrack.engine.program import trace_loop

    todo = [(c, p, a) for c, p, a in jobs
            if not is_compiled(cache.kernel_name(codegen.module_source(
                trace_loop(c, p, fixed=a is not None), "numba")))]
    if not todo or (os.cpu_count() or 1) < 2:
        return Prefetch(None)
    try:
        payload = pickle.dumps(todo)
    except (pickle.PicklingError, TypeError, AttributeError):
        return Prefetch(None)  # e.g. a law defined in a notebook: compile in the foreground
    proc = subprocess.Popen([sys.executable, "-m", "sdtrack.engine.prefetch"],
                            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        assert proc.stdin is not None
        proc.stdin.write(payload)
        proc.stdin.close()
    except OSError:
        proc.kill()
        proc.wait()
        return Prefetch(None)
    return Prefetch(proc)


def _main() -> None:
    import numpy as np

    from sdtrack.references import Sinusoid
    from sdtrack.simulate import simulate

    ref = Sinusoid.paper()
    for controller, plant, arithmetic in pickle.loads(sys.stdin.buffer.read()):
        x0 = np.zeros(plant.n_states)
        x0[:2] = ref.derivatives(np.zeros(1))[0, 0]
        x0[plant.speed_index] = 1.0
        simulate(controller, ref, x0, 0.01, 0.02, plant=plant, arithmetic=arithmetic,
                 engine="numba")


if __name__ == "__main__":
    _main()
