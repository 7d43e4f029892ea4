"""Tracking metrics (docs/conventions.md), evaluated at the sampling instants, batch-first.

All functions take arrays with leading batch axes and a time axis: ``times (N+1,)``,
``positions``/``reference (..., N+1, 2)`` (the positions are the plant's
``position_states``, :func:`positions`), ``inputs (..., N, p)``, ``speed (..., N+1)``.
A loop whose state became non-finite (it diverged) gets ``inf`` position errors, never NaN.
"""

from __future__ import annotations

import numpy as np

from sdtrack.errors import ParameterError

STEADY_STATE_FROM = 2.0
"""Start (s) of the steady-state window: the initial-error transient is over by then."""

WINDOW_COLUMN = "steady_state_from_s"
"""The column beside ``max_error_after_2s_m`` in every table: the start (s) of the window
the metric was taken over. The metric keeps its historical name whatever the window (a
scenario's ``steady_state_from``); this column says which window it is."""

METRIC_NAMES = (
    "rms_error_m",
    "max_error_after_2s_m",
    "final_error_m",
    "max_abs_u1",
    "max_abs_u2",
    "min_speed",
)


def window_label(steady_state_from: float = STEADY_STATE_FROM) -> str:
    """The console label of the steady-state error, ``"err t>=5s"`` for a window from 5 s."""
    return f"err t>={steady_state_from:g}s"


def positions(states: np.ndarray, position_states: tuple[int, ...]) -> np.ndarray:
    """The position ``z`` the metrics compare with ``z_d``: the states ``position_states``
    (the plant's declaration, :attr:`sdtrack.model.plants.FlatPlant.position_states`) of
    ``states (..., n)``, shape ``(..., len(position_states))`` (a view for adjacent
    indices)."""
    idx = tuple(int(i) for i in position_states)
    if idx == tuple(range(idx[0], idx[0] + len(idx))):
        return states[..., idx[0]: idx[0] + len(idx)]
    return states[..., list(idx)]


def position_error(positions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``|z(t_k) - z_d(t_k)|``, shape ``(..., N+1)``; ``inf`` where the state is not finite."""
    with np.errstate(over="ignore", invalid="ignore"):
        dx = positions[..., 0] - reference[..., 0]
        dy = positions[..., 1] - reference[..., 1]
        dx *= dx
        dy *= dy
        dx += dy
        err = np.sqrt(dx, out=dx)  # squares overflow to inf only for errors > 1e154 m
    return np.nan_to_num(err, copy=False, nan=np.inf)


def _nanfree_abs_max(a: np.ndarray, axis: int) -> np.ndarray:
    a = np.abs(a)
    return np.where(np.all(np.isfinite(a), axis=axis), np.max(a, axis=axis, initial=0.0), np.inf)


def steady_window(times: np.ndarray, steady_state_from: float) -> np.ndarray:
    """The samples ``t_k >= steady_state_from`` (to a relative 1e-9) of the steady state.

    Raises
    ------
    ParameterError
        If ``steady_state_from`` is not a finite number >= 0, or no sample lies at or after
        it.
    """
    from sdtrack.validation import steady_state_start

    steady_state_from = steady_state_start(steady_state_from)
    times = np.asarray(times)
    steady = times >= steady_state_from - 1e-9 * max(1.0, abs(steady_state_from))
    if not np.any(steady):
        raise ParameterError(
            f"steady_state_from = {steady_state_from} s lies after the horizon "
            f"t_end = {times[-1]:g} s; choose t_end >= {steady_state_from} s or a smaller "
            f"steady_state_from"
        )
    return steady


def tracking_metrics(
    times: np.ndarray,
    positions: np.ndarray,
    reference: np.ndarray,
    inputs: np.ndarray,
    speed: np.ndarray,
    steady_state_from: float = STEADY_STATE_FROM,
) -> dict[str, np.ndarray]:
    """The metrics of docs/conventions.md.

    Returns
    -------
    dict of arrays with the batch shape
        ``rms_error_m`` (RMS of the position error over all samples),
        ``max_error_after_2s_m`` (max for ``t >= steady_state_from``), ``final_error_m``,
        ``max_abs_u1``, ``max_abs_u2`` (over the held inputs), ``min_speed`` (over samples;
        ``-inf`` once diverged).

    Raises
    ------
    ParameterError
        If ``steady_state_from`` is not a finite number >= 0, or no sample lies at or after
        it.
    """
    steady = steady_window(times, steady_state_from)
    err = position_error(positions, reference)
    with np.errstate(over="ignore", invalid="ignore"):
        rms = np.sqrt(np.mean(err**2, axis=-1))
    speed = np.where(np.isfinite(speed), speed, -np.inf)
    return {
        "rms_error_m": rms,
        "max_error_after_2s_m": np.max(err[..., steady], axis=-1),
        "final_error_m": err[..., -1],
        "max_abs_u1": _nanfree_abs_max(inputs[..., 0], axis=-1),
        "max_abs_u2": _nanfree_abs_max(inputs[..., 1], axis=-1),
        "min_speed": np.min(speed, axis=-1),
    }


def fit_loglog_slope(periods: np.ndarray, errors: np.ndarray) -> float:
    """Least-squares slope of ``log(error)`` against ``log(T)`` (the convergence order)."""
    periods = np.asarray(periods, float)
    errors = np.asarray(errors, float)
    ok = np.isfinite(errors) & (errors > 0)
    if ok.sum() < 2:
        raise ParameterError("need at least two finite, positive errors to fit a slope")
    return float(np.polyfit(np.log(periods[ok]), np.log(errors[ok]), 1)[0])
