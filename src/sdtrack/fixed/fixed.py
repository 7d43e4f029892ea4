"""The bit-true fixed-point arithmetic: its configuration and what a run feeds the kernel.

``FixedPoint(table)`` is passed to :func:`sdtrack.run.simulate.simulate` as ``arithmetic``. The
law is traced once (:mod:`sdtrack.ir.program`) and compiled once; every type table only
changes the parameter vector. The measurement enters through the ADC (the
``measurement.*`` types), references and parameters are quantized once to their types
(:func:`quantize_inputs`), ``U_k`` leaves in the ``u1``, ``u2`` types and the ZOH applies its
real value (:func:`output_scale`) to the exact float64 plant.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError, SdtrackError
from sdtrack.fixed.fixedtypes import float_to_raw
from sdtrack.fixed.formats import TypeTable, check_representable
from sdtrack.fixed.intops import NUMPY_INTOPS
from sdtrack.ir.program import REFERENCE_DERIVATIVES

ON_OVERFLOW = ("count", "error")


class FixedPointOverflowError(SdtrackError, ArithmeticError):
    """A value left the range of its signal's type while ``on_overflow = "error"``."""


@dataclass(frozen=True)
class FixedPoint:
    """Fixed-point arithmetic for the digital law.

    Parameters
    ----------
    table : TypeTable
        A numeric type for every signal of the law (see :mod:`sdtrack.fixed.formats`).
    cordic_iterations : int, 1 ... 40, optional
        Iterations of the CORDIC sin/cos and atan2; default ``min(w + 4, 40)`` for the
        table's largest word length ``w`` (the angle error then stays below ~2^-(w+3)).
    on_overflow : {"count", "error"}
        Count saturations/wraps per signal (default), or stop at the first one with an
        error naming the signal, step and value.
    """

    table: TypeTable
    cordic_iterations: int | None = None
    on_overflow: str = "count"

    def __post_init__(self) -> None:
        if not isinstance(self.table, TypeTable):
            raise ParameterError(f"table must be a TypeTable, got {type(self.table).__name__}")
        check_representable(self.table, self.table.source)
        it = self.cordic_iterations
        if it is None:
            object.__setattr__(self, "cordic_iterations",
                               min(max(self.table.word_lengths, default=16) + 4, 40))
        elif isinstance(it, bool) or not isinstance(it, int) or not 1 <= it <= 40:
            raise ParameterError(f"cordic_iterations must be an integer in [1, 40], got {it!r}")
        if self.on_overflow not in ON_OVERFLOW:
            raise ParameterError(f"on_overflow must be one of {ON_OVERFLOW}, "
                                 f"got {self.on_overflow!r}")

    @property
    def name(self) -> str:
        """``fixed16`` for a table of 16-bit types, ``fixed`` for mixed word lengths."""
        words = self.table.word_lengths
        return f"fixed{words.pop()}" if len(words) == 1 else "fixed"


def quantize_inputs(fx: FixedPoint, index: dict[str, int], ref: np.ndarray,
                    params: np.ndarray, names: tuple[str, ...],
                    counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """References ``(R, N+1, 4, 2)`` and per-loop parameters ``(B, n_p)`` to raw integers in
    their signals' types, counting their overflows in ``counts (B, n_signals)``."""
    ref_raw = np.zeros(ref.shape, dtype=np.int64)
    for j, d in enumerate(REFERENCE_DERIVATIVES):
        for c in range(2):
            name = f"reference.{d}.{c + 1}"
            if name in index:
                raw, flag = float_to_raw(ref[:, :, j, c], fx.table[name])
                ref_raw[:, :, j, c] = raw
                counts[:, index[name]] += int(flag.sum()) if ref.shape[0] == 1 else flag.sum(1)
    raw_params = np.zeros(params.shape, dtype=np.int64)
    for j, name in enumerate(names):
        if name in index:
            raw, flag = float_to_raw(params[:, j], fx.table[name])
            raw_params[:, j] = raw
            counts[:, index[name]] += flag
    return ref_raw, raw_params


def output_scale(fx: FixedPoint, input_names: tuple[str, ...]) -> np.ndarray:
    """The real value of one LSB of each output ``u_j``."""
    return np.ldexp(1.0, -np.array([fx.table[u].fraction_length for u in input_names]))


def overflow_error(fx: FixedPoint, signal: str, step: int, time: float, loop: int,
                   target_units: float) -> FixedPointOverflowError:
    """The error of ``on_overflow = "error"``: names the signal, step, time, loop, value."""
    t = fx.table[signal]
    value = math.ldexp(target_units, -t.fraction_length)
    return FixedPointOverflowError(
        f"fixed-point overflow in signal {signal!r} at step k = {step} (t = {time:.6g} s), "
        f"loop {loop}: value {value:.6g} outside the range [{t.range[0]:.6g}, "
        f"{t.range[1]:.6g}] of {t.describe()}"
    )


class Overflow(Exception):
    """Raised by :data:`STRICT_INTOPS` at the first out-of-range value."""

    def __init__(self, slot: int, loop: int, target_units: float) -> None:
        self.slot, self.loop, self.target_units = slot, loop, target_units


def _strict_intops() -> Any:
    """The numpy primitives, raising :class:`Overflow` at the first out-of-range value (the
    reference engine of ``on_overflow = "error"``)."""
    ns = types.ModuleType("sdtrack_intops_strict")
    for name in dir(NUMPY_INTOPS):
        if not name.startswith("_"):
            setattr(ns, name, getattr(NUMPY_INTOPS, name))

    def guard(fn, estimate):
        def wrapped(*args):
            cnt, slot = args[-2], args[-1]
            before = np.array(cnt[slot], copy=True)
            out = fn(*args)
            hit = np.atleast_1d(cnt[slot] != before)
            if hit.any():
                i = int(np.argmax(hit))
                raise Overflow(int(slot), i, float(np.atleast_1d(estimate(*args))[i]))
            return out

        return wrapped

    def cast_est(v, s, *rest):
        return np.ldexp(np.asarray(v, dtype=float), -int(s))

    def div_est(a, b, s_num, s_den, *rest):
        with np.errstate(divide="ignore", invalid="ignore"):
            return (np.ldexp(np.asarray(a, float), int(s_num))
                    / np.ldexp(np.asarray(b, float), int(s_den)))

    def sqrt_est(a, s, up, *rest):
        a = np.asarray(a, float)
        return np.where(a < 0, -np.inf, np.sqrt(np.abs(np.ldexp(a, int(s)))) * 2.0 ** int(up))

    def adc_est(value, frac, *rest):
        return np.ldexp(np.asarray(value, float), int(frac))

    ns.cast = guard(NUMPY_INTOPS.cast, cast_est)
    ns.div_cast = guard(NUMPY_INTOPS.div_cast, div_est)
    ns.sqrt_cast = guard(NUMPY_INTOPS.sqrt_cast, sqrt_est)
    ns.adc = guard(NUMPY_INTOPS.adc, adc_est)
    return ns


STRICT_INTOPS = _strict_intops()
