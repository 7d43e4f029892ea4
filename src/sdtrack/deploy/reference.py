"""The shipped reference generated on the board, in the law's own arithmetic
(``sdtrack codegen --with-reference``).

The paper's sinusoid ``z_m(t) = A_m sin(w_m t + phi_m) + v_m t + c_m`` (and the circle, a
sinusoid with a quarter-turn phase shift between its axes) at ``t_k = k T``:

fixed point
    the phase ``w_m T k + phi_m`` is a 64-bit phase accumulator (a full turn is ``2^64``, so
    the phase does not drift); its top 32 bits become a CORDIC angle and the same CORDIC as
    the law's (:mod:`sdtrack.fixed.intops`) gives ``sin`` and ``cos``. Every term is summed
    with :data:`GUARD_BITS` bits beyond the output type and cast to the reference signal's
    type once, with its rounding and overflow mode: the result is within
    :func:`error_bound_lsb` of the exact reference quantized as the simulation quantizes it
    (one LSB up to 24-bit types for the paper's sinusoid; the ramp ``v t_k = k (v T)``
    carries ``v T`` to ``2^-(frac + 20)``, so it drifts by one LSB per ``2^20`` periods);
floating point
    the formula in ``double`` (or ``float``) with ``<math.h>``.

``sdtrack_reference(k, ref)`` writes ``z_d^(j)(t_k)`` for the derivatives the law reads, and
``sdtrack_step_at(s, k, y, u)`` runs the law at ``t_k`` on its own reference.
"""

from __future__ import annotations

import math
from typing import Any

from sdtrack.fixed.fixedtypes import float_to_raw
from sdtrack.fixed.intops import ANGLE_FRAC, TRIG_FRAC, TWO_PI_A
from sdtrack.ir.emit_c import c_double
from sdtrack.ir.program import REFERENCE_DERIVATIVES
from sdtrack.ir.trace import TraceError

GUARD_BITS = 20
"""Fractional bits kept beyond the output type before its one rounding."""


def sinusoid_parameters(reference: Any) -> list[tuple[float, float, float, float, float]]:
    """``(A, w, phi, v, c)`` per flat output of a sinusoid or circle reference."""
    from sdtrack.model.references import Circle, Sinusoid

    if isinstance(reference, Sinusoid):
        return [(reference.amplitude[m], reference.frequency[m], reference.phase[m],
                 reference.velocity[m], reference.offset[m]) for m in range(2)]
    if isinstance(reference, Circle):
        r, w, phi = reference.radius, reference.angular_rate, reference.phase
        return [(r, w, phi + math.pi / 2, 0.0, reference.center[0]),
                (r, w, phi, 0.0, reference.center[1])]
    raise TraceError(f"--with-reference generates sinusoid and circle references; "
                     f"{type(reference).__name__} has no board implementation (feed its samples "
                     "to sdtrack_step instead)")


def _zero_lines(zero: str) -> list[str]:
    """``ref[j][m] = zero`` for every entry (the ones the law does not read stay so)."""
    return ["    int j, m;",
            "    for (j = 0; j < SDTRACK_NDER; j++) {",
            "        for (m = 0; m < SDTRACK_NZ; m++) {",
            f"            ref[j][m] = {zero};",
            "        }",
            "    }"]


def _coefficient(value: float) -> tuple[int, int]:
    """``value`` as ``(raw, frac)`` with ``|raw| < 2^30``."""
    if value == 0.0:
        return 0, 0
    frac = 29 - math.ceil(math.log2(abs(value)))
    return round(value * 2.0**frac), frac


def _phase(turns: float) -> int:
    """A phase in turns as an unsigned 64-bit accumulator value."""
    return round((turns % 1.0) * 2.0**64) % 2**64


