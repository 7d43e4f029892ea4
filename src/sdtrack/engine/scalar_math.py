"""The float primitives of compiled programs: one loop's scalars, compiled by numba.

Generated kernels call these as ``M.<name>``; :mod:`sdtrack.engine.array_math` has the same
functions on numpy arrays for the reference engine. Both follow IEEE 754 double precision
without fast-math, so the two engines agree bit for bit on every loop.
"""

from __future__ import annotations

import math

import numba
import numpy as np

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


# ---- metrics-only runs: the tracking metrics accumulated in the loop -----------------------
# acc = [sum of squared errors, max error from the steady-state step on, final error,
#        min speed, diverged flag, max |u_1|, ..., max |u_p|] (see sdtrack.metrics).


@jit
def track_state(acc, x1, x2, speed, z, k, steady_k):
    """Fold the sample ``k`` (position ``x1, x2``, speed) into ``acc``."""
    dx = x1 - z[k, 0]
    dy = x2 - z[k, 1]
    e = math.sqrt(dx * dx + dy * dy)
    if math.isnan(e) or math.isinf(e):
        e = math.inf
        acc[4] = 1.0
    acc[0] += e * e
    if k >= steady_k and e > acc[1]:
        acc[1] = e
    acc[2] = e
    if math.isnan(speed) or math.isinf(speed):
        speed = -math.inf
        acc[4] = 1.0
    if speed < acc[3]:
        acc[3] = speed


@jit
def track_state_at(acc, x1, x2, speed, z, g, steady_k, inside):
    """:func:`track_state` of grid instant ``g`` where ``inside`` (the timed loop's grid)."""
    if inside:
        track_state(acc, x1, x2, speed, z, g, steady_k)


@jit
def put(X, row, j, value, inside):
    """``X[row, j] = value`` where ``inside``."""
    if inside:
        X[row, j] = value


@jit
def both(a, b):
    return a and b


@jit
def most(v):
    """The loop's count (the largest over the loops on numpy)."""
    return np.int64(v)


@jit
def least(v):
    """The loop's index (the smallest over the loops on numpy)."""
    return np.int64(v)


@jit
def like_int(v, value):
    """The integer ``value`` (one per loop on numpy)."""
    return np.int64(value)


@jit
def track_input(acc, j, u):
    """Fold the applied input component ``j`` into ``acc``."""
    a = math.fabs(u)
    if math.isnan(a):
        a = math.inf
    if a > acc[5 + j]:
        acc[5 + j] = a
