"""Quadrature of the averaging law (11), its time-average fallback (8), and its closed form.

The general law of Section III turns the steering input ``u_k(nu)`` on ``[0, T]`` into the
held value::

    U_k = (int_0^T g1(x_k(nu)) dnu)^(-1) int_0^T g1(x_k(nu)) u_k(nu) dnu          (11)
    U_k = (1/T) int_0^T u_k(nu) dnu                 where int g1 is singular   (8)

For the unicycle ``g1 = I`` and (11) is the closed form (32),
``U_k = (|t| - |e|, wrap(atan2 t - atan2 e)) / T``.

Along a steering polynomial whose speed nearly vanishes, ``u_k`` has a sharp peak (the
heading rate of a near-reversal is a Lorentzian of width ~ the speed dip), which a fixed
Gauss rule misses. This module integrates with an error-controlled, batch-vectorized
adaptive Gauss-Kronrod (10, 21) rule: every interval of every batch element whose error
estimate is above its share of the element's tolerance is bisected, level by level, so one
numpy call per level serves the whole batch and only the hard elements are refined.

Angles. ``int g1 u`` is the increment of the actuated states along ``x_k(nu)`` minus
``int f``. Where an actuated state is an angle, that increment is the *unwrapped* change
along the polynomial, ``wrap(theta(T) - theta(0)) + 2 pi n``; ``n != 0`` when the
polynomial's heading turns by more than pi, which happens when its velocity passes close to
the origin (a near-reversal: the heading swings by about +-pi in a time of the order of
the dip, the sign set by which side of the origin the velocity passes). Both choices of
``n`` land on the same angle after ``T``; (32) takes ``n = 0`` (the shortest turn). With
``wrap_rows``, :func:`wrap_angle_rows` does the same for any plant: it removes ``2 pi n``
from those rows, with ``n`` computed from the quadrature (robust: its error is far below
pi) and the endpoint angles taken exactly as (32) takes them.

The functions take and return plain arrays (no plant objects) so that the law can be ported
to a compiled engine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# Gauss-Kronrod rules on [-1, 1] (QUADPACK qk15 and qk21; the same constants as
# scipy.integrate._quad_vec): the non-negative Kronrod nodes in decreasing order (the Gauss
# nodes are every other one, from the second), their Kronrod weights, the Gauss weights.
_GK = {
    15: ((0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
          0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
          0.586087235467691130294144838258730, 0.405845151377397166906606412076961,
          0.207784955007898467600689403773245, 0.0),
         (0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
          0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
          0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
          0.204432940075298892414161999234649, 0.209482141084727828012999174891714),
         (0.129484966168869693270611432679082, 0.279705391489276667901467771423780,
          0.381830050505118944950369775488975, 0.417959183673469387755102040816327)),
    21: ((0.995657163025808080735527280689003, 0.973906528517171720077964012084452,
          0.930157491355708226001207180059508, 0.865063366688984510732096688423493,
          0.780817726586416897063717578345042, 0.679409568299024406234327365114874,
          0.562757134668604683339000099272694, 0.433395394129247190799265943165784,
          0.294392862701460198131126603103866, 0.148874338981631210884826001129720, 0.0),
         (0.011694638867371874278064396062192, 0.032558162307964727478818972459390,
          0.054755896574351996031381300244580, 0.075039674810919952767043140916190,
          0.093125454583697605535065465083366, 0.109387158802297641899210590325805,
          0.123491976262065851077958109831074, 0.134709217311473325928054001771707,
          0.142775938577060080797094273138717, 0.147739104901338491374841515972068,
          0.149445554002916905664936468389821),
         (0.066671344308688137593568809893332, 0.149451349150580593145776339657697,
          0.219086362515982043995534934228163, 0.269266719309996355091226921569469,
          0.295524224714752870173892994651338)),
}


def kronrod_rule(points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``points``-point (15 or 21) Gauss-Kronrod rule on ``[0, 1]``: ascending nodes,
    Kronrod weights, and the embedded Gauss rule's weights on the same nodes (zero on the
    Kronrod-only nodes)."""
    if points not in _GK:
        raise ValueError(f"points must be one of {sorted(_GK)}, got {points!r}")
    x, wk, wg = (np.array(v) for v in _GK[points])
    nodes = 0.5 * (1.0 + np.concatenate([-x[:-1], x[::-1]]))  # the centre once
    kronrod = 0.5 * np.concatenate([wk[:-1], wk[::-1]])
    half = np.zeros(len(x))
    half[1::2] = wg  # Gauss nodes: x[1], x[3], ... (the centre is one for G7, not for G10)
    gauss = 0.5 * np.concatenate([half[:-1], half[::-1]])
    return nodes, kronrod, gauss


