"""The C engine (``engine="c"``): the one loop as generated C, compiled on this machine.

The same traced programs as the Python reference loop (:mod:`sdtrack.engine.codegen`: the
law's ``init`` and ``step``, the plant's hold) are written as C and compiled once into the
kernel cache (:mod:`sdtrack.engine.c_build`):

float64
    :mod:`sdtrack.engine.c_lanes`: one loop at a time (``engine="c"``) or
    :data:`~sdtrack.engine.c_lanes.LANES` at a time (``"c-vector"``), IEEE arithmetic in the
    program's order (``-ffp-contract=off``, no fast-math). ``engine="c"`` calls the C
    library's scalar ``sin``, ``cos`` and ``atan2``: the states are the reference engine's bits
    (``tests/test_engine.py``). ``engine="c-vector"`` calls glibc's vector variants
    (libmvec, <= 4 ulp), 8 loops per block: more throughput on large batches, the states within
    1e-12 relative of the others (tested), not their bits;
fixed point
    :mod:`sdtrack.engine.c_fixed`: the integer-only law of :mod:`sdtrack.deploy` with the
    scalar C library for the float plant, one loop after the other: the states, inputs and
    overflow counts are the reference engine's bits. A type table is compiled in, so each table
    is its own library.

A loop gives the same bits alone or in any batch, serial or threaded.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.engine.c_build import batch_rows, build, native_target, packaged_source, run_sliced
from sdtrack.engine.c_fixed import fixed_kernel_source
from sdtrack.engine.c_lanes import (
    LANES,
    LOOP_FILES,
    VECTOR_DEFINES,
    flags_for,
    kernel_libraries,
    kernel_source,
)
from sdtrack.ir.program import LoopProgram


def _loop_files() -> dict[str, str]:
    return {name: packaged_source(name) for name in LOOP_FILES}


def float_library(lp: LoopProgram, vector: bool = False) -> Path:
    """The compiled library of a float program (built once into the kernel cache)."""
    source = kernel_source(lp, vector)
    flags = flags_for(source) + (VECTOR_DEFINES if vector else ())
    files = {"kernel.c": source, **_loop_files()}
    return build(files, "kernel.c", "".join(files.values()) + native_target(), flags,
                 kernel_libraries(lp))


def fixed_library(lp: LoopProgram, controller: Any, plant: Any, fx: Any) -> Path:
    """The compiled library of a fixed-point program under ``fx``'s table."""
    header, law, driver = fixed_kernel_source(lp, controller, plant, fx)
    files = {"sdtrack_law.h": header, "sdtrack_law.c": law, "kernel.c": driver,
             **_loop_files()}
    return build(files, "kernel.c", "".join(files.values()), FIXED_FLAGS)


