"""The C engine's float64 loop in *lane form*: the text :mod:`sdtrack.engine.c_kernel` compiles.

Every traced instruction is one short ``#pragma omp simd`` loop over the lanes of a block
(``v12[l] = v10[l] * v11[l]``), and every operation is IEEE arithmetic in the program's order
(``-ffp-contract=off``, no fast-math). For ``engine="c"`` ``sin``, ``cos`` and ``atan2`` are
calls of the C library's scalar functions, as in the reference engine: the states are its
bits, and a block is one loop (:data:`C_LANES`). For ``engine="c-vector"``
(:data:`VECTOR_DEFINES`) they are glibc's vector variants (libmvec), the loops of a batch
are taken :data:`LANES` at a time and the compiler turns the arithmetic into SIMD
instructions: more throughput on large batches (1.2x ``engine="c"`` on one core of a Zen 1
machine, ``benchmarks/bench_core.py``), accurate to 4 ulp instead of
libm's < 1, so the states differ from the other engines' in the last bits.
The loop around the law and the hold is the real C file ``engine/c/loop.c``, the C twin of
the one loop of :mod:`sdtrack.engine.codegen` (sampler, noise, law, saturation, hold,
metrics, timing faults), written once for float64 and fixed point (:mod:`sdtrack.engine.c_fixed`):
this module writes what it includes, the law as a state machine on ``law_state`` and the hold.
"""

from __future__ import annotations

from typing import Any

from sdtrack import __version__
from sdtrack.ir.columns import COLUMNS
from sdtrack.ir.emit_c import c_double, c_extern, extern_sources, loop_lines, wrap_angle_source
from sdtrack.ir.program import LoopProgram
from sdtrack.ir.trace import Program, TraceError

LANES = 8
"""Loops computed together (two AVX2 vectors of doubles per instruction)."""
FLAGS = ("-std=c99", "-O2", "-march=native", "-fopenmp-simd", "-fno-math-errno",
         "-ffp-contract=off", "-fPIC", "-shared")
"""``-O2``: as fast as ``-O3`` here (the ``omp simd`` loops vectorize either way), compiled
in a third of the time."""
LARGE_SOURCE = 75_000
"""Characters of kernel source beyond which GCC compiles a kernel with :data:`GCC_LARGE`.
The nominal loops of the shipped laws are 12-25 kB in one-lane form (25-50 kB in 8 lanes);
a lagged truth's semi-analytic hold (16 Gauss-Legendre nodes, each its own exponential)
makes 130-260 kB, the car's general SD law about 150 kB."""
C_LANES = 1
"""Loops per block of ``engine="c"`` (scalar C library): one. With scalar ``sin``, ``cos``
and ``atan2`` calls between them, 8-lane blocks vectorized little of the arithmetic, and
their lane arrays (a value's 8 lanes per instruction) cost cache and compile time: on a
2-core Zen 1 machine, 1 and 8 lanes gave the same bits, and one lane compiled the paper's
SD and CT+Hold loops in 0.57 s and 0.49 s against 1.54 s and 1.22 s, ran 2000 loops as fast
(SD, 2.86e6 against 2.83e6 trajectory-steps/s) or faster (CT+Hold, 7.2e6 against 4.2e6), and
a 10 ms lag truth's loop (1375 instructions in its hold) compiled in 1.5 s against 13.1 s
and ran 1000 loops in 0.20 s against 0.39 s (one measurement each)."""


GCC_LARGE = ("--param=sccvn-max-alias-queries-per-access=50",)
"""For a large kernel under GCC: value numbering asks at most 50 alias queries per memory
access (GCC's default is 1000). Its alias walk over the kernel's thousands of small lane
arrays (each distinct, so the answers are easy and the code the same) was most of ``-O2``'s
time on 8-lane kernels: the paper's law on a 10 ms lag truth compiled in 8.5 s against 24 s
on a 2-core machine, the same bits, and its loop ran as fast (one measurement, B = 1000)."""


