"""The float primitives of compiled programs: one loop's scalars, compiled by numba.

Generated kernels call these as ``M.<name>``; :mod:`sdtrack.engine.array_math` has the same
functions on numpy arrays for the reference engine. Both follow IEEE 754 double precision
without fast-math, so the two engines agree bit for bit on every loop.
"""

from __future__ import annotations

import math

import numba

jit = numba.njit(cache=True, error_model="numpy")
TWO_PI = 2.0 * math.pi


@jit
def sqrt(a):
    return math.sqrt(a)


@jit
def sin(a):
    return math.sin(a)


@jit
def cos(a):
    return math.cos(a)


@jit
def atan2(y, x):
    return math.atan2(y, x)


@jit
def abs(a):
    return math.fabs(a)


@jit
def wrap_angle(a):
    """``a`` wrapped into ``(-pi, pi]``."""
    return a - TWO_PI * math.ceil((a - math.pi) / TWO_PI)


@jit
def select(c, a, b):
    return a if c else b


@jit
def clip(v, limit):
    """Actuator saturation: ``v`` clipped to ``[-limit, limit]``."""
    return min(max(v, -limit), limit)
