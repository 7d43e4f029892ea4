"""Argument checks used at sdtrack's public boundary."""

from __future__ import annotations

import math
import numbers
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.errors import ConfigError, ParameterError


def describe(value: Any) -> str:
    """A value as an error message quotes it: its type, and its shape for an array or a
    sequence, never the data (``Timing(trace=...)``, ``ndarray of shape (3, 4)``); short
    scalars and strings as they are."""
    if value is None or isinstance(value, bool | int | float | complex | np.generic):
        return repr(value)
    if isinstance(value, str):
        return repr(value) if len(value) <= 60 else f"str of length {len(value)}"
    shape = getattr(value, "shape", None)
    if isinstance(shape, tuple):
        return f"{type(value).__name__} of shape {shape}"
    if isinstance(value, list | tuple):
        return f"{type(value).__name__} of length {len(value)}"
    text = repr(value)
    return text if len(text) <= 80 else f"{type(value).__name__}(...)"


def is_number(value: Any) -> bool:
    """True for a real number (Python or numpy, or a 0-d numeric array); False for a bool, a
    string or anything else (``float(True)`` and ``float("0.03")`` would pass silently)."""
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, numbers.Real):
        return True
    return isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"


def integer_input(value: Any) -> Any:
    """A configuration's integer field, before pydantic reads it: numpy integers as ints;
    bools, floats (``16.0``) and strings refused (pydantic's lax mode reads ``true`` as 1)."""
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"must be an integer, got {value!r}")
    return value


