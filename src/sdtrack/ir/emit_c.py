"""C99 from a traced program: the third emitter, beside :func:`~sdtrack.ir.trace.propagate`
and :func:`~sdtrack.ir.emit.emit_function`.

The program is the one the simulation runs (:func:`sdtrack.ir.program.trace_loop`); what
:mod:`sdtrack.ir.emit` reads from the parameter vector at run time is written here as a
literal, because a generated file serves one type table and one set of gains:

fixed point
    integer-only: every intermediate is a raw integer, ``int32_t`` where its propagated type
    fits 32 bits and ``int64_t`` elsewhere, every operation one of the primitives of
    ``c/fixed_runtime.c`` and ``c/cordic_runtime.c`` (the C twins of
    :mod:`sdtrack.fixed.intops`) with its shifts, modes and word lengths as constants, so the
    bits are the simulation's;
float
    ``double`` (or ``float``) expressions in the order the program records them, with
    ``<math.h>`` for ``sqrt``, ``sin``, ``cos``, ``atan2`` and ``ceil``.

An external function call (``xp.call``, :mod:`sdtrack.ir.externs`) is a call of the
extern's C symbol, ``symbol(in, out)`` on arrays of ``double``; an extern without a C form is
refused with the one message of :func:`sdtrack.ir.externs.no_c_form`. A loop (``xp.repeat``,
float programs) is a C ``for`` loop over its body's statements, its carry variables updated
at the end of each trip through copies (:func:`loop_lines` writes the same loop in lane
form).

Every named signal (a measurement, a reference sample, a parameter, a constant, each
``xp.cast``) becomes a commented local variable of its storage type, with the equation of the
law's source it belongs to; unnamed intermediates are ``v<id>``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from sdtrack.fixed.fixedtypes import NumericType
from sdtrack.ir.externs import Extern, no_c_form
from sdtrack.ir.externs import get as get_extern
from sdtrack.ir.trace import Instruction, Layout, Program, TraceError, loop_source

ROUNDING_C = ("SD_FLOOR", "SD_CEILING", "SD_ZERO", "SD_NEAREST", "SD_ROUND", "SD_CONVERGENT")
OVERFLOW_C = ("SD_SATURATE", "SD_WRAP")
_INFIX = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<="}
_FIXED_BINARY = {"add": "sd_add", "sub": "sd_sub", "mul": "sd_mul"}


def c_extern(name: str) -> Extern:
    """The registered extern ``name`` if it has a C form, else a :class:`TraceError` with the
    one message of :func:`sdtrack.ir.externs.no_c_form`."""
    ext = get_extern(name)
    if ext.c_symbol is None:
        raise TraceError(no_c_form(ext))
    return ext


def extern_sources(*programs: Program) -> list[str]:
    """The C definitions of the externs ``programs`` call (each once), refusing any without a
    C form (:func:`c_extern`)."""
    names: list[str] = []
    for program in programs:
        names += [n for n in program.externs() if n not in names]
    return [c_extern(n).c_source for n in names]


def storage_type(t: NumericType) -> str:
    """The narrowest C integer type holding ``t``'s raw values."""
    for bits in (8, 16, 32):
        if t.word_length <= bits:
            return f"{'' if t.signed else 'u'}int{bits}_t"
    raise TraceError(f"no C storage type for {t.describe()}")  # pragma: no cover


_RESERVED = frozenset(
    "s y u ref ti yr rr ur first ignored i j m k l auto break case char const continue default "
    "do double else enum extern float for goto if inline int long register restrict return "
    "short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary".split())
"""The generated functions' own names and C99's keywords: no signal may take them."""


def identifier(signal: str) -> str:
    """A C identifier for a signal name (``xi.position.1`` -> ``xi_position_1``)."""
    name = re.sub(r"[^0-9A-Za-z_]", "_", signal).strip("_") or "signal"
    if (name[0].isdigit() or name in _RESERVED or name.startswith(("sd_", "SD_"))
            or re.fullmatch(r"v\d+(_cos|_sin|_next)?", name)):  # the unnamed intermediates' names
        name = f"sig_{name}"
    return name


