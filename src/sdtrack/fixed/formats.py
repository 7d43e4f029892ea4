"""Type tables (signal name -> numeric type) as TOML files, and automatic scaling.

File format::

    [defaults]              # optional: rounding and overflow of every signal
    rounding = "Nearest"
    overflow = "Saturate"

    [signals]
    "measurement.x1" = { signed = true, word = 16, frac = 9 }
    "u2"             = { signed = true, word = 16, frac = 10, rounding = "Floor" }

:func:`autoscale` chooses, for a word length, the best-precision fraction length of every
signal from the range a float simulation recorded, with a safety margin.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sdtrack.errors import ConfigError, ParameterError
from sdtrack.fixed.fixedtypes import MAX_WORD, MIN_WORD, NumericType
from sdtrack.ir.trace import ACCUMULATOR_BITS
from sdtrack.run.results import atomic_write_text

DEFAULT_MARGIN = 2.0


MAX_FRACTION_LENGTH = 60
"""The largest ``|frac|`` the fixed-point arithmetic represents: the accumulator holds
:data:`~sdtrack.ir.trace.ACCUMULATOR_BITS` bits, and from ``2**61`` on the scalings and
quantized constants :func:`~sdtrack.ir.trace.propagate` derives overflow int64."""


def max_fraction_length(word: int) -> int:
    """The largest ``|frac|`` a ``word``-bit type may have (:data:`MAX_FRACTION_LENGTH`)."""
    return MAX_FRACTION_LENGTH


@dataclass(frozen=True)
class TypeTable(Mapping):
    """An immutable mapping signal name -> :class:`NumericType`."""

    types: dict[str, NumericType] = field(default_factory=dict)
    source: str = "type table"

    def __getitem__(self, name: str) -> NumericType:
        try:
            return self.types[name]
        except KeyError:
            raise ConfigError(f"{self.source}: no type for signal {name!r}") from None

    def __iter__(self):
        return iter(self.types)

    def __len__(self) -> int:
        return len(self.types)

    def check_signals(self, needed: Iterable[str]) -> None:
        """Raise :class:`ConfigError` naming missing and unknown signals."""
        needed = set(needed)
        missing = sorted(needed - set(self.types))
        unknown = sorted(set(self.types) - needed)
        msgs = []
        if missing:
            msgs.append(f"missing types for signals {missing}")
        if unknown:
            msgs.append(f"unknown signals {unknown} (the law has no such signal)")
        if msgs:
            raise ConfigError(f"{self.source}: " + "; ".join(msgs))

    def restricted(self, names: Iterable[str]) -> TypeTable:
        """The sub-table of ``names``."""
        return TypeTable({n: self[n] for n in names}, self.source)

    def to_toml(self) -> str:
        lines = ["# sdtrack fixed-point type table: signal = { signed, word, frac, rounding, "
                 "overflow }", "", "[signals]"]
        for name in sorted(self.types):
            t = self.types[name]
            lines.append(
                f'"{name}" = {{ signed = {str(t.signed).lower()}, word = {t.word_length}, '
                f'frac = {t.fraction_length}, rounding = "{t.rounding}", '
                f'overflow = "{t.overflow}" }}'
            )
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> Path:
        """Write the table as TOML (atomically)."""
        return atomic_write_text(path, self.to_toml())

    @property
    def word_lengths(self) -> set[int]:
        return {t.word_length for t in self.types.values()}


def parse_type_table(data: Mapping[str, Any], source: str = "type table") -> TypeTable:
    """Validate a type table dictionary (as read from TOML)."""
    unknown = set(data) - {"defaults", "signals"}
    if unknown:
        raise ConfigError(f"{source}: unknown sections {sorted(unknown)}; allowed: "
                          "[defaults], [signals]")
    defaults = data.get("defaults", {})
    if not isinstance(defaults, Mapping):
        raise ConfigError(f"{source}: [defaults] must be a table (rounding, overflow)")
    bad = set(defaults) - {"rounding", "overflow"}
    if bad:
        raise ConfigError(f"{source}: [defaults] allows rounding and overflow, got {sorted(bad)}")
    signals = data.get("signals")
    if not isinstance(signals, Mapping) or not signals:
        raise ConfigError(f"{source}: a non-empty [signals] table is required")
    types = {}
    for name, spec in signals.items():
        if not isinstance(spec, Mapping):
            raise ConfigError(f"{source}: signal {name!r} must be an inline table "
                              "{ signed, word, frac }")
        extra = set(spec) - {"signed", "word", "frac", "rounding", "overflow"}
        if extra or not {"word", "frac"} <= set(spec):
            raise ConfigError(
                f"{source}: signal {name!r} needs word and frac (optional signed, rounding, "
                f"overflow); got keys {sorted(spec)}"
            )
        signed = spec.get("signed", True)
        if not isinstance(signed, bool):
            raise ConfigError(f"{source}: signal {name!r}: signed must be true or false, got "
                              f"{signed!r}")
        try:
            t = NumericType(
                signed,
                spec["word"],
                spec["frac"],
                spec.get("rounding", defaults.get("rounding", "Nearest")),
                spec.get("overflow", defaults.get("overflow", "Saturate")),
            )
        except ParameterError as err:
            raise ConfigError(f"{source}: signal {name!r}: {err}") from None
        try:
            check_representable({name: t}, source)
        except ParameterError as err:
            raise ConfigError(str(err)) from None
        types[name] = t
    return TypeTable(types, source)


def check_representable(table: Mapping[str, NumericType], source: str = "type table") -> None:
    """Raise :class:`ParameterError` naming the first type whose fraction length the
    fixed-point arithmetic cannot represent (``|frac| > MAX_FRACTION_LENGTH``)."""
    for name, t in table.items():
        lim = max_fraction_length(t.word_length)
        if abs(t.fraction_length) > lim:
            raise ParameterError(
                f"{source}: signal {name!r}: frac = {t.fraction_length} cannot be represented "
                f"with word = {t.word_length}: the {ACCUMULATOR_BITS}-bit fixed-point "
                f"arithmetic allows frac in [{-lim}, {lim}]"
            )


def range_warnings(table: Mapping[str, NumericType],
                   ranges: Mapping[str, tuple[float, float]]) -> list[str]:
    """Warnings for signals whose type cannot hold the range a float run recorded.

    A type is flagged when the recorded magnitude exceeds its range (it saturates or wraps),
    or when the whole recorded range is below half its least significant bit (the signal
    quantizes to zero).
    """
    out = []
    for name in sorted(set(table) & set(ranges)):
        t = table[name]
        lo, hi = ranges[name]
        big = max(abs(lo), abs(hi))
        tmin, tmax = t.range
        if hi > tmax or lo < tmin:
            out.append(f"type {t.describe()} of signal {name!r} holds [{tmin:.6g}, {tmax:.6g}] "
                       f"but a float64 run reaches [{lo:.6g}, {hi:.6g}]: it will overflow")
        elif 0.0 < big < 0.5 * t.lsb:
            out.append(f"type {t.describe()} of signal {name!r} has a resolution of "
                       f"{t.lsb:.6g} but the signal stays within +-{big:.6g}: it quantizes "
                       "to 0")
    return out


def load_type_table(path: str | Path) -> TypeTable:
    """Read and validate a type table TOML file."""
    from sdtrack.validation import read_toml

    return parse_type_table(read_toml(path, "type table"), str(path))


def fraction_length_for(max_abs: float, word: int, margin: float = DEFAULT_MARGIN) -> int:
    """Best-precision fraction length of a signed ``word``-bit type holding ``±max_abs·margin``.

    The type's range ``[-2**(w-1-f), 2**(w-1-f))`` must contain ``max_abs * margin``.
    """
    if not MIN_WORD <= word <= MAX_WORD:
        raise ParameterError(f"word_length must be in [{MIN_WORD}, {MAX_WORD}], got {word!r}")
    need = float(max_abs) * float(margin)
    if not math.isfinite(need):
        raise ParameterError(f"cannot scale a signal whose range is not finite ({max_abs!r})")
    if need == 0.0:
        return word - 2
    int_bits = math.floor(math.log2(need)) + 1  # 2**int_bits > need
    lim = max_fraction_length(word)
    return min(max(word - 1 - int_bits, -lim), lim)


def check_margin(margin: Any, word: int) -> float:
    """``margin`` if it is a number in ``[1, max(2^(word - 2), 2)]`` (:func:`autoscale`),
    else a :class:`ParameterError` naming the range."""
    top = max(2.0 ** (int(word) - 2), 2.0)
    if isinstance(margin, bool) or not isinstance(margin, numbers.Real) or not (
            math.isfinite(margin) and 1.0 <= margin <= top):
        raise ParameterError(f"margin must be a number in [1, {top:g}] for {int(word)}-bit "
                             f"types (beyond, a signal's largest recorded value is under two "
                             f"LSBs, and its values quantize to a level or two, or to zero), "
                             f"got {margin!r}")
    return float(margin)


def autoscale(
    ranges: Mapping[str, tuple[float, float]],
    word: int,
    margin: float = DEFAULT_MARGIN,
    rounding: str = "Nearest",
    overflow: str = "Saturate",
) -> TypeTable:
    """A signed ``word``-bit type table from recorded signal ranges.

    Parameters
    ----------
    ranges : mapping signal -> (min, max)
    word : int, 2 ... 32
    margin : float, in [1, max(2^(word - 2), 2)]
        Head-room factor on the largest magnitude (2: one spare integer bit). Beyond
        ``2^(word - 2)`` a signal's largest recorded value is under two LSBs: every value
        would be quantized to a level or two, or to zero.
    """
    check_margin(margin, word)
    types = {
        name: NumericType(True, word, fraction_length_for(max(abs(lo), abs(hi)), word, margin),
                          rounding, overflow)
        for name, (lo, hi) in ranges.items()
    }
    return TypeTable(types, f"autoscaled {word}-bit table")
