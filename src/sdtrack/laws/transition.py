"""The SD law's error transition ``Phi = expm([[0, 1], [-k2, -k1]] T)`` in closed form.

``A_d = [[0, I], [-k2 I, -k1 I]]`` is the error dynamics of the linearizing law (28), so
``e^{A_d T} = Phi (x) I_2`` (eq. 31). With ``s = -k1 / 2`` (half the trace) and
``d = k1^2 / 4 - k2`` (the discriminant), ``M - s I`` squares to ``d I``, hence

    Phi = e^{s T} (C I + S (M - s I)),      M - s I = [[k1 / 2, 1], [-k2, -k1 / 2]],

with ``C = cos(sqrt(-d) T)``, ``S = sin(sqrt(-d) T) / sqrt(-d)`` for ``d < 0`` (complex
poles), and their Taylor series in ``d T^2`` near ``d = 0`` (a double pole), where the closed
forms lose digits. For ``d > 0`` (real poles ``l1 > l2``) the same matrix is written as
``E1 I + D (M - l1 I)``, ``E1 = e^{l1 T}``, ``D = (E1 - E2) / (l1 - l2)``, with ``l1`` and
``D`` in forms that neither cancel nor overflow (``cosh`` and ``sinh`` would overflow where
``e^{sT}`` underflows, for gains up to the accepted 1e12). Evaluated elementwise on arrays
of gains: a sweep's 10^5 gain pairs cost milliseconds, where ``scipy.linalg.expm`` takes a
Python-level call per matrix.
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
    real = (d > 0) & ~small
    phi = np.empty((*k1.shape, 2, 2))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r = np.sqrt(np.abs(d))
        # complex poles and the double pole: e^{sT} (C I + S (M - s I))
        rt = r * t
        c = np.where(small, 1.0 + x * (1 / 2 + x * (1 / 24 + x * (1 / 720 + x / 40320))),
                     np.cos(rt))
        sh = np.where(small, t * (1.0 + x * (1 / 6 + x * (1 / 120 + x * (1 / 5040
                                                                          + x / 362880)))),
                      np.sin(rt) / r)
        e = np.exp(s * t)
        phi[..., 0, 0] = e * (c + sh * (0.5 * k1))
        phi[..., 0, 1] = e * sh
        phi[..., 1, 0] = -e * sh * k2
        phi[..., 1, 1] = e * (c - sh * (0.5 * k1))
        # real poles l1 = -k2 / (k1/2 + r) (the slow one, without cancellation) and
        # l2 = -k1/2 - r: Phi = E1 I + D (M - l1 I), E1 = e^{l1 T},
        # D = (E1 - E2) / (l1 - l2) = -E1 expm1(-2 r T) / (2 r): neither overflows nor cancels
        l1 = -k2 / (0.5 * k1 + r)
        l2 = -0.5 * k1 - r
        e1 = np.exp(l1 * t)
        dd = -e1 * np.expm1(-2.0 * rt) / (2.0 * r)
        phi[..., 0, 0] = np.where(real, e1 - l1 * dd, phi[..., 0, 0])
        phi[..., 0, 1] = np.where(real, dd, phi[..., 0, 1])
        phi[..., 1, 0] = np.where(real, -k2 * dd, phi[..., 1, 0])
        phi[..., 1, 1] = np.where(real, e1 + l2 * dd, phi[..., 1, 1])
    return phi
