"""Integer primitives of the bit-true fixed-point backend.

Written once, as plain functions over int64 numpy arrays (the batch as one array); their C
twins are the runtime of :mod:`sdtrack.ir.emit_c`, tied bit for bit by the tests and
both checked against apytypes. Every type-dependent number (shift amounts, word lengths,
modes, counter slots) is an argument, so one law serves every type table. Nothing here goes
through floating point except :func:`adc`, the analog-to-digital converter at the input
boundary.

Internal precisions: CORDIC angles carry :data:`ANGLE_FRAC` = 29 fractional bits
(pi < 4 fits 32 bits), CORDIC sine/cosine :data:`TRIG_FRAC` = 30.
"""

from __future__ import annotations

import math
import types

import numpy as np

from sdtrack.fixed.fixedtypes import CEILING, FLOOR, NEAREST, ROUND, SATURATE, ZERO

ANGLE_FRAC = 29
TRIG_FRAC = 30
MAX_CORDIC_ITERATIONS = 40
ATAN_TABLE = np.array(
    [round(math.atan(2.0**-i) * 2**ANGLE_FRAC) for i in range(MAX_CORDIC_ITERATIONS)],
    dtype=np.int64,
)
CORDIC_GAIN_INV = np.array(
    [
        round(math.prod(math.cos(math.atan(2.0**-i)) for i in range(n)) * 2**TRIG_FRAC)
        for n in range(MAX_CORDIC_ITERATIONS + 1)
    ],
    dtype=np.int64,
)
PI_A = round(math.pi * 2**ANGLE_FRAC)
HALF_PI_A = round(math.pi / 2 * 2**ANGLE_FRAC)
TWO_PI_A = round(2 * math.pi * 2**ANGLE_FRAC)



def _numpy_to_int(r):
    return np.asarray(r).astype(np.int64)


# ---- the primitives, over numpy arrays.
_sel = np.where
_floor = np.floor
_rint = np.rint
_to_int = _numpy_to_int


def shl(v, s):
    """``v * 2**s``: left shift for ``s >= 0``, arithmetic (floor) right shift otherwise.

    Shifts of 64 bits or more give what a wider register would (0, or the sign for a right
    shift), the same in every flavour and in the generated C."""
    if s >= 0:
        if s > 63:
            return v * 0
        return v << s
    if s < -63:
        s = -63
    return v >> (-s)


def round_shift(v, s, mode):
    """``v * 2**-s`` rounded by ``mode`` (``s <= 0``: exact left shift)."""
    if s <= 0:
        return shl(v, -s)
    if s > 62:
        s = 62
    q = v >> s
    r = v - (q << s)
    half = 1 << (s - 1)
    if mode == FLOOR:
        return q
    if mode == CEILING:
        return q + (r > 0)
    if mode == ZERO:
        return q + ((r > 0) & (v < 0))
    if mode == NEAREST:
        return q + (r >= half)
    if mode == ROUND:
        return q + ((r > half) | ((r == half) & (v >= 0)))
    return q + ((r > half) | ((r == half) & ((q & 1) == 1)))


def overflow(v, word, signed, omode):
    """Saturate or wrap into a ``word``-bit type; returns ``(value, out_of_range)``."""
    if signed:
        lo = -(1 << (word - 1))
        hi = (1 << (word - 1)) - 1
    else:
        lo = 0
        hi = (1 << word) - 1
    flag = (v < lo) | (v > hi)
    if omode == SATURATE:
        return _sel(v < lo, lo, _sel(v > hi, hi, v)), flag
    mask = (1 << word) - 1
    if signed:
        return ((v - lo) & mask) + lo, flag
    return v & mask, flag


def cast(v, s, mode, word, signed, omode, cnt, slot):
    """Quantize ``v`` (shift ``s``, rounding ``mode``), handle overflow, count it."""
    out, flag = overflow(round_shift(v, s, mode), word, signed, omode)
    cnt[slot] = cnt[slot] + flag
    return out


def round_division(num, den, mode):
    """``num / den`` rounded by ``mode`` for ``den > 0``."""
    q = num // den
    r = num - q * den
    r2 = 2 * r
    if mode == FLOOR:
        return q
    if mode == CEILING:
        return q + (r > 0)
    if mode == ZERO:
        return q + ((r > 0) & (q < 0))
    if mode == NEAREST:
        return q + (r2 >= den)
    if mode == ROUND:
        return q + ((r2 > den) | ((r2 == den) & (q >= 0)))
    return q + ((r2 > den) | ((r2 == den) & ((q & 1) == 1)))


def div_cast(a, b, s_num, s_den, mode, word, signed, omode, cnt, slot):
    """``cast(a / b)`` with one rounding: ``round((a 2**s_num) / (b 2**s_den))``.

    A zero denominator gives the type's extreme of the numerator's sign (counted as an
    overflow).
    """
    num = shl(a, s_num)
    den = shl(b, s_den)
    neg = den < 0
    num = _sel(neg, -num, num)
    den = _sel(neg, -den, den)
    zero = den == 0
    q = round_division(num, _sel(zero, 1, den), mode)
    big = 1 << 62
    q = _sel(zero, _sel(num >= 0, big, -big), q)
    out, flag = overflow(q, word, signed, omode)
    cnt[slot] = cnt[slot] + flag
    return out