def flags_for(source: str) -> tuple[str, ...]:
    """The compiler flags of a kernel of this source: :data:`FLAGS`, with :data:`GCC_LARGE`
    for GCC beyond :data:`LARGE_SOURCE` characters."""
    from sdtrack.engine.c_build import is_gcc

    return FLAGS + GCC_LARGE if len(source) > LARGE_SOURCE and is_gcc() else FLAGS


VECTOR_DEFINES = ("-D__FAST_MATH__",)
"""For ``engine="c-vector"``: glibc declares the vector variants of ``sin``, ``cos`` and
``atan2`` (libmvec) under ``__FAST_MATH__`` only; the macro changes declarations, not the
arithmetic (no ``-ffast-math``)."""
if COLUMNS != ("interval", "remaining", "fresh", "offset", "d1", "d2", "run", "pre", "apply",
               "delay", "grid"):  # the TM_* indices of engine/c/loop.c
    raise ImportError("engine/c/loop.c's timing columns differ from sdtrack.run.timing")
_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<="}


def _lanes(program: Program, read: Any, outputs: list[str], width: int = LANES,
           counter_slot: dict[str, int] | None = None) -> list[str]:
    """``program`` in lane form: one loop over the lanes per instruction. ``read(source)``
    gives the lane expression of a leaf; ``outputs[i]`` the lane lvalue of output ``i``;
    ``counter_slot`` the row of ``SN->c`` each status counter an extern counts adds to
    (None: the hold, which counts nothing). In the law's programs an extern is not called
    again on a block's padding lanes (``b[l]`` repeating the last loop): they take the
    lane before's outputs, so a batch of one loop in 8-lane blocks solves once."""
    ins = program.instructions
    lines: list[str] = []
    expr: dict[int, str] = {}  # node -> lane expression (with [l])

    def loop(target: str, value: str) -> None:
        # omp simd keeps the loop a loop (not unrolled into scalars) for the vectorizer
        lines.append("#pragma omp simd")
        lines.append(f"    for (l = 0; l < {width}; l++) {target}[l] = {value};")

    for i in program.schedule():
        inst = ins[i]
        op = inst.op
        if op in ("loop", "carried"):  # xp.repeat: a C loop around its body's lines
            lines += loop_lines(ins, i, expr, width)
            continue
        a = [expr[j] for j in inst.args] if op not in ("cos", "sin") else []
        if op in ("input", "leaf"):
            expr[i] = read(inst.source)
            continue
        if op in ("adc", "cast"):
            expr[i] = a[0]
            continue
        if op in ("const", "lit"):
            expr[i] = c_double(inst.value)
            continue
        if op == "sincos":
            expr[i] = a[0]
            continue
        if op == "call":  # an extern's C symbol, lane by lane (refused without one)
            ext = c_extern(inst.source[1])
            args = ", ".join(a) or "0.0"
            n_all = ext.n_out + len(ext.counters)
            lines += [f"    double v{i}[{ext.n_out}][{width}];",
                      f"    for (l = 0; l < {width}; l++) {{",
                      *(["        if (l > 0 && b[l] == b[l - 1]) { /* a padding lane */",
                         f"            for (int j_ = 0; j_ < {ext.n_out}; j_++) "
                         f"v{i}[j_][l] = v{i}[j_][l - 1];",
                         "            continue;",
                         "        }"] if counter_slot is not None and width > 1 else []),
                      "        {",
                      f"        const double in_[] = {{{args}}};",
                      f"        double out_[{n_all}];",
                      f"        {ext.c_symbol}(in_, out_);",
                      f"        for (int j_ = 0; j_ < {ext.n_out}; j_++) v{i}[j_][l] = out_[j_];",
                      *(f"        SN->c[{counter_slot[c]}][l] += (int64_t)out_[{ext.n_out + j}];"
                        for j, c in enumerate(ext.counters) if counter_slot is not None),
                      "        }",
                      "    }"]
            expr[i] = f"v{i}"
            continue
        if op == "out":
            expr[i] = f"{a[0]}[{inst.source[1]}][l]"
            continue
        ctype = "long long" if op in ("lt", "le") else "double"
        lines.append(f"    {ctype} v{i}[{width}];")
        if op in _BINARY:
            value = f"{a[0]} {_BINARY[op]} {a[1]}"
        elif op == "neg":
            value = f"-{a[0]}"
        elif op == "sin":
            value = f"sin({expr[inst.args[0]]})"
        elif op == "cos":  # + 0.0: cos is even, and it keeps gcc from fusing sin and cos
            value = f"cos({expr[inst.args[0]]} + 0.0)"  # into a scalar sincos call
        elif op == "sqrt":
            value = f"sqrt({a[0]})"
        elif op == "atan2":
            value = f"atan2({a[0]}, {a[1]})"
        elif op == "wrap":
            value = f"sd_wrap_angle({a[0]})"
        elif op == "abs":
            value = f"fabs({a[0]})"
        elif op == "select":
            value = f"{a[0]} ? {a[1]} : {a[2]}"
        else:
            raise TraceError(f"the C engine cannot write the instruction {op!r}")
        loop(f"v{i}", value)
        expr[i] = f"v{i}[l]"
    for target, o in zip(outputs, program.outputs, strict=True):
        lines.append(f"    for (l = 0; l < {width}; l++) {target} = {expr[o]};")
    return lines