def prebuild(jobs: list[Any]) -> Any:
    """Compile the libraries of ``jobs`` (``(controller, plant, arithmetic)``, or a function
    that builds one) at once, one compiler per core, in the background; returns the executor
    (``shutdown()`` waits). A failure is left for the run that needs the library, which
    reports it."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    from sdtrack.ir.program import trace_loop

    def one(job: Any) -> None:
        try:
            if callable(job):
                job()
                return
            controller, plant, fx = job
            lp = trace_loop(controller, plant, fixed=fx is not None)
            if fx is None:
                float_library(lp)
            else:
                fixed_library(lp, controller, plant, fx)
        except Exception:  # reported by the run that needs the library
            pass

    pool = ThreadPoolExecutor(max(1, os.cpu_count() or 1))
    for job in jobs:
        pool.submit(one, job)
    return pool


def load(lp: LoopProgram, vector: bool = False) -> Any:
    """``sdtrack_kernel`` of a float program, compiled once into the kernel cache (with
    libmvec's vector sin/cos/atan2 if ``vector``)."""
    flavour = "c-vector" if vector else "c"
    fn = lp.modules.get(flavour)
    if fn is not None:
        return fn
    fn = kernel_function(float_library(lp, vector))
    lp.modules[flavour] = fn
    return fn


def kernel_function(lib: Path) -> Any:
    """``sdtrack_kernel`` of a compiled library (``engine/c/loop_export.c``)."""
    fn = ctypes.CDLL(str(lib)).sdtrack_kernel
    i64, dp = ctypes.c_int64, ctypes.c_void_p
    fn.argtypes = [i64, i64, dp, dp, i64, dp, dp, i64, dp, i64, dp, i64, dp, i64,
                   ctypes.c_double, dp, dp, i64, dp, i64, i64, dp, i64, i64, dp, dp, dp]
    fn.restype = None
    return fn


FIXED_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-DSDTRACK_UNROLL")


def load_fixed(lp: LoopProgram, controller: Any, plant: Any, fx: Any) -> Any:
    """``sdtrack_kernel`` of ``fx``'s type table (the layout is compiled in, so a table is a
    library), compiled once into the kernel cache."""
    key = ("c-fixed", tuple(sorted(fx.table.types.items())), fx.cordic_iterations)
    fn = lp.modules.get(key)
    if fn is not None:
        return fn
    fn = kernel_function(fixed_library(lp, controller, plant, fx))
    lp.modules[key] = fn
    return fn


def run_c(lp: LoopProgram, f: Any, states: np.ndarray, inputs: np.ndarray,
          noise: np.ndarray | None, limits: np.ndarray, period: float,
          tracking: Any = None, threads: int = 1, fixed: Any = None,
          counts: np.ndarray | None = None, timing: np.ndarray | None = None,
          sample_states: np.ndarray | None = None, vector: bool = False) -> None:
    """Every loop through the C engine (the arguments of
    :func:`sdtrack.engine.run.run_reference`, batch first).

    ``timing`` is the table ``(B or 1, N+1, columns)`` of :mod:`sdtrack.run.timing`
    (None: the nominal loop); a timed run writes the states at the actual sample instants into
    ``sample_states (B, N+1, n)`` if given. ``vector``: libmvec's sin/cos/atan2 (float64).

    ``fixed = (controller, plant, FixedPoint)`` runs the fixed-point kernel (``f`` then holds
    the raw reference and parameters) and adds its overflow counts to ``counts (B, n_sig)``.
    With ``threads > 1`` the batch is cut into that many slices run at once (ctypes
    releases the GIL); the loops are independent, so the bits do not change.
    """
    fn = load(lp, vector) if fixed is None else load_fixed(lp, *fixed)
    n_loops = states.shape[0]
    n_steps = f.ref.shape[1] - 1

    def arr(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.float64)

    def iarr(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.int64)

    x0 = arr(states[:, 0])
    ref = arr(f.ref) if fixed is None else iarr(f.ref)
    par = f.params if f.params.size else np.zeros((1, 1))
    par = arr(par) if fixed is None else iarr(par)
    cnt = counts if counts is not None else np.zeros((n_loops, 1), dtype=np.int64)
    if fixed is not None and not (cnt.flags.c_contiguous and cnt.dtype == np.int64):
        raise ValueError("run_c needs C-contiguous int64 overflow counts")
    hp = arr(f.hold_params if f.hold_params.size else np.zeros(1))
    if hp.ndim == 1:
        hp = hp[None]  # one row shared by every loop (stride 0)
    lim = arr(limits)
    w = arr(noise) if noise is not None else None
    ref_pos = arr(tracking.ref_pos) if tracking is not None else np.zeros((1, 1, 2))
    acc = tracking.acc if tracking is not None else np.zeros((n_loops, 1))
    if not (acc.flags.c_contiguous and states.flags.c_contiguous
            and inputs.flags.c_contiguous):
        raise ValueError("run_c needs C-contiguous states, inputs and accumulators")
    tm = arr(timing) if timing is not None else np.zeros((1, 1, 1))
    xs = sample_states
    if xs is not None and not (xs.flags.c_contiguous and xs.dtype == np.float64):
        raise ValueError("run_c needs C-contiguous float64 sample states")

    def run(lo: int, hi: int) -> None:
        r, rp = batch_rows(ref, lo, hi), batch_rows(ref_pos, lo, hi)
        pa, li = batch_rows(par, lo, hi), batch_rows(lim, lo, hi)
        wn = w[lo:hi] if w is not None else np.zeros(1)
        tl, hr = batch_rows(tm, lo, hi), batch_rows(hp, lo, hi)
        fn(hi - lo, n_steps, x0[lo:hi].ctypes.data, r.ctypes.data, r.shape[0],
           rp.ctypes.data, pa.ctypes.data, pa.shape[0], hr.ctypes.data,
           hr.shape[1] if hr.shape[0] > 1 else 0, li.ctypes.data,
           li.shape[0], wn.ctypes.data, int(w is not None), float(period),
           states[lo:hi].ctypes.data, inputs[lo:hi].ctypes.data, int(tracking is None),
           acc[lo:hi].ctypes.data, int(tracking is not None),
           int(tracking.steady_k if tracking is not None else 0),
           tl.ctypes.data, tl.shape[0], int(timing is not None),
           xs[lo:hi].ctypes.data if xs is not None else None, cnt[lo:hi].ctypes.data, None)

    run_sliced(run, n_loops, min(int(threads), n_loops // LANES or 1))