def c_double(value: float, single: bool = False) -> str:
    """A C literal that reads back as exactly ``value`` (shortest round-trip decimal;
    ``HUGE_VAL``/``HUGE_VALF`` of ``<math.h>`` for an infinity, e.g. a law without a speed
    floor, ``v_min = -inf``)."""
    text = repr(float(value))
    if text in ("inf", "-inf"):
        huge = "HUGE_VALF" if single else "HUGE_VAL"
        return huge if text == "inf" else f"(-{huge})"
    if text == "nan":
        raise TraceError(f"the constant {value!r} has no C literal")
    if "." not in text and "e" not in text:
        text += ".0"
    return text + ("f" if single else "")


def wrap_angle_source(real: str = "double") -> list[str]:
    """The C of the float ``sd_wrap_angle``: ``a`` wrapped into ``(-pi, pi]`` as the
    simulation's ``array_math.wrap_angle`` computes it."""
    single = real == "float"
    f = "f" if single else ""
    two_pi, pi = c_double(2 * math.pi, single), c_double(math.pi, single)
    return ["/* a wrapped into (-pi, pi], as the simulation's wrap_angle */",
            f"static inline {real} sd_wrap_angle({real} a)",
            "{",
            f"    return a - {two_pi} * ceil{f}((a - {pi}) / {two_pi});",
            "}"]


def shift_expr(value: str, s: int, bits: int = 64) -> str:
    """``value * 2**s`` as the simulation's ``I.shl`` computes it (on ``bits``-bit values)."""
    if s == 0:
        return value
    w = "" if bits == 64 else "32"
    return f"sd_lsl{w}({value}, {s})" if s > 0 else f"sd_asr{w}({value}, {-s})"


@dataclass
class Context:
    """What a program's C needs besides the program.

    Attributes
    ----------
    read : callable
        Leaf source -> C expression (``y[0]``, ``ref[1][2][0]``, ``s->x1``).
    parameter : callable
        Parameter name -> literal C expression (raw integer or real value).
    table : mapping, optional
        Signal -> NumericType (fixed point); None for float.
    real : str
        ``double`` or ``float`` (float programs).
    equation : callable
        Signal -> short description with the equation number, for the comments.
    """

    read: Callable[[tuple], str]
    parameter: Callable[[str], str]
    table: Mapping[str, NumericType] | None
    equation: Callable[[str], str]
    real: str = "double"
    taken: set[str] = field(default_factory=set)

    def unique(self, base: str) -> str:
        """``base``, or ``base_2``, ``base_3``, ... if taken in this function."""
        name, n = base, 1
        while name in self.taken:
            n += 1
            name = f"{base}_{n}"
        self.taken.add(name)
        return name


def emit_body(program: Program, ctx: Context, layout: Layout | None) -> tuple[list[str],
                                                                               list[str]]:
    """The statements computing ``program``'s outputs, and the C expression of each output.

    ``layout`` is the program's fixed-point layout (None: a float program).
    """
    w = _Writer(program, ctx, layout)
    for i in program.schedule():
        w.instruction(i)
    return w.lines, [w.ref(o) for o in program.outputs]


