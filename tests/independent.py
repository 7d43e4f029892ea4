"""An independent, deliberately plain implementation of the paper's loops.

Vector form, one trajectory, one Python step at a time, the plant integrated by DOP853 on
every hold interval, ``e^{A_d T}`` as a 4x4 ``scipy.linalg.expm``, the angle wrapped with
complex numbers. It shares no code with sdtrack's laws, so agreement is evidence.
(``benchmarks/bench_core.py`` times it as "the obvious implementation".)
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm


def unicycle(x, u):
    return np.array([x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), u[0], u[1]])


def rk4(x, u, h):
    k1 = unicycle(x, u)
    k2 = unicycle(x + h / 2 * k1, u)
    k3 = unicycle(x + h / 2 * k2, u)
    k4 = unicycle(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def hold(x, u, h, rtol=1e-12, atol=1e-12):
    sol = solve_ivp(lambda t, s: unicycle(s, u), (0.0, h), x, method="DOP853",
                    rtol=rtol, atol=atol)
    return sol.y[:, -1]


def sd_control(x_hat, d_k, d_k1, period, k1, k2):
    """(30)-(32) from an estimate; ``d_k``/``d_k1``: reference derivatives at t_k, t_{k+1}."""
    i2 = np.eye(2)
    a_d = np.block([[np.zeros((2, 2)), i2], [-k2 * i2, -k1 * i2]])
    e = x_hat[2] * np.array([np.cos(x_hat[3]), np.sin(x_hat[3])])
    xi = np.concatenate([x_hat[:2] - d_k[0], e - d_k[1]])
    target = np.concatenate([d_k1[0], d_k1[1]]) + expm(a_d * period) @ xi
    t = target[2:]
    turn = np.angle(np.exp(1j * (np.arctan2(t[1], t[0]) - np.arctan2(e[1], e[0]))))
    return np.array([(np.linalg.norm(t) - np.linalg.norm(e)) / period, turn / period])


def ct_control(x, d, k1, k2):
    """Eq. (27) at state ``x`` with reference derivatives ``d = [z, z', z'']``."""
    dz = x[2] * np.array([np.cos(x[3]), np.sin(x[3])])
    v = d[2] - k1 * (dz - d[1]) - k2 * (x[:2] - d[0])
    c, s = np.cos(x[3]), np.sin(x[3])
    return np.array([v[0] * c + v[1] * s, (v[1] * c - v[0] * s) / x[2]])


def simulate_sd(ref, x0, period, n_steps, k1=14.0, k2=100.0, rtol=1e-12):
    """The SD loop with the RK4 estimator (DESIGN.md §2). Returns states (N+1, 4), U (N, 2)."""
    xs = [np.asarray(x0, float)]
    us = []
    u_prev = np.zeros(2)
    for k in range(n_steps):
        d = ref.derivatives(np.array([k * period, (k + 1) * period]))
        x_hat = xs[0] if k == 0 else rk4(xs[k - 1], u_prev, period)
        u = sd_control(x_hat, d[0], d[1], period, k1, k2)
        us.append(u)
        xs.append(hold(xs[k], u, period, rtol, rtol))
        u_prev = u
    return np.array(xs), np.array(us)


def simulate_cthold(ref, x0, period, n_steps, delay=1, k1=14.0, k2=100.0):
    """CT+Hold: U_k = kappa(y_{k-d}, t_{k-d}), U_k = kappa(y_0, t_0) for k < d."""
    xs = [np.asarray(x0, float)]
    us = []
    for k in range(n_steps):
        m = max(k - delay, 0)
        u = ct_control(xs[m], ref.derivatives(m * period), k1, k2)
        us.append(u)
        xs.append(hold(xs[k], u, period))
    return np.array(xs), np.array(us)


def observer_update(model, gain, d, d_used, r, period):
    """The causal input-disturbance observer's update from the residual ``r`` (the actuated
    rows, angles wrapped) of the estimate made with ``d_used``: ``(d, d_est, d_comp)``, the
    new state (constant: ``d_k``; ramp: the filtered mean ``f_k``), the disturbance the
    estimator adds and the one the law subtracts (issue 21: constant ``d += g r / T``;
    ramp ``f = d + g (d_used + r / T - d)`` extrapolated one and two periods ahead)."""
    if model == "constant":
        d = d + gain * r / period
        return d, d, d
    f = d + gain * (d_used + r / period - d)
    return f, f + (f - d), f + 2 * (f - d)