def _law_read(lp: LoopProgram):
    index = lp.param_index

    def read(source: tuple) -> str:
        kind, *idx = source
        if kind == "y":
            return f"Y[{idx[0]}][l]"
        if kind == "rk":
            return f"RK[{idx[0] * 2 + idx[1]}][l]"
        if kind == "rk1":
            return f"RK1[{idx[0] * 2 + idx[1]}][l]"
        if kind == "s":
            return f"S->v[{idx[0]}][l]"
        if kind in ("p", "h"):
            return f"P[{index[idx[0]]}][l]"
        if kind == "ti":
            return f"TI[{idx[0]}][l]"
        raise TraceError(f"the C engine cannot read {source!r}")

    return read


def _hold_read(lp: LoopProgram):
    index = {name: i for i, (name, _) in enumerate(lp.hold_params)}

    def read(source: tuple) -> str:
        kind, *idx = source
        if kind == "x":
            return f"X[{idx[0]}][l]"
        if kind == "u":
            return f"UA[{idx[0]}][l]"
        if kind == "tau":
            return "TAU[l]"
        if kind == "h":
            return f"H->v[{index[idx[0]]}][l]"
        raise TraceError(f"the C engine cannot read {source!r}")

    return read


def kernel_source(lp: LoopProgram, vector: bool = False) -> str:
    """The C text of ``lp``'s loop (float programs only): the law and the hold in lane form,
    followed by the one loop of ``engine/c/loop.c``, and ``engine/c/loop_export.c``. A batch
    runs one loop at a time (:data:`C_LANES`) with the scalar C library, in blocks of
    :data:`LANES` loops with libmvec (``vector``; the last block partly filled)."""
    if lp.fixed:
        raise TraceError("the C engine runs float64 programs")
    if lp.hold is None:
        raise TraceError("the plant's hold step cannot be traced: write its vector_field(xp) "
                         "against xp to compile it")
    widths = (LANES,) if vector else (C_LANES,)
    lines = [
        f"/* Generated by sdtrack {__version__}: the C engine's loop. Do not edit. */",
        "#include <math.h>",
        "#include <stdint.h>",
        "#include <string.h>",
        "",
        *wrap_angle_source(),
        "",
        *extern_sources(lp.init, lp.step, lp.hold),
        *loop_defines(lp, "double", "double"),
    ]
    for width in widths:
        lines += [*unit_begin(width), *_unit_lines(lp, width), *unit_end()]
    lines += export_lines(widths)
    return "\n".join(lines) + "\n"


