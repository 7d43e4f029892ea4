"""The NMPC peer's closed-loop runs, for comparisons with the predictive law
(``benchmarks/bench_predictive.py``, ``tests/test_nmpc.py``): :class:`~sdtrack.laws.nmpc.
NMPCPeer` through :func:`~sdtrack.run.simulate.simulate`, one loop, with the wall time of
each IPOPT solve."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.laws.nmpc import NMPCPeer
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.run.simulate import simulate
from sdtrack.validation import horizon_steps


@dataclass
class NMPCRun:
    states: np.ndarray  # (N+1, 4)
    inputs: np.ndarray  # (N, 2)
    seconds_per_step: np.ndarray  # (N,) wall time of each step's IPOPT solve
    failures: int  # solves IPOPT did not report as successful


def simulate_nmpc(law: PredictiveSD, reference, x0, period: float, t_end: float,
                  *, max_iter: int = 100, tol: float = 1e-8, plant: Any = None) -> NMPCRun:
    """Run the closed loop with (P1) of ``law`` (its ``H``, ``M``, weights, limits and
    ``v_min``) solved by IPOPT at every step: :class:`NMPCPeer` through
    :func:`~sdtrack.run.simulate.simulate` (the plant's exact ZOH step), one loop."""
    n_steps = horizon_steps(t_end, period)
    x0 = np.asarray(x0, float)
    law.check_run(n_steps, x0)
    peer = NMPCPeer(law, reference, max_iter=max_iter, tol=tol)
    res = simulate(peer, reference, x0, period, t_end, plant=plant)
    return NMPCRun(res.states, res.inputs, np.asarray(peer.solve_seconds[:n_steps]),
                   int(np.sum(res.counters["solver_failed"])))


def nmpc_error(run: NMPCRun, reference, period: float, steady_state_from: float = 2.0) -> float:
    """Max position error at the samples ``t_k >= steady_state_from``."""
    t = np.arange(run.states.shape[0]) * period
    z = reference.derivatives(t)[:, 0, :]
    e = np.hypot(run.states[:, 0] - z[:, 0], run.states[:, 1] - z[:, 1])
    keep = t >= steady_state_from - 1e-9
    if not np.any(keep):
        raise ParameterError("steady_state_from lies after the horizon")
    return float(np.max(e[keep])) if np.all(np.isfinite(e)) else math.inf
