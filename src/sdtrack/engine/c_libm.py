"""The C library's ``sin``, ``cos`` and ``atan2`` over numpy arrays: ``engine/c/libm.c``.

What the numpy reference engine (:mod:`sdtrack.engine.array_math`) calls where the C engine
is the default: the scalar functions the compiled kernels call, so it gives their bits,
where Python's ``math`` module would go one element at a time.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from sdtrack.engine.c_build import packaged_library


def functions() -> dict[str, Any]:
    """``{"sin": f, "cos": f, "atan2": f}`` on arrays (numbers broadcast like ufuncs)."""
    lib = ctypes.CDLL(str(packaged_library("libm.c")))
    i64, dp = ctypes.c_int64, ctypes.c_void_p
    for name, n_in in (("sdtrack_sin", 1), ("sdtrack_cos", 1), ("sdtrack_atan2", 2)):
        getattr(lib, name).argtypes = [i64, *([dp] * n_in), dp]
        getattr(lib, name).restype = None

    def elementwise(fn: Any) -> Any:
        def call(*args: Any) -> Any:
            arrays = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
            flat = [np.ascontiguousarray(a).ravel() for a in arrays]
            out = np.empty(flat[0].size)
            fn(out.size, *(a.ctypes.data for a in flat), out.ctypes.data)
            return out.reshape(arrays[0].shape)[()]

        return call

    return {"sin": elementwise(lib.sdtrack_sin), "cos": elementwise(lib.sdtrack_cos),
            "atan2": elementwise(lib.sdtrack_atan2)}
