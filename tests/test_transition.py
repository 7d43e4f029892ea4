"""The closed-form error transition Phi = expm([[0, 1], [-k2, -k1]] T) (eq. 31).

Three independent checks over a population of gains (real, complex and double poles):
``scipy.linalg.expm`` (a scaling-and-squaring Pade approximant, whose own error grows with
``|A T|``: 1e-13 relative is its accuracy at ``|A T| <= 60``, measured 1.2e-14); the
semigroup property ``Phi(T)^2 = Phi(2 T)``, which no formula error survives; and the
ODE ``Phi' = A Phi`` by central differences in ``T``.
"""

import numpy as np
from scipy.linalg import expm

from sdtrack.laws.transition import SERIES_BELOW, error_transition_2x2


def _gains(rng, n):
    k1 = rng.uniform(0.1, 200.0, n)
    k2 = rng.uniform(0.1, 5000.0, n)
    kc = rng.uniform(1.0, 100.0, n // 5)  # double poles, k2 = k1^2 / 4, and just off them
    k1 = np.concatenate([k1, kc, kc, [14.0, 20.0, 3.0]])
    k2 = np.concatenate([k2, kc**2 / 4, kc**2 / 4 * (1 + rng.uniform(-1e-4, 1e-4, kc.size)),
                         [100.0, 100.0, 7.0]])
    return k1, k2


def _companion(k1, k2):
    a = np.zeros((*np.shape(k1), 2, 2))
    a[..., 0, 1] = 1.0
    a[..., 1, 0] = -k2
    a[..., 1, 1] = -k1
    return a


def test_against_scipy_expm(rng):
    k1, k2 = _gains(rng, 3000)
    for period in (0.001, 0.005, 0.03):
        a = _companion(k1, k2) * period
        keep = np.abs(a).sum(axis=-1).max(axis=-1) <= 60.0
        want = expm(a[keep])
        got = error_transition_2x2(k1[keep], k2[keep], period)
        scale = np.abs(want).max(axis=(-1, -2), keepdims=True)
        assert np.max(np.abs(got - want) / scale) < 1e-13


def test_semigroup_and_ode(rng):
    k1, k2 = _gains(rng, 2000)
    for period in (0.001, 0.03, 0.2):
        one = error_transition_2x2(k1, k2, period)
        two = error_transition_2x2(k1, k2, 2 * period)
        scale = np.abs(two).max(axis=(-1, -2), keepdims=True) + np.abs(one).max(
            axis=(-1, -2), keepdims=True) ** 2
        assert np.max(np.abs(one @ one - two) / scale) < 2e-14
        h = 1e-6 * period  # central differences: truncation ~h^2 |A|^3, rounding ~1e-16 / h
        dphi = (error_transition_2x2(k1, k2, period + h)
                - error_transition_2x2(k1, k2, period - h)) / (2 * h)
        a = _companion(k1, k2)
        want = a @ one
        scale = np.abs(a).max(axis=(-1, -2), keepdims=True) * np.abs(one).max(
            axis=(-1, -2), keepdims=True)
        assert np.max(np.abs(dphi - want) / scale) < 1e-6


def test_series_branch_is_continuous():
    """On both sides of |d| T^2 = SERIES_BELOW, for real and complex poles, the series and
    the closed forms each agree with scipy's expm (measured 1.2e-16 there) to 1e-15."""
    period = 0.03
    k1 = 20.0
    for side in (-1.0, 1.0):
        for f in (1 - 1e-9, 1 + 1e-9):
            k2 = k1**2 / 4 - side * f * SERIES_BELOW / period**2
            got = error_transition_2x2(k1, k2, period)
            want = expm(_companion(k1, k2) * period)
            assert np.max(np.abs(got - want)) / np.abs(want).max() < 1e-15


def _spectral_long_double(k1, k2, period):
    """Phi from the eigenvalues in long double, for real poles: Sylvester's formula
    E1 I + (E1 - E2) / (l1 - l2) (M - l1 I) written plainly (no expm1), each eigenvalue from
    the quadratic formula; an independent evaluation with 11 more bits where it is exact."""
    ld = np.longdouble
    k1, k2, t = ld(k1), ld(k2), ld(period)
    r = np.sqrt(k1 * k1 / 4 - k2)
    l1, l2 = -k2 / (k1 / 2 + r), -k1 / 2 - r
    e1, e2 = np.exp(l1 * t), np.exp(l2 * t)
    d = (e1 - e2) / (l1 - l2)
    return np.array([[e1 - l1 * d, d], [-k2 * d, e1 + l2 * d]])


def test_large_gains_stay_finite_and_accurate(rng):
    """Gains up to the accepted 1e12 with real poles far apart (cosh and sinh of the
    closed form would overflow where e^{sT} underflows): finite, within 1e-15 of the
    long-double spectral form (measured 1.3e-16), and Phi(T)^2 = Phi(2 T)."""
    k1 = 10 ** rng.uniform(3, 12, 300)
    k2 = k1 * 10 ** rng.uniform(-3, 0, 300)  # k1^2 / 4 > k2: real poles
    for period in (0.03, 1.0):
        phi = error_transition_2x2(k1, k2, period)
        assert np.all(np.isfinite(phi))
        for i in range(0, 300, 7):
            want = _spectral_long_double(k1[i], k2[i], period)
            scale = float(np.abs(want).max())
            assert float(np.abs(phi[i] - want).max()) <= 1e-15 * scale
        two = error_transition_2x2(k1, k2, 2 * period)
        scale = np.abs(two).max(axis=(-1, -2), keepdims=True) + 1.0
        assert np.max(np.abs(phi @ phi - two) / scale) < 1e-14


def test_shapes_broadcast():
    phi = error_transition_2x2(np.array([[14.0], [3.0]]), np.array([100.0, 7.0, 50.0]), 0.03)
    assert phi.shape == (2, 3, 2, 2)
    np.testing.assert_array_equal(phi[1, 2], error_transition_2x2(3.0, 50.0, 0.03))
