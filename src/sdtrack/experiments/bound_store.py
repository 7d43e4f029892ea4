"""Bounds kept once computed, so that every law's metrics row can be set against its bound.

:func:`sdtrack.experiments.bound.optimal_bound` takes seconds to minutes; a law's run,
milliseconds. Each
converged bound is recorded under the hash of the problem it solves (the reference, the
initial state, ``T``, the horizon, the limits, ``V_min``, the steady-state window, the
objective and the points per period) in the user's cache folder (``bounds/`` in the kernel
cache, :func:`sdtrack.engine.cache.cache_dir`). A metrics row of a run of the same problem
(``sdtrack simulate``, the predictive table of ``sdtrack reproduce``) then gains
``bound_objective``, ``bound_m`` and ``bound_ratio`` = error / bound. The package version is
part of the hash, and the reference enters by its ``repr`` (its parameters; a reference
defined by a user function, by that function's name). The bound is of the noise-free,
perfect-timing float problem: a noisy, timed or fixed-point run of the same problem is set
against it too (how far its faults leave it from the ideal).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from typing import Any

import numpy as np

from sdtrack import __version__

BOUND_COLUMNS = ("bound_objective", "bound_m", "bound_ratio")
"""The columns a metrics row gains against its bound."""
PREFERRED = ("max", "ls")
"""Which objective's bound a row takes when both are recorded: the max-error one first (it
bounds the same metric the row reports)."""


def problem_key(reference: Any, x0: Any, period: float, t_end: float, limits: Any,
                v_min: float | None, steady_state_from: float, objective: str,
                points: int) -> str:
    """The hash naming one bound problem."""
    from sdtrack.validation import horizon_steps

    lims = (math.inf, math.inf) if limits is None else tuple(float(v) for v in limits)
    text = json.dumps({"version": __version__, "reference": repr(reference),
                       "x0": [float(v).hex() for v in np.asarray(x0, float).ravel()],
                       "period": float(period).hex(),
                       "periods": horizon_steps(t_end, period),  # 3.99 and 133 * 0.03 alike
                       "limits": [repr(v) for v in lims],
                       "v_min": None if v_min is None else float(v_min).hex(),
                       "steady": float(steady_state_from).hex(), "objective": objective,
                       "points": int(points)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _folder():
    from sdtrack.engine.cache import cache_dir

    return cache_dir() / "bounds"


def record(key: str, bound_m: float, objective: str, status: str) -> None:
    """Keep a converged bound, unless a lower one of the same problem is kept already (a
    bound is the best sequence found: from other starts the optimizer may find another
    local optimum). Best effort: a cache that cannot be written is skipped."""
    folder = _folder()
    try:
        old = json.loads((folder / f"{key}.json").read_text(encoding="utf-8"))
        if float(old["bound_m"]) <= bound_m:
            return
    except (OSError, ValueError, KeyError, TypeError):
        pass
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{key}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps({"bound_m": float(bound_m), "objective": objective,
                                   "status": status}), encoding="utf-8")
        os.replace(tmp, folder / f"{key}.json")
    except OSError:
        pass


def lookup(reference: Any, x0: Any, period: float, t_end: float, limits: Any,
           v_min: float | None, steady_state_from: float, points: int = 4) -> dict | None:
    """The recorded bound of this problem (:data:`PREFERRED` objective first), or None."""
    for objective in PREFERRED:
        path = _folder() / (problem_key(reference, x0, period, t_end, limits, v_min,
                                        steady_state_from, objective, points) + ".json")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            value = float(data["bound_m"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if math.isfinite(value) and value > 0:
            return {"bound_objective": str(data.get("objective", objective)),
                    "bound_m": value}
    return None


def with_bound(row: dict, bound: dict | None) -> dict:
    """``row`` with ``bound_objective``, ``bound_m`` and ``bound_ratio`` when ``bound``."""
    if bound is not None:
        row = {**row, **bound,
               "bound_ratio": row["max_error_after_2s_m"] / bound["bound_m"]}
    return row
