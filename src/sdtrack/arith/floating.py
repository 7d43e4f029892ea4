"""Floating-point backends: numpy arrays, and the same laws compiled by numba."""

from __future__ import annotations

import math
import types
from collections.abc import Callable
from typing import Any

import numba
import numpy as np

_TWO_PI = 2.0 * math.pi


class NumpyFloat64:
    """float64 numpy backend: values are arrays with leading batch axes (or scalars)."""

    name = "float64"
    compiled = False

    @staticmethod
    def function(fn: Callable[..., Any]) -> Callable[..., Any]:
        return fn

    @staticmethod
    def cast(value: Any, signal: str) -> Any:
        return value

    @staticmethod
    def constant(value: Any, signal: str) -> Any:
        return np.asarray(value, dtype=np.float64)

    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    atan2 = staticmethod(np.arctan2)
    where = staticmethod(np.where)
    abs = staticmethod(np.abs)

    @staticmethod
    def wrap_angle(a: Any) -> Any:
        return a - _TWO_PI * np.ceil((a - math.pi) / _TWO_PI)

    def __repr__(self) -> str:
        return "FLOAT64"


def _numba_namespace() -> types.ModuleType:
    """The numba float64 backend: a module object whose attributes are numba functions.

    numba resolves attribute access on a *module* captured by a closure at compile time, so a
    law written as ``xp.sqrt(...)`` compiles to a direct call of ``math.sqrt``. (A class
    instance would not do: numba cannot type it.)
    """
    ns = types.ModuleType("sdtrack_numba_float64")
    jit = numba.njit(cache=False, error_model="numpy")

    @jit
    def cast(value, signal):
        return value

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
    def wrap_angle(a):
        return a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)

    @jit
    def abs(a):
        return math.fabs(a)

    @jit
    def where(cond, a, b):
        return a if cond else b

    for f in (cast, sqrt, sin, cos, atan2, wrap_angle, abs, where):
        setattr(ns, f.__name__, f)
    ns.name = "float64"
    ns.compiled = True
    ns.function = _numba_function
    ns.constant = _numba_constant
    return ns


def _numba_function(fn: Callable[..., Any]) -> Callable[..., Any]:
    # error_model="numpy": a division by zero gives inf/nan (reported by the simulator as
    # divergence) instead of raising inside the kernel.
    return numba.njit(cache=False, error_model="numpy")(fn)


def _numba_constant(value: Any, signal: str) -> Any:
    return np.asarray(value, dtype=np.float64)


FLOAT64 = NumpyFloat64()
NUMBA_FLOAT64 = _numba_namespace()

_BACKENDS = {"float64": FLOAT64, "numba": NUMBA_FLOAT64}


def get_backend(name: str) -> Any:
    """Return a backend by name (``"float64"`` or ``"numba"``)."""
    try:
        return _BACKENDS[name]
    except KeyError:
        raise ValueError(
            f"arithmetic: unknown backend {name!r}; allowed: {sorted(_BACKENDS)}"
        ) from None
