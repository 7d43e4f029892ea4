"""The C engine's float64 loop in *lane form*: the text :mod:`sdtrack.engine.c_kernel` compiles.

The loops of a batch are taken :data:`LANES` at a time, every traced instruction is one short
``#pragma omp simd`` loop over the lanes (``v12[l] = v10[l] * v11[l]``), and the compiler turns
the arithmetic into SIMD instructions. Every operation is IEEE arithmetic in the program's
order (``-ffp-contract=off``, no fast-math). For ``engine="c"`` ``sin``, ``cos`` and
``atan2`` are calls of the C library's scalar functions, as in the reference engine: the
states are its bits. For ``engine="c-vector"`` (:data:`VECTOR_DEFINES`) they are
glibc's vector variants (libmvec): about twice the throughput on large batches, accurate to
4 ulp instead of libm's < 1, so the states differ from the other engines' in the last bits.
:func:`kernel_source`'s ``sdtrack_kernel`` is the C twin of the one loop of
:mod:`sdtrack.engine.codegen` (sampler, noise, law, saturation, hold, metrics).
"""

from __future__ import annotations

import re
from typing import Any

from sdtrack import __version__
from sdtrack.arith.trace import Program, TraceError
from sdtrack.codegen.emit_c import c_double, wrap_angle_source
from sdtrack.engine.program import LoopProgram
from sdtrack.timing import COLUMNS

LANES = 8
"""Loops computed together (two AVX2 vectors of doubles per instruction)."""
FLAGS = ("-std=c99", "-O2", "-march=native", "-fopenmp-simd", "-fno-math-errno",
         "-ffp-contract=off", "-fPIC", "-shared")
"""``-O2``: as fast as ``-O3`` here (the ``omp simd`` loops vectorize either way), compiled
in a third of the time."""
VECTOR_DEFINES = ("-D__FAST_MATH__",)
"""For ``engine="c-vector"``: glibc declares the vector variants of ``sin``, ``cos`` and
``atan2`` (libmvec) under ``__FAST_MATH__`` only; the macro changes declarations, not the
arithmetic (no ``-ffast-math``)."""
_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<="}


def _lanes(program: Program, read: Any, outputs: list[str], width: int = LANES) -> list[str]:
    """``program`` in lane form: one loop over the lanes per instruction. ``read(source)``
    gives the lane expression of a leaf; ``outputs[i]`` the lane lvalue of output ``i``."""
    ins = program.instructions
    lines: list[str] = []
    expr: dict[int, str] = {}  # node -> lane expression (with [l])

    def loop(target: str, value: str) -> None:
        # omp simd keeps the loop a loop (not unrolled into scalars) for the vectorizer
        lines.append("#pragma omp simd")
        lines.append(f"    for (l = 0; l < {width}; l++) {target}[l] = {value};")

    for i in program.reachable():
        inst = ins[i]
        op = inst.op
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
            return f"S[{idx[0]}][l]"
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
            return f"hp[{index[idx[0]]}]"
        raise TraceError(f"the C engine cannot read {source!r}")

    return read


def kernel_source(lp: LoopProgram, vector: bool = False) -> str:
    """The C text of ``lp``'s loop (float programs only). A batch runs in blocks of
    :data:`LANES` loops; with the scalar C library (not ``vector``) its last ``B mod LANES``
    loops run one at a time (the same bits: lanes are independent and the functions scalar),
    so that a small batch does not pay for 8 lanes."""
    if lp.fixed:
        raise TraceError("the C engine runs float64 programs")
    if lp.hold is None:
        raise TraceError("the plant's hold step cannot be traced: write its vector_field(xp) "
                         "against xp to compile it")
    n, p, ns, npar = lp.n_states, lp.n_inputs, max(lp.n_state, 1), max(len(lp.param_names), 1)
    widths = (LANES,) if vector else (LANES, 1)
    lines = [
        f"/* Generated by sdtrack {__version__}: the C engine's loop. Do not edit. */",
        "#include <math.h>",
        "#include <stdint.h>",
        "#include <string.h>",
        "",
        *wrap_angle_source(),
        "",
        *track_lines(),
        "",
    ]
    for width in widths:
        lines += _renamed(_unit_lines(lp, width, n, p, ns, npar), width)
    lines += _export_lines(widths)
    return "\n".join(lines) + "\n"


