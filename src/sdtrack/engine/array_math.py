"""The float primitives of programs run on numpy arrays (the reference engine).

Elementwise over a batch axis (the C engine's loop calls the same operations on one lane),
plus :func:`record`, which the range-recording programs call at every named signal.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi

sqrt = np.sqrt  # correctly rounded everywhere
abs = np.abs
select = np.where

# numpy's own sin, cos and arctan2 may be SIMD implementations that differ from the C
# library's in the last ulp; these call the C library, as the C engine does, so the reference
# engine gives its bits: through a small C library where a C compiler works
# (engine/c/libm.c), else through Python's math module (which calls the same C library,
# element by element).
_LIBM: dict = {}


def _libm() -> dict:
    if not _LIBM:
        from sdtrack.engine.c_build import available

        if available():
            from sdtrack.engine import c_libm
            from sdtrack.engine.compiler import ToolchainError

            try:
                _LIBM.update(c_libm.functions())
            except (ToolchainError, OSError):
                pass
        if not _LIBM:
            _LIBM.update(math_module_libm())
    return _LIBM


def _nan_outside(fn):
    """``fn`` of a finite argument, NaN of an infinite one (as C's ``sin`` and ``cos`` give;
    Python's raise ``ValueError``), NaN of NaN."""
    def call(a):
        return fn(a) if math.isfinite(a) else math.nan

    return call


def math_module_libm() -> dict:
    """``sin``, ``cos`` and ``atan2`` of Python's math module (the C library's) over arrays,
    element by element: the reference engine's functions without a C compiler (one value
    and small arrays without ``numpy.vectorize``, :func:`sdtrack.engine.c_libm.short_paths`)."""
    from sdtrack.engine.c_libm import short_paths

    return short_paths({"sin": np.vectorize(_nan_outside(math.sin), otypes=[float]),
                        "cos": np.vectorize(_nan_outside(math.cos), otypes=[float]),
                        "atan2": np.vectorize(math.atan2, otypes=[float])})


def sin(a):
    """The C library's ``sin``, elementwise."""
    return (_LIBM or _libm())["sin"](a)


def cos(a):
    """The C library's ``cos``, elementwise."""
    return (_LIBM or _libm())["cos"](a)


def atan2(y, x):
    """The C library's ``atan2``, elementwise."""
    return (_LIBM or _libm())["atan2"](y, x)


_F64 = np.dtype(np.float64)


def _one_value(v) -> bool:
    return type(v) is np.ndarray and v.shape == (1,) and v.dtype is _F64


def one_loop(hold):
    """``hold(x, u, tau, h)`` (a traced hold step), on numpy floats where the batch is one
    loop: every state and input an array of shape ``(1,)`` and ``tau`` a number or one
    value. The same operations on scalars give the same bits (IEEE arithmetic, the same
    ``sin`` and ``cos``) and cost a fraction of a one-element array's; the result is again
    arrays of shape ``(1,)``. A larger batch runs ``hold`` as it is."""
    def call(x, u, tau, h):
        if all(map(_one_value, x)) and all(map(_one_value, u)):
            if type(tau) is np.ndarray:
                t = tau[0] if tau.shape == (1,) else tau[()] if tau.shape == () else None
            else:
                t = np.float64(tau)
            if t is not None:
                out = hold(tuple(v[0] for v in x), tuple(v[0] for v in u), t, h)
                return tuple(np.array((v,), dtype=np.float64) for v in out)
        return hold(x, u, tau, h)

    return call


def wrap_angle(a):
    """``a`` wrapped into ``(-pi, pi]``."""
    return a - TWO_PI * np.ceil((a - math.pi) / TWO_PI)


def clip(v, limit):
    """Actuator saturation: ``v`` clipped to ``[-limit, limit]``."""
    return np.minimum(np.maximum(v, -limit), limit)


def record(v, ranges, slot):
    """Widen ``ranges[slot] = (min, max)`` by the finite values of ``v``; return ``v``."""
    a = np.asarray(v, dtype=float)
    a = a[np.isfinite(a)]
    if a.size:
        ranges[slot, 0] = min(ranges[slot, 0], float(a.min()))
        ranges[slot, 1] = max(ranges[slot, 1], float(a.max()))
    return v


def track_state(acc, x1, x2, speed, z, k, steady_k):
    """Fold the sample ``k`` of every loop into ``acc (A, B)`` (its C twin: ``track_state``
    in ``engine/c/loop.h``)."""
    dx = x1 - z[k, 0]
    dy = x2 - z[k, 1]
    e = np.sqrt(dx * dx + dy * dy)
    bad = ~np.isfinite(e)
    e = np.where(bad, np.inf, e)
    acc[0] += e * e
    if k >= steady_k:
        acc[1] = np.maximum(acc[1], e)
    acc[2] = e
    sbad = ~np.isfinite(speed)
    acc[3] = np.minimum(acc[3], np.where(sbad, -np.inf, speed))
    acc[4] = np.where(bad | sbad, 1.0, acc[4])


def track_state_at(acc, x1, x2, speed, z, g, steady_k, inside):
    """:func:`track_state` of grid instant ``g[b]`` for the loops ``b`` where ``inside``."""
    idx = np.nonzero(inside)[0]
    if not idx.size:
        return
    shape = np.shape(inside)
    gi = np.broadcast_to(g, shape)[idx]

    def at(v):
        return np.broadcast_to(v, shape)[idx]

    zi = idx if z.shape[-1] > 1 else np.zeros_like(idx)  # one shared reference, or per loop
    dx = at(x1) - z[gi, 0, zi]
    dy = at(x2) - z[gi, 1, zi]
    e = np.sqrt(dx * dx + dy * dy)
    bad = ~np.isfinite(e)
    e = np.where(bad, np.inf, e)
    acc[0, idx] += e * e
    acc[1, idx] = np.where(gi >= steady_k, np.maximum(acc[1, idx], e), acc[1, idx])
    acc[2, idx] = e
    sp = at(speed)
    sbad = ~np.isfinite(sp)
    acc[3, idx] = np.minimum(acc[3, idx], np.where(sbad, -np.inf, sp))
    acc[4, idx] = np.where(bad | sbad, 1.0, acc[4, idx])


def put(X, row, j, value, inside):
    """``X[row[b], j, b] = value[b]`` for the loops ``b`` where ``inside``."""
    idx = np.nonzero(inside)[0]
    if idx.size:
        shape = np.shape(inside)
        X[np.broadcast_to(row, shape)[idx], j, idx] = np.broadcast_to(value, shape)[idx]


def both(a, b):
    return np.logical_and(a, b)


def most(v):
    return int(np.max(v))


def least(v):
    return int(np.min(v))


def like_int(v, value):
    return np.full(np.shape(v), value, dtype=np.int64)


def track_input(acc, j, u):
    """Fold the applied input component ``j`` of every loop into ``acc``."""
    a = np.abs(u)
    acc[5 + j] = np.maximum(acc[5 + j], np.where(np.isnan(a), np.inf, a))
