"""Straight-line Python from a traced program.

One emitter, two arithmetics:

``float``
    IEEE double precision through the primitives ``M`` (:mod:`sdtrack.engine.array_math`, on
    numpy arrays); casts and the ADC are the
    identity, or record the signal's range when ``record`` is set.
``fixed``
    raw int64 values through the integer primitives ``I`` (:mod:`sdtrack.fixed.intops`), with
    every type-dependent number read from the parameter vector ``P`` laid out by
    :func:`sdtrack.ir.trace.propagate`; nothing here depends on the type table.

An external function call (``xp.call``, :mod:`sdtrack.ir.externs`) is written as a call of
:func:`sdtrack.ir.externs.call` (``X.call``) on the batch, float programs only. A loop
(``xp.repeat``) is a Python ``for`` loop over its body's statements, the carry one tuple
assignment at the end of each trip.

The text depends on the program only, so it is the content the kernel cache is keyed by.
"""

from __future__ import annotations

from collections.abc import Mapping

from sdtrack.ir.trace import Layout, Program, TraceError, loop_source

_FLOAT_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<="}


def _leaf(source: tuple, param_index: Mapping[str, int], param_vector: str) -> str:
    kind, *idx = source
    if kind in ("h", "p"):  # a plant or law parameter, looked up by name
        return f"{param_vector}[{param_index[idx[0]]}]"
    if not idx:
        return kind
    if len(idx) == 1:
        return f"{kind}[{idx[0]}]"
    return f"{kind}[{', '.join(str(i) for i in idx)}]"


def _call(name: str, args: list[str], counter_index: Mapping[str, int] | None) -> str:
    """``X.call(name, cnt, slots, *args)``: the extern on the batch, its counts into the rows
    of ``cnt`` its counters have (none without ``counter_index``)."""
    from sdtrack.ir.externs import get

    ext = get(name)
    if ext.counters and counter_index is not None:
        slots = "(" + "".join(f"{counter_index[c]}, " for c in ext.counters) + ")"
        cnt = "cnt"
    else:
        slots, cnt = "()", "None"
    return f"X.call({name!r}, {cnt}, {slots}{''.join(f', {v}' for v in args)})"