LOOP_FILES = ("loop.h", "loop.c", "loop_export.c", "lane_hold.c", "fixed_law.c")
"""The packaged C files of the one loop (``engine/c``), included by the kernels: the loop
itself, the scalar hold over lanes and the fixed-point law."""


def kernel_libraries(lp: LoopProgram) -> tuple[Any, ...]:
    """The shared libraries a kernel of ``lp`` links: those of its externs that define
    their C symbol in one (``Extern.c_library``), each built once into the kernel cache."""
    from sdtrack.ir.externs import get as get_extern

    libs: list[Any] = []
    for name in lp.externs:
        make = get_extern(name).c_library
        lib = None if make is None else make()
        if lib is not None and lib not in libs:
            libs.append(lib)
    return tuple(libs)


def loop_defines(lp: LoopProgram, ref_t: str, par_t: str) -> list[str]:
    """The sizes and types ``engine/c/loop.c`` reads, for ``lp``."""
    truth = [f"#define N_Y {lp.n_measured}", "#define MEAS(j) (j)"]
    if lp.measure:  # a truth plant apart from the law's model: the law samples its states
        truth = [f"#define N_Y {lp.n_measured}",
                 f"static const int sample_index[N_Y] = {{{', '.join(map(str, lp.measure))}}};",
                 "#define MEAS(j) sample_index[j]"]
    preview = ([f"#define N_REF {8 + lp.n_preview} /* z_d to z_d(3), then the preview */"]
               if lp.n_preview else [])
    return [*preview, '#include "loop.h"', f"#define N_X {lp.n_states}",
            f"#define N_U {lp.n_inputs}",
            *truth,
            f"#define N_P {max(len(lp.param_names), 1)}", f"#define SPEED {lp.speed_index}",
            f"#define POS_X {lp.position_index[0]}", f"#define POS_Y {lp.position_index[1]}",
            f"#define REF_T {ref_t}",
            f"#define PAR_T {par_t}", ""]


def unit_begin(width: int) -> list[str]:
    """The macros of one block width, before its law, hold and ``#include "loop.c"``."""
    return [f"/* ---- blocks of {width} lane(s) ---- */", f"#define W {width}",
            f"#define UNIT(name) name##_{width}", f"#define law_state law_state_{width}", ""]


def unit_end() -> list[str]:
    """The loop of one block width, and its macros undone."""
    return ['#include "loop.c"', "#undef law_state", "#undef UNIT", "#undef W", ""]


def export_lines(widths: tuple[int, ...]) -> list[str]:
    """``sdtrack_kernel`` over blocks of the widest width, the rest one by one."""
    lines = [f"#define KERNEL_FULL kernel_block_{widths[0]}",
             f"#define KERNEL_FULL_W {widths[0]}"]
    if len(widths) > 1:
        lines.append(f"#define KERNEL_TAIL kernel_block_{widths[-1]}")
    return [*lines, '#include "loop_export.c"']


def hold_par_lines(n_hp: int) -> list[str]:
    """``UNIT(hold_par)`` of ``engine/c/loop.c`` as the lanes' values of the hold's ``n_hp``
    parameters, loaded once per block from each loop's row (``hs = 0``: the one shared row;
    the values, hence the bits, are the same either way)."""
    load = (["    int l, j;", f"    for (j = 0; j < {n_hp}; j++)",
             "        for (l = 0; l < W; l++) H->v[j][l] = hp[b[l] * hs + j];"] if n_hp
            else ["    memset(H, 0, sizeof *H); /* no parameters: its one padding row */",
                  "    (void)hp; (void)hs; (void)b;"])
    return [f"typedef struct {{ double v[{max(n_hp, 1)}][W]; }} UNIT(hold_par);",
            "",
            "static void UNIT(hold_load)(const double *hp, int64_t hs, const int64_t b[W],",
            "                            UNIT(hold_par) *H)",
            "{",
            *load,
            "}",
            ""]