def bool_input(value: Any) -> Any:
    """A configuration's true/false field: a bool (numpy's too); not ``1`` or ``"yes"``."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise ValueError(f"must be true or false, got {value!r}")


def positive_finite(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not a finite number > 0."""
    if not is_number(value):
        raise ParameterError(f"{name} must be a finite number > 0, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ParameterError(f"{name} must be a finite number > 0, got {v!r}")
    return v


def nonnegative_int(name: str, value: Any, maximum: int | None = None) -> int:
    """Return ``value`` as an int, or raise if it is not an integer in ``[0, maximum]``."""
    allowed = ">= 0" if maximum is None else f"in [0, {maximum}]"
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ParameterError(f"{name} must be an integer {allowed}, got {value!r}")
    if value < 0 or (maximum is not None and value > maximum):
        raise ParameterError(f"{name} must be an integer {allowed}, got {value!r}")
    return int(value)


def number_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array (infinities and NaN kept), or raise if it holds anything
    but numbers: a bool or a string is refused (``[1, True]`` would be an int array, so a
    list's entries are looked at one by one)."""
    try:
        raw = np.asarray(value, dtype=object if isinstance(value, list | tuple) else None)
        if raw.dtype.kind not in "iufO" or (raw.dtype.kind == "O" and not all(
                is_number(v) for v in raw.ravel())):
            raise TypeError  # bools, strings
        return raw.astype(np.float64, copy=False)
    except (TypeError, ValueError, OverflowError):  # 10**400 does not fit a float
        raise ParameterError(f"{name} must be an array of numbers, got {value!r}") from None


def finite_array(name: str, value: Any, *, last_dim: int | None = None) -> np.ndarray:
    """Return ``value`` as a float64 array, or raise if it holds NaN/inf or has a bad shape."""
    arr = number_array(name, value)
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

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read {what} ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: {what} is not UTF-8 text ({err.reason} at byte "
                          f"{err.start})") from None
    except ValueError as err:  # e.g. a NUL character in the path
        raise ConfigError(f"{path!r}: cannot read {what} ({err})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: malformed TOML: {err}") from None


# ---- size guards ---------------------------------------------------------------------------

MAX_RUN_BYTES = 2 * 2**30
"""Memory one simulation call may take (trajectories of all its loops), bytes."""

MAX_RUN_SECONDS = 24 * 3600.0
"""Estimated single-core time one simulation call may take, seconds."""

SECONDS_PER_LOOP_STEP = 2.5e-7
"""A conservative single-core cost of one loop over one period (float64 kernel, with the
allocation and the metrics: ``benchmarks/bench_sweep.py`` measures ~2.6e-7 s)."""

_VALUES_PER_STEP = 8
"""float64 values per loop and step besides the state and the input: the position error, the
reference it is measured against, a measurement-noise sample and the metrics' temporaries."""


def format_bytes(n: float) -> str:
    """``n`` bytes as a short human-readable size (``"1.5 GiB"``)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover - the loop always returns


def format_seconds(s: float) -> str:
    """``s`` seconds as a short duration (``"3.2 h"``)."""
    for unit, size in (("d", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


def run_size(n_loops: int, n_steps: int, n_states: int, n_inputs: int,
             keep_trajectories: bool = True) -> tuple[float, float]:
    """Estimated memory (bytes) and single-core time (seconds) of simulating ``n_loops``
    closed loops over ``n_steps`` periods, as floats (they may be astronomically large).
    A metrics-only run (``keep_trajectories=False``) keeps two steps per loop."""
    loop_steps = float(n_loops) * (float(n_steps) + 1.0)
    kept = loop_steps if keep_trajectories else 2.0 * float(n_loops)
    nbytes = 8.0 * kept * (n_states + n_inputs + _VALUES_PER_STEP)
    return nbytes, loop_steps * SECONDS_PER_LOOP_STEP


def check_run_size(n_loops: int, n_steps: int, n_states: int, n_inputs: int, *,
                   what: str, way_out: str = "a shorter horizon t_end or a longer period",
                   max_bytes: float = MAX_RUN_BYTES,
                   max_seconds: float = MAX_RUN_SECONDS,
                   keep_trajectories: bool = True) -> tuple[float, float]:
    """Refuse a simulation that would not fit in memory or would run for days.

    Parameters
    ----------
    n_loops, n_steps, n_states, n_inputs : int
        Batch size, periods of the horizon, state and input dimensions.
    what : str
        What is being run (named in the message, e.g. ``"scenario 'paper'"``).
    way_out : str
        How to make it smaller (named in the message).
    max_bytes, max_seconds : float
        The limits (default :data:`MAX_RUN_BYTES`, :data:`MAX_RUN_SECONDS`).
    keep_trajectories : bool
        False for a metrics-only run (memory independent of the horizon).

    Returns
    -------
    (bytes, seconds) : the estimate.

    Raises
    ------
    ParameterError
        Giving the estimate, the limit and ``way_out``.
    """
    nbytes, seconds = run_size(n_loops, n_steps, n_states, n_inputs, keep_trajectories)
    if nbytes > max_bytes or seconds > max_seconds:
        raise ParameterError(
            f"{what}: {n_loops:,} loop(s) x {n_steps:,} periods would need about "
            f"{format_bytes(nbytes)} of memory (limit {format_bytes(max_bytes)}) and about "
            f"{format_seconds(seconds)} on one core (limit {format_seconds(max_seconds)}); "
            f"make it smaller: {way_out}"
        )
    return nbytes, seconds


def steady_state_start(value: Any) -> float:
    """``value`` as a float, or raise if it is not a finite number >= 0 (the start of the
    steady-state window, s)."""
    if not is_number(value):
        raise ParameterError(f"steady_state_from must be a finite number >= 0 (s), got "
                             f"{value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ParameterError(f"steady_state_from must be a finite number >= 0 (s), got {v!r}")
    return v


# ---- names and output locations -----------------------------------------------------------

_SAFE_NAME = r"[A-Za-z0-9][A-Za-z0-9._+-]{0,99}"


def safe_name(name: Any, what: str = "name") -> str:
    """Return ``name`` if it is a safe file stem, else raise :class:`ParameterError`.

    A safe stem is 1 to 100 characters of letters, digits, ``.``, ``_``, ``+`` and ``-``,
    starting with a letter or a digit: no path separator, no ``..``, not hidden, not empty.
    """
    import re

    if not isinstance(name, str) or re.fullmatch(_SAFE_NAME, name) is None or ".." in name:
        raise ParameterError(
            f"{what} must be a file stem of 1-100 letters, digits, '.', '_', '+' or '-' "
            f"starting with a letter or digit (no '/', no '..'), got {name!r}"
        )
    return name


def name_field(value: str) -> str:
    """:func:`safe_name` as a pydantic field validator (it reports a ``ValueError``)."""
    try:
        return safe_name(value, "name")
    except ParameterError as err:
        raise ValueError(str(err)) from None


def check_output_dir(out: Any, what: str = "--out") -> Path:
    """Check, without creating anything, that ``out`` can be (or is) a writable folder.

    Raises
    ------
    ParameterError
        If ``out`` (or the nearest existing parent) is a file, or is not writable.
    """
    import os

    path = Path(out)
    if str(out) == "" or "\x00" in str(out):
        raise ParameterError(f"{what} must be a folder path, got {str(out)!r}")
    probe = path
    while not probe.exists():
        if probe.is_symlink():
            raise ParameterError(f"{what} {path}: {probe} is a dangling symbolic link")
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ParameterError(f"{what} {path}: {probe} exists and is not a folder")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise ParameterError(f"{what} {path}: {probe} is not writable")
    return path


def check_output_file(out: Any, what: str = "--out") -> Path:
    """Check, without creating anything, that ``out`` can be written as a file."""
    path = Path(out)
    if path.is_dir():
        raise ParameterError(f"{what} {path} is a folder; give a file name")
    if path.name in ("", ".", ".."):
        raise ParameterError(f"{what} must be a file path, got {str(out)!r}")
    check_output_dir(path.parent if str(path.parent) else ".", what)
    return path