_UNIT_FUNCTIONS = ("law_init", "law_step", "hold", "load_rows", "timed_block", "kernel_block")


def _renamed(lines: list[str], width: int) -> list[str]:
    """``lines`` with the unit's functions named for ``width`` (``hold_8``, ``hold_1``)."""
    pattern = re.compile(r"\b(" + "|".join(_UNIT_FUNCTIONS) + r")\(")
    return [pattern.sub(lambda m: f"{m.group(1)}_{width}(", line) for line in lines]


def _unit_lines(lp: LoopProgram, W: int, n: int, p: int, ns: int, npar: int) -> list[str]:
    """The law, the hold, the timed and the nominal loop for blocks of ``W`` lanes."""
    nc = len(COLUMNS)
    law_args = (f"const double Y[{n}][{W}], const double RK[8][{W}], const double RK1[8][{W}], "
                f"const double P[{npar}][{W}], const double S[{ns}][{W}], "
                f"const double TI[{nc}][{W}], double SN[{ns}][{W}], double UN[{p}][{W}]")
    outs = [f"UN[{j}][l]" for j in range(p)] + [f"SN[{j}][l]" for j in range(lp.n_state)]
    return [
        f"static void law_init(const double Y[{n}][{W}], const double RK[8][{W}], "
        f"const double RK1[8][{W}],",
        f"                     const double P[{npar}][{W}], const double TI[{nc}][{W}], "
        f"double SN[{ns}][{W}],",
        f"                     double UN[{p}][{W}])",
        "{",
        "    int l;",
        *_lanes(lp.init, _law_read(lp), outs, W),
        "    (void)Y; (void)RK; (void)RK1; (void)P; (void)TI; (void)SN;",
        "}",
        "",
        f"static void law_step({law_args})",
        "{",
        "    int l;",
        *_lanes(lp.step, _law_read(lp), outs, W),
        "    (void)Y; (void)RK; (void)RK1; (void)P; (void)S; (void)TI; (void)SN;",
        "}",
        "",
        f"static void hold(double X[{n}][{W}], const double UA[{p}][{W}], "
        f"const double TAU[{W}], const double *hp)",
        "{",
        "    int l;",
        f"    double XN[{n}][{W}]; /* X is read until the last instruction */",
        *_lanes(lp.hold, _hold_read(lp), [f"XN[{j}][l]" for j in range(n)], W),
        "    memcpy(X, XN, sizeof XN);",
        "    (void)hp; (void)TAU; (void)UA;",
        "}",
        "",
        *_timed_lines(lp, n, p, ns, W),
        "",
        *_driver_lines(lp, n, p, ns, W),
        "",
    ]


def _export_lines(widths: tuple[int, ...]) -> list[str]:
    """``sdtrack_kernel``: the batch in blocks of the widest unit, the rest one by one."""
    args = ("n_steps, x0, ref, n_ref, ref_pos, par, n_par, hp, lim, n_lim, noise, noisy, "
            "period, states, inputs, keep, acc, track, steady_k, tm, n_tm, timed, xs")
    full = f"n_loops - n_loops % {LANES}" if len(widths) > 1 else "n_loops"
    lines = [
        "/* Every loop of the batch. states (B, N+1, n) and inputs (B, N, p) are written when",
        " * keep != 0; acc (B, 5 + p) is folded when track != 0; tm (n_tm, N+1, columns) is",
        " * followed when timed != 0, the states at the sample instants written to xs if given. */",
        "void sdtrack_kernel(int64_t n_loops, int64_t n_steps, const double *x0,",
        "                    const double *ref, int64_t n_ref, const double *ref_pos,",
        "                    const double *par, int64_t n_par, const double *hp,",
        "                    const double *lim, int64_t n_lim, const double *noise, int64_t noisy,",
        "                    double period, double *states, double *inputs, int64_t keep,",
        "                    double *acc, int64_t track, int64_t steady_k, const double *tm,",
        "                    int64_t n_tm, int64_t timed, double *xs)",
        "{",
        f"    const int64_t full = {full};",
        f"    kernel_block_{LANES}(0, full, {args});",
    ]
    if len(widths) > 1:
        lines.append(f"    kernel_block_1(full, n_loops, {args});")
    return [*lines, "}"]


