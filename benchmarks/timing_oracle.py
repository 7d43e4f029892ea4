"""A yardstick for the timestamp-aware SD law under jitter: the same law, told the next
sample instant (a non-causal oracle), in plain numpy.

The timestamp-aware law (docs/timing.md) plans ``U_k`` for the time left to the next
*nominal* instant, ``h_k = (k + 1) T - s_k``; the plant then holds it until the next
*actual* sample ``s_{k+1} = (k + 1) T + delta_{k+1}``, which no causal law knows. The
oracle plans for ``s_{k+1} - s_k`` and targets the reference at ``s_{k+1}``. What separates
the two is the price of not knowing ``delta_{k+1}``.

Written from the paper's equations, vectorized over draws, sharing no code with sdtrack's
law or loop: the plant is the closed-form ZOH step of (25), the estimator (29) one RK4
step over the measured interval, ``e^{A_d h}`` in closed form (checked against
``scipy.linalg.expm``). Used by
``benchmarks/bench_timing.py``, which first checks its causal variant against sdtrack's
law draw by draw.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def zoh(x: np.ndarray, u: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Exact solution of (25) (``x = (x1, x2, V, theta)``) with ``u = (a, w)`` held for
    ``tau``: ``V`` and ``theta`` affine, the position by the integrals of ``(V cos, V sin)``
    in closed form."""
    a, w = u[:, 0], u[:, 1]
    phi = 0.5 * w * tau
    small = np.abs(phi) < 1e-3
    ps = np.where(small, 1.0, phi)
    sinc = np.where(small, 1.0 - phi**2 / 6.0, np.sin(ps) / ps)
    g = np.where(small, phi / 3.0 - phi**3 / 30.0, (np.sin(ps) - ps * np.cos(ps)) / ps**2)
    th = x[:, 3] + phi
    travel = (x[:, 2] * tau + 0.5 * a * tau**2) * sinc
    bend = 0.5 * a * tau**2 * g
    return np.stack([x[:, 0] + travel * np.cos(th) - bend * np.sin(th),
                     x[:, 1] + travel * np.sin(th) + bend * np.cos(th),
                     x[:, 2] + a * tau, x[:, 3] + w * tau], axis=1)


def rk4(x: np.ndarray, u: np.ndarray, h: np.ndarray) -> np.ndarray:
    """One classical RK4 step of (25) over ``h`` (the estimator (29))."""
    def f(x):
        return np.stack([x[:, 2] * np.cos(x[:, 3]), x[:, 2] * np.sin(x[:, 3]), u[:, 0], u[:, 1]],
                        axis=1)

    h = h[:, None]
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def error_transition_row(h: np.ndarray, k1: float, k2: float) -> tuple:
    """``(Phi21, Phi22)`` of ``expm([[0, 1], [-k2, -k1]] h)`` for underdamped gains
    (``k2 > k1^2 / 4``; the paper's): ``e^{-alpha h} (cos(beta h) I + sin(beta h) / beta
    (A + alpha I))`` with ``alpha = k1 / 2``, ``beta = sqrt(k2 - alpha^2)``; checked against
    ``scipy.linalg.expm``."""
    alpha = 0.5 * k1
    beta = np.sqrt(k2 - alpha * alpha)
    decay, c, sn = np.exp(-alpha * h), np.cos(beta * h), np.sin(beta * h) / beta
    row = decay * -k2 * sn, decay * (c + (alpha - k1) * sn)
    ref = expm(np.array([[0.0, 1.0], [-k2, -k1]]) * float(np.ravel(h)[0]))[1]
    if not np.allclose([row[0].ravel()[0], row[1].ravel()[0]], ref, rtol=1e-12, atol=1e-12):
        raise ValueError("the closed form needs underdamped gains, k2 > k1^2 / 4")
    return row


def law(xh: np.ndarray, d_now: np.ndarray, d_next: np.ndarray, h: np.ndarray, k1: float,
        k2: float) -> np.ndarray:
    """(30)-(32) over the time ``h`` left: ``d_now``, ``d_next`` the reference's derivatives
    ``(B, 4, 2)`` at the sample and at the planned instant."""
    phi21, phi22 = error_transition_row(h, k1, k2)
    e = xh[:, 2:3] * np.stack([np.cos(xh[:, 3]), np.sin(xh[:, 3])], axis=1)
    t = d_next[:, 1] + phi21[:, None] * (xh[:, :2] - d_now[:, 0]) + phi22[:, None] * (
        e - d_now[:, 1])
    turn = np.angle(np.exp(1j * (np.arctan2(t[:, 1], t[:, 0]) - np.arctan2(e[:, 1], e[:, 0]))))
    return np.stack([(np.hypot(*t.T) - np.hypot(*e.T)) / h, turn / h], axis=1)


def max_sample_errors(ref, x0: np.ndarray, period: float, sample_times: np.ndarray,
                      oracle: bool, k1: float = 14.0, k2: float = 100.0,
                      steady_state_from: float = 2.0, lead: float = 0.0) -> np.ndarray:
    """Per draw, the max over the samples at nominal ``k T >= steady_state_from`` of
    ``|z(s_k) - z_d(s_k)|``, ``sample_times (B, N + 1)`` with ``s_0 = 0``. ``lead`` (s)
    plans for an instant that much before the next one (a variant, 0 for the law)."""
    s = np.asarray(sample_times, float)
    n_loops, n1 = s.shape
    x = np.broadcast_to(np.asarray(x0, float), (n_loops, 4)).copy()
    worst = np.zeros(n_loops)
    y_prev = u_prev = None
    for k in range(n1 - 1):
        xh = x if k == 0 else rk4(y_prev, u_prev, s[:, k] - s[:, k - 1])
        t_next = (s[:, k + 1] if oracle else np.full(n_loops, (k + 1) * period)) - lead
        u = law(xh, ref.derivatives(s[:, k]), ref.derivatives(t_next), t_next - s[:, k], k1, k2)
        y_prev, u_prev = x, u
        x = zoh(x, u, s[:, k + 1] - s[:, k])
        if (k + 1) * period >= steady_state_from - 1e-12:
            worst = np.maximum(worst, np.hypot(*(x[:, :2] - ref(s[:, k + 1])).T))
    return worst
