"""Fixed-point numeric types and MATLAB's rounding and overflow modes.

A :class:`NumericType` is ``(signed, word_length, fraction_length)``: a raw integer ``r``
stands for ``r * 2**-fraction_length``; a signed type holds ``-2**(w-1) ... 2**(w-1) - 1``,
an unsigned one ``0 ... 2**w - 1``. Raw values are numpy int64.

Rounding (MATLAB ``fimath`` names): ``Floor`` (toward -inf), ``Ceiling`` (toward +inf),
``Zero`` (toward 0), ``Nearest`` (ties toward +inf), ``Round`` (ties away from 0),
``Convergent`` (ties to even). Overflow: ``Saturate`` (clip to the range) or ``Wrap``
(two's-complement modulo ``2**w``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError

ROUNDING_MODES = ("Floor", "Ceiling", "Zero", "Nearest", "Round", "Convergent")
OVERFLOW_MODES = ("Saturate", "Wrap")
FLOOR, CEILING, ZERO, NEAREST, ROUND, CONVERGENT = range(6)
SATURATE, WRAP = range(2)
MIN_WORD, MAX_WORD = 2, 32


def rounding_code(name: str) -> int:
    """The integer code of a rounding mode name (case-insensitive)."""
    for i, m in enumerate(ROUNDING_MODES):
        if str(name).lower() == m.lower():
            return i
    raise ParameterError(f"rounding must be one of {list(ROUNDING_MODES)}, got {name!r}")


def overflow_code(name: str) -> int:
    """The integer code of an overflow mode name (case-insensitive)."""
    for i, m in enumerate(OVERFLOW_MODES):
        if str(name).lower() == m.lower():
            return i
    raise ParameterError(f"overflow must be one of {list(OVERFLOW_MODES)}, got {name!r}")


@dataclass(frozen=True)
class NumericType:
    """A fixed-point type.

    Parameters
    ----------
    signed : bool
    word_length : int, 2 ... 32
    fraction_length : int
        May be negative or exceed the word length (MATLAB allows both).
    rounding : str
        One of :data:`ROUNDING_MODES` (used when a value is cast to this type).
    overflow : str
        ``"Saturate"`` or ``"Wrap"``.
    """

    signed: bool
    word_length: int
    fraction_length: int
    rounding: str = "Nearest"
    overflow: str = "Saturate"

    def __post_init__(self) -> None:
        w = self.word_length
        if isinstance(w, bool) or not isinstance(w, int | np.integer) or not (
            MIN_WORD <= w <= MAX_WORD
        ):
            raise ParameterError(
                f"word_length must be an integer in [{MIN_WORD}, {MAX_WORD}], got {w!r}"
            )
        f = self.fraction_length
        if isinstance(f, bool) or not isinstance(f, int | np.integer) or abs(f) > 64:
            raise ParameterError(f"fraction_length must be an integer in [-64, 64], got {f!r}")
        object.__setattr__(self, "rounding", ROUNDING_MODES[rounding_code(self.rounding)])
        object.__setattr__(self, "overflow", OVERFLOW_MODES[overflow_code(self.overflow)])
        object.__setattr__(self, "signed", bool(self.signed))
        object.__setattr__(self, "word_length", int(w))
        object.__setattr__(self, "fraction_length", int(f))

    @property
    def raw_min(self) -> int:
        return -(1 << (self.word_length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.word_length - 1)) - 1 if self.signed else (1 << self.word_length) - 1

    @property
    def lsb(self) -> float:
        """The value of one least-significant bit, ``2**-fraction_length``."""
        return math.ldexp(1.0, -self.fraction_length)

    @property
    def range(self) -> tuple[float, float]:
        return (self.raw_min * self.lsb, self.raw_max * self.lsb)

    @property
    def integer_bits(self) -> int:
        """Bits left of the binary point in a signed intermediate holding this type."""
        return self.word_length - self.fraction_length + (0 if self.signed else 1)

    def to_float(self, raw: Any) -> np.ndarray:
        """Real values of raw integers (exact in float64 for words <= 32)."""
        return np.ldexp(np.asarray(raw, dtype=np.float64), -self.fraction_length)

    def describe(self) -> str:
        s = "s" if self.signed else "u"
        return f"{s}fix{self.word_length}_{self.fraction_length}"


def round_shift(v: np.ndarray, s: int, mode: int) -> np.ndarray:
    """``v * 2**-s`` rounded to an integer by ``mode`` (exact left shift for ``s <= 0``).

    Pure integer arithmetic on int64 arrays: the numpy flavour of
    :func:`sdtrack.fixed.intops.round_shift`, the primitive the compiled laws use.
    """
    from sdtrack.fixed.intops import NUMPY_INTOPS

    return NUMPY_INTOPS.round_shift(np.asarray(v, dtype=np.int64), int(s), int(mode))


def handle_overflow(
    v: np.ndarray, word: int, signed: bool, mode: int
) -> tuple[np.ndarray, np.ndarray]:
    """Bring int64 values into the range of a ``word``-bit type; returns ``(values, flags)``
    with ``flags`` true where the value was out of range (:func:`sdtrack.fixed.intops.overflow`).
    """
    from sdtrack.fixed.intops import NUMPY_INTOPS

    out, flag = NUMPY_INTOPS.overflow(np.asarray(v, dtype=np.int64), int(word), bool(signed),
                                      int(mode))
    return np.asarray(out, dtype=np.int64), np.asarray(flag)


def quantize_raw(raw: Any, from_fraction: int, to: NumericType) -> tuple[np.ndarray, np.ndarray]:
    """Cast raw integers with ``from_fraction`` fractional bits to the type ``to``."""
    v = round_shift(np.asarray(raw, dtype=np.int64), from_fraction - to.fraction_length,
                    rounding_code(to.rounding))
    return handle_overflow(v, to.word_length, to.signed, overflow_code(to.overflow))


def float_to_raw(value: Any, to: NumericType) -> tuple[np.ndarray, np.ndarray]:
    """Quantize real values to ``to`` (the ADC, and constants, enter here).

    Scaling by ``2**frac`` is exact in float64; the rounding modes are applied to that exact
    product. NaN becomes 0 and counts as an overflow.
    """
    x = np.ldexp(np.asarray(value, dtype=np.float64), to.fraction_length)
    mode = rounding_code(to.rounding)
    nan = np.isnan(x)
    x = np.where(nan, 0.0, x)
    if mode == FLOOR:
        r = np.floor(x)
    elif mode == CEILING:
        r = np.ceil(x)
    elif mode == ZERO:
        r = np.trunc(x)
    elif mode == NEAREST:
        r = np.floor(x + 0.5)
    elif mode == ROUND:
        r = np.sign(x) * np.floor(np.abs(x) + 0.5)
    else:
        r = np.rint(x)
    r = np.clip(r, -(2.0**62), 2.0**62)
    v, flag = handle_overflow(r.astype(np.int64), to.word_length, to.signed,
                              overflow_code(to.overflow))
    return v, flag | nan
