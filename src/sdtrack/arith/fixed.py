"""The bit-true fixed-point arithmetic: configuration and the compiled closed-loop kernel.

``FixedPoint(table)`` is passed to :func:`sdtrack.simulate.simulate` as ``arithmetic``. The
law is traced once (:mod:`sdtrack.arith.trace`), its program compiled once per law and
engine, and every type table only changes the parameter vector. The measurement enters
through the ADC (the ``measurement.*`` types), references and constants are quantized once to
their types, ``U_k`` leaves in the ``u1``, ``u2`` types and the ZOH applies its real value to
the exact float64 plant.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba.np.unsafe.ndarray import to_fixed_tuple

from sdtrack.arith.fixedtypes import float_to_raw, overflow_code, rounding_code
from sdtrack.arith.formats import TypeTable
from sdtrack.arith.intops import NUMBA_INTOPS, NUMPY_INTOPS
from sdtrack.arith.trace import Program, generate_source, propagate, trace_law
from sdtrack.errors import ParameterError, SdtrackError
from sdtrack.kernel import closed_loop_kernel, jit, sample, saturate

ON_OVERFLOW = ("count", "error")


class FixedPointOverflowError(SdtrackError, ArithmeticError):
    """A value left the range of its signal's type while ``on_overflow = "error"``."""


@dataclass(frozen=True)
class FixedPoint:
    """Fixed-point arithmetic for the digital law.

    Parameters
    ----------
    table : TypeTable
        A numeric type for every signal of the law (see :mod:`sdtrack.arith.formats`).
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


@dataclass
class CompiledLaw:
    """A traced law (``first`` and later steps) and its signals."""

    programs: tuple[Program, Program]
    signals: tuple[str, ...]
    index: dict[str, int]  # signal -> overflow counter slot
    sources: tuple[str, str]
    numpy_laws: tuple[Callable, Callable]
    kernel: Callable | None = None


_LAWS: dict[tuple, CompiledLaw] = {}


def compile_law(plant: Any, controller: Any) -> CompiledLaw:
    """Trace ``controller``'s law for ``plant`` (cached per law structure)."""
    key = (type(plant).__name__, repr(plant), controller.key)
    if key in _LAWS:
        return _LAWS[key]
    progs = tuple(
        trace_law(controller.build, plant, controller.constant_names, plant.n_inputs, first)
        for first in (True, False)
    )
    signals = {f"measurement.{s}" for s in plant.state_names}
    for p in progs:
        signals |= p.signals()
    signals = tuple(sorted(signals))
    index = {s: i for i, s in enumerate(signals)}
    # The generated source depends on the program only: lay it out with any table whose
    # types are valid, here 32-bit placeholders.
    from sdtrack.arith.fixedtypes import NumericType

    placeholder = TypeTable({s: NumericType(True, 32, 16) for s in signals})
    sources = tuple(
        generate_source(p, propagate(p, placeholder, index, 1), name)
        for p, name in zip(progs, ("law_first", "law_next"), strict=True)
    )
    numpy_laws = tuple(_exec(src, NUMPY_INTOPS, name)
                       for src, name in zip(sources, ("law_first", "law_next"), strict=True))
    law = CompiledLaw(progs, signals, index, sources, numpy_laws)
    _LAWS[key] = law
    return law


def _exec(source: str, intops: Any, name: str) -> Callable:
    ns: dict[str, Any] = {"I": intops}
    exec(compile(source, f"<fixed-point {name}>", "exec"), ns)
    return ns[name]


@dataclass
class Setup:
    """Everything a run needs that depends on the type table."""

    p_first: np.ndarray
    p_next: np.ndarray
    adc: np.ndarray  # (n, 6): frac, mode, word, signed, omode, slot
    out_scale: np.ndarray  # (p,): the real value of one output LSB


def setup(law: CompiledLaw, plant: Any, fx: FixedPoint) -> Setup:
    table = fx.table
    table.check_signals(law.signals)
    index = law.index
    pf, pn = (propagate(p, table, index, fx.cordic_iterations).params for p in law.programs)
    adc = []
    for s in plant.state_names:
        t = table[f"measurement.{s}"]
        adc.append([t.fraction_length, rounding_code(t.rounding), t.word_length, int(t.signed),
                    overflow_code(t.overflow), index[f"measurement.{s}"]])
    out_frac = np.array([table[u].fraction_length for u in plant.input_names])
    return Setup(pf, pn, np.asarray(adc, dtype=np.int64), np.ldexp(1.0, -out_frac))


