"""The predictive law's loop on the C engine: ``engine/c/predictive.c``, compiled once.

The C file is the statement-for-statement twin of :mod:`sdtrack.engine.predictive_kernel`
(the same bits, ``tests/test_predictive.py``). It compiles in a fraction of a second where
numba takes several, and it is the law as a board would run it.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from sdtrack.engine.c_build import batch_rows, packaged_library, run_sliced
from sdtrack.timing import COLUMNS

if COLUMNS != ("interval", "remaining", "fresh", "offset", "d1", "d2", "run", "pre", "apply",
               "delay", "grid"):  # the TM_* indices of predictive.c
    raise ImportError("engine/c/predictive.c's timing columns differ from sdtrack.timing")

FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")
_LIB: dict[str, Any] = {}


def library() -> Any:
    """The compiled library (built once into the kernel cache)."""
    return packaged_library("predictive.c", FLAGS, native=True,
                            includes=("predictive_solver.c",))


def load() -> Any:
    """``sdtrack_predictive``, compiled once into the kernel cache."""
    fn = _LIB.get("fn")
    if fn is not None:
        return fn
    fn = ctypes.CDLL(str(library())).sdtrack_predictive
    i64, dp, d = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
    fn.argtypes = [i64, i64, dp, dp, dp, i64, i64, dp, i64, dp, dp, i64, i64, d, i64, i64, i64,
                   i64, d, d, d, dp, i64, dp, i64, dp, d, d, i64, dp, dp, i64, dp, i64]
    fn.restype = i64
    _LIB["fn"] = fn
    return fn


def run(states: np.ndarray, inputs: np.ndarray, zref: np.ndarray, zvel: np.ndarray,
        ref0: np.ndarray, noise: np.ndarray, noisy: bool, period: float, n_pts: int,
        horizon: int, iterations: int, first_iterations: int, damping: float, weight: float,
        terminal: float, plan: np.ndarray, sat: np.ndarray, qp_passes: int,
        capped: np.ndarray, tm: np.ndarray, xs: np.ndarray, timed: int,
        threads: int = 1) -> None:
    """The arguments of :func:`sdtrack.engine.predictive_kernel.kernel`, on the C loop (a
    batch cut into ``threads`` slices run at once; the loops are independent)."""
    from sdtrack.engine import zoh_series as zs

    fn = load()
    coef = np.ascontiguousarray(np.concatenate([zs.SINC, zs.G, zs.H]), dtype=np.float64)

    def arr(a: np.ndarray, dtype: Any = np.float64) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=dtype)

    zref, zvel = arr(zref, np.complex128), arr(zvel, np.complex128)
    ref0, noise, plan, sat, tm = arr(ref0), arr(noise), arr(plan), arr(sat), arr(tm)
    if timed and not (xs.flags.c_contiguous and xs.dtype == np.float64
                      and xs.shape == states.shape):
        raise ValueError("the C predictive loop needs C-contiguous float64 sample states "
                         "shaped like the states")
    if not (states.flags.c_contiguous and inputs.flags.c_contiguous
            and states.dtype == inputs.dtype == np.float64):
        raise ValueError("the C predictive loop needs C-contiguous float64 states and inputs")
    if not (capped.flags.c_contiguous and capped.dtype == np.int64
            and capped.shape == (states.shape[0],)):
        raise ValueError("the C predictive loop needs a C-contiguous int64 capped array, one "
                         "count per loop")
    n_steps = inputs.shape[1]

    def one(lo: int, hi: int) -> None:
        zr, zv, r0 = batch_rows(zref, lo, hi), batch_rows(zvel, lo, hi), batch_rows(ref0, lo, hi)
        w, pl, sa = batch_rows(noise, lo, hi), batch_rows(plan, lo, hi), batch_rows(sat, lo, hi)
        tb = batch_rows(tm, lo, hi)
        xsb = xs[lo:hi] if timed else xs
        failed = fn(hi - lo, n_steps, states[lo:hi].ctypes.data, inputs[lo:hi].ctypes.data,
                    zr.ctypes.data, zr.shape[0], zr.shape[1], zv.ctypes.data, zv.shape[1],
                    r0.ctypes.data, w.ctypes.data, w.shape[0], int(noisy), float(period),
                    int(n_pts), int(horizon), int(iterations), int(first_iterations),
                    float(damping), float(weight), float(terminal), pl.ctypes.data,
                    pl.shape[0], sa.ctypes.data, sa.shape[0], coef.ctypes.data,
                    float(zs.MAX_DV), float(zs.MAX_DTH), int(qp_passes), capped[lo:hi].ctypes.data,
                    tb.ctypes.data, tb.shape[0], xsb.ctypes.data, int(timed))
        if failed:
            raise MemoryError(f"the C predictive loop could not allocate its work arrays for "
                              f"{failed} loops")

    run_sliced(one, states.shape[0], threads)