def _unit_lines(lp: LoopProgram, W: int) -> list[str]:
    """The law (a state machine on ``law_state``) and the hold for blocks of ``W`` lanes, as
    ``engine/c/loop.c`` calls them."""
    ns = max(lp.n_state, 1)
    nc = len(lp.counters)
    slot = {c: j for j, c in enumerate(lp.counters)}
    n_rows = len(lp.signals) + nc  # the counts array's columns: signals, then counters
    state_type = (f"typedef struct {{ double v[{ns}][W]; int64_t c[{nc}][W]; }} law_state;"
                  if nc else f"typedef struct {{ double v[{ns}][W]; }} law_state;")
    head = ("static void UNIT(law_counts)(law_state *SN, int64_t *counts, const int64_t b[W], "
            "int nl)")
    counts = ([head, "{", "    int l, j;", "    for (l = 0; l < nl; l++)",
               f"        for (j = 0; j < {nc}; j++) "
               f"counts[b[l] * {n_rows} + {len(lp.signals)} + j] += SN->c[j][l];",
               "    memset(SN->c, 0, sizeof SN->c);", "}"] if nc else
              [head, "{", "    (void)SN; (void)counts; (void)b; (void)nl; /* it counts nothing */",
               "}"])
    law_args = ("const double Y[N_Y][W], const double RK[N_REF][W], const double RK1[N_REF][W], "
                "const double P[N_P][W]")
    outs = [f"UN[{j}][l]" for j in range(lp.n_inputs)] + [f"SN->v[{j}][l]"
                                                          for j in range(lp.n_state)]
    return [
        state_type,
        "",
        f"static void UNIT(law_init)({law_args},",
        "                            const double TI[N_TM][W], law_state *SN, double UN[N_U][W],",
        "                            const void *ctx, const int64_t b[W], int64_t k)",
        "{",
        "    int l;",
        "    memset(SN, 0, sizeof *SN);",
        *_lanes(lp.init, _law_read(lp), outs, W, slot),
        "    (void)Y; (void)RK; (void)RK1; (void)P; (void)TI; (void)ctx; (void)b; (void)k;",
        "}",
        "",
        f"static void UNIT(law_step)({law_args},",
        "                            const law_state *S, const double TI[N_TM][W], law_state *SN,",
        "                            double UN[N_U][W], const void *ctx, const int64_t b[W],",
        "                            int64_t k)",
        "{",
        "    int l;",
        *(["    memset(SN, 0, sizeof *SN); /* no state: its one padding row */"]
          if lp.n_state == 0 else []),
        *(["    memset(SN->c, 0, sizeof SN->c); /* this step's counts */"]
          if nc and lp.n_state else []),
        *_lanes(lp.step, _law_read(lp), outs, W, slot),
        "    (void)Y; (void)RK; (void)RK1; (void)P; (void)S; (void)TI; (void)SN; (void)ctx;",
        "    (void)b; (void)k;",
        "}",
        "",
        "static void UNIT(law_keep)(const int ran[W], const law_state *SN, law_state *S)",
        "{",
        "    int l, j;",
        f"    for (j = 0; j < {ns}; j++)",
        "        for (l = 0; l < W; l++) S->v[j][l] = ran[l] ? SN->v[j][l] : S->v[j][l];",
        "}",
        "",
        *counts,

        "",
        *hold_par_lines(len(lp.hold_params)),
        "static void UNIT(hold)(double X[N_X][W], const double UA[N_U][W], const double TAU[W],",
        "                       const UNIT(hold_par) *H)",
        "{",
        "    int l;",
        "    double XN[N_X][W]; /* X is read until the last instruction */",
        *_lanes(lp.hold, _hold_read(lp), [f"XN[{j}][l]" for j in range(lp.n_states)], W),
        "    memcpy(X, XN, sizeof XN);",
        "    (void)H; (void)TAU; (void)UA;",
        "}",
        "",
    ]