def loop_lines(ins: list[Instruction], i: int, expr: dict[int, str], width: int,
               pad: str = "    ") -> list[str]:
    """The lane-form C of the ``loop`` instruction ``i`` (at its start) or of a ``carried``
    instruction (the first closes the loop): ``expr`` maps a node to its lane expression
    (with ``[l]``) and gets the carry leaves' and the ``carried`` nodes'. Between the two the
    body's instructions are written as everywhere else, inside the loop's braces."""
    inst = ins[i]
    if inst.op == "loop":
        src = loop_source(inst)
        out = []
        for j, c in enumerate(src.carry):
            out += [f"{pad}double v{c}[{width}]; /* carry */",
                    f"{pad}for (l = 0; l < {width}; l++) v{c}[l] = {expr[inst.args[j]]};"]
            expr[c] = f"v{c}[l]"
        return [*out, f"{pad}for (int it{i} = 0; it{i} < {src.count}; it{i}++) {{"]
    src = loop_source(ins[inst.args[0]])
    j = inst.source[1]
    expr[i] = f"v{src.carry[j]}[l]"
    if j:
        return []
    # a result that is a carry entry (passed on or swapped) goes through a copy; the others
    # (the body's values, or values from before the loop) are written to the carry directly
    pairs = list(zip(src.carry, src.results, strict=True))
    carried = {f"v{c}[l]" for c in src.carry}  # (a named cast of one is the same array)
    swapped = [(c, r) for c, r in pairs if expr[r] in carried]
    out = [f"{pad}    double v{c}_next[{width}];" for c, _ in swapped]
    out += [f"{pad}    for (l = 0; l < {width}; l++) v{c}_next[l] = {expr[r]};"
            for c, r in swapped]
    out += [f"{pad}    for (l = 0; l < {width}; l++) v{c}[l] = {expr[r]};"
            for c, r in pairs if expr[r] not in carried]
    out += [f"{pad}    memcpy(v{c}, v{c}_next, sizeof v{c});" for c, _ in swapped]
    return [*out, f"{pad}}}"]