_RULES = {p: kronrod_rule(p) for p in _GK}
_EPS = np.finfo(float).eps
_TINY = np.finfo(float).tiny

#: ``integrand(owner, s)``: values at normalized times ``s`` (shape ``(K, M)``, in [0, 1],
#: node-major so that the rule's weighted sums are single BLAS calls) for the batch elements
#: ``owner`` (shape ``(M,)``), shape ``(K, M, Q)``.
Integrand = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Integrals:
    """What :func:`adaptive_integrals` returns, per batch element.

    Attributes
    ----------
    value : (B, Q) array
        The integrals over ``[0, 1]``.
    error : (B, Q) array
        The summed error estimates of the accepted intervals.
    absolute : (B, Q) array
        The integrals of ``|f|`` (what ``rtol`` is measured against).
    converged : (B,) bool array
        False where the tolerance was not reached within ``max_depth`` bisections or
        ``max_intervals`` intervals, or where the integrand was not finite.
    intervals : (B,) int array
        The number of intervals the result was summed over.
    """

    value: np.ndarray
    error: np.ndarray
    absolute: np.ndarray
    converged: np.ndarray
    intervals: np.ndarray


def _gauss_kronrod(f: np.ndarray, h: np.ndarray, rule: tuple
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kronrod value, QUADPACK error estimate and ``int |f|`` on intervals of length ``h``.

    ``f`` has shape ``(K, M, Q)`` (``K`` nodes of ``rule``). The error estimate is
    QUADPACK's (qk15, qk21):
    ``resasc * min(1, (200 |K - G| / resasc)^1.5)``, at least ``50 eps resabs``.
    """
    hk = h[:, None]
    _, wk, wg = rule
    shape = f.shape[1:]
    flat = f.reshape(len(f), -1)
    mean = (wk @ flat).reshape(shape)
    k = hk * mean
    g = hk * (wg @ flat).reshape(shape)
    resabs = hk * (wk @ np.abs(flat)).reshape(shape)
    resasc = hk * (wk @ np.abs(f - mean).reshape(len(f), -1)).reshape(shape)
    diff = np.abs(k - g)
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.where(resasc > 0, resasc * np.minimum(1.0, (200.0 * diff / resasc) ** 1.5),
                       diff)
    err = np.where(resabs > _TINY / (50 * _EPS), np.maximum(50 * _EPS * resabs, err), err)
    return k, err, resabs


def _sum_by(owner: np.ndarray, values: np.ndarray, batch: int) -> np.ndarray:
    """``out[b] = sum of values[i] with owner[i] == b``, shape ``(batch, Q)``."""
    return np.stack([np.bincount(owner, weights=v, minlength=batch) for v in values.T], -1)


def adaptive_integrals(integrand: Integrand, batch: int, rtol: float = 1e-12,
                       max_depth: int = 30, max_intervals: int = 200,
                       points: int = 21) -> Integrals:
    """Error-controlled integrals over ``[0, 1]`` of a batch of vector integrands.

    Globally adaptive Gauss-Kronrod, vectorized over the batch and synchronous in
    levels. Each batch element keeps a set of intervals with their Kronrod values and
    QUADPACK error estimates. It is finished when, for every component ``q``, the summed
    error estimate is at most ``rtol * A_q``, with ``A_q`` the estimate of ``int_0^1 |f_q|``
    (QUADPACK's ``epsrel`` against ``resabs``). Otherwise every interval whose error exceeds
    its fair share ``rtol * A_q / N`` (``N`` intervals in the element; there is always at
    least one) is bisected, and all bisected intervals of all elements are evaluated in one
    call of ``integrand``. Used for the integrals of the averaging law (11) and the
    fallback (8).

    Parameters
    ----------
    integrand : callable
        ``integrand(owner, s) -> (K, M, Q)`` for batch indices ``owner`` ``(M,)`` and
        normalized times ``s`` ``(K, M)``.
    batch : int
        The number of batch elements ``B``.
    rtol : float
        Relative tolerance (against ``int |f_q|``), in ``[1e-14, 1)``.
    max_depth : int
        Maximum number of bisections of an interval. An element that would need to bisect
        further is returned with its current sum and marked not converged.
    max_intervals : int
        Maximum number of intervals per element (a guard against integrands that rounding
        keeps above the tolerance); reaching it is treated like reaching ``max_depth``.
    points : int
        The Gauss-Kronrod rule: 21 (G10-K21, default) or 15 (G7-K15).

    Returns
    -------
    Integrals
        Values ``(B, Q)``, error estimates, ``int |f|``, convergence flags and interval
        counts.
    """
    if not 1e-14 <= rtol < 1:
        raise ValueError(f"rtol must be in [1e-14, 1), got {rtol!r}")
    rule = _RULES[points] if points in _RULES else kronrod_rule(points)
    # the intervals evaluated at this level
    owner = np.arange(batch)
    a = np.zeros(batch)
    h = np.ones(batch)
    depth = np.zeros(batch, dtype=np.int64)
    pool = None  # the unfinished elements' intervals: owner, a, h, depth, value, err, abs
    out = None
    converged = np.ones(batch, dtype=bool)
    count = np.zeros(batch, dtype=np.int64)
    while True:
        f = integrand(owner, a[None, :] + h[None, :] * rule[0][:, None])
        k, err, resabs = _gauss_kronrod(f, h, rule)
        if out is None:
            out = [np.zeros((batch, k.shape[1])) for _ in range(3)]
        new = (owner, a, h, depth, k, err, resabs)
        pool = new if pool is None else tuple(np.concatenate([p, n]) for p, n in
                                              zip(pool, new, strict=True))
        po, pa, ph, pd, pk, pe, pr = pool
        sums = [_sum_by(po, part, batch) for part in (pk, pe, pr)]
        n_int = np.bincount(po, minlength=batch)
        tol = rtol * sums[2]
        with np.errstate(invalid="ignore"):
            finite = np.all(np.isfinite(sums[0]) & np.isfinite(sums[1]), axis=1)
            done = np.all(sums[1] <= tol, axis=1) | ~finite
            share = tol[po] / n_int[po, None]
            split = np.any(pe > share, axis=1) & (pd < max_depth) & ~done[po]
        n_split = np.bincount(po[split], minlength=batch)
        stuck = ~done & (n_int > 0) & ((n_split == 0) | (n_int + n_split > max_intervals))
        finish = (done | stuck) & (n_int > 0)
        converged[stuck | (finish & ~finite)] = False
        for res, total in zip(out, sums, strict=True):
            res[finish] = total[finish]
        count[finish] = n_int[finish]
        split &= ~finish[po]
        keep = ~finish[po] & ~split
        if not np.any(split):
            break
        half = 0.5 * ph[split]
        owner = np.repeat(po[split], 2)
        a = np.stack([pa[split], pa[split] + half], axis=1).ravel()
        h = np.repeat(half, 2)
        depth = np.repeat(pd[split] + 1, 2)
        pool = tuple(p[keep] for p in pool)
    return Integrals(out[0], out[1], out[2], converged, count)


def fixed_gauss_integrals(integrand: Integrand, batch: int, nodes: int) -> Integrals:
    """The integrals over ``[0, 1]`` by one ``nodes``-point Gauss-Legendre rule (no error
    control: the rule the general law used before the adaptive one; ``converged`` is all
    True and ``error`` NaN)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    s = np.broadcast_to(0.5 * (x + 1.0)[:, None], (nodes, batch))
    f = integrand(np.arange(batch), s)
    value = np.einsum("k,kbq->bq", 0.5 * w, f)
    absolute = np.einsum("k,kbq->bq", 0.5 * w, np.abs(f))
    return Integrals(value, np.full_like(value, np.nan), absolute, np.ones(batch, dtype=bool),
                     np.ones(batch, dtype=np.int64))


def wrap_angle_rows(rhs: np.ndarray, drift: np.ndarray, start: np.ndarray,
                    end: np.ndarray) -> np.ndarray:
    """Remove whole turns from the angle rows of ``int g1 u`` (see the module docstring).

    For an actuated angle state ``theta``, ``rhs + drift`` (``int g1 u`` plus ``int f`` on
    that row) is its change along the steering path, ``wrap(end - start) + 2 pi n``. Returns
    ``rhs - 2 pi n``: the row of the shortest turn, the one (32) uses.

    Parameters
    ----------
    rhs, drift : (B, W) arrays
        Rows of ``int g1 u`` and ``int f`` of the actuated angle states.
    start, end : (B, W) arrays
        The angles at the two ends of the path, ``beta`` of the estimate and of the target.
    """
    d = end - start
    shortest = d - 2 * np.pi * np.ceil((d - np.pi) / (2 * np.pi))  # wrap into (-pi, pi]
    turns = np.round((rhs + drift - shortest) / (2 * np.pi))
    return rhs - 2 * np.pi * turns


def solve_average(g_int: np.ndarray, gu_int: np.ndarray, u_int: np.ndarray, period: float,
                  max_condition: float) -> tuple[np.ndarray, np.ndarray]:
    """The held input from the integrals: (11) where ``int g1`` is well conditioned, else (8).

    Parameters
    ----------
    g_int : (B, m, m) array
        ``int_0^T g1(x_k(nu)) dnu``.
    gu_int : (B, m) array
        ``int_0^T g1(x_k(nu)) u_k(nu) dnu``.
    u_int : (B, m) array
        ``int_0^T u_k(nu) dnu``.
    period : float
        ``T``.
    max_condition : float
        ``int g1`` with a larger (or non-finite) condition number uses (8).

    Returns
    -------
    U : (B, m) array
        The held input.
    fallback : (B,) bool array
        Where the time average (8) was used.
    """
    finite = np.all(np.isfinite(g_int), axis=(-2, -1))
    cond = np.full(len(g_int), np.inf)
    with np.errstate(all="ignore"):
        if np.any(finite):  # (np.linalg.cond fails on a matrix that is not finite)
            cond[finite] = np.linalg.cond(g_int[finite])
    ok = np.isfinite(cond) & (cond < max_condition)
    out = u_int / period
    if np.any(ok):
        out[ok] = np.linalg.solve(g_int[ok], gu_int[ok][..., None])[..., 0]
    return out, ~ok


def endpoint_average(start: np.ndarray, end: np.ndarray, period: float,
                     angle_rows: tuple[int, ...] = ()) -> np.ndarray:
    """The closed form of (11) for plants whose actuated states obey ``x_a' = u``
    (``g1 = I``, no drift on them), such as the unicycle: ``int u = x_a(T) - x_a(0)``, so
    ``U = (x_a(T) - x_a(0)) / T`` with angle rows wrapped into (-pi, pi]. For the unicycle
    this is (32).

    Parameters
    ----------
    start, end : (B, m) arrays
        The actuated states of ``beta`` at the estimate and at the target.
    period : float
        ``T``.
    angle_rows : tuple of int
        The rows that are angles.
    """
    d = np.array(end - start, dtype=float)
    for i in angle_rows:
        d[..., i] -= 2 * np.pi * np.ceil((d[..., i] - np.pi) / (2 * np.pi))
    return d / period