def emit_function(
    program: Program,
    name: str,
    args: str,
    *,
    param_index: Mapping[str, int],
    signal_index: Mapping[str, int],
    layout: Layout | None = None,
    record: bool = False,
    returns: tuple[int, ...] | None = None,
    param_vector: str = "c",
    counter_index: Mapping[str, int] | None = None,
) -> list[str]:
    """The lines of ``def name(args): ...`` computing ``program``'s outputs.

    Parameters
    ----------
    program : Program
    name, args : str
        Function name and argument list.
    param_index : mapping
        Parameter name -> index in the parameter vector ``param_vector`` (default ``c``).
    signal_index : mapping
        Signal -> overflow counter (fixed) or range slot (record).
    layout : Layout, optional
        Given: the fixed-point program (parameters in ``P``). None: the float program.
    record : bool
        Float only: call ``M.record(value, cnt, slot)`` at every named signal.
    returns : tuple of int, optional
        How many outputs go in each returned tuple (default: one tuple of all).
    counter_index : mapping, optional
        Status counter -> row of ``cnt`` where an extern's counts go (float programs; None:
        the function has no ``cnt`` and its externs count nothing).
    """
    ins = program.instructions
    fixed = layout is not None
    lines = [f"def {name}({args}):"]
    alias: dict[int, str] = {}

    def ref(j: int) -> str:
        return alias.get(j, f"v{j}")

    def p(i: int, j: int) -> str:
        assert layout is not None
        return f"P[{layout.slots[i][j]}]"

    def typed_tail(i: int) -> str:
        """Fixed point: the quantization parameters, the counters and the counter slot."""
        *quant, slot = (p(i, j) for j in range(len(layout.slots[i])))
        return f"{', '.join(quant)}, cnt, {slot})"

    def named(i: int, value: str) -> str | None:
        """Float: a named signal is its value (recorded in ``record`` programs)."""
        if record:
            return f"M.record({value}, cnt, {signal_index[ins[i].signal]})"
        alias[i] = value
        return None

    pad = ["    "]  # the indentation of the current statement (deeper in a loop)
    for i in program.schedule():
        inst = ins[i]
        a = [ref(j) for j in inst.args]
        op = inst.op
        expr: str | None = None
        if op == "loop":
            src = loop_source(inst)
            lines += [f"{pad[-1]}v{c} = {a[j]}  # carry" for j, c in enumerate(src.carry)]
            lines.append(f"{pad[-1]}for _ in range({src.count}):")
            pad.append(pad[-1] + "    ")
            continue
        if op == "carried":
            src = loop_source(ins[inst.args[0]])
            if inst.source[1] == 0:  # the end of the body: the next trip's carry
                lines.append(f"{pad[-1]}{', '.join(f'v{c}' for c in src.carry)}, = "
                             f"{''.join(f'{ref(r)}, ' for r in src.results)}")
                pad.pop()
            alias[i] = f"v{src.carry[inst.source[1]]}"
            continue
        if op in ("input", "leaf"):
            expr = _leaf(inst.source, param_index, param_vector)
            if record and op == "leaf" and inst.signal:
                expr = f"M.record({expr}, cnt, {signal_index[inst.signal]})"
        elif op == "adc":
            expr = f"I.adc({a[0]}, {typed_tail(i)}" if fixed else named(i, a[0])
        elif op == "const":
            expr = p(i, 0) if fixed else repr(inst.value)
            if record:
                expr = f"M.record({expr}, cnt, {signal_index[inst.signal]})"
        elif op == "lit":
            expr = repr(inst.value)
        elif op in ("div", "sqrt") and fixed:
            continue  # fused into its cast
        elif op in ("add", "sub", "mul") and fixed:
            sym = _FLOAT_BINARY[op]
            expr = f"I.shl({a[0]}, {p(i, 0)}) {sym} I.shl({a[1]}, {p(i, 1)})"
        elif op in _FLOAT_BINARY:
            expr = f"{a[0]} {_FLOAT_BINARY[op]} {a[1]}"
        elif op == "neg":
            expr = f"-{a[0]}"
        elif op == "cast" and fixed:
            src = ins[inst.args[0]]
            if src.op == "div":
                x, y = (ref(j) for j in src.args)
                expr = f"I.div_cast({x}, {y}, {typed_tail(i)}"
            elif src.op == "sqrt":
                expr = f"I.sqrt_cast({ref(src.args[0])}, {typed_tail(i)}"
            else:
                expr = f"I.cast({a[0]}, {typed_tail(i)}"
        elif op == "cast":
            expr = named(i, a[0])
        elif op == "sincos":
            if fixed:
                expr = f"I.sincos({a[0]}, {p(i, 0)}, {p(i, 1)})"
            else:
                alias[i] = a[0]  # cos and sin below read the angle
        elif op in ("cos", "sin"):
            expr = (f"{a[0]}[{0 if op == 'cos' else 1}]" if fixed else f"M.{op}({a[0]})")
        elif op == "atan2":
            expr = (f"I.atan2({a[0]}, {a[1]}, {p(i, 0)}, {p(i, 1)}, {p(i, 2)})" if fixed
                    else f"M.atan2({a[0]}, {a[1]})")
        elif op == "wrap":
            expr = (f"I.wrap_angle_raw({a[0]}, {p(i, 0)}, {p(i, 1)})" if fixed
                    else f"M.wrap_angle({a[0]})")
        elif op in ("sqrt", "abs"):
            expr = f"M.{op}({a[0]})"
        elif op == "select":
            expr = f"M.select({a[0]}, {a[1]}, {a[2]})"
        elif op == "call":
            expr = _call(inst.source[1], a, None if record else counter_index)
        elif op == "out":
            alias[i] = f"{a[0]}[{inst.source[1]}]"
        else:  # pragma: no cover - every op the Tracer records is handled above
            raise TraceError(f"unknown instruction {op!r}")
        if expr is not None:
            comment = f"  # {inst.signal}" if inst.signal else ""
            lines.append(f"{pad[-1]}v{i} = {expr}{comment}")
    outs = [ref(o) for o in program.outputs]
    groups = returns or (len(outs),)
    parts, at = [], 0
    for g in groups:
        parts.append("(" + "".join(f"{o}, " for o in outs[at:at + g]) + ")")
        at += g
    lines.append(f"    return {', '.join(parts)}")
    return lines
