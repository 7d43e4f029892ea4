"""The float64 numpy backend: laws and plant steps evaluated on arrays with batch axes."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

_TWO_PI = 2.0 * math.pi


class NumpyFloat64:
    """float64 numpy backend: values are arrays with leading batch axes (or scalars)."""

    name = "float64"

    @staticmethod
    def function(fn: Callable[..., Any]) -> Callable[..., Any]:
        return fn

    @staticmethod
    def cast(value: Any, signal: str) -> Any:
        return value

    @staticmethod
    def constant(value: Any, signal: str) -> Any:
        return np.asarray(value, dtype=np.float64)

    @staticmethod
    def parameter(name: str, value: Any) -> Any:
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


FLOAT64 = NumpyFloat64()

_BACKENDS = {"float64": FLOAT64}


def get_backend(name: str) -> Any:
    """Return a backend by name (``"float64"``)."""
    try:
        return _BACKENDS[name]
    except KeyError:
        raise ValueError(
            f"arithmetic: unknown backend {name!r}; allowed: {sorted(_BACKENDS)}"
        ) from None
