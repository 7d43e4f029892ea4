"""The timing model's scheduler on the C engine: ``engine/c/schedule.c``, compiled once.

The C file is the statement-for-statement twin of :func:`sdtrack.run.timing._schedule_loops` (the
same bits, ``tests/test_timing.py``). Where a C compiler works it is what
:func:`sdtrack.run.timing.timing_table` runs where a C compiler works (else the Python
original, one step at a time).
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from sdtrack.engine.c_build import packaged_library

_LIB: dict[str, Any] = {}


def library() -> Any:
    """The compiled library (built once into the kernel cache; portable C, no -march)."""
    return packaged_library("schedule.c")


def load() -> Any:
    """``sdtrack_schedule``."""
    fn = _LIB.get("fn")
    if fn is None:
        fn = ctypes.CDLL(str(library())).sdtrack_schedule
        i64, dp = ctypes.c_int64, ctypes.c_void_p
        fn.argtypes = [i64, i64, dp, dp, dp, dp, ctypes.c_double, i64, ctypes.c_double, dp]
        fn.restype = None
        _LIB["fn"] = fn
    return fn


def schedule(offset: np.ndarray, comp: np.ndarray, lost_s: np.ndarray, lost_a: np.ndarray,
             T: float, policy: int, rho: float, tm: np.ndarray) -> None:
    """Fill ``tm`` as :func:`sdtrack.run.timing._schedule_loops` does (the same arguments)."""
    fn = load()
    offset = np.ascontiguousarray(offset, dtype=np.float64)
    comp = np.ascontiguousarray(comp, dtype=np.float64)
    lost_s = np.ascontiguousarray(lost_s, dtype=np.uint8)
    lost_a = np.ascontiguousarray(lost_a, dtype=np.uint8)
    from sdtrack.ir.columns import COLUMNS

    if not (tm.flags.c_contiguous and tm.dtype == np.float64
            and tm.shape == (*offset.shape, len(COLUMNS))):
        raise ValueError(f"the timing table must be a C-contiguous float64 (B, N+1, "
                         f"{len(COLUMNS)}) array for offsets {offset.shape}, got {tm.shape}")
    if offset.ndim != 2 or not comp.shape == lost_s.shape == lost_a.shape == offset.shape:
        raise ValueError(f"offset, comp, lost_s and lost_a must share one (B, N+1) shape, got "
                         f"{offset.shape}, {comp.shape}, {lost_s.shape}, {lost_a.shape}")
    fn(offset.shape[0], offset.shape[1], offset.ctypes.data, comp.ctypes.data,
       lost_s.ctypes.data, lost_a.ctypes.data, float(T), int(policy), float(rho),
       tm.ctypes.data)