def isqrt(n, nbits):
    """``(floor(sqrt(n)), n - floor(sqrt(n))**2)`` for ``0 <= n < 4**nbits``, digit by digit."""
    res = n * 0
    for i in range(nbits):
        bit = 1 << (2 * (nbits - 1 - i))
        t = res + bit
        ge = n >= t
        n = _sel(ge, n - t, n)
        res = _sel(ge, (res >> 1) + bit, res >> 1)
    return res, n


def sqrt_cast(a, s, up, nbits, mode, word, signed, omode, cnt, slot):
    """``cast(sqrt(a))``: ``isqrt(a 2**s) 2**up``, rounded by ``mode`` when ``up == 0``.

    A negative radicand gives 0 and counts as an overflow.
    """
    negative = a < 0
    n = shl(_sel(negative, 0, a), s)
    root, rem = isqrt(n, nbits)
    if mode == CEILING:
        root = root + (rem > 0)
    elif mode != FLOOR and mode != ZERO:
        root = root + (rem > root)
    root = shl(root, up)
    out, flag = overflow(root, word, signed, omode)
    cnt[slot] = cnt[slot] + (flag | negative)
    return out


def wrap_angle_raw(a, pi_raw, two_pi_raw):
    """Wrap into ``(-pi_q, pi_q]`` with the quantized ``pi`` of the angle's own type."""
    k = -((pi_raw - a) // two_pi_raw)
    return a - k * two_pi_raw


def sincos(a, s, n):
    """``(cos a, sin a)`` at :data:`TRIG_FRAC` by ``n`` CORDIC rotations.

    ``a * 2**s`` brings the angle to :data:`ANGLE_FRAC`; it is wrapped into (-pi, pi] and
    reflected into [-pi/2, pi/2] first, so any heading works.
    """
    z = wrap_angle_raw(shl(a, s), PI_A, TWO_PI_A)
    high = z > HALF_PI_A
    low = z < -HALF_PI_A
    z = _sel(high, z - PI_A, _sel(low, z + PI_A, z))
    flip = high | low
    x = z * 0 + CORDIC_GAIN_INV[n]
    y = z * 0
    for i in range(n):
        d = z >= 0
        xs = x >> i
        ys = y >> i
        x, y = _sel(d, x - ys, x + ys), _sel(d, y + xs, y - xs)
        z = _sel(d, z - ATAN_TABLE[i], z + ATAN_TABLE[i])
    return _sel(flip, -x, x), _sel(flip, -y, y)


def atan2(y, x, sy, sx, n):
    """``atan2(y, x)`` in (-pi, pi] at :data:`ANGLE_FRAC` by ``n`` CORDIC vectoring steps.

    ``y 2**sy`` and ``x 2**sx`` bring both to a common scale of ~30 bits. ``atan2(0, 0) = 0``.
    """
    y = shl(y, sy)
    x = shl(x, sx)
    origin = (x == 0) & (y == 0)
    left = x < 0
    z = _sel(left, _sel(y >= 0, PI_A, -PI_A), x * 0)
    x = _sel(left, -x, x)
    y = _sel(left, -y, y)
    for i in range(n):
        d = y < 0
        xs = x >> i
        ys = y >> i
        x, y = _sel(d, x - ys, x + ys), _sel(d, y + xs, y - xs)
        z = _sel(d, z - ATAN_TABLE[i], z + ATAN_TABLE[i])
    return _sel(origin, 0, z)


def adc(value, frac, mode, word, signed, omode, cnt, slot):
    """The analog-to-digital converter: quantize a float (the plant's sample) to raw.

    ``value * 2**frac`` is exact; NaN reads as 0 and counts as an overflow.
    """
    x = value * (2.0**frac)
    nan = x != x
    x = _sel(nan, 0.0, x)
    if mode == FLOOR:
        r = _floor(x)
    elif mode == CEILING:
        r = -_floor(-x)
    elif mode == ZERO:
        r = _sel(x < 0, -_floor(-x), _floor(x))
    elif mode == NEAREST:
        r = _floor(x + 0.5)
    elif mode == ROUND:
        r = _sel(x < 0, -_floor(-x + 0.5), _floor(x + 0.5))
    else:
        r = _rint(x)
    lim = 4.0e18
    r = _sel(r > lim, lim, _sel(r < -lim, -lim, r))
    out, flag = overflow(_to_int(r), word, signed, omode)
    cnt[slot] = cnt[slot] + (flag | nan)
    return out


PRIMITIVES = (shl, round_shift, overflow, cast, round_division, div_cast, isqrt, sqrt_cast,
              wrap_angle_raw, sincos, atan2, adc)

# ---- the primitives as one namespace -----------------------------------------------------

NUMPY_INTOPS = types.SimpleNamespace(**{f.__name__: f for f in PRIMITIVES})
"""The primitives on numpy arrays (or numbers): what the reference loop calls as ``I``."""