def fixed_reference_lines(reference: Any, period: float, table: Any,
                          slots: set[tuple[int, int]], raw: str) -> list[str]:
    """The C of ``sdtrack_reference`` in fixed point (``raw``: the ``sdtrack_raw`` type)."""
    params = sinusoid_parameters(reference)
    lines = ["/* The reference z_d^(j)(t_k) in the law's arithmetic (see README.md). */",
             "static void reference_at(uint32_t k, sdtrack_raw ref[SDTRACK_NDER][SDTRACK_NZ],",
             "                         uint32_t *counts)",
             "{",
             "    uint32_t ignored = 0u;",
             *_zero_lines("0")]
    for m, (a, w, phi, v, c) in enumerate(params):
        used = sorted(j for j, mm in slots if mm == m)
        if not used:
            continue
        dphase = _phase(w * period / (2 * math.pi))
        phase0 = _phase(phi / (2 * math.pi))
        lines += ["    {",
                  f"        /* z_{m + 1} = {a!r} sin({w!r} t + {phi!r}) + {v!r} t + {c!r} */"]
        if a != 0.0:
            lines += [
                f"        const uint64_t phase = {phase0}u + (uint64_t)k * {dphase}u;",
                "        const int64_t top = (int64_t)(int32_t)(uint32_t)(phase >> 32);",
                f"        const int64_t angle = sd_asr(top * {TWO_PI_A}, 32); "
                f"/* 2^-{ANGLE_FRAC} rad */",
                f"        int64_t cw, sw; /* cos, sin at 2^-{TRIG_FRAC} */",
                "        sd_sincos(angle, 0, &cw, &sw);",
            ]
        for j in used:
            sig = f"reference.{REFERENCE_DERIVATIVES[j]}.{m + 1}"
            t = table[sig]
            g = t.fraction_length + GUARD_BITS
            coef, cf = _coefficient(a * w**j * (-1 if j >= 2 else 1))
            trig = "sw" if j in (0, 2) else "cw"
            for value, what in ((a * w**j, "amplitude term"), (v * period, "ramp step"),
                                (c if j == 0 else v if j == 1 else 0.0, "offset")):
                if abs(value) * 2.0**g >= 2.0**62:
                    raise TraceError(f"--with-reference: the {what} of {sig} ({value:.6g}) is "
                                     f"far outside the range of {t.describe()}")
            terms = []
            if coef != 0:
                terms.append(f"sd_shl(sd_mul({coef}, {trig}), {g - cf - TRIG_FRAC})")
            if j == 0 and v != 0.0:  # v t_k = k (v T), v T to 2^-g: drifts 1 LSB per 2^20 k
                terms.append(f"sd_mul((int64_t)k, (int64_t){round(v * period * 2.0**g)})")
            const = (c if j == 0 else 0.0) + (v if j == 1 else 0.0)
            if const != 0.0:
                terms.append(f"(int64_t){round(const * 2.0**g)}")
            total = terms[0] if terms else "0"
            for term in terms[1:]:
                total = f"sd_add({total}, {term})"
            count = f"counts != 0 ? &counts[SLOT_{_slot_name(sig)}] : &ignored"
            lines.append(f"        ref[{j}][{m}] = ({raw})sd_cast({total}, {GUARD_BITS}, "
                         f"{_quant(t)}, {count}); /* {sig}, {t.describe()} */")
        lines.append("    }")
    lines.append("}")
    return lines


def error_bound_lsb(amplitude: float, frac: int, iterations: int) -> float:
    """The largest distance (LSB) of the generated reference from the exact one quantized:
    one LSB of rounding plus the CORDIC's accumulated rounding, ``(n + 4) 2^-30`` relative to
    the term's amplitude ``|A w^j|`` (one LSB up to 24-bit types for the paper's sinusoid)."""
    return 1.0 + abs(amplitude) * (iterations + 4) * 2.0 ** (frac - TRIG_FRAC)


def _slot_name(sig: str) -> str:
    return sig.replace(".", "_").upper()


def _quant(t: Any) -> str:
    from sdtrack.fixed.fixedtypes import overflow_code, rounding_code
    from sdtrack.ir.emit_c import OVERFLOW_C, ROUNDING_C

    return (f"{ROUNDING_C[rounding_code(t.rounding)]}, {t.word_length}, {int(t.signed)}, "
            f"{OVERFLOW_C[overflow_code(t.overflow)]}")


def float_reference_lines(reference: Any, period: float, slots: set[tuple[int, int]],
                          real: str) -> list[str]:
    """The C of ``sdtrack_reference`` in floating point."""
    params = sinusoid_parameters(reference)
    single = real == "float"
    f = "f" if single else ""
    lines = ["/* The reference z_d^(j)(t_k) (see README.md). */",
             f"static void reference_at(uint32_t k, {real} ref[SDTRACK_NDER][SDTRACK_NZ])",
             "{",
             f"    const {real} t = ({real})k * {c_double(period, single)};",
             *_zero_lines(c_double(0.0, single))]
    for m, (a, w, phi, v, c) in enumerate(params):
        used = sorted(j for j, mm in slots if mm == m)
        if not used:
            continue
        lit = lambda x: c_double(x, single)  # noqa: E731
        lines += ["    {",
                  f"        const {real} arg = {lit(w)} * t + {lit(phi)};",
                  f"        const {real} s = sin{f}(arg), c = cos{f}(arg);"]
        exprs = {0: f"{lit(a)} * s + {lit(v)} * t + {lit(c)}",
                 1: f"{lit(a * w)} * c + {lit(v)}",
                 2: f"{lit(-a * w**2)} * s",
                 3: f"{lit(-a * w**3)} * c"}
        lines += [f"        ref[{j}][{m}] = {exprs[j]};" for j in used]
        lines.append("    }")
    lines.append("}")
    return lines


def slot_defines(table: Any, index: dict[str, int], slots: set[tuple[int, int]]) -> list[str]:
    """``#define SLOT_REFERENCE_<D>_<M> <counter index>`` for the fixed-point reference."""
    out = []
    for j, m in sorted(slots):
        sig = f"reference.{REFERENCE_DERIVATIVES[j]}.{m + 1}"
        out.append(f"#define SLOT_{_slot_name(sig)} {index[sig]}")
    return out


def quantized_reference(reference: Any, times: Any, table: Any,
                        slots: set[tuple[int, int]]) -> dict[tuple[int, int], Any]:
    """The exact reference quantized as the simulation quantizes it (for tests)."""
    d = reference.derivatives(times)
    return {(j, m): float_to_raw(d[:, j, m],
                                 table[f"reference.{REFERENCE_DERIVATIVES[j]}.{m + 1}"])[0]
            for j, m in slots}
