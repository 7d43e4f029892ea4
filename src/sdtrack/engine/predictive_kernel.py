"""The compiled loop of the multistep predictive SD law (docs/predictive.md).

Hand-written numba rather than traced: a Gauss-Newton iteration over ``2H`` inputs and
``2 M H`` residuals unrolls into tens of thousands of straight-line operations for
``H = 10`` (the normal equations alone are ``(2 M H) (2H)^2 / 2`` products), which numba
compiles in minutes; written as loops over small arrays it compiles once, in seconds, and
runs in microseconds per step.

Notation (docs/predictive.md): positions are complex numbers ``P = x1 + i x2``. Over a hold
interval with speed ``v``, heading ``theta`` and input ``(a, w)`` held, the displacement
after ``tau`` is (the exact ZOH of the unicycle (25))::

    D(tau) = int_0^tau (v + a s) e^{i (theta + w s)} ds = v J0 + a J1,
    J_n(tau) = int_0^tau s^n e^{i (theta + w s)} ds,

with, for ``phi = w tau / 2`` and ``e = e^{i (theta + phi)}``::

    J0 = tau sinc(phi) e,  J1 = tau^2/2 (sinc + i g) e,  J2 = tau^3/4 (sinc + h + 2 i g) e,

``g(phi) = (sin phi - phi cos phi)/phi^2``, ``h(phi) = ((phi^2 - 2) sin phi + 2 phi cos phi)
/ phi^3``. Its derivatives are ``dD/dv = J0``, ``dD/dtheta = i D``, ``dD/da = J1``,
``dD/dw = i (v J1 + a J2)``: the Jacobian of the predicted positions is exact.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sdtrack.engine.zoh_series import MAX_DTH, MAX_DV
from sdtrack.engine.zoh_series import N_SERIES as _N_SERIES
from sdtrack.engine.zoh_series import SERIES_BELOW as _SERIES_BELOW
from sdtrack.engine.zoh_series import SINC as _SINC
from sdtrack.engine.zoh_series import G as _G
from sdtrack.engine.zoh_series import H as _H
from sdtrack.timing import COLUMNS as _COLUMNS

_D1, _D2, _RUN, _PRE, _APPLY, _FRESH, _OFFSET, _GRID = (
    _COLUMNS.index(c) for c in ("d1", "d2", "run", "pre", "apply", "fresh", "offset", "grid"))


@njit(cache=True)
def shape_functions(phi):
    """``(sinc, g, h)`` of ``phi`` (series below ``|phi| < 0.5``, closed forms above)."""
    if abs(phi) < _SERIES_BELOW:
        s2 = phi * phi
        a = _SINC[-1]
        b = _G[-1]
        c = _H[-1]
        for n in range(_N_SERIES - 2, -1, -1):
            a = a * s2 + _SINC[n]
            b = b * s2 + _G[n]
            c = c * s2 + _H[n]
        return a, phi * b, c
    sp = math.sin(phi)
    cp = math.cos(phi)
    return (sp / phi, (sp - phi * cp) / (phi * phi),
            ((phi * phi - 2.0) * sp + 2.0 * phi * cp) / (phi * phi * phi))


@njit(cache=True)
def zoh_moments(theta, w, tau):
    """``(J0, J1, J2)`` of the module docstring."""
    phi = 0.5 * w * tau
    sinc, g, h = shape_functions(phi)
    e = complex(math.cos(theta + phi), math.sin(theta + phi))
    return (tau * sinc * e, 0.5 * tau * tau * complex(sinc, g) * e,
            0.25 * tau * tau * tau * complex(sinc + h, 2.0 * g) * e)


@njit(cache=True)
def zoh_state(x, a, w, tau):
    """The exact ZOH step of (25) (the estimator (29) with ``q`` = exact)."""
    j0, j1, _ = zoh_moments(x[3], w, tau)
    d = x[2] * j0 + a * j1
    return np.array([x[0] + d.real, x[1] + d.imag, x[2] + a * tau, x[3] + w * tau])


@njit(cache=True)
def residuals(x, u, zref, zvel, k0, period, n_pts, horizon, terminal, r, jac, want_jac):
    """Position errors at ``n_pts`` points per period over ``horizon`` periods from ``x``
    (``r[2 q], r[2 q + 1]``: point ``q``), and their exact Jacobian in ``jac`` if asked.

    ``zref[k0 + q + 1]``: the reference position at the ``q``-th point (complex). The last
    two rows are the terminal flat-velocity error ``terminal T (z'(t_H) - z_d'(t_H))``,
    ``zvel[k0 // n_pts + horizon]`` the reference velocity there. Returns the cost
    ``|r|^2 / 2``.
    """
    p = complex(x[0], x[1])
    v = x[2]
    th = x[3]
    n = 2 * horizon
    dp = np.zeros(n, dtype=np.complex128)
    cost = 0.0
    dt = period / n_pts
    q = 0
    for i in range(horizon):
        a = u[2 * i]
        w = u[2 * i + 1]
        for m in range(1, n_pts + 1):
            tau = m * dt
            j0, j1, j2 = zoh_moments(th, w, tau)
            d = v * j0 + a * j1
            e = p + d - zref[k0 + q + 1]
            r[2 * q] = e.real
            r[2 * q + 1] = e.imag
            cost += 0.5 * (e.real * e.real + e.imag * e.imag)
            if want_jac:
                jd = 1j * d
                for col in range(n):
                    jac[2 * q, col] = 0.0
                    jac[2 * q + 1, col] = 0.0
                for ll in range(i):
                    ga = dp[2 * ll] + j0 * period
                    gw = dp[2 * ll + 1] + jd * period
                    jac[2 * q, 2 * ll] = ga.real
                    jac[2 * q + 1, 2 * ll] = ga.imag
                    jac[2 * q, 2 * ll + 1] = gw.real
                    jac[2 * q + 1, 2 * ll + 1] = gw.imag
                gw = 1j * (v * j1 + a * j2)
                jac[2 * q, 2 * i] = j1.real
                jac[2 * q + 1, 2 * i] = j1.imag
                jac[2 * q, 2 * i + 1] = gw.real
                jac[2 * q + 1, 2 * i + 1] = gw.imag
                if m == n_pts:
                    for ll in range(i):
                        dp[2 * ll] += j0 * period
                        dp[2 * ll + 1] += jd * period
                    dp[2 * i] = j1
                    dp[2 * i + 1] = gw
            if m == n_pts:
                p = p + d
            q += 1
        v = v + a * period
        th = th + w * period
    # terminal flat velocity z' = v e^{i th}: dz'/da_l = T e^{i th}, dz'/dw_l = i z' T
    eth = complex(math.cos(th), math.sin(th))
    zd = v * eth
    e = terminal * period * (zd - zvel[k0 // n_pts + horizon])
    r[2 * q] = e.real
    r[2 * q + 1] = e.imag
    cost += 0.5 * (e.real * e.real + e.imag * e.imag)
    if want_jac:
        ga = terminal * period * period * eth
        gw = terminal * period * period * 1j * zd
        for ll in range(horizon):
            jac[2 * q, 2 * ll] = ga.real
            jac[2 * q + 1, 2 * ll] = ga.imag
            jac[2 * q, 2 * ll + 1] = gw.real
            jac[2 * q + 1, 2 * ll + 1] = gw.imag
    return cost


@njit(cache=True)
def project(u, v0, period, lim1, lim2, v_min, lo, hi):
    """Project ``u`` in place on ``|a| <= lim1``, ``|w| <= lim2`` and speeds ``>= v_min`` at
    the end of every period (sequentially: ``a_i >= (v_min - v_i) / T``); the bounds of each
    input at the projected point land in ``lo``, ``hi``."""
    v = v0
    for i in range(u.shape[0] // 2):
        lo_a = max(-lim1, (v_min - v) / period)
        lo_a = min(lo_a, lim1)
        lo[2 * i] = lo_a
        hi[2 * i] = lim1
        lo[2 * i + 1] = -lim2
        hi[2 * i + 1] = lim2
        u[2 * i] = min(max(u[2 * i], lo_a), lim1)
        u[2 * i + 1] = min(max(u[2 * i + 1], -lim2), lim2)
        v = v + u[2 * i] * period


@njit(cache=True)
def cholesky_factor(a, n, rel_tol):
    """Overwrite the leading ``n x n`` block of the symmetric positive definite ``a`` with its
    Cholesky factor ``L`` (lower triangle). Returns -1, or the first column ``j`` whose pivot
    is at most ``rel_tol`` times ``a[j, j]`` (the factor then stops there; ``-inf``: never
    stop, a pivot below 1e-300 is taken as 1e-300)."""
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if s <= rel_tol * (abs(a[j, j]) + 1e-300):
            return j
        d = math.sqrt(max(s, 1e-300))
        a[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d
    return -1


@njit(cache=True)
def cholesky_subst(a, n, b, x):
    """Solve ``L L' x = b`` with the factor of :func:`cholesky_factor`."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= a[i, k] * x[k]
        x[i] = s / a[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= a[k, i] * x[k]
        x[i] = s / a[i, i]


@njit(cache=True)
def effort(u, weight):
    """``weight / 2 |u|^2``: the effort term of (P1)."""
    s = 0.0
    for i in range(u.shape[0]):
        s += u[i] * u[i]
    return 0.5 * weight * s


@njit(cache=True)
def qp_step(a, g, lo, hi, slack, period, d, max_changes, fixed, on_floor, free_idx, rowj, hf,
            rhs, y, z, sm, lam, step):
    """The Gauss-Newton subproblem of (P1), solved by a primal active-set method::

        min  d' A d / 2 + g' d   s.t.  lo <= d <= hi,
                                       T (d[0] + d[2] + ... + d[2 j]) + slack[j] >= 0  (j < H)

    (``d[2 i]`` moves ``a_i``: the speed floors ``V_{j+1} >= V_min`` along the step; ``lo <= 0
    <= hi`` and ``slack >= 0``, so that ``d = 0`` is feasible). It starts from ``d = 0`` with
    the constraints active there. Each pass solves the equality-constrained problem of the
    working set on the free inputs by range space (Cholesky of ``A`` on them, then of the
    active floors' Schur complement). It moves towards that solution up to the first
    constraint in the way and adds that constraint; or, at the solution, it drops the
    constraint with the most negative multiplier, and it stops when none is negative (the
    KKT conditions hold). An active floor whose row on the free inputs is implied by the
    other active floors' (no free input of its own) is left out. At most ``max_changes``
    passes, and ``d`` is feasible wherever it stops, to ``1e-12`` of the bounds' scale: a
    step that would cross a constraint by less does not stop at it, so that rounding cannot
    make a degenerate constraint enter and leave the working set in turn.

    ``fixed[i]`` is -1 or +1 for an input held at its lower or upper bound, 0 for a free one;
    ``on_floor[j]`` is 1 for an active floor. The other arguments are work arrays. Returns the
    number of passes, negated when it stopped at ``max_changes`` rather than at a solution.
    """
    n = d.shape[0]
    horizon = n // 2
    for i in range(n):
        d[i] = 0.0
        fixed[i] = -1 if lo[i] >= 0.0 else (1 if hi[i] <= 0.0 else 0)
    for j in range(horizon):
        on_floor[j] = 1 if slack[j] <= 0.0 else 0
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(g[i]))
    tol = 1e-10 * scale + 1e-300
    bscale = 1.0  # feasibility tolerance: a constraint blocks a step past it by more
    for i in range(n):
        if -lo[i] > bscale and lo[i] > -1e300:
            bscale = -lo[i]
        if hi[i] > bscale and hi[i] < 1e300:
            bscale = hi[i]
    ftol = 1e-12 * bscale
    changes = 0
    while changes < max_changes:
        changes += 1
        nf = 0
        for i in range(n):
            if fixed[i] == 0:
                free_idx[nf] = i
                nf += 1
        for r in range(nf):  # the free inputs' block of A and right-hand side
            i = free_idx[r]
            s = -g[i]
            for k in range(n):
                if fixed[k] != 0:
                    s -= a[i, k] * d[k]
            rhs[r] = s
            for c in range(r + 1):
                hf[r, c] = a[i, free_idx[c]]
        cholesky_factor(hf, nf, -math.inf)
        cholesky_subst(hf, nf, rhs, y)
        m = 0  # the active floors' rows C (T on the free a_l, l <= j): z = A_FF^-1 C'
        for j in range(horizon):
            if on_floor[j] == 1:
                t = slack[j]  # C d_F = -(slack + the held inputs' part)
                for ll in range(j + 1):
                    if fixed[2 * ll] != 0:
                        t += period * d[2 * ll]
                for r in range(nf):
                    rhs[r] = period if (free_idx[r] % 2 == 0 and free_idx[r] // 2 <= j) else 0.0
                cholesky_subst(hf, nf, rhs, z[m])
                s = -t
                for r in range(nf):
                    s -= rhs[r] * y[r]
                lam[m] = s
                rowj[m] = j
                m += 1
        for p in range(m):  # their Schur complement S = C A_FF^-1 C'
            for q in range(p + 1):
                s = 0.0
                for r in range(nf):
                    if free_idx[r] % 2 == 0 and free_idx[r] // 2 <= rowj[q]:
                        s += period * z[p, r]
                sm[p, q] = s
        redundant = cholesky_factor(sm, m, 1e-13)  # a floor implied by the others: left out
        if redundant >= 0:
            on_floor[rowj[redundant]] = 0
            continue
        cholesky_subst(sm, m, lam, lam)
        for i in range(n):
            step[i] = 0.0
        for r in range(nf):  # the working set's solution d_F = y + Z lam, and the step to it
            s = y[r]
            for p in range(m):
                s += z[p, r] * lam[p]
            step[free_idx[r]] = s - d[free_idx[r]]
        alpha = 1.0  # the first constraint in the way
        block = -1
        for r in range(nf):
            i = free_idx[r]
            if step[i] < 0.0 and d[i] + alpha * step[i] < lo[i] - ftol:
                alpha = max((lo[i] - d[i]) / step[i], 0.0)
                block = i
            elif step[i] > 0.0 and d[i] + alpha * step[i] > hi[i] + ftol:
                alpha = max((hi[i] - d[i]) / step[i], 0.0)
                block = i
        value = 0.0
        slope = 0.0
        for j in range(horizon):
            value += period * d[2 * j]
            slope += period * step[2 * j]
            if (on_floor[j] == 0 and slope < 0.0
                    and value + slack[j] + alpha * slope < -period * ftol):
                alpha = max((value + slack[j]) / -slope, 0.0)
                block = n + j
        for r in range(nf):
            i = free_idx[r]
            d[i] = d[i] + alpha * step[i]
        if block >= n:
            on_floor[block - n] = 1
            continue
        if block >= 0:
            if step[block] < 0.0:
                fixed[block] = -1
                d[block] = lo[block]
            else:
                fixed[block] = 1
                d[block] = hi[block]
            continue
        worst = -tol  # at the working set's solution: the most negative multiplier
        drop = -1
        for p in range(m):
            if lam[p] < worst:
                worst = lam[p]
                drop = n + rowj[p]
        for i in range(n):
            if fixed[i] != 0:
                s = g[i]
                for k in range(n):
                    s += a[i, k] * d[k]
                if i % 2 == 0:
                    for p in range(m):
                        if i // 2 <= rowj[p]:
                            s -= period * lam[p]
                mu = s if fixed[i] < 0 else -s
                if mu < worst:
                    worst = mu
                    drop = i
        if drop < 0:
            return changes
        if drop >= n:
            on_floor[drop - n] = 0
        else:
            fixed[drop] = 0
    return -changes


@njit(cache=True)
def gauss_newton(x, u, zref, zvel, k0, period, n_pts, iterations, damping, weight, terminal,
                 lim1, lim2, v_min, work_r, work_j, trial, qp_passes=0, max_dv=MAX_DV,
                 max_dth=MAX_DTH):
    """``iterations`` Gauss-Newton steps on ``u`` (in place, feasible on return); returns
    how many of their subproblems stopped at the pass limit ``qp_passes`` of
    :func:`qp_step` (0: ``4 * 2H + 4``) instead of at a solution.

    Each step solves the subproblem ``min d' (J'J + damping diag(J'J) + eps I) d / 2 + (J'r +
    eps u)' d`` within the limits, the speed floors and the trust region (at most ``max_dv``
    of speed and ``max_dth`` of heading per period) exactly, by :func:`qp_step`, then halves
    the step up to 4 times while the cost rises (a fixed, bounded amount of work).
    """
    n = u.shape[0]
    horizon = n // 2
    lo = np.empty(n)
    hi = np.empty(n)
    a = np.empty((n, n))
    g = np.empty(n)
    du = np.zeros(n)
    slack = np.empty(horizon)
    fixed = np.empty(n, dtype=np.int64)
    on_floor = np.empty(horizon, dtype=np.int64)
    free_idx = np.empty(n, dtype=np.int64)
    rowj = np.empty(horizon, dtype=np.int64)
    hf = np.empty((n, n))
    rhs = np.empty(n)
    y = np.empty(n)
    z = np.empty((horizon, n))
    sm = np.empty((horizon, horizon))
    lam = np.empty(horizon)
    pstep = np.empty(n)
    max_passes = qp_passes if qp_passes > 0 else 4 * n + 4
    capped = 0
    project(u, x[2], period, lim1, lim2, v_min, lo, hi)
    for _ in range(iterations):
        cost = residuals(x, u, zref, zvel, k0, period, n_pts, horizon, terminal, work_r, work_j,
                         True)
        cost += effort(u, weight)
        rows = work_r.shape[0]
        for i in range(n):
            g[i] = weight * u[i]
            for j in range(n):
                a[i, j] = 0.0
        for q in range(rows):  # J'J, J'r; a row of period p has columns 0 ... 2p + 1 only
            ncol = min(n, 2 * (q // (2 * n_pts)) + 2) if q < rows - 2 else n
            rq = work_r[q]
            for i in range(ncol):
                jqi = work_j[q, i]
                g[i] += jqi * rq
                for j in range(i + 1):
                    a[i, j] += jqi * work_j[q, j]
        for i in range(n):
            for j in range(i):
                a[j, i] = a[i, j]
            a[i, i] = a[i, i] * (1.0 + damping) + weight + 1e-18
        v = x[2]
        for i in range(horizon):  # the step's bounds: limits and trust region; floors' slack
            lo[2 * i] = max(-lim1 - u[2 * i], -max_dv / period)
            hi[2 * i] = min(lim1 - u[2 * i], max_dv / period)
            lo[2 * i + 1] = max(-lim2 - u[2 * i + 1], -max_dth / period)
            hi[2 * i + 1] = min(lim2 - u[2 * i + 1], max_dth / period)
            v = v + u[2 * i] * period
            slack[i] = max(v - v_min, 0.0)  # below a floor no input can lift: keep the speed
        if qp_step(a, g, lo, hi, slack, period, du, max_passes, fixed, on_floor, free_idx,
                   rowj, hf, rhs, y, z, sm, lam, pstep) < 0:
            capped += 1
        step = 1.0
        for _half in range(5):
            for i in range(n):
                trial[i] = u[i] + step * du[i]
            project(trial, x[2], period, lim1, lim2, v_min, lo, hi)
            c = residuals(x, trial, zref, zvel, k0, period, n_pts, horizon, terminal, work_r,
                          work_j, False)
            c += effort(trial, weight)
            if c <= cost:
                break
            step *= 0.5
        if c <= cost:
            for i in range(n):
                u[i] = trial[i]
        project(u, x[2], period, lim1, lim2, v_min, lo, hi)
    return capped


@njit(cache=True)
def sd_input(x, z, dz, dz1, phi21, phi22, period):
    """The paper's law (30)-(32) from the estimate ``x``: the initial guess at ``k = 0``."""
    e1 = x[2] * math.cos(x[3])
    e2 = x[2] * math.sin(x[3])
    t1 = dz1[0] + phi21 * (x[0] - z[0]) + phi22 * (e1 - dz[0])
    t2 = dz1[1] + phi21 * (x[1] - z[1]) + phi22 * (e2 - dz[1])
    turn = math.atan2(t2, t1) - math.atan2(e2, e1)
    turn = turn - 2.0 * math.pi * math.floor((turn + math.pi) / (2.0 * math.pi))
    return (math.sqrt(t1 * t1 + t2 * t2) - math.sqrt(e1 * e1 + e2 * e2)) / period, turn / period


@njit(cache=True)
def _remember(u, y, y_prev, sat1, sat2):
    """The law's memory after a step: the sample it read into ``y_prev``; returns the
    saturated first input of the plan ``(U_k1, U_k2)``."""
    y_prev[:] = y
    return min(max(u[0], -sat1), sat1), min(max(u[1], -sat2), sat2)


@njit(cache=True)
def plan_start(y, u, zref, zvel, ref0, period, n_pts, first_iterations, damping, weight,
               terminal, lim1, lim2, v_min, sat1, sat2, phi21, phi22, qp_passes, work_r,
               work_j, trial, y_prev):
    """``k = 0`` of the law's state machine: the SD law's input (30)-(32) from the first
    sample ``y`` as the plan ``u``, ``first_iterations`` Gauss-Newton steps from ``y``, the
    memory into ``y_prev``. Returns ``(capped, U_01, U_02)``."""
    a0, w0 = sd_input(y, ref0[0], ref0[1], ref0[2], phi21, phi22, period)
    for i in range(u.shape[0] // 2):
        u[2 * i] = a0
        u[2 * i + 1] = w0
    capped = gauss_newton(y, u, zref, zvel, 0, period, n_pts, first_iterations, damping,
                          weight, terminal, lim1, lim2, v_min, work_r, work_j, trial,
                          qp_passes)
    o1, o2 = _remember(u, y, y_prev, sat1, sat2)
    return capped, o1, o2


@njit(cache=True)
def plan_step(y, keep_estimate, k0, u, o1, o2, zref, zvel, period, n_pts, iterations, damping,
              weight, terminal, lim1, lim2, v_min, sat1, sat2, qp_passes, work_r, work_j,
              trial, y_prev):
    """``k >= 1``: the estimate (29) from the memory ``y_prev`` and the last input sent
    ``(o1, o2)``, the plan ``u`` shifted by one period (the warm start), ``iterations``
    Gauss-Newton steps from the estimate (``k0``: the preview's offset in ``zref``), then the
    new memory from the sample ``y`` (or, with ``keep_estimate``, from the estimate:
    ``lost_samples = "predict"``). Returns ``(capped, U_k1, U_k2)``."""
    xh = zoh_state(y_prev, o1, o2, period)  # (29)
    for i in range(u.shape[0] - 2):
        u[i] = u[i + 2]
    capped = gauss_newton(xh, u, zref, zvel, k0, period, n_pts, iterations, damping, weight,
                          terminal, lim1, lim2, v_min, work_r, work_j, trial, qp_passes)
    if keep_estimate:
        o1, o2 = _remember(u, xh, y_prev, sat1, sat2)
    else:
        o1, o2 = _remember(u, y, y_prev, sat1, sat2)
    return capped, o1, o2


@njit(cache=True)
def run_loop(X, U, XS, TM, timed, zref, zvel, ref0, W, noisy, period, n_pts, horizon,
             iterations, first_iterations, damping, weight, terminal, lim1, lim2, v_min, sat1,
             sat2, phi21, phi22, qp_passes):
    """One closed loop: sampler -> noise -> estimator (29) -> predictive law -> saturation
    ``(sat1, sat2)`` -> exact hold, for ``k = 0 ... N - 1`` (``X[0]`` given). Returns how many
    subproblems stopped at the pass limit (:func:`gauss_newton`).

    ``zref[k M + j]``: the reference position at ``t_k + j T / M`` (complex), ``j`` up to
    ``(N + H) M``; ``ref0``: ``z_d(0), z_d'(0), z_d'(T)`` for the initial guess.

    The law is the state machine :func:`plan_start`, :func:`plan_step` (its memory: the
    last sample it read ``y_{k-1}``, the last input it sent ``U_{k-1}`` after the
    saturation, its plan). With ``timed`` the loop follows the timing table ``TM``
    (``sdtrack.timing.COLUMNS``) as the traced loop does (``sdtrack.engine.codegen``): actual
    sample instants (``XS[k]``: the state at ``s_k``), lost samples (the law reads the
    previous one; with ``timed == 2`` it knows the sample is lost and remembers its estimate
    ``x_hat_k`` in its place, ``lost_samples = "predict"``), skipped and discarded steps
    (the law's state is kept), the hold split at the actuation instant, lost actuator
    messages and late outputs; ``X`` stays on the nominal grid and ``U[k]`` is the input
    applied at the end of step ``k``.
    """
    n_steps = U.shape[0]
    n = 2 * horizon
    u = np.empty(n)
    trial = np.empty(n)
    work_r = np.empty(2 * n_pts * horizon + 2)
    work_j = np.empty((2 * n_pts * horizon + 2, n))
    x = X[0].copy()
    y = x.copy()
    if noisy:
        for j in range(4):
            y[j] += W[0, j]
    y_prev = np.empty(4)
    capped, o1, o2 = plan_start(y, u, zref, zvel, ref0, period, n_pts, first_iterations,
                                damping, weight, terminal, lim1, lim2, v_min, sat1, sat2,
                                phi21, phi22, qp_passes, work_r, work_j, trial, y_prev)
    if not timed:
        for k in range(n_steps):
            if k > 0:
                y = x.copy()
                if noisy:
                    for j in range(4):
                        y[j] += W[k, j]
                c, o1, o2 = plan_step(y, False, k * n_pts, u, o1, o2, zref, zvel, period,
                                      n_pts, iterations, damping, weight, terminal, lim1,
                                      lim2, v_min, sat1, sat2, qp_passes, work_r, work_j,
                                      trial, y_prev)
                capped += c
            U[k, 0] = o1
            U[k, 1] = o2
            x = zoh_state(x, o1, o2, period)
            X[k + 1] = x
        return capped
    q1, q2 = o1, o2  # the pending output
    a1, a2 = o1, o2  # the applied input: U_0 until the first actuation
    most = int(TM[0, _GRID])  # grid instants one step may hold
    glo = 1  # the next grid instant to write
    for k in range(n_steps):
        if k > 0:
            if TM[k, _PRE] > 0.5:
                a1, a2 = q1, q2
            fresh = TM[k, _FRESH] > 0.5
            if fresh:
                y = x.copy()
                if noisy:
                    for j in range(4):
                        y[j] += W[k, j]
            if TM[k, _RUN] > 0.5:
                c, o1, o2 = plan_step(y, not fresh and timed == 2, k * n_pts, u, o1, o2, zref,
                                      zvel, period, n_pts, iterations, damping, weight,
                                      terminal, lim1, lim2, v_min, sat1, sat2, qp_passes,
                                      work_r, work_j, trial, y_prev)
                capped += c
                q1, q2 = o1, o2
        XS[k] = x
        d1 = TM[k, _D1]
        xa = x
        b1, b2 = a1, a2
        x = zoh_state(x, a1, a2, d1)
        xb = x
        if TM[k, _APPLY] > 0.5:
            a1, a2 = q1, q2
        x = zoh_state(x, a1, a2, TM[k, _D2])
        g0 = glo
        for m in range(most):
            g = g0 + m
            if g <= n_steps and (g - k - 1) * period - TM[k + 1, _OFFSET] < 0.0:
                tau = (g - k) * period - TM[k, _OFFSET]
                if tau >= d1:
                    X[g] = zoh_state(xb, a1, a2, tau - d1)
                else:
                    X[g] = zoh_state(xa, b1, b2, tau)
                glo += 1
        U[k, 0] = a1
        U[k, 1] = a2
    XS[n_steps] = x
    tf = 0.0  # after the last sample: held from it, instant to instant
    for g in range(glo, n_steps + 1):
        tau = (g - n_steps) * period - TM[n_steps, _OFFSET]
        x = zoh_state(x, a1, a2, tau - tf)
        X[g] = x
        tf = tau
    return capped


@njit(cache=True)
def kernel(states, inputs, zref, zvel, ref0, noise, noisy, period, n_pts, horizon, iterations,
           first_iterations, damping, weight, terminal, plan, sat, qp_passes, capped, tm, xs,
           timed):
    """Every loop of a batch, serially (``plan[b] = (L1, L2, V_min)``, ``sat[b]``: the
    actuator saturation; one row shared when the array has one). ``capped[b]``: how many
    of loop ``b``'s subproblems stopped at the pass limit ``qp_passes`` (0: the default).
    With ``timed``, ``tm[b]`` is loop ``b``'s timing table and ``xs[b]`` receives its states
    at the sample instants (:func:`run_loop`)."""
    for b in range(states.shape[0]):
        _one(b, states, inputs, zref, zvel, ref0, noise, noisy, period, n_pts, horizon,
             iterations, first_iterations, damping, weight, terminal, plan, sat, qp_passes,
             capped, tm, xs, timed)


@njit(cache=True, parallel=True)
def kernel_parallel(states, inputs, zref, zvel, ref0, noise, noisy, period, n_pts, horizon,
                    iterations, first_iterations, damping, weight, terminal, plan, sat,
                    qp_passes, capped, tm, xs, timed):
    """:func:`kernel` on every core (the loops are independent: the same bits)."""
    for i in prange(states.shape[0]):
        _one(np.int64(i), states, inputs, zref, zvel, ref0, noise, noisy, period, n_pts, horizon,
             iterations, first_iterations, damping, weight, terminal, plan, sat, qp_passes,
             capped, tm, xs, timed)


@njit(cache=True)
def _one(b, states, inputs, zref, zvel, ref0, noise, noisy, period, n_pts, horizon, iterations,
         first_iterations, damping, weight, terminal, plan, sat, qp_passes, capped, tm, xs,
         timed):
    rb = min(b, zref.shape[0] - 1)
    pb = plan[min(b, plan.shape[0] - 1)]
    sb = sat[min(b, sat.shape[0] - 1)]
    capped[b] = run_loop(states[b], inputs[b], xs[min(b, xs.shape[0] - 1)],
                         tm[min(b, tm.shape[0] - 1)], timed, zref[rb], zvel[rb], ref0[rb],
                         noise[min(b, noise.shape[0] - 1)], noisy, period, n_pts, horizon,
                         iterations, first_iterations, damping, weight, terminal, pb[0], pb[1],
                         pb[2], sb[0], sb[1], pb[3], pb[4], qp_passes)
