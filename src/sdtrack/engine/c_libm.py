"""The C library's ``sin``, ``cos`` and ``atan2`` over numpy arrays: ``engine/c/libm.c``.

What the numpy reference engine (:mod:`sdtrack.engine.array_math`) calls where the C engine
is the default: the scalar functions the compiled kernels call, so it gives their bits,
where Python's ``math`` module would go one element at a time.

One value (a float, or an array of shape ``()`` or ``(1,)``: a batch of one loop, which a
general law's hold step passes hundreds of times per step), and for ``sin`` and ``cos`` a
small 1-D array (:data:`SMALL`), go through Python's ``math`` module instead, which calls
the same C library function on a finite argument (and on a NaN); a ctypes call over an
array of one element costs ten times more. That path is used only where it is the C
library's value: an infinite argument of ``sin`` and ``cos``, and the arguments of
``atan2`` that Python answers itself (a NaN, an infinity, ``y = 0``), go through the array
path, and :func:`functions` checks the two paths against each other bit for bit on
:func:`probe_values` before it uses the short one (``tests/test_engine.py`` checks them
over many more).
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from sdtrack.engine.c_build import packaged_library

_F64 = np.dtype(np.float64)
_ARRAY = np.ndarray
_SCALARS = (float, np.float64)


def probe_values(size: int = 256) -> np.ndarray:
    """Arguments on which the two paths must agree: signed zeros, subnormals, the largest
    float, multiples of pi (hard argument reductions), infinities, NaNs of either sign and of
    two payloads, and ``size`` each of spread values in ``[-10, 10]`` and ``[-1e3, 1e3]`` and
    of log-uniform magnitudes in ``[1e-304, 1e304]`` (a deterministic low-discrepancy
    sequence)."""
    nans = np.array([0x7FF8000000000000, 0xFFF8000000000000, 0x7FF8000000000123,
                     0x7FF4000000000000], dtype=np.uint64).view(np.float64)
    special = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-300, 1.0, -1.0,
               math.pi, -math.pi, math.pi / 2, 2 * math.pi, 1e22, -3e300,
               np.finfo(float).max, -np.finfo(float).max, math.inf, -math.inf]
    k = np.arange(1, size + 1)
    u = (k * 0.7548776662466927) % 1.0
    w = (k * 0.5698402909980532) % 1.0
    sign = np.where(k % 2 == 0, 1.0, -1.0)
    return np.concatenate([special, nans, 20.0 * u - 10.0, 2e3 * w - 1e3,
                           sign * np.exp(1400.0 * w - 700.0)])


def _array_path(fn: Any, n_in: int) -> Callable[..., Any]:
    """``fn`` (the C loop) over arrays; numbers broadcast like ufuncs, and a result of
    shape ``()`` is a numpy float."""
    if n_in == 1:
        def one(a: Any) -> Any:
            a = np.asarray(a, dtype=np.float64)
            if not a.flags.c_contiguous:
                a = a.copy()
            out = np.empty(a.shape)
            fn(out.size, a.ctypes.data, out.ctypes.data)
            return out[()]

        return one

    def two(y: Any, x: Any) -> Any:
        y = np.asarray(y, dtype=np.float64)
        x = np.asarray(x, dtype=np.float64)
        if y.shape != x.shape:
            y, x = np.broadcast_arrays(y, x)
        if not y.flags.c_contiguous:
            y = y.copy()
        if not x.flags.c_contiguous:
            x = x.copy()
        out = np.empty(y.shape)
        fn(out.size, y.ctypes.data, x.ctypes.data, out.ctypes.data)
        return out[()]

    return two


def _one_value(a: Any) -> tuple[float, bool] | None:
    """``(value, as_vector)`` of a float64 number or array of shape ``()`` or ``(1,)``
    (``as_vector``: of shape ``(1,)``); None otherwise."""
    t = type(a)
    if t is _ARRAY:
        if a.dtype is _F64:
            shape = a.shape
            if shape == (1,):
                return a[0], True
            if shape == ():
                return a[()], False
        return None
    if t in _SCALARS:
        return a, False
    return None


SMALL = 48
"""The largest array (1-D, float64) that :func:`functions` gives to Python's math module
element by element: below about 50 values, a ctypes call costs more than the loop."""


def _unary(array: Callable[[Any], Any], scalar: Callable[[float], float]
           ) -> Callable[[Any], Any]:
    """``array``, with one value, or a 1-D array of at most :data:`SMALL`, through ``scalar``
    (the C library's function through Python's math module) where every argument is finite
    or NaN (one infinite: ``array``)."""
    def call(a: Any) -> Any:
        if type(a) is np.float64:  # the hold step of one loop (array_math.one_loop)
            try:
                return np.float64(scalar(a))
            except ValueError:
                return array(a)
        if type(a) is _ARRAY and a.ndim == 1 and 1 < a.size <= SMALL and a.dtype is _F64:
            try:
                return np.fromiter(map(scalar, a.tolist()), np.float64, a.size)
            except ValueError:  # an infinite argument: the C library gives NaN
                return array(a)
        one = _one_value(a)
        if one is not None:
            v, vector = one
            try:
                r = scalar(v)
            except ValueError:  # an infinite argument: the C library gives NaN
                return array(a)
            if vector:
                out = np.empty(1)
                out[0] = r
                return out
            return np.float64(r)
        return array(a)

    return call


def _atan2(array: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    """``array``, with one pair through ``math.atan2`` where ``y`` is finite and non-zero and
    ``x`` finite (where Python calls the C library's ``atan2``; elsewhere it answers itself)."""
    isfinite = math.isfinite

    def call(y: Any, x: Any) -> Any:
        oy = _one_value(y)
        if oy is not None:
            ox = _one_value(x)
            if ox is not None:
                vy, vx = oy[0], ox[0]
                if vy != 0.0 and isfinite(vy) and isfinite(vx):
                    r = math.atan2(vy, vx)
                    if oy[1] or ox[1]:
                        out = np.empty(1)
                        out[0] = r
                        return out
                    return np.float64(r)
        return array(y, x)

    return call


def _bits(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).view(np.int64)


def agree(short: Callable[..., Any], array: Callable[..., Any], *args: np.ndarray) -> bool:
    """Whether ``short`` gives the bits of ``array`` on the whole arrays ``args`` element by
    element (as floats and as arrays of shape ``(1,)``) and on their slices of 2, 7 and
    :data:`SMALL` values."""
    want = _bits(array(*args))
    cols = [np.asarray(a, dtype=np.float64).reshape(-1) for a in args]
    n = want.size
    vectors = [short(*(c[i:i + 1] for c in cols))[0] for i in range(n)]
    floats = [short(*(float(c[i]) for c in cols)) for i in range(n)]
    if not (np.array_equal(_bits(vectors), want) and np.array_equal(_bits(floats), want)):
        return False
    for size in (2, 7, SMALL):
        for i in range(0, n - size + 1, size):
            if not np.array_equal(_bits(short(*(c[i:i + size] for c in cols))),
                                  want[i:i + size]):
                return False
    return True


def short_paths(arrays: dict[str, Callable[..., Any]]) -> dict[str, Callable[..., Any]]:
    """``arrays`` (``sin``, ``cos`` and ``atan2`` over arrays) with one value, and small
    arrays of ``sin`` and ``cos``, through Python's math module where that is the C library's
    value (see the module docstring)."""
    return {"sin": _unary(arrays["sin"], math.sin), "cos": _unary(arrays["cos"], math.cos),
            "atan2": _atan2(arrays["atan2"])}


def functions(short: bool = True) -> dict[str, Any]:
    """``{"sin": f, "cos": f, "atan2": f}`` on arrays (numbers broadcast like ufuncs).

    With ``short``, one value goes through Python's math module where it is the C library's
    value (see the module docstring), if that agrees with the array path bit for bit on
    :func:`probe_values` (else the array path alone)."""
    lib = ctypes.CDLL(str(packaged_library("libm.c")))
    i64, dp = ctypes.c_int64, ctypes.c_void_p
    for name, n_in in (("sdtrack_sin", 1), ("sdtrack_cos", 1), ("sdtrack_atan2", 2)):
        getattr(lib, name).argtypes = [i64, *([dp] * n_in), dp]
        getattr(lib, name).restype = None
    arrays = {"sin": _array_path(lib.sdtrack_sin, 1), "cos": _array_path(lib.sdtrack_cos, 1),
              "atan2": _array_path(lib.sdtrack_atan2, 2)}
    if not short:
        return arrays
    shorts = short_paths(arrays)
    a = probe_values(size=64)
    b = np.roll(a, 7)
    b[::5] = 1.0
    checks = {"sin": (a,), "cos": (a,), "atan2": (a, b)}
    return {name: fn if agree(fn, arrays[name], *checks[name]) else arrays[name]
            for name, fn in shorts.items()}