def quantize_inputs(law: CompiledLaw, fx: FixedPoint, ref: np.ndarray, consts: np.ndarray,
                    names: tuple[str, ...], counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """References ``(R, N+1, 4, 2)`` and per-loop constants ``(B, n_c)`` to raw integers,
    counting their overflows."""
    index = law.index
    ref_raw = np.zeros((*ref.shape[:2], 3, 2), dtype=np.int64)
    for j, d in enumerate(("z", "dz", "ddz")):
        for c in range(2):
            name = f"reference.{d}.{c + 1}"
            if name in index:
                raw, flag = float_to_raw(ref[:, :, j, c], fx.table[name])
                ref_raw[:, :, j, c] = raw
                counts[:, index[name]] += int(flag.sum()) if ref.shape[0] == 1 else flag.sum(1)
    const_raw = np.zeros(consts.shape, dtype=np.int64)
    for j, name in enumerate(names):
        if name in index:
            raw, flag = float_to_raw(consts[:, j], fx.table[name])
            const_raw[:, j] = raw
            counts[:, index[name]] += flag
    return ref_raw, const_raw


def numba_kernel(law: CompiledLaw, plant: Any, lag: int, n_const: int) -> Callable:
    """The closed-loop kernel: ADC -> traced law -> output type -> ZOH -> exact plant.

    Call as ``kernel(states, inputs, ref_raw, const_raw, p_first, p_next, adc, out_scale,
    counts, period, u0)`` (see :func:`sdtrack.kernel.closed_loop_kernel`)."""
    if law.kernel is not None:
        return law.kernel
    from sdtrack.arith import NUMBA_FLOAT64

    adc_fn = NUMBA_INTOPS.adc
    n = plant.n_states

    @jit
    def measure(row, adc, cnt, buf):
        for j in range(n):
            buf[j] = adc_fn(row[j], adc[j, 0], adc[j, 1], adc[j, 2], adc[j, 3], adc[j, 4], cnt,
                            adc[j, 5])
        return to_fixed_tuple(buf, n)

    law.kernel = closed_loop_kernel(
        jit(_exec(law.sources[0], NUMBA_INTOPS, "law_first")),
        jit(_exec(law.sources[1], NUMBA_INTOPS, "law_next")),
        measure, plant.zoh_step(NUMBA_FLOAT64), n, plant.n_inputs, lag, n_const,
    )
    return law.kernel


class _Overflow(Exception):
    def __init__(self, slot: int, loop: int, target_units: float) -> None:
        self.slot, self.loop, self.target_units = slot, loop, target_units


def _strict_intops() -> Any:
    """The numpy primitives, raising at the first out-of-range value (for ``"error"``)."""
    import types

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
                raise _Overflow(int(slot), i, float(np.atleast_1d(estimate(*args))[i]))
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


def run_numpy(law: CompiledLaw, plant: Any, lag: int, st: Setup, states: np.ndarray,
              inputs: np.ndarray, ref_raw: np.ndarray, const_raw: np.ndarray,
              counts: np.ndarray, period: float, fx: FixedPoint, times: np.ndarray,
              env: tuple[np.ndarray, np.ndarray]) -> None:
    """The same loop as :func:`numba_kernel`, vectorized over the batch with numpy."""

    strict = fx.on_overflow == "error"
    intops = _strict_intops() if strict else NUMPY_INTOPS
    laws = (law.numpy_laws if not strict else
            tuple(_exec(src, intops, nm) for src, nm in zip(law.sources,
                                                            ("law_first", "law_next"),
                                                            strict=True)))
    step = plant.hold_step()
    n, p = plant.n_states, plant.n_inputs
    cnt = counts.T  # (n_signals, B) view: cnt[slot] is one row per signal
    c = tuple(const_raw[:, j] for j in range(const_raw.shape[1]))

    def ref_at(k):
        return tuple((ref_raw[:, k, j, 0], ref_raw[:, k, j, 1]) for j in range(3))

    up = tuple(np.zeros(states.shape[0], dtype=np.int64) for _ in range(p))
    x = tuple(states[:, 0, j] for j in range(n))
    for k in range(inputs.shape[1]):
        m = max(k - lag, 0)
        try:
            y_m = sample(states, m, env)
            y = tuple(intops.adc(y_m[:, j], *st.adc[j, :5], cnt, st.adc[j, 5])
                      for j in range(n))
            args = (y, up, ref_at(m), ref_at(k), ref_at(k + 1), c)
            u = laws[0](*args, st.p_first, cnt) if k < lag else laws[1](*args, st.p_next, cnt)
        except _Overflow as ov:
            name = law.signals[ov.slot]
            t = fx.table[name]
            value = math.ldexp(ov.target_units, -t.fraction_length)
            raise FixedPointOverflowError(
                f"fixed-point overflow in signal {name!r} at step k = {k} "
                f"(t = {times[k]:.6g} s), loop {ov.loop}: value {value:.6g} outside the range "
                f"[{t.range[0]:.6g}, {t.range[1]:.6g}] of {t.describe()}"
            ) from None
        for j in range(p):
            inputs[:, k, j] = saturate(u[j] * st.out_scale[j], env, j)
        x = step(x, tuple(inputs[:, k, j] for j in range(p)), period)
        for j in range(n):
            states[:, k + 1, j] = x[j]
        up = u