def track_lines() -> list[str]:
    """The metrics-only accumulators (the C twins of ``scalar_math.track_state`` and
    ``track_input``)."""
    return [
        "static void track_state(double *acc, double x1, double x2, double speed,",
        "                        const double *z, int64_t k, int64_t steady_k)",
        "{",
        "    const double dx = x1 - z[2 * k], dy = x2 - z[2 * k + 1];",
        "    double e = sqrt(dx * dx + dy * dy);",
        "    if (isnan(e) || isinf(e)) {",
        "        e = INFINITY;",
        "        acc[4] = 1.0;",
        "    }",
        "    acc[0] += e * e;",
        "    if (k >= steady_k && e > acc[1]) {",
        "        acc[1] = e;",
        "    }",
        "    acc[2] = e;",
        "    if (isnan(speed) || isinf(speed)) {",
        "        speed = -INFINITY;",
        "        acc[4] = 1.0;",
        "    }",
        "    if (speed < acc[3]) {",
        "        acc[3] = speed;",
        "    }",
        "}",
        "",
        "static void track_input(double *acc, int j, double u)",
        "{",
        "    double a = fabs(u);",
        "    if (isnan(a)) {",
        "        a = INFINITY;",
        "    }",
        "    if (a > acc[5 + j]) {",
        "        acc[5 + j] = a;",
        "    }",
        "}",
    ]


