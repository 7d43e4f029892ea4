"""The loop of laws defined on numpy arrays (:class:`~sdtrack.laws.contract.ArrayLaw`).

The general method of Section III (Hermite steering polynomial, averaging quadrature) is
written on arrays and is not traced yet, so it has this float64 loop over time steps, with
the law on the whole batch; the plant's hold step is the same as in the traced loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdtrack.ir.floating import FLOAT64
from sdtrack.laws.status import LoopStatus


def run_array_law(plant: Any, controller: Any, states: np.ndarray, inputs: np.ndarray,
                  ref: np.ndarray, consts: np.ndarray, period: float,
                  noise: np.ndarray | None, limits: np.ndarray) -> LoopStatus:
    """Fill ``states (B, N+1, n)`` and ``inputs (B, N, p)``; ``ref (R, N+1, 4, 2)``.
    Returns the law's status channel (its per-loop counters and events)."""
    status = LoopStatus(states.shape[0])
    law = controller.build(FLOAT64, plant, status)
    step = plant.hold_step()
    n, p, lag = plant.n_states, plant.n_inputs, controller.lag

    def ref_at(k):
        return tuple((ref[:, k, j, 0], ref[:, k, j, 1]) for j in range(4))

    pb = tuple(np.asarray(c) for c in consts.T)
    x = tuple(states[:, 0, j] for j in range(n))
    u = tuple(np.zeros(states.shape[0]) for _ in range(p))
    for k in range(inputs.shape[1]):
        m = max(k - lag, 0)
        y_m = states[:, m] if noise is None else states[:, m] + noise[:, m]
        y = tuple(y_m[:, j] for j in range(n))
        u = law(y, u, k < lag, ref_at(m), ref_at(k), ref_at(k + 1), pb)
        for j in range(p):
            lim = limits[:, j]
            inputs[:, k, j] = np.minimum(np.maximum(u[j], -lim), lim)
        x = step(x, tuple(inputs[:, k, j] for j in range(p)), period)
        for j in range(n):
            states[:, k + 1, j] = x[j]
    return status
