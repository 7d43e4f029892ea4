"""Tracing a law (or a plant's hold step) into a program.

The function is called once with :class:`Tracer` as its backend ``xp``: every operation on a
:class:`Node` records an instruction. The recorded program is independent of the arithmetic
and of the numeric types. :mod:`sdtrack.ir.emit` writes it as straight-line Python (float
or integer-only), and :func:`propagate` takes a fixed-point type table and computes, for every
instruction, the numbers that depend on it (alignment shifts, rounding and overflow modes,
word lengths, quantized constants) as one int64 parameter vector, so one compiled program
serves every type table.

Fixed-point arithmetic rules: sums and products are exact (full precision)
as long as they fit 62 bits, beyond which the least significant bits are dropped (floor) to
fit ("keep MSB", a 64-bit accumulator); each ``xp.cast(value, signal)`` quantizes to the
signal's type with its rounding and overflow modes and counts out-of-range values. A
division or a square root must be cast directly: it is then computed with a single rounding
to the signal's type. sin, cos and atan2 are CORDIC (``iterations`` configurable) with
outputs at 30 and 29 fractional bits, to be cast by the law.

What the tracer cannot record is an external function call, ``xp.call(name, *args)``
(:mod:`sdtrack.ir.externs`): one ``call`` instruction with the extern's name as its source
and one ``out`` instruction per output; float programs only.

A loop, ``xp.repeat(count, body, carry)`` (float programs; :func:`repeat` on any backend),
is ``carry = body(carry)`` ``count`` times, ``count`` known when tracing, as
``jax.lax.fori_loop`` with a carry of fixed structure (a tuple of values). The body is
traced once: one ``carry`` leaf per entry, its instructions, one ``loop`` instruction (its
source :class:`LoopSource`: the count, the carry leaves, the body's instructions in order and
its results) and one ``carried`` instruction per entry, the value after the last trip. The
body's instructions that do not depend on the carry are recorded before the loop (computed
once: the same values); the others belong to the loop alone, and no instruction outside it
may read them. The emitters write a real loop with the body's operations in the traced
order, so the bits are those of the body traced ``count`` times in a row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.fixed.fixedtypes import NumericType, float_to_raw, overflow_code, rounding_code
from sdtrack.fixed.intops import ANGLE_FRAC, MAX_CORDIC_ITERATIONS, TRIG_FRAC

ACCUMULATOR_BITS = 62


class TraceError(ParameterError):
    """A law uses an operation the fixed-point backend cannot express."""


@dataclass
class Instruction:
    op: str
    args: tuple[int, ...] = ()
    signal: str | None = None
    source: tuple | None = None  # where a leaf's value comes from
    value: float | None = None  # the value of a law-internal constant


LOOP_OPS = ("loop", "carried")
"""The instructions of a loop besides its ``carry`` leaves (see the module docstring)."""


def loop_source(inst: Instruction) -> LoopSource:
    """The :class:`LoopSource` of a ``loop`` instruction."""
    return LoopSource(*inst.source[1:])


@dataclass(frozen=True)
class LoopSource:
    """What a ``loop`` instruction's source holds (``("loop", *fields)``).

    Attributes
    ----------
    count : int
        Trips (>= 0).
    carry : tuple of int
        The ``carry`` leaves: the values at the start of a trip (before the first: the
        loop's arguments, in order).
    body : tuple of int
        The instructions of one trip, in execution order (``carry`` leaves excluded; a loop
        inside is one of them, its body its own).
    results : tuple of int
        The carry at the end of a trip (a body instruction, a carry leaf or a value from
        before the loop).
    carried : tuple of int
        The ``carried`` instructions: the carry after the last trip.
    """

    count: int
    carry: tuple[int, ...]
    body: tuple[int, ...]
    results: tuple[int, ...]
    carried: tuple[int, ...]


@dataclass
class Program:
    """A traced law: instructions in execution order and the output node ids."""

    instructions: list[Instruction] = field(default_factory=list)
    outputs: tuple[int, ...] = ()

    def schedule(self) -> list[int]:
        """The order an emitter writes the instructions in: :meth:`reachable`, each loop
        followed by its body (recursively), then its ``carried`` instructions (all of them,
        in order: the first closes the loop). The ``carry`` leaves are the loop's to write
        (at its start)."""
        return self._scheduled(self.reachable())

    def _scheduled(self, ids: list[int]) -> list[int]:
        out: list[int] = []
        for i in ids:
            inst = self.instructions[i]
            if inst.op == "carried":
                continue  # after its loop's body
            out.append(i)
            if inst.op == "loop":
                src = loop_source(inst)
                out += self._scheduled(list(src.body))
                out += list(src.carried)
        return out

    def every(self) -> list[int]:
        """Every instruction the outputs depend on, loop bodies included (in
        :meth:`schedule` order)."""
        out: list[int] = []
        for i in self.schedule():
            if self.instructions[i].op == "loop":
                out += list(loop_source(self.instructions[i]).carry)
            out.append(i)
        return out

    def externs(self) -> tuple[str, ...]:
        """The externs the outputs call (:mod:`sdtrack.ir.externs`), in call order."""
        names: list[str] = []
        for i in self.every():
            inst = self.instructions[i]
            if inst.op == "call" and inst.source[1] not in names:
                names.append(inst.source[1])
        return tuple(names)

    def reachable(self) -> list[int]:
        """Ids of the instructions the outputs depend on, in execution order."""
        need = set(self.outputs)
        for i in range(len(self.instructions) - 1, -1, -1):
            if i in need:
                need.update(self.instructions[i].args)
        return sorted(need)

    def signals(self) -> set[str]:
        """Every named signal the outputs depend on (leaves, constants and casts)."""
        return {
            self.instructions[i].signal
            for i in self.every()
            if self.instructions[i].signal is not None
        }


class Node:
    """A traced value."""

    __slots__ = ("id", "tracer")
    __array_priority__ = 1000

    def __init__(self, tracer: Tracer, id_: int) -> None:
        self.tracer = tracer
        self.id = id_

    def _other(self, other: Any) -> Node:
        if isinstance(other, Node):
            return other
        if self.tracer.literals and isinstance(other, int | float) and not isinstance(other, bool):
            return self.tracer.literal(float(other))
        raise TraceError(
            f"a fixed-point law met the unnamed constant {other!r}; bring constants in with "
            "xp.constant(value, 'signal') so that they get a type"
        )

    def __add__(self, o):
        return self.tracer._emit("add", self, self._other(o))

    def __radd__(self, o):
        return self.tracer._emit("add", self._other(o), self)

    def __sub__(self, o):
        return self.tracer._emit("sub", self, self._other(o))

    def __rsub__(self, o):
        return self.tracer._emit("sub", self._other(o), self)

    def __mul__(self, o):
        return self.tracer._emit("mul", self, self._other(o))

    def __rmul__(self, o):
        return self.tracer._emit("mul", self._other(o), self)

    def __neg__(self):
        return self.tracer._emit("neg", self)

    def __truediv__(self, o):
        return self.tracer._emit("div", self, self._other(o))

    def __rtruediv__(self, o):
        return self.tracer._emit("div", self._other(o), self)

    def __bool__(self):
        raise TraceError("a traced law cannot branch on a traced value; use xp.where")

    def _compare(self, op: str, a: Any, b: Any) -> Node:
        if not self.tracer.literals:
            raise TraceError("comparisons are not available in fixed-point laws")
        return self.tracer._emit(op, self._other(a), self._other(b))

    def __lt__(self, o):
        return self._compare("lt", self, o)

    def __le__(self, o):
        return self._compare("le", self, o)

    def __gt__(self, o):
        return self._compare("lt", o, self)

    def __ge__(self, o):
        return self._compare("le", o, self)


class Tracer:
    """The backend a law is traced with (see the module docstring).

    Parameters
    ----------
    literals : bool
        Float programs (``True``): plain Python numbers, comparisons, ``abs`` and ``where``
        are allowed and recorded. Fixed-point programs (``False``, the default): every
        constant must be named (``xp.constant``) so that it gets a type, and there are no
        comparisons or selections.
    """

    name = "traced"

    def __init__(self, literals: bool = False) -> None:
        self.literals = literals
        self.program = Program()
        self._memo: dict[tuple, Node] = {}
        self.parameters: dict[str, float] = {}
        self._local: set[int] = set()  # the instructions of closed loop bodies

    # -- recording
    def _emit(self, op: str, *args: Node, signal: str | None = None, **kw: Any) -> Node:
        key = (op, tuple(a.id for a in args), signal, kw.get("source"), kw.get("value"))
        if key in self._memo:
            return self._memo[key]
        if self._local and any(a.id in self._local for a in args):
            raise TraceError("a value computed inside an xp.repeat body was used after the "
                             "loop; return it in the carry")
        self.program.instructions.append(
            Instruction(op, tuple(a.id for a in args), signal, kw.get("source"), kw.get("value"))
        )
        node = Node(self, len(self.program.instructions) - 1)
        self._memo[key] = node
        return node

    def leaf(self, signal: str, source: tuple) -> Node:
        """A typed input: a measurement, a reference value, a parameter, a state entry."""
        return self._emit("leaf", signal=signal, source=source)

    def sample(self, signal: str, source: tuple) -> Node:
        """A real-valued input that reaches the law through the ADC (``measurement.*``)."""
        return self._emit("adc", self._emit("input", source=source), signal=signal)

    def literal(self, value: float) -> Node:
        return self._emit("lit", value=float(value))

    # -- the backend interface
    @staticmethod
    def function(fn):
        return fn

    def cast(self, value: Any, signal: str) -> Node:
        if not isinstance(value, Node):
            raise TraceError(f"xp.cast({value!r}, {signal!r}): only traced values can be cast")
        return self._emit("cast", value, signal=signal)

    def constant(self, value: Any, signal: str) -> Node:
        v = np.asarray(value, dtype=float)
        if v.ndim != 0:
            raise TraceError(f"law-internal constant {signal!r} must be a scalar")
        return self._emit("const", signal=signal, value=float(v))

    def parameter(self, name: str, value: float) -> Node:
        """A plant parameter (e.g. a wheelbase): a runtime input of the compiled program, so
        one kernel serves every value. ``name`` is its signal (``plant.<field>``)."""
        self.parameters[name] = float(value)
        return self._emit("leaf", signal=name, source=("h", name))

    def sqrt(self, a: Node) -> Node:
        return self._emit("sqrt", a)

    def _sincos(self, a: Node) -> Node:
        return self._emit("sincos", a)

    def cos(self, a: Node) -> Node:
        return self._emit("cos", self._sincos(a))

    def sin(self, a: Node) -> Node:
        return self._emit("sin", self._sincos(a))

    def atan2(self, y: Node, x: Node) -> Node:
        return self._emit("atan2", y, x)

    def wrap_angle(self, a: Node) -> Node:
        return self._emit("wrap", a)

    def abs(self, a: Node) -> Node:
        if not self.literals:
            raise TraceError("abs is not available in fixed-point laws")
        return self._emit("abs", a)

    def where(self, c: Node, a: Any, b: Any) -> Node:
        if not self.literals:
            raise TraceError("where is not available in fixed-point laws")
        return self._emit("select", c, c._other(a), c._other(b))

    def repeat(self, count: int, body: Any, carry: tuple) -> tuple:
        """``carry = body(carry)`` ``count`` times (see the module docstring): the body traced
        once as a loop in a float program; in a fixed-point program traced ``count`` times
        (unrolled: every cast needs its own counters' place in the parameter vector)."""
        count = _count(count)
        carry = tuple(carry)
        if not self.literals or not carry:
            for _ in range(count):
                carry = _carry(body(carry), len(carry))
            return carry
        init = [c if isinstance(c, Node) else self.literal(_number(c)) for c in carry]
        ins = self.program.instructions
        tag = len(ins)  # makes the carry leaves this loop's own
        leaves = tuple(self._emit("carry", source=("carry", tag, j)) for j in range(len(init)))
        start = len(ins)
        out = _carry(body(leaves), len(leaves))
        results = [o if isinstance(o, Node) else self.literal(_number(o)) for o in out]
        # the body's instructions that read the carry (directly or not) are the loop's
        variant = {c.id for c in leaves}
        for i in range(start, len(ins)):
            if ins[i].op in ("carry", "call", "out") or any(a in variant for a in ins[i].args):
                variant.add(i)
            elif ins[i].op == "loop":  # an inner loop reading the carry through its body
                inner = loop_source(ins[i])
                if any(a in variant for j in inner.body for a in ins[j].args):
                    variant.add(i)
        need = {r.id for r in results}
        body_ids: list[int] = []
        for i in range(len(ins) - 1, start - 1, -1):
            if i in need and i in variant:
                body_ids.append(i)
                need.update(ins[i].args)
        body_ids.reverse()
        local = set(body_ids)
        for i in body_ids:  # an inner loop's carry leaves and body are the loop's too
            if ins[i].op == "loop":
                inner = loop_source(ins[i])
                local.update(inner.carry, inner.body)
        # what the body reads from before the loop (or computes once), its results included
        captured = sorted(({a for i in body_ids for a in ins[i].args} | {r.id for r in results})
                          - local - variant)
        self._memo = {k: v for k, v in self._memo.items() if v.id not in variant}
        loop_id = len(ins)
        carried = tuple(range(loop_id + 1, loop_id + 1 + len(leaves)))
        src = LoopSource(count, tuple(c.id for c in leaves), tuple(body_ids),
                         tuple(r.id for r in results), carried)
        ins.append(Instruction("loop", tuple(c.id for c in init) + tuple(captured),
                               source=("loop", *(getattr(src, f) for f in
                                                 ("count", "carry", "body", "results",
                                                  "carried")))))
        loop = Node(self, loop_id)
        outs = tuple(self._emit("carried", loop, source=("carried", j))
                     for j in range(len(leaves)))
        assert tuple(o.id for o in outs) == carried
        self._local |= variant | local
        return outs

    def call(self, name: str, *args: Any) -> tuple[Node, ...]:
        """The outputs of the registered extern ``name`` on ``args``
        (:mod:`sdtrack.ir.externs`): one ``call`` instruction and one ``out`` per output.
        Float programs only: an extern computes in float64."""
        from sdtrack.ir.externs import get, no_fixed_form

        ext = get(name)
        if not self.literals:
            raise TraceError(no_fixed_form(ext))
        if len(args) != ext.n_in:
            raise TraceError(f"the extern {name!r} takes {ext.n_in} inputs, got {len(args)}")
        nodes = []
        for a in args:
            if isinstance(a, Node):
                nodes.append(a)
            elif isinstance(a, int | float) and not isinstance(a, bool):
                nodes.append(self.literal(float(a)))
            else:
                raise TraceError(f"the extern {name!r} takes traced values or numbers, got "
                                 f"{type(a).__name__}")
        node = self._emit("call", *nodes, source=("extern", name))
        return tuple(self._emit("out", node, source=("out", j)) for j in range(ext.n_out))


def _count(count: Any) -> int:
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 0:
        raise TraceError(f"xp.repeat: the trip count must be an integer >= 0 known when "
                         f"tracing, got {count!r}")
    return int(count)


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TraceError(f"xp.repeat: a carry entry must be a traced value or a number, got "
                         f"{type(v).__name__}")
    return float(v)


def _carry(out: Any, n: int) -> tuple:
    out = tuple(out)
    if len(out) != n:
        raise TraceError(f"xp.repeat: the body must return a carry of {n} values (the "
                         f"structure it was given), got {len(out)}")
    return out


def repeat(xp: Any, count: int, body: Any, carry: tuple) -> tuple:
    """``carry = body(carry)`` ``count`` times on the backend ``xp``.

    ``xp.repeat`` where the backend has one (:meth:`Tracer.repeat`: one loop in a float
    program), else a Python loop (numpy arrays: the same operations in the same order, hence
    the same values as the compiled loop).

    Parameters
    ----------
    xp : backend
    count : int
        Trips, >= 0, known when tracing.
    body : callable
        ``body(carry) -> carry``, a tuple of the same length (values or numbers).
    carry : tuple
        The values before the first trip.

    Returns
    -------
    tuple
        The carry after the last trip.
    """
    own = getattr(xp, "repeat", None)
    if own is not None:
        return own(count, body, carry)
    carry = tuple(carry)
    for _ in range(_count(count)):
        carry = _carry(body(carry), len(carry))
    return carry


@dataclass
class Layout:
    """Where each instruction's parameters sit in the parameter vector, and its type."""

    params: np.ndarray
    types: dict[int, tuple[int, int]]  # node id -> (integer bits incl. sign, fraction bits)
    slots: dict[int, list[int]]  # node id -> parameter indices


def _int_frac(t: NumericType) -> tuple[int, int]:
    return t.integer_bits, t.fraction_length


def _quant_params(t: NumericType) -> list[int]:
    return [rounding_code(t.rounding), t.word_length, int(t.signed), overflow_code(t.overflow)]


def propagate(program: Program, table: Any, signal_index: dict[str, int],
              iterations: int) -> Layout:
    """Types and parameters of every reachable instruction under ``table``.

    Parameters
    ----------
    program : Program
    table : mapping signal -> NumericType
    signal_index : mapping signal -> overflow counter slot
    iterations : int
        CORDIC iterations for sin/cos/atan2.
    """
    if not 1 <= iterations <= MAX_CORDIC_ITERATIONS:
        raise ParameterError(
            f"cordic_iterations must be an integer in [1, {MAX_CORDIC_ITERATIONS}], "
            f"got {iterations!r}"
        )
    params: list[int] = []
    types: dict[int, tuple[int, int]] = {}
    slots: dict[int, list[int]] = {}
    ins = program.instructions
    consumers: dict[int, list[str]] = {}
    for i in program.reachable():
        for a in ins[i].args:
            consumers.setdefault(a, []).append(ins[i].op)

    def put(i: int, values: list[int]) -> None:
        slots[i] = list(range(len(params), len(params) + len(values)))
        params.extend(int(v) for v in values)

    for i in program.reachable():
        inst = ins[i]
        op = inst.op
        if op in ("div", "sqrt"):
            if consumers.get(i) != ["cast"]:
                raise TraceError(
                    f"a {'division' if op == 'div' else 'square root'} must be cast directly "
                    "to a named signal in a fixed-point law"
                )
            continue  # fused into its cast
        if op == "input":
            continue  # a real value: only the ADC reads it
        if op == "adc":
            t = table[inst.signal]
            put(i, [t.fraction_length, *_quant_params(t), signal_index[inst.signal]])
            types[i] = _int_frac(t)
        elif op == "leaf":
            types[i] = _int_frac(table[inst.signal])
            put(i, [])
        elif op == "const":
            t = table[inst.signal]
            raw, _ = float_to_raw(inst.value, t)
            types[i] = _int_frac(t)
            put(i, [int(raw)])
        elif op in ("add", "sub"):
            (ia, fa), (ib, fb) = types[inst.args[0]], types[inst.args[1]]
            f = max(fa, fb)
            iw = max(ia, ib) + 1
            f -= max(0, iw + f - ACCUMULATOR_BITS)
            types[i] = (iw, f)
            put(i, [f - fa, f - fb])
        elif op == "mul":
            (ia, fa), (ib, fb) = types[inst.args[0]], types[inst.args[1]]
            excess = max(0, ia + fa + ib + fb - ACCUMULATOR_BITS)
            ra, rb = (excess + 1) // 2, excess // 2
            types[i] = (ia + ib, fa - ra + fb - rb)
            put(i, [-ra, -rb])
        elif op == "neg":
            ia, fa = types[inst.args[0]]
            types[i] = (ia + 1, fa)
            put(i, [])
        elif op == "cast":
            t = table[inst.signal]
            src = ins[inst.args[0]]
            q = _quant_params(t)
            slot = signal_index[inst.signal]
            if src.op == "div":
                (ia, fa), (ib, fb) = types[src.args[0]], types[src.args[1]]
                s = t.fraction_length - fa + fb
                s_num = max(s, 0)
                s_den = s_num - s
                if ia + fa + s_num > ACCUMULATOR_BITS:
                    s_num = ACCUMULATOR_BITS - ia - fa
                    s_den = s_num - s
                if ib + fb + s_den > ACCUMULATOR_BITS:
                    s_den = ACCUMULATOR_BITS - ib - fb
                    s_num = s + s_den
                put(i, [s_num, s_den, *q, slot])
            elif src.op == "sqrt":
                ia, fa = types[src.args[0]]
                s = 2 * t.fraction_length - fa
                used = min(s, ACCUMULATOR_BITS - ia - fa)
                if (s - used) % 2:
                    used -= 1
                up = (s - used) // 2
                nbits = max(1, min(31, math.ceil((ia + fa + used) / 2) + 1))
                put(i, [used, up, nbits, *q, slot])
            else:
                fa = types[inst.args[0]][1]
                put(i, [fa - t.fraction_length, *q, slot])
            types[i] = _int_frac(t)
        elif op == "sincos":
            ia, fa = types[inst.args[0]]
            put(i, [ANGLE_FRAC - fa, iterations])
            types[i] = (2, TRIG_FRAC)
        elif op in ("cos", "sin"):
            types[i] = (2, TRIG_FRAC)
            put(i, [])
        elif op == "atan2":
            (iy, fy), (ix, fx) = types[inst.args[0]], types[inst.args[1]]
            f = 30 - max(iy, ix)
            put(i, [f - fy, f - fx, iterations])
            types[i] = (3, ANGLE_FRAC)
        elif op == "wrap":
            ia, fa = types[inst.args[0]]
            two_pi = max(1, round(2 * math.pi * 2.0**fa))
            put(i, [round(math.pi * 2.0**fa), two_pi])
            types[i] = (ia, fa)
        elif op in ("call", "out", "carry", *LOOP_OPS):  # float programs only
            raise TraceError("an external function call or a loop has no fixed-point form")
        else:  # pragma: no cover - every op the Tracer emits is handled above
            raise TraceError(f"unknown instruction {op!r}")
    for o in program.outputs:
        if ins[o].op not in ("cast", "adc", "leaf"):
            raise TraceError("every output of a fixed-point law must be a named signal (a cast, "
                             "a measurement or a parameter)")
    return Layout(np.asarray(params, dtype=np.int64), types, slots)
