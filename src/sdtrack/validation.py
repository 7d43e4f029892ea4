"""Argument checks used at sdtrack's public boundary (DESIGN.md §3, principle 6)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sdtrack.errors import ConfigError, ParameterError


def positive_finite(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not a finite number > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a finite number > 0, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ParameterError(f"{name} must be a finite number > 0, got {v!r}")
    return v


def nonnegative_int(name: str, value: Any) -> int:
    """Return ``value`` as an int, or raise if it is not an integer >= 0."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ParameterError(f"{name} must be an integer >= 0, got {value!r}")
    if value < 0:
        raise ParameterError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def finite_array(name: str, value: Any, *, last_dim: int | None = None) -> np.ndarray:
    """Return ``value`` as a float64 array, or raise if it holds NaN/inf or has a bad shape."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be an array of numbers, got {value!r}") from None
    if last_dim is not None and (arr.ndim == 0 or arr.shape[-1] != last_dim):
        raise ParameterError(
            f"{name} must have shape (..., {last_dim}), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ParameterError(f"{name} must be finite; found {arr[bad]!r} at index {bad}")
    return arr


def horizon_steps(t_end: float, period: float, *, rtol: float = 1e-9) -> int:
    """Number of periods ``N = round(t_end / T)``; the horizon must be a multiple of T.

    Raises
    ------
    ParameterError
        If ``t_end`` is not a positive multiple of ``period`` (relative tolerance ``rtol``).
    """
    t_end = positive_finite("t_end", t_end)
    period = positive_finite("period", period)
    n = round(t_end / period)
    if n < 1 or abs(n * period - t_end) > rtol * max(t_end, period):
        raise ParameterError(
            f"t_end = {t_end!r} s must be a positive integer multiple of the period "
            f"T = {period!r} s (t_end / T = {t_end / period!r}); nearest multiples: "
            f"{max(math.floor(t_end / period), 1) * period:.12g} s and "
            f"{math.ceil(t_end / period) * period:.12g} s"
        )
    return n


def read_toml(path: Any, what: str) -> dict:
    """Read a TOML file; :class:`ConfigError` (naming the file and ``what`` it should be)
    if it is missing or malformed."""
    import tomllib
    from pathlib import Path

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read {what} ({err.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: malformed TOML: {err}") from None
