"""The fixed-point quantizer against apytypes, bit for bit, and the integer primitives."""

from fractions import Fraction
from math import floor

import apytypes as apy
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sdtrack.errors import ParameterError
from sdtrack.fixed.fixedtypes import (
    OVERFLOW_MODES,
    ROUNDING_MODES,
    NumericType,
    float_to_raw,
    overflow_code,
    quantize_raw,
    rounding_code,
)
from sdtrack.fixed.intops import NUMPY_INTOPS

APY_Q = {
    "Floor": apy.QuantizationMode.TO_NEG,
    "Ceiling": apy.QuantizationMode.TO_POS,
    "Zero": apy.QuantizationMode.TO_ZERO,
    "Nearest": apy.QuantizationMode.TIES_POS,
    "Round": apy.QuantizationMode.TIES_AWAY,
    "Convergent": apy.QuantizationMode.TIES_EVEN,
}
APY_O = {"Saturate": apy.OverflowMode.SAT, "Wrap": apy.OverflowMode.WRAP}


@pytest.mark.parametrize("rounding", ROUNDING_MODES)
@pytest.mark.parametrize("overflow", OVERFLOW_MODES)
def test_quantizer_matches_apytypes(rounding, overflow):
    """Random sources (2..40 bits) cast to random signed targets (2..32 bits)."""
    rng = np.random.default_rng(hash((rounding, overflow)) % 2**32)
    for _ in range(60):
        w_in, f_in = int(rng.integers(2, 41)), int(rng.integers(-6, 40))
        raw = rng.integers(-(1 << (w_in - 1)), 1 << (w_in - 1), 64)
        raw[:4] = [0, -1, -(1 << (w_in - 1)), (1 << (w_in - 1)) - 1]
        w, f = int(rng.integers(2, 33)), int(rng.integers(-6, 38))
        t = NumericType(True, w, f, rounding, overflow)
        ours, _ = quantize_raw(raw, f_in, t)
        src = apy.APyFixedArray([int(r) & ((1 << w_in) - 1) for r in raw],
                                int_bits=w_in - f_in, frac_bits=f_in)
        ref = src.cast(int_bits=w - f, frac_bits=f, quantization=APY_Q[rounding],
                       overflow=APY_O[overflow])
        np.testing.assert_array_equal(ours & ((1 << w) - 1),
                                      np.array(ref.to_bits(), dtype=np.int64))


def _exact_round(x: Fraction, mode: str) -> int:
    fl = floor(x)
    r = x - fl
    if mode == "Floor":
        return fl
    if mode == "Ceiling":
        return fl + (r > 0)
    if mode == "Zero":
        return fl + (r > 0 and x < 0)
    if r != Fraction(1, 2):
        return fl + (r > Fraction(1, 2))
    return {"Nearest": fl + 1, "Round": fl + (x > 0), "Convergent": fl + (fl % 2)}[mode]


@given(
    raw=st.integers(-(2**40), 2**40),
    f_in=st.integers(-4, 40),
    word=st.integers(2, 32),
    frac=st.integers(-4, 36),
    rounding=st.sampled_from(ROUNDING_MODES),
    overflow=st.sampled_from(OVERFLOW_MODES),
)
def test_unsigned_and_signed_against_exact_rationals(raw, f_in, word, frac, rounding, overflow):
    for signed in (True, False):
        t = NumericType(signed, word, frac, rounding, overflow)
        q = _exact_round(Fraction(raw) * Fraction(2) ** (frac - f_in), rounding)
        if overflow == "Saturate":
            q = min(max(q, t.raw_min), t.raw_max)
        else:
            q = (q - t.raw_min) % (1 << word) + t.raw_min
        ours, _ = quantize_raw(np.array([raw]), f_in, t)
        assert int(ours[0]) == q


@given(
    x=st.floats(-1e6, 1e6, allow_nan=False),
    frac=st.integers(-4, 30),
    rounding=st.sampled_from(ROUNDING_MODES),
)
def test_float_to_raw_rounds_the_exact_value(x, frac, rounding):
    t = NumericType(True, 32, frac, rounding, "Saturate")
    q = _exact_round(Fraction(x) * Fraction(2) ** frac, rounding)
    q = min(max(q, t.raw_min), t.raw_max)
    assert int(float_to_raw(x, t)[0]) == q


def test_numpy_primitives_agree_with_the_quantizer():
    rng = np.random.default_rng(5)
    raw = rng.integers(-(2**45), 2**45, 300)
    for mode in ROUNDING_MODES:
        for om in OVERFLOW_MODES:
            t = NumericType(True, 16, 3, mode, om)
            ref, flags = quantize_raw(raw, 20, t)
            cnt = np.zeros((1, raw.size), dtype=np.int64)
            vec = NUMPY_INTOPS.cast(raw, 17, rounding_code(mode), 16, 1, overflow_code(om), cnt,
                                    0)
            np.testing.assert_array_equal(vec, ref)
            np.testing.assert_array_equal(cnt[0], flags)


def test_nan_reaches_the_adc_as_an_overflow():
    t = NumericType(True, 16, 8)
    raw, flag = float_to_raw(np.array([np.nan, 1.0]), t)
    assert list(raw) == [0, 256] and list(flag) == [True, False]


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"word_length": 1}, r"word_length must be an integer in \[2, 32\]"),
        ({"word_length": 33}, r"word_length must be an integer in \[2, 32\]"),
        ({"fraction_length": 1.5}, "fraction_length"),
        ({"rounding": "Stochastic"}, "rounding must be one of"),
        ({"overflow": "Clamp"}, "overflow must be one of"),
    ],
)
def test_bad_numeric_types(kw, match):
    args = {"signed": True, "word_length": 16, "fraction_length": 8, **kw}
    with pytest.raises(ParameterError, match=match):
        NumericType(**args)


def test_type_properties():
    t = NumericType(False, 8, 4)
    assert (t.raw_min, t.raw_max, t.lsb) == (0, 255, 1 / 16)
    assert t.range == (0.0, 255 / 16)
    assert t.describe() == "ufix8_4"
