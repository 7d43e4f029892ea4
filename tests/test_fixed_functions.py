"""Elementary functions in integer arithmetic: documented error bounds, both flavours."""

import math

import numpy as np
import pytest

from sdtrack.fixed.fixedtypes import CEILING, FLOOR, NEAREST, SATURATE
from sdtrack.fixed.intops import ANGLE_FRAC, NUMPY_INTOPS, TRIG_FRAC

RNG = np.random.default_rng(2024)


def _cnt(n):
    return np.zeros((4, n), dtype=np.int64)


@pytest.mark.parametrize("n", [8, 16, 24, 30])
def test_cordic_sincos_error_bound(n):
    """|error| <= 2^-(n-1) + 2 n 2^-30: the residual angle after n rotations plus the
    truncation of every shift. Any angle, wrapped into (-pi, pi] first."""
    a = RNG.integers(-(40 << ANGLE_FRAC), 40 << ANGLE_FRAC, 4000)
    c, s = NUMPY_INTOPS.sincos(a, 0, n)
    ang = a / 2.0**ANGLE_FRAC
    bound = 2.0 ** -(n - 1) + 2 * n * 2.0**-TRIG_FRAC
    assert np.max(np.abs(c / 2.0**TRIG_FRAC - np.cos(ang))) <= bound
    assert np.max(np.abs(s / 2.0**TRIG_FRAC - np.sin(ang))) <= bound


@pytest.mark.parametrize("n", [8, 16, 24, 30])
def test_cordic_atan2_error_bound(n):
    """|error| <= 2^-(n-1) + 2 n / r + 2^-28 rad for inputs of magnitude r (in internal
    units, here r >= 2^20): the residual angle, the truncated shifts relative to the vector's
    length, and the angle table's rounding."""
    r = RNG.uniform(2**20, 2**29, 4000)
    th = RNG.uniform(-np.pi, np.pi, 4000)
    x = np.round(r * np.cos(th)).astype(np.int64)
    y = np.round(r * np.sin(th)).astype(np.int64)
    z = NUMPY_INTOPS.atan2(y, x, 0, 0, n) / 2.0**ANGLE_FRAC
    err = np.angle(np.exp(1j * (z - np.arctan2(y, x))))
    bound = 2.0 ** -(n - 1) + 2 * n / np.hypot(x, y) + 2.0**-28
    assert np.all(np.abs(err) <= bound)
    assert np.all((z > -np.pi - 1e-9) & (z <= np.pi + 1e-9))


def test_atan2_special_points():
    y = np.array([0, 0, 1, -1, 0], dtype=np.int64) << 20
    x = np.array([0, -1, 0, 0, 1], dtype=np.int64) << 20
    z = NUMPY_INTOPS.atan2(y, x, 0, 0, 30) / 2.0**ANGLE_FRAC
    assert z[0] == 0.0
    np.testing.assert_allclose(z, [0, np.pi, np.pi / 2, -np.pi / 2, 0], atol=2.0**-29 + 60 / 2**20)


def test_isqrt_is_exact():
    n = np.concatenate([np.arange(0, 2000), RNG.integers(0, 2**62, 5000)]).astype(np.int64)
    root, rem = NUMPY_INTOPS.isqrt(n, 31)
    exact = np.array([math.isqrt(int(v)) for v in n])
    np.testing.assert_array_equal(root, exact)
    np.testing.assert_array_equal(rem, n - exact**2)


@pytest.mark.parametrize("mode, bound", [(NEAREST, 0.5), (FLOOR, 1.0), (CEILING, 1.0)])
def test_sqrt_cast_error_bound_in_lsb(mode, bound):
    """Radicand with 20 fractional bits, result at 12: within 0.5 LSB (Nearest) or 1 LSB
    (Floor/Ceiling, one-sided) of the exact root."""
    a = RNG.integers(0, 2**40, 5000)
    out = NUMPY_INTOPS.sqrt_cast(a, 2 * 12 - 20, 0, 31, mode, 32, 1, SATURATE, _cnt(5000), 0)
    exact = np.sqrt(a / 2.0**20) * 2**12
    err = out - exact
    assert np.max(np.abs(err)) <= bound + 1e-6
    if mode == FLOOR:
        assert np.all(err <= 1e-9)
    if mode == CEILING:
        assert np.all(err >= -1e-9)


@pytest.mark.parametrize("mode", [NEAREST, FLOOR, CEILING])
def test_division_error_bound_in_lsb(mode):
    """a (frac 10) / b (frac 6) to frac 8: within 0.5 LSB (Nearest) or 1 LSB."""
    a = RNG.integers(-(2**30), 2**30, 5000)
    b = RNG.integers(-(2**20), 2**20, 5000)
    b[b == 0] = 1
    s = 8 - 10 + 6
    out = NUMPY_INTOPS.div_cast(a, b, s, 0, mode, 40, 1, SATURATE, _cnt(5000), 0)
    exact = (a / 2.0**10) / (b / 2.0**6) * 2**8
    bound = 0.5 if mode == NEAREST else 1.0
    assert np.max(np.abs(out - exact)) <= bound + 1e-6


def test_division_by_zero_saturates_and_counts():
    cnt = _cnt(3)
    out = NUMPY_INTOPS.div_cast(np.array([5, -5, 0]), np.array([0, 0, 0]), 0, 0, NEAREST, 16, 1,
                                SATURATE, cnt, 2)
    np.testing.assert_array_equal(out, [32767, -32768, 32767])
    np.testing.assert_array_equal(cnt[2], [1, 1, 1])


def test_wrap_angle_raw():
    f = 12
    pi_raw, two_pi = round(math.pi * 2**f), round(2 * math.pi * 2**f)
    a = RNG.integers(-(200 << f), 200 << f, 3000)
    w = NUMPY_INTOPS.wrap_angle_raw(a, pi_raw, two_pi)
    assert np.all((w > -pi_raw) & (w <= pi_raw))
    assert np.all((a - w) % two_pi == 0)
