"""The SD law's error transition ``Phi = expm([[0, 1], [-k2, -k1]] T)`` in closed form.

``A_d = [[0, I], [-k2 I, -k1 I]]`` is the error dynamics of the linearizing law (28), so
``e^{A_d T} = Phi (x) I_2`` (eq. 31). With ``s = -k1 / 2`` (half the trace) and
``d = k1^2 / 4 - k2`` (the discriminant), ``M - s I`` squares to ``d I``, hence

    Phi = e^{s T} (C I + S (M - s I)),      M - s I = [[k1 / 2, 1], [-k2, -k1 / 2]],

with ``C = cosh(sqrt(d) T)``, ``S = sinh(sqrt(d) T) / sqrt(d)`` for ``d > 0`` (real poles),
``C = cos(sqrt(-d) T)``, ``S = sin(sqrt(-d) T) / sqrt(-d)`` for ``d < 0`` (complex poles),
and their Taylor series in ``d T^2`` near ``d = 0`` (a double pole), where the closed forms
lose digits. Evaluated elementwise on arrays of gains: a sweep's 10^5 gain pairs cost
milliseconds, where ``scipy.linalg.expm`` takes a Python-level call per matrix.
"""

from __future__ import annotations

from typing import Any

import numpy as np

SERIES_BELOW = 1e-3
"""``|d| T^2`` below which ``C`` and ``S`` are taken from their series (to ``(d T^2)^4``,
whose next term is below ``1e-15`` relative there)."""


def error_transition_2x2(k1: Any, k2: Any, period: float) -> np.ndarray:
    """``expm([[0, 1], [-k2, -k1]] T)``, shape ``broadcast(k1, k2).shape + (2, 2)``.

    Parameters
    ----------
    k1, k2 : float or array
        The gains of the error dynamics ``e'' + k1 e' + k2 e = 0`` (eq. 28), finite.
    period : float
        ``T`` (s), finite and > 0.

    Returns
    -------
    ndarray
        The transition of ``(e, e')`` over one period, within a few ulps of the exact one
        (``tests/test_transition.py`` checks it against ``scipy.linalg.expm``).
    """
    k1, k2 = np.broadcast_arrays(np.asarray(k1, dtype=float), np.asarray(k2, dtype=float))
    t = float(period)
    s = -0.5 * k1
    d = 0.25 * k1 * k1 - k2
    x = d * (t * t)
    small = np.abs(x) < SERIES_BELOW
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.sqrt(np.abs(d))
        rt = r * t
        c_closed = np.where(d > 0, np.cosh(rt), np.cos(rt))
        s_closed = np.where(d > 0, np.sinh(rt), np.sin(rt)) / r
    # cosh(sqrt(x)) = sum x^n / (2n)!,  sinh(sqrt(x)) / sqrt(x) = sum x^n / (2n + 1)!
    c_series = 1.0 + x * (1 / 2 + x * (1 / 24 + x * (1 / 720 + x / 40320)))
    s_series = t * (1.0 + x * (1 / 6 + x * (1 / 120 + x * (1 / 5040 + x / 362880))))
    c = np.where(small, c_series, c_closed)
    sh = np.where(small, s_series, s_closed)
    e = np.exp(s * t)
    phi = np.empty((*k1.shape, 2, 2))
    phi[..., 0, 0] = e * (c + sh * (0.5 * k1))
    phi[..., 0, 1] = e * sh
    phi[..., 1, 0] = -e * sh * k2
    phi[..., 1, 1] = e * (c - sh * (0.5 * k1))
    return phi