def _timed_lines(lp: LoopProgram, n: int, p: int, ns: int, W: int) -> list[str]:
    """``timed_block``: one block of lanes under their timing tables, the C twin of the
    timed loop of :func:`sdtrack.engine.codegen._timed_lines` (the same holds, in the same
    order, the same selections, the grid instants written by the same test)."""
    nc = len(COLUMNS)
    c = {name: j for j, name in enumerate(COLUMNS)}
    speed = lp.speed_index
    pre, fresh, run, d1, d2 = (f"TK[{c[k]}][l]" for k in ("pre", "fresh", "run", "d1", "d2"))
    apply, off, grid = f"TK[{c['apply']}][l]", f"TK[{c['offset']}][l]", f"TK[{c['grid']}][l]"

    def each(body: str, m: int) -> list[str]:
        return [f"        for (j = 0; j < {m}; j++)", f"            for (l = 0; l < {W}; l++) "
                + body]

    def put(g: str, inside: str, ind: str) -> list[str]:
        """``X[g] = XT`` and its metrics, for the lanes where ``inside``."""
        return [
            f"{ind}for (l = 0; l < nl; l++) {{",
            f"{ind}    if (!({inside})) continue;",
            f"{ind}    if (keep)",
            f"{ind}        for (j = 0; j < {n}; j++) states[(b[l] * (n_steps + 1) + {g}) * {n}"
            " + j] = XT[j][l];",
            f"{ind}    if (track)",
            f"{ind}        track_state(acc + b[l] * {5 + p}, XT[0][l], XT[1][l], XT[{speed}][l],",
            f"{ind}                    ref_pos + rr[l] * (n_steps + 1) * 2, {g}, steady_k);",
            f"{ind}}}",
        ]

    def sample_state(k: str) -> list[str]:
        return [
            "    if (xs)",
            "        for (l = 0; l < nl; l++)",
            f"            for (j = 0; j < {n}; j++) xs[(b[l] * (n_steps + 1) + {k}) * {n} + j] "
            "= X[j][l];",
        ]

    clip = "-L[j][l] > UN[j][l] ? -L[j][l] : UN[j][l]"
    next_off = f"tm[(tr[l] * (n_steps + 1) + k + 1) * {nc} + {c['offset']}]"
    return [
        "static void load_rows(const double *tab, const int64_t *row, int64_t n_steps, int64_t k,",
        f"                      int width, double out[][{W}])",
        "{",
        "    int l, j;",
        f"    for (l = 0; l < {W}; l++)",
        "        for (j = 0; j < width; j++) out[j][l] = tab[(row[l] * (n_steps + 1) + k) * width "
        "+ j];",
        "}",
        "",
        "/* One block of lanes under its timing tables tm (n_tm, N+1, columns): the timed loop. */",
        f"static void timed_block(int nl, const int64_t b[{W}], const int64_t rr[{W}],",
        f"                        const int64_t tr[{W}], int64_t n_steps, double X[{n}][{W}],",
        f"                        const double P[][{W}], const double L[{p}][{W}],",
        "                        const double *ref, const double *ref_pos, const double *noise,",
        "                        int64_t noisy, double period, const double *hp, const double *tm,",
        "                        double *states, double *inputs, int64_t keep, double *acc,",
        "                        int64_t track, int64_t steady_k, double *xs)",
        "{",
        f"    double Y[{n}][{W}], S[{ns}][{W}], SN[{ns}][{W}], UN[{p}][{W}], Q[{p}][{W}];",
        f"    double A[{p}][{W}], AA[{p}][{W}], AT[{p}][{W}], XA[{n}][{W}], XB[{n}][{W}];",
        f"    double XT[{n}][{W}], RK[8][{W}], RK1[8][{W}], TK[{nc}][{W}], TT[{W}], TF[{W}];",
        f"    int64_t glo[{W}], g0[{W}], k, g, gmin;",
        f"    int ins[{W}], mg = 0, m, l, j;",
        "    load_rows(ref, rr, n_steps, 0, 8, RK);",
        "    load_rows(ref, rr, n_steps, 1, 8, RK1);",
        f"    load_rows(tm, tr, n_steps, 0, {nc}, TK);",
        f"    for (j = 0; j < {n}; j++)",
        f"        for (l = 0; l < {W}; l++)",
        f"            Y[j][l] = noisy ? X[j][l] + noise[b[l] * (n_steps + 1) * {n} + j] : "
        "X[j][l];",
        "    law_init(Y, RK, RK1, P, TK, SN, UN);",
        "    memcpy(S, SN, sizeof S);",
        f"    for (j = 0; j < {p}; j++)",
        f"        for (l = 0; l < {W}; l++) {{",
        f"            const double mm = {clip};",
        "            Q[j][l] = L[j][l] < mm ? L[j][l] : mm; /* the pending output */",
        "            A[j][l] = Q[j][l]; /* the applied input: U_0 until the first actuation */",
        "        }",
        f"    for (l = 0; l < {W}; l++) {{ /* grid instants one step may hold; the next one */",
        f"        if ((int){grid} > mg) mg = (int){grid};",
        "        glo[l] = 1;",
        "    }",
        "    for (k = 0; k < n_steps; k++) {",
        f"        load_rows(tm, tr, n_steps, k, {nc}, TK);",
        "        if (k > 0) {",
        "            load_rows(ref, rr, n_steps, k, 8, RK);",
        "            load_rows(ref, rr, n_steps, k + 1, 8, RK1);",
        f"            for (j = 0; j < {p}; j++)",
        f"                for (l = 0; l < {W}; l++) A[j][l] = {pre} > 0.5 ? Q[j][l] : A[j][l];",
        f"            for (j = 0; j < {n}; j++)",
        f"                for (l = 0; l < {W}; l++) {{",
        f"                    const double yn = noisy ? X[j][l] + noise[(b[l] * (n_steps + 1) + k)"
        f" * {n} + j] : X[j][l];",
        f"                    Y[j][l] = {fresh} > 0.5 ? yn : Y[j][l];",
        "                }",
        "            law_step(Y, RK, RK1, P, S, TK, SN, UN);",
        f"            for (l = 0; l < {W}; l++) {{",
        f"                const int ran = {run} > 0.5;",
        f"                for (j = 0; j < {ns}; j++) S[j][l] = ran ? SN[j][l] : S[j][l];",
        f"                for (j = 0; j < {p}; j++) {{",
        f"                    const double mm = {clip};",
        "                    const double qn = L[j][l] < mm ? L[j][l] : mm;",
        "                    Q[j][l] = ran ? qn : Q[j][l];",
        "                }",
        "            }",
        "        }",
        *("    " + line for line in sample_state("k")),
        "        memcpy(XA, X, sizeof XA);",
        "        memcpy(AA, A, sizeof AA);",
        f"        for (l = 0; l < {W}; l++) TT[l] = {d1};",
        "        hold(X, A, TT, hp);",
        "        memcpy(XB, X, sizeof XB);",
        *each(f"A[j][l] = {apply} > 0.5 ? Q[j][l] : A[j][l];", p),
        f"        for (l = 0; l < {W}; l++) TT[l] = {d2};",
        "        hold(X, A, TT, hp);",
        "        memcpy(g0, glo, sizeof g0);",
        "        for (m = 0; m < mg; m++) { /* the grid instants in [s_k, s_{k+1}) */",
        f"            for (l = 0; l < {W}; l++) {{",
        "                const int64_t gl = g0[l] + m;",
        f"                const double tau = (double)(gl - k) * period - {off};",
        f"                const int inb = tau >= {d1};",
        f"                ins[l] = gl <= n_steps && (double)(gl - k - 1) * period - {next_off}"
        " < 0.0;",
        f"                for (j = 0; j < {n}; j++) XT[j][l] = inb ? XB[j][l] : XA[j][l];",
        f"                for (j = 0; j < {p}; j++) AT[j][l] = inb ? A[j][l] : AA[j][l];",
        f"                TT[l] = inb ? tau - {d1} : tau;",
        "            }",
        "            hold(XT, AT, TT, hp);",
        *put("g0[l] + m", "ins[l]", "            "),
        f"            for (l = 0; l < {W}; l++) glo[l] += ins[l] ? 1 : 0;",
        "        }",
        "        for (l = 0; l < nl; l++) {",
        "            if (keep)",
        f"                for (j = 0; j < {p}; j++) inputs[(b[l] * n_steps + k) * {p} + j] = "
        "A[j][l];",
        "            if (track)",
        f"                for (j = 0; j < {p}; j++) track_input(acc + b[l] * {5 + p}, j, "
        "A[j][l]);",
        "        }",
        "    }",
        *sample_state("n_steps"),
        f"    load_rows(tm, tr, n_steps, n_steps, {nc}, TK);",
        "    gmin = glo[0];",
        f"    for (l = 1; l < {W}; l++) gmin = glo[l] < gmin ? glo[l] : gmin;",
    f"    for (l = 0; l < {W}; l++) TF[l] = 0.0 * {off}; /* X: held from s_N, instant to "
    "instant */",
    "    for (g = gmin; g <= n_steps; g++) { /* the instants after the last sample */",
    "        memcpy(XT, X, sizeof XT);",
    f"        for (l = 0; l < {W}; l++) TT[l] = ((double)(g - n_steps) * period - {off}) - TF[l];",
    "        hold(XT, A, TT, hp);",
    *put("g", "g >= glo[l]", "        "),
    f"        for (l = 0; l < {W}; l++) {{",
    "            if (g < glo[l]) continue;",
    f"            for (j = 0; j < {n}; j++) X[j][l] = XT[j][l];",
    f"            TF[l] = (double)(g - n_steps) * period - {off};",
    "        }",
    "    }",
        "    (void)AT;",
        "}",
    ]


