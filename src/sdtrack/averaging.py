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
adaptive Gauss-Kronrod (7, 15) rule: every interval of every batch element whose error
estimate is above its share of the tolerance is bisected, level by level, so one numpy call
per level serves the whole batch and only the hard elements are refined.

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

# Gauss-Kronrod (7, 15) on [-1, 1] (QUADPACK qk15; the same constants as
# scipy.integrate._quad_vec). Nodes in decreasing order; the Gauss nodes are 1, 3, 5, 7, ...
_XGK = np.array([
    0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
    0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
    0.586087235467691130294144838258730, 0.405845151377397166906606412076961,
    0.207784955007898467600689403773245, 0.0])
_WGK = np.array([
    0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
    0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
    0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
    0.204432940075298892414161999234649, 0.209482141084727828012999174891714])
_WG = np.array([
    0.129484966168869693270611432679082, 0.279705391489276667901467771423780,
    0.381830050505118944950369775488975, 0.417959183673469387755102040816327])

#: The 15 Kronrod nodes on [0, 1] (ascending) and their weights on [0, 1].
KRONROD_NODES = 0.5 * (1.0 + np.concatenate([-_XGK[:-1], _XGK[::-1]]))
KRONROD_WEIGHTS = 0.5 * np.concatenate([_WGK[:-1], _WGK[::-1]])
#: The 7-point Gauss weights on [0, 1], placed on the Kronrod nodes (zero on the others).
GAUSS_WEIGHTS = np.zeros(15)
GAUSS_WEIGHTS[1::2] = 0.5 * np.concatenate([_WG[:-1], _WG[::-1]])

_EPS = np.finfo(float).eps
_TINY = np.finfo(float).tiny

#: ``integrand(owner, s)``: values at normalized times ``s`` (shape ``(M, K)``, in [0, 1])
#: for the batch elements ``owner`` (shape ``(M,)``), shape ``(M, K, Q)``.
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


def _gk15(f: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kronrod value, QUADPACK error estimate and ``int |f|`` on intervals of length ``h``.

    ``f`` has shape ``(M, 15, Q)``. The error estimate is QUADPACK's (qk15):
    ``resasc * min(1, (200 |K - G| / resasc)^1.5)``, at least ``50 eps resabs``.
    """
    hk = h[:, None]
    k = hk * np.einsum("k,mkq->mq", KRONROD_WEIGHTS, f)
    g = hk * np.einsum("k,mkq->mq", GAUSS_WEIGHTS, f)
    resabs = hk * np.einsum("k,mkq->mq", KRONROD_WEIGHTS, np.abs(f))
    resasc = hk * np.einsum("k,mkq->mq", KRONROD_WEIGHTS, np.abs(f - (k / hk)[:, None, :]))
    diff = np.abs(k - g)
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.where(resasc > 0, resasc * np.minimum(1.0, (200.0 * diff / resasc) ** 1.5),
                       diff)
    err = np.where(resabs > _TINY / (50 * _EPS), np.maximum(50 * _EPS * resabs, err), err)
    return k, err, resabs


def adaptive_integrals(integrand: Integrand, batch: int, rtol: float = 1e-12,
                       max_depth: int = 30, max_intervals: int = 500) -> Integrals:
    """Error-controlled integrals over ``[0, 1]`` of a batch of vector integrands.

    Level-synchronous adaptive Gauss-Kronrod (7, 15): at each level the rule is applied to
    every active interval of every batch element in one call of ``integrand``; an interval
    ``[a, a + h]`` is accepted when, for every component ``q``, its error estimate is at most
    ``h * rtol * A_q``, with ``A_q`` the current estimate of ``int_0^1 |f_q|`` of its batch
    element (so the accepted errors sum to at most ``rtol * A_q``: QUADPACK's ``epsrel``
    measured against ``resabs``); the others are bisected. Used for the integrals of the
    averaging law (11) and the fallback (8).

    Parameters
    ----------
    integrand : callable
        ``integrand(owner, s) -> (M, K, Q)`` for batch indices ``owner`` ``(M,)`` and
        normalized times ``s`` ``(M, K)``.
    batch : int
        The number of batch elements ``B``.
    rtol : float
        Relative tolerance (against ``int |f_q|``), at least ``1e-14``.
    max_depth : int
        Maximum number of bisections of ``[0, 1]``; intervals still above their tolerance
        there are accepted and their element marked not converged.
    max_intervals : int
        Maximum number of intervals per element (a guard against rounding-limited
        integrands, whose refinement would otherwise double per level); reaching it is
        treated like reaching ``max_depth``.

    Returns
    -------
    Integrals
        Values ``(B, Q)``, error estimates, convergence flags and interval counts.
    """
    if not 1e-14 <= rtol < 1:
        raise ValueError(f"rtol must be in [1e-14, 1), got {rtol!r}")
    owner = np.arange(batch)
    a = np.zeros(batch)
    h = np.ones(batch)
    value = err_sum = abs_acc = None
    converged = np.ones(batch, dtype=bool)
    count = np.zeros(batch, dtype=np.int64)
    for depth in range(max_depth + 1):
        f = integrand(owner, a[:, None] + h[:, None] * KRONROD_NODES[None, :])
        k, err, resabs = _gk15(f, h)
        if value is None:
            value = np.zeros((batch, k.shape[1]))
            err_sum = np.zeros_like(value)
            abs_acc = np.zeros_like(value)
        scale = abs_acc.copy()
        np.add.at(scale, owner, resabs)
        finite = np.all(np.isfinite(k), axis=1) & np.all(np.isfinite(err), axis=1)
        ok = np.all(err <= h[:, None] * rtol * scale[owner], axis=1) | ~finite
        if depth == max_depth:
            ok[:] = True
        else:
            # intervals of an element after this level's bisections
            after = count + np.bincount(owner, weights=np.where(ok, 1, 2),
                                        minlength=batch).astype(np.int64)
            ok |= (after > max_intervals)[owner]
        forced = ~finite | np.any(err > h[:, None] * rtol * scale[owner], axis=1)
        converged[owner[ok & forced]] = False
        acc = owner[ok]
        np.add.at(value, acc, k[ok])
        np.add.at(err_sum, acc, err[ok])
        np.add.at(abs_acc, acc, resabs[ok])
        np.add.at(count, acc, 1)
        split = ~ok
        if not np.any(split):
            break
        half = 0.5 * h[split]
        owner = np.repeat(owner[split], 2)
        a = np.stack([a[split], a[split] + half], axis=1).ravel()
        h = np.repeat(half, 2)
    return Integrals(value, err_sum, abs_acc, converged, count)


def fixed_gauss_integrals(integrand: Integrand, batch: int, nodes: int) -> Integrals:
    """The integrals over ``[0, 1]`` by one ``nodes``-point Gauss-Legendre rule (no error
    control: the rule the general law used before the adaptive one; ``converged`` is all
    True and ``error`` NaN)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    s = np.broadcast_to(0.5 * (x + 1.0), (batch, nodes))
    f = integrand(np.arange(batch), s)
    value = np.einsum("k,bkq->bq", 0.5 * w, f)
    absolute = np.einsum("k,bkq->bq", 0.5 * w, np.abs(f))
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
    with np.errstate(all="ignore"):
        cond = np.linalg.cond(g_int)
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
