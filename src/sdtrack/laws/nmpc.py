"""The peer of the predictive SD law: the same problem (P1) solved by IPOPT (CasADi).

Optional (``pip install sdtrack[mpc]``). Same causality (the estimate (29) from
``y_{k-1}, U_{k-1}``), same exact ZOH model, same cost (positions at ``M`` points per period
over ``H`` periods, the terminal flat-velocity and effort terms) and constraints
(``|u_i| <= L_i``, ``V >= V_min`` at the end of every period), but each period's problem is
solved to IPOPT's tolerance (single shooting, exact derivatives by CasADi's AD), warm-started
from the previous plan shifted; a Python loop over the steps, one loop at a time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.laws.predictive import PredictiveSD


def casadi_available() -> bool:
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def _zoh(ca, x, a, w, tau):
    """The exact ZOH step of (25) in CasADi (series for ``|phi| < 1e-3``)."""
    phi = 0.5 * w * tau
    small = ca.fabs(phi) < 1e-3
    phi_s = ca.if_else(small, 1.0, phi)
    sinc = ca.if_else(small, 1 - phi**2 / 6 + phi**4 / 120, ca.sin(phi_s) / phi_s)
    g = ca.if_else(small, phi / 3 - phi**3 / 30,
                   (ca.sin(phi_s) - phi_s * ca.cos(phi_s)) / phi_s**2)
    c, s = ca.cos(x[3] + phi), ca.sin(x[3] + phi)
    travel = (x[2] * tau + 0.5 * a * tau**2) * sinc
    bend = 0.5 * a * tau**2 * g
    return ca.vertcat(x[0] + travel * c - bend * s, x[1] + travel * s + bend * c,
                      x[2] + a * tau, x[3] + w * tau)


@dataclass
class NMPCRun:
    states: np.ndarray  # (N+1, 4)
    inputs: np.ndarray  # (N, 2)
    seconds_per_step: np.ndarray  # (N,) wall time of each solve
    failures: int  # solves IPOPT did not report as successful


def simulate_nmpc(law: PredictiveSD, reference, x0, period: float, t_end: float,
                  *, max_iter: int = 100, tol: float = 1e-8) -> NMPCRun:
    """Run the closed loop with (P1) of ``law`` (its ``H``, ``M``, weights, limits and
    ``v_min``) solved by IPOPT at every step; the plant is the exact ZOH step."""
    import casadi as ca

    from sdtrack.engine.c_predictive import zoh_state
    from sdtrack.validation import horizon_steps

    n_steps = horizon_steps(t_end, period)
    x0 = np.asarray(x0, float)
    law.check_run(n_steps, x0)
    h, m = law.horizon, law.points
    u = ca.SX.sym("u", 2 * h)
    p = ca.SX.sym("p", 4 + 2 * h * m + 2)  # x_hat, reference points, terminal velocity
    x = p[:4]
    cost = 0
    speeds = []
    for i in range(h):
        a, w = u[2 * i], u[2 * i + 1]
        for j in range(1, m + 1):
            xm = _zoh(ca, x, a, w, j * period / m)
            q = 4 + 2 * (i * m + j - 1)
            cost += 0.5 * ((xm[0] - p[q]) ** 2 + (xm[1] - p[q + 1]) ** 2)
        x = _zoh(ca, x, a, w, period)
        speeds.append(x[2])
    tv = law.terminal * period
    cost += 0.5 * tv**2 * ((x[2] * ca.cos(x[3]) - p[-2]) ** 2
                           + (x[2] * ca.sin(x[3]) - p[-1]) ** 2)
    cost += 0.5 * law.effort * (period**2 / 2) ** 2 * ca.sumsqr(u)
    g = ca.vertcat(*speeds)
    solver = ca.nlpsol("p1", "ipopt", {"x": u, "p": p, "f": cost, "g": g},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                        "ipopt.max_iter": max_iter, "ipopt.tol": tol,
                        "ipopt.warm_start_init_point": "yes"})
    lim = np.tile(np.minimum(law.limits, 1e19), h)
    v_min = -1e19 if law.v_min is None else law.v_min
    tq = np.arange(n_steps + h) * period
    zq = reference.derivatives(np.arange((n_steps + h) * m + 1) * (period / m))[:, 0, :]
    dz = reference.derivatives(tq)[:, 1, :]
    states = np.empty((n_steps + 1, 4))
    inputs = np.empty((n_steps, 2))
    seconds = np.empty(n_steps)
    states[0] = x0
    plan = np.zeros(2 * h)
    failures = 0
    from sdtrack.engine.c_predictive import sd_input
    from sdtrack.laws.sd import error_transition

    phi = error_transition(law.k1, law.k2, period)
    r0 = reference.derivatives(np.array([0.0, period]))
    a0, w0 = sd_input(x0, r0[0, 0], r0[0, 1], r0[1, 1], phi[1, 0], phi[1, 1], period)
    plan[:] = np.tile([a0, w0], h)
    for k in range(n_steps):
        xh = states[0] if k == 0 else zoh_state(states[k - 1], inputs[k - 1, 0],
                                                inputs[k - 1, 1], period)  # (29)
        if k > 0:
            plan = np.concatenate([plan[2:], plan[-2:]])
        pk = np.concatenate([xh, zq[k * m + 1:(k + h) * m + 1].ravel(), dz[k + h]])
        t0 = time.perf_counter()
        sol = solver(x0=np.clip(plan, -lim, lim), p=pk, lbx=-lim, ubx=lim, lbg=v_min,
                     ubg=1e19)
        seconds[k] = time.perf_counter() - t0
        if not solver.stats()["success"]:
            failures += 1
        plan = np.asarray(sol["x"]).ravel()
        inputs[k] = np.clip(plan[:2], -np.asarray(law.limits), np.asarray(law.limits))
        states[k + 1] = zoh_state(states[k], inputs[k, 0], inputs[k, 1], period)
    return NMPCRun(states, inputs, seconds, failures)


def nmpc_error(run: NMPCRun, reference, period: float, steady_state_from: float = 2.0) -> float:
    """Max position error at the samples ``t_k >= steady_state_from``."""
    t = np.arange(run.states.shape[0]) * period
    z = reference.derivatives(t)[:, 0, :]
    e = np.hypot(run.states[:, 0] - z[:, 0], run.states[:, 1] - z[:, 1])
    keep = t >= steady_state_from - 1e-9
    if not np.any(keep):
        raise ParameterError("steady_state_from lies after the horizon")
    return float(np.max(e[keep])) if np.all(np.isfinite(e)) else math.inf