def _driver_lines(lp: LoopProgram, n: int, p: int, ns: int, W: int) -> list[str]:
    npar = max(len(lp.param_names), 1)
    speed = lp.speed_index
    return [
        f"/* Loops [lo, n_loops) of the batch, {W} at a time (see sdtrack_kernel). */",
        "static void kernel_block(int64_t lo, int64_t n_loops, int64_t n_steps, const double *x0,",
        "                    const double *ref, int64_t n_ref, const double *ref_pos,",
        "                    const double *par, int64_t n_par, const double *hp,",
        "                    const double *lim, int64_t n_lim, const double *noise, int64_t noisy,",
        "                    double period, double *states, double *inputs, int64_t keep,",
        "                    double *acc, int64_t track, int64_t steady_k, const double *tm,",
        "                    int64_t n_tm, int64_t timed, double *xs)",
        "{",
        "    int64_t b0;",
        f"    for (b0 = lo; b0 < n_loops; b0 += {W}) {{",
        f"        double X[{n}][{W}], Y[{n}][{W}], S[{ns}][{W}], SN[{ns}][{W}], UN[{p}][{W}];",
        f"        double UA[{p}][{W}], P[{npar}][{W}], L[{p}][{W}], RK[8][{W}], RK1[8][{W}];",
        f"        double TAU[{W}], TI[{len(COLUMNS)}][{W}];",
        f"        int64_t b[{W}], rr[{W}], tr[{W}];",
        "        int64_t k;",
        "        int l, j;",
        f"        for (l = 0; l < {W}; l++) {{",
        "            b[l] = b0 + l < n_loops ? b0 + l : n_loops - 1; /* padding lanes repeat */",
        "            rr[l] = b[l] < n_ref - 1 ? b[l] : n_ref - 1;",
        "            tr[l] = b[l] < n_tm - 1 ? b[l] : n_tm - 1;",
        "            TAU[l] = period;",
        f"            for (j = 0; j < {len(COLUMNS)}; j++) TI[j][l] = 0.0;",
        f"            for (j = 0; j < {n}; j++) X[j][l] = x0[b[l] * {n} + j];",
        f"            for (j = 0; j < {len(lp.param_names)}; j++)",
        f"                P[j][l] = par[(b[l] < n_par - 1 ? b[l] : n_par - 1) * {npar} + j];",
        f"            for (j = 0; j < {p}; j++) L[j][l] = lim[(b[l] < n_lim - 1 ? b[l] : "
        f"n_lim - 1) * {p} + j];",
        f"            for (j = 0; j < {ns}; j++) S[j][l] = 0.0;",
        "            if (track && b0 + l < n_loops)",
        f"                track_state(acc + b[l] * {5 + p}, X[0][l], X[1][l], X[{speed}][l],",
        "                            ref_pos + rr[l] * (n_steps + 1) * 2, 0, steady_k);",
        "        }",
        "        if (timed) {",
        f"            const int nl = n_loops - b0 < {W} ? (int)(n_loops - b0) : {W};",
        "            timed_block(nl, b, rr, tr, n_steps, X, P, L, ref, ref_pos, noise, noisy,",
        "                        period, hp, tm, states, inputs, keep, acc, track, steady_k, xs);",
        "            continue;",
        "        }",
        "        for (k = 0; k < n_steps; k++) {",
        f"            for (l = 0; l < {W}; l++) {{",
        "                const double *r0 = ref + (rr[l] * (n_steps + 1) + k) * 8;",
        "                for (j = 0; j < 8; j++) {",
        "                    RK[j][l] = r0[j];",
        "                    RK1[j][l] = r0[8 + j];",
        "                }",
        f"                for (j = 0; j < {n}; j++)",
        f"                    Y[j][l] = noisy ? X[j][l] + noise[(b[l] * (n_steps + 1) + k) * "
        f"{n} + j] : X[j][l];",
        "            }",
        "            if (k == 0) {",
        "                law_init(Y, RK, RK1, P, TI, SN, UN);",
        "            } else {",
        "                law_step(Y, RK, RK1, P, S, TI, SN, UN);",
        "            }",
        "            memcpy(S, SN, sizeof S);",
        f"            for (j = 0; j < {p}; j++) {{",
        f"                for (l = 0; l < {W}; l++) {{",
        "                    const double m = -L[j][l] > UN[j][l] ? -L[j][l] : UN[j][l];",
        "                    UA[j][l] = L[j][l] < m ? L[j][l] : m; /* clip, as M.clip */",
        "                }",
        "            }",
        "            hold(X, UA, TAU, hp);",
        f"            for (l = 0; l < {W} && b0 + l < n_loops; l++) {{",
        "                if (keep) {",
        f"                    for (j = 0; j < {p}; j++) inputs[(b[l] * n_steps + k) * {p} + j] "
        "= UA[j][l];",
        f"                    for (j = 0; j < {n}; j++)",
        f"                        states[(b[l] * (n_steps + 1) + k + 1) * {n} + j] = X[j][l];",
        "                }",
        "                if (track) {",
        f"                    for (j = 0; j < {p}; j++) track_input(acc + b[l] * {5 + p}, j, "
        "UA[j][l]);",
        f"                    track_state(acc + b[l] * {5 + p}, X[0][l], X[1][l], X[{speed}][l],",
        "                                ref_pos + rr[l] * (n_steps + 1) * 2, k + 1, steady_k);",
        "                }",
        "            }",
        "        }",
        "    }",
        "}",
    ]