class _Writer:
    """Writes one program's instructions as C statements (see :func:`emit_body`)."""

    def __init__(self, program: Program, ctx: Context, layout: Layout | None) -> None:
        self.ins = program.instructions
        self.ctx = ctx
        self.layout = layout
        self.fixed = layout is not None
        self.single = ctx.real == "float"
        self.lines: list[str] = []
        self.name: dict[int, str | tuple[str, str]] = {}
        self.ctype: dict[int, str] = {}
        self.pad = "    "  # deeper in a loop's body

    # -- helpers
    def ref(self, j: int) -> str:
        v = self.name.get(j, f"v{j}")
        assert isinstance(v, str)
        return v

    def par(self, i: int) -> list[int]:
        assert self.layout is not None
        return [int(self.layout.params[j]) for j in self.layout.slots[i]]

    @staticmethod
    def counter(slot: int) -> str:
        return f"&s->overflows[{slot}]"

    @staticmethod
    def quant(q: list[int]) -> str:
        mode, word, signed, omode = q
        return f"{ROUNDING_C[mode]}, {word}, {signed}, {OVERFLOW_C[omode]}"

    def comment(self, signal: str) -> str:
        table = self.ctx.table
        t = f", {table[signal].describe()}" if table is not None and signal in table else ""
        return f"  /* {signal}{t}: {self.ctx.equation(signal)} */"

    def declare(self, i: int, ctype: str, expr: str, signal: str | None = None,
                suffix: str = "") -> None:
        var = self.ctx.unique(identifier(signal) + suffix) if signal else f"v{i}"
        self.name[i] = var
        self.ctype[i] = ctype
        self.lines.append(f"{self.pad}const {ctype} {var} = {expr};"
                          + (self.comment(signal) if signal else ""))

    def named_type(self, signal: str) -> str:
        if not self.fixed:
            return self.ctx.real
        assert self.ctx.table is not None
        return storage_type(self.ctx.table[signal])

    # -- instructions
    def instruction(self, i: int) -> None:
        inst = self.ins[i]
        op, sig = inst.op, inst.signal
        if op == "loop":
            src = loop_source(inst)
            for j, c in enumerate(src.carry):
                self.name[c] = f"v{c}"
                self.lines.append(f"{self.pad}{self.ctx.real} v{c} = {self.ref(inst.args[j])};"
                                  "  /* carry */")
            self.lines.append(f"{self.pad}for (int it{i} = 0; it{i} < {src.count}; it{i}++) {{")
            self.pad += "    "
        elif op == "carried":
            src = loop_source(self.ins[inst.args[0]])
            j = inst.source[1]
            if j == 0:  # the end of the body: the next trip's carry, through copies
                self.lines += [f"{self.pad}const {self.ctx.real} v{c}_next = {self.ref(r)};"
                               for c, r in zip(src.carry, src.results, strict=True)]
                self.lines += [f"{self.pad}v{c} = v{c}_next;" for c in src.carry]
                self.pad = self.pad[:-4]
                self.lines.append(f"{self.pad}}}")
            self.name[i] = f"v{src.carry[j]}"
        elif op == "input":
            if not self.fixed:  # fixed point: the ADC below reads the raw sample
                self.name[i] = self.ctx.read(inst.source)
        elif op == "leaf":
            kind = inst.source[0]
            if kind in ("p", "h"):  # a law or plant parameter: a literal of its type
                expr = self.ctx.parameter(inst.source[1])
                ctype = self.named_type(sig)
            else:  # a sample, a reference value or the law's state
                expr = self.ctx.read(inst.source)
                ctype = (self.named_type(sig) if kind == "s" and sig
                         else ("sdtrack_raw" if self.fixed else self.ctx.real))
            if sig:  # z_d at t_{k+1} is reference.*_next
                self.declare(i, ctype, expr, sig, "_next" if kind == "rk1" else "")
            else:
                self.name[i] = expr
        elif op == "adc":
            if self.fixed:  # the raw sample, converted by the board's ADC
                ctype = self.named_type(sig)
                self.declare(i, ctype,
                             f"({ctype}){self.ctx.read(self.ins[inst.args[0]].source)}", sig)
            else:
                self.declare(i, self.ctx.real, self.ref(inst.args[0]), sig)
        elif op == "const":
            expr = str(self.par(i)[0]) if self.fixed else c_double(inst.value, self.single)
            self.declare(i, self.named_type(sig), expr, sig)
        elif op == "lit":
            self.name[i] = c_double(inst.value, self.single)
        elif self.fixed:
            self.fixed_op(i)
        else:
            self.float_op(i)

    def fixed_op(self, i: int) -> None:
        inst = self.ins[i]
        op = inst.op
        a = [self.ref(j) for j in inst.args] if op not in ("cos", "sin") else []
        if op in ("div", "sqrt"):
            return  # fused into its cast
        if op in _FIXED_BINARY:
            sa, sb = self.par(i)
            x, y = inst.args
            if self.narrow(i):  # the exact result fits 32 bits: so do the operands
                self.declare(i, "int32_t", f"{_FIXED_BINARY[op]}32("
                             f"{shift_expr(self.as32(x), sa, 32)}, "
                             f"{shift_expr(self.as32(y), sb, 32)})")
            elif op == "mul" and self.narrow(x) and self.narrow(y):  # 32 x 32 -> 64 bits
                self.declare(i, "int64_t", f"sd_mul_wide({shift_expr(self.as32(x), sa, 32)}, "
                                           f"{shift_expr(self.as32(y), sb, 32)})")
            else:
                self.declare(i, "int64_t", f"{_FIXED_BINARY[op]}({shift_expr(a[0], sa)}, "
                                           f"{shift_expr(a[1], sb)})")
        elif op == "neg":
            if self.narrow(i):
                self.declare(i, "int32_t", f"sd_neg32({self.as32(inst.args[0])})")
            else:
                self.declare(i, "int64_t", f"sd_neg({a[0]})")
        elif op == "cast":
            src = self.ins[inst.args[0]]
            ctype = self.named_type(inst.signal)
            p = self.par(i)
            if src.op == "div":
                x, y = (self.ref(j) for j in src.args)
                s_num, s_den, *q, slot = p
                expr = (f"sd_div_cast({x}, {y}, {s_num}, {s_den}, {self.quant(q)}, "
                        f"{self.counter(slot)})")
            elif src.op == "sqrt":
                used, up, nbits, *q, slot = p
                expr = (f"sd_sqrt_cast({self.ref(src.args[0])}, {used}, {up}, {nbits}, "
                        f"{self.quant(q)}, {self.counter(slot)})")
            else:
                shift, *q, slot = p
                expr = f"sd_cast({a[0]}, {shift}, {self.quant(q)}, {self.counter(slot)})"
            self.declare(i, ctype, f"({ctype}){expr}", inst.signal)
        elif op == "sincos":
            s, _iterations = self.par(i)
            c, sn = f"v{i}_cos", f"v{i}_sin"
            self.name[i] = (c, sn)
            self.lines += [f"    int64_t {c};", f"    int64_t {sn};",
                           f"    sd_sincos({a[0]}, {s}, &{c}, &{sn});"]
        elif op in ("cos", "sin"):
            pair = self.name[inst.args[0]]
            self.name[i] = pair[0] if op == "cos" else pair[1]
        elif op == "atan2":
            sy, sx, _iterations = self.par(i)
            self.declare(i, "int64_t", f"sd_atan2({a[0]}, {a[1]}, {sy}, {sx})")
        elif op == "wrap":
            pi_raw, two_pi_raw = self.par(i)
            self.declare(i, "int64_t", f"sd_wrap_angle({a[0]}, {pi_raw}, {two_pi_raw})")
        else:
            raise TraceError(f"the C emitter cannot write the fixed-point instruction {op!r}")

    def narrow(self, j: int) -> bool:
        """Whether node ``j``'s propagated type (sign included) fits 32 bits, so that 32-bit
        arithmetic on it is exact (the layout bounds every value by its type)."""
        assert self.layout is not None
        t = self.layout.types.get(j)
        return t is not None and t[0] + t[1] <= 32

    def as32(self, j: int) -> str:
        """Node ``j`` as an ``int32_t`` operand (a value-preserving conversion)."""
        v = self.ref(j)
        return v if self.ctype.get(j) in ("int32_t", "int16_t", "int8_t", "uint16_t",
                                          "uint8_t") else f"(int32_t){v}"

    def float_op(self, i: int) -> None:
        inst = self.ins[i]
        op = inst.op
        a = [self.ref(j) for j in inst.args]
        f = "f" if self.single else ""
        real = self.ctx.real
        if op in _INFIX:
            ctype = "int" if op in ("lt", "le") else real
            self.declare(i, ctype, f"{a[0]} {_INFIX[op]} {a[1]}")
        elif op == "neg":
            self.declare(i, real, f"-{a[0]}")
        elif op == "cast":
            self.declare(i, real, a[0], inst.signal)
        elif op == "sincos":
            self.name[i] = a[0]  # cos and sin below read the angle
        elif op in ("cos", "sin", "sqrt"):
            self.declare(i, real, f"{op}{f}({a[0]})")
        elif op == "atan2":
            self.declare(i, real, f"atan2{f}({a[0]}, {a[1]})")
        elif op == "wrap":
            self.declare(i, real, f"sd_wrap_angle({a[0]})")
        elif op == "abs":
            self.declare(i, real, f"fabs{f}({a[0]})")
        elif op == "select":
            self.declare(i, real, f"{a[0]} ? {a[1]} : {a[2]}")
        elif op == "call":
            ext = c_extern(inst.source[1])
            self.name[i] = f"v{i}"
            args = ", ".join(f"(double){v}" for v in a) or "0.0"
            self.lines += [f"    double v{i}[{ext.n_out + len(ext.counters)}]; /* then counts */",
                           f"    {ext.c_symbol}((const double[]){{{args}}}, v{i});"]
        elif op == "out":
            self.declare(i, real, f"({real})v{inst.args[0]}[{inst.source[1]}]")
        else:
            raise TraceError(f"the C emitter cannot write the instruction {op!r}")
