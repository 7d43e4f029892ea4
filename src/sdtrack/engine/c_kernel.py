"""The C engine (``engine="c"``): the one loop as generated C, vectorized across loops.

The same traced programs as the numba kernel (the law's ``init`` and ``step``, the plant's
hold) are written as C in *lane form*: the loops of a batch are taken :data:`LANES` at a
time, every traced instruction is one short loop over the lanes (``v12[l] = v10[l] *
v11[l]``), and the compiler turns each into SIMD instructions, ``sin``, ``cos`` and ``atan2``
into calls of glibc's vector math library (libmvec). The loop around them (sampler, noise,
law, saturation, hold, metrics) is :func:`kernel_source`'s ``sdtrack_kernel``, the C twin of
:func:`sdtrack.engine.codegen._loop_lines`.

Fixed point runs the integer-only law of :mod:`sdtrack.codegen` (one loop after the other:
CORDIC does not vectorize) with the scalar C library for the float plant, so its states,
inputs and overflow counts are the numba kernel's bits. In float64 the vector ``sin``,
``cos`` and ``atan2`` are accurate to 4 ulp instead of libm's < 1 ulp, so the states differ
from the numba kernel's in the last bits (``tests/test_engine.py`` bounds the difference);
everything else is IEEE arithmetic in the program's order (``-ffp-contract=off``, no
fast-math). Each library is compiled once (a fixed-point one per type table) and kept in the
kernel cache, named by the hash of its source, the compiler and the flags.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import subprocess
import tempfile
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack import __version__
from sdtrack.arith.trace import Program, TraceError
from sdtrack.engine.program import LoopProgram

LANES = 8
"""Loops computed together (two AVX2 vectors of doubles per instruction)."""
FLAGS = ("-std=c99", "-O3", "-march=native", "-fopenmp-simd", "-fno-math-errno",
         "-ffp-contract=off", "-fPIC", "-shared")
# glibc declares the vector variants of sin, cos, atan2 (libmvec) under __FAST_MATH__ only;
# defining the macro changes declarations, not the arithmetic (no -ffast-math).
DEFINES = ("-D__FAST_MATH__",)
_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<="}


def _lit(value: float) -> str:
    if not math.isfinite(value):
        raise TraceError(f"the constant {value!r} has no C literal")
    text = repr(float(value))
    return text if ("." in text or "e" in text) else text + ".0"


def _lanes(program: Program, read: Any, outputs: list[str]) -> list[str]:
    """``program`` in lane form: one loop over the lanes per instruction. ``read(source)``
    gives the lane expression of a leaf; ``outputs[i]`` the lane lvalue of output ``i``."""
    ins = program.instructions
    lines: list[str] = []
    expr: dict[int, str] = {}  # node -> lane expression (with [l])

    def loop(target: str, value: str) -> None:
        # omp simd keeps the loop a loop (not unrolled into scalars), so that the
        # vectorizer can call libmvec's vector sin, cos and atan2
        lines.append("#pragma omp simd")
        lines.append(f"    for (l = 0; l < {LANES}; l++) {target}[l] = {value};")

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
            expr[i] = _lit(inst.value)
            continue
        if op == "sincos":
            expr[i] = a[0]
            continue
        ctype = "long long" if op in ("lt", "le") else "double"
        lines.append(f"    {ctype} v{i}[{LANES}];")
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
        lines.append(f"    for (l = 0; l < {LANES}; l++) {target} = {expr[o]};")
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
            return "tau"
        if kind == "h":
            return f"hp[{index[idx[0]]}]"
        raise TraceError(f"the C engine cannot read {source!r}")

    return read


def kernel_source(lp: LoopProgram) -> str:
    """The C text of ``lp``'s loop (float programs only)."""
    if lp.fixed:
        raise TraceError("the C engine runs float64 programs")
    if lp.hold is None:
        raise TraceError("the plant's hold step cannot be traced: write its vector_field(xp) "
                         "against xp to compile it")
    n, p, ns, npar = lp.n_states, lp.n_inputs, max(lp.n_state, 1), max(len(lp.param_names), 1)
    W = LANES
    law_args = (f"const double Y[{n}][{W}], const double RK[8][{W}], const double RK1[8][{W}], "
                f"const double P[{npar}][{W}], const double S[{ns}][{W}], double SN[{ns}][{W}], "
                f"double UN[{p}][{W}]")
    outs = [f"UN[{j}][l]" for j in range(p)] + [f"SN[{j}][l]" for j in range(lp.n_state)]
    lines = [
        f"/* Generated by sdtrack {__version__}: the C engine's loop. Do not edit. */",
        "#include <math.h>",
        "#include <stdint.h>",
        "#include <string.h>",
        "",
        "static inline double sd_wrap_angle(double a)",
        "{",
        f"    return a - {_lit(2 * math.pi)} * ceil((a - {_lit(math.pi)}) / {_lit(2 * math.pi)});",
        "}",
        "",
        f"static void law_init(const double Y[{n}][{W}], const double RK[8][{W}], "
        f"const double RK1[8][{W}],",
        f"                     const double P[{npar}][{W}], double SN[{ns}][{W}], "
        f"double UN[{p}][{W}])",
        "{",
        "    int l;",
        *_lanes(lp.init, _law_read(lp), outs),
        "    (void)Y; (void)RK; (void)RK1; (void)P; (void)SN;",
        "}",
        "",
        f"static void law_step({law_args})",
        "{",
        "    int l;",
        *_lanes(lp.step, _law_read(lp), outs),
        "    (void)Y; (void)RK; (void)RK1; (void)P; (void)S; (void)SN;",
        "}",
        "",
        f"static void hold(double X[{n}][{W}], const double UA[{p}][{W}], double tau, "
        "const double *hp)",
        "{",
        "    int l;",
        f"    double XN[{n}][{W}]; /* X is read until the last instruction */",
        *_lanes(lp.hold, _hold_read(lp), [f"XN[{j}][l]" for j in range(n)]),
        "    memcpy(X, XN, sizeof XN);",
        "    (void)hp; (void)tau; (void)UA;",
        "}",
        "",
        *_track_lines(),
        "",
        *_driver_lines(lp, n, p, ns),
    ]
    return "\n".join(lines) + "\n"


def _track_lines() -> list[str]:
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


def _driver_lines(lp: LoopProgram, n: int, p: int, ns: int) -> list[str]:
    W = LANES
    npar = max(len(lp.param_names), 1)
    speed = lp.speed_index
    return [
        "/* Every loop of the batch, LANES at a time. states (B, N+1, n) and inputs (B, N, p)",
        " * are written when keep != 0; acc (B, 5 + p) is folded when track != 0. */",
        "void sdtrack_kernel(int64_t n_loops, int64_t n_steps, const double *x0,",
        "                    const double *ref, int64_t n_ref, const double *ref_pos,",
        "                    const double *par, int64_t n_par, const double *hp,",
        "                    const double *lim, int64_t n_lim, const double *noise, int64_t noisy,",
        "                    double period, double *states, double *inputs, int64_t keep,",
        "                    double *acc, int64_t track, int64_t steady_k)",
        "{",
        "    int64_t b0;",
        f"    for (b0 = 0; b0 < n_loops; b0 += {W}) {{",
        f"        double X[{n}][{W}], Y[{n}][{W}], S[{ns}][{W}], SN[{ns}][{W}], UN[{p}][{W}];",
        f"        double UA[{p}][{W}], P[{npar}][{W}], L[{p}][{W}], RK[8][{W}], RK1[8][{W}];",
        f"        int64_t b[{W}], rr[{W}];",
        "        int64_t k;",
        "        int l, j;",
        f"        for (l = 0; l < {W}; l++) {{",
        "            b[l] = b0 + l < n_loops ? b0 + l : n_loops - 1; /* padding lanes repeat */",
        "            rr[l] = b[l] < n_ref - 1 ? b[l] : n_ref - 1;",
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
        "                law_init(Y, RK, RK1, P, SN, UN);",
        "            } else {",
        "                law_step(Y, RK, RK1, P, S, SN, UN);",
        "            }",
        "            memcpy(S, SN, sizeof S);",
        f"            for (j = 0; j < {p}; j++) {{",
        f"                for (l = 0; l < {W}; l++) {{",
        "                    const double m = -L[j][l] > UN[j][l] ? -L[j][l] : UN[j][l];",
        "                    UA[j][l] = L[j][l] < m ? L[j][l] : m; /* clip, as M.clip */",
        "                }",
        "            }",
        "            hold(X, UA, period, hp);",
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


def fixed_kernel_source(lp: LoopProgram, controller: Any, plant: Any, fx: Any) -> str:
    """The C of a fixed-point loop: the generated integer-only law (:mod:`sdtrack.codegen`,
    parameters at run time), the ADC, the exact float64 hold with the C library's scalar
    ``sin``/``cos`` (so the states are the numba kernel's bits) and the loop, one loop after
    the other (CORDIC does not vectorize)."""
    from sdtrack.codegen.emit_c import Context, emit_body
    from sdtrack.codegen.law import generate

    claw = generate(controller, plant, 1.0, fx, runtime_parameters=True)
    n, p = lp.n_states, lp.n_inputs
    npar = max(len(lp.param_names), 1)
    nsig = len(lp.signals)
    hold_index = {name: i for i, (name, _) in enumerate(lp.hold_params)}

    def hold_read(source: tuple) -> str:
        kind, *idx = source
        return {"x": lambda: f"x[{idx[0]}]", "u": lambda: f"u[{idx[0]}]",
                "tau": lambda: "tau", "h": lambda: f"hp[{hold_index.get(idx[0], 0)}]"}[kind]()

    if any(lp.hold.instructions[i].op == "wrap" for i in lp.hold.reachable()):
        raise TraceError("the C engine's fixed-point loop cannot write a hold step that "
                         "wraps angles; use engine='numba'")
    ctx = Context(read=hold_read, parameter=str, signal_slot={}, table=None, equation=str)
    body, outs = emit_body(lp.hold, ctx, None)
    lsb = [repr(t.lsb) for t in claw.input_types]
    speed = lp.speed_index
    lines = [
        f"/* Generated by sdtrack {__version__}: the C engine's fixed-point loop. */",
        "#include <math.h>",
        "",
        '#include "sdtrack_law.c"',
        "",
        f"static void hold(double x[{n}], const double u[{p}], double tau, const double *hp)",
        "{",
        *body,
        *(f"    const double xn{j} = {o};" for j, o in enumerate(outs)),
        *(f"    x[{j}] = xn{j};" for j in range(n)),
        "    (void)u; (void)tau; (void)hp;",
        "}",
        "",
        *_track_lines(),
        "",
        "void sdtrack_kernel_fixed(int64_t n_loops, int64_t n_steps, const double *x0,",
        "                          const int64_t *ref, int64_t n_ref, const double *ref_pos,",
        "                          const int64_t *par, int64_t n_par, const double *hp,",
        "                          const double *lim, int64_t n_lim, const double *noise,",
        "                          int64_t noisy, double period, double *states,",
        "                          double *inputs, int64_t keep, double *acc, int64_t track,",
        "                          int64_t steady_k, int64_t *counts)",
        "{",
        "    int64_t b;",
        "    for (b = 0; b < n_loops; b++) {",
        "        sdtrack_state st;",
        "        sdtrack_state *s = &st;",
        "        const int64_t rr = b < n_ref - 1 ? b : n_ref - 1;",
        "        const int64_t *pr = par + (b < n_par - 1 ? b : n_par - 1) * " + str(npar) + ";",
        f"        const double *lb = lim + (b < n_lim - 1 ? b : n_lim - 1) * {p};",
        f"        double x[{n}], y[{n}], u[{p}];",
        f"        sdtrack_raw yr[{n}], rr2[2][SDTRACK_NDER][SDTRACK_NZ], ur[{p}];",
        "        uint32_t ignored = 0u;",
        "        int64_t k;",
        "        int i, j, m;",
        "        sdtrack_init(s);",
        f"        for (j = 0; j < {len(lp.param_names)}; j++) s->par[j] = (sdtrack_raw)pr[j];",
        f"        for (j = 0; j < {n}; j++) x[j] = x0[b * {n} + j];",
        "        if (track)",
        f"            track_state(acc + b * {5 + p}, x[0], x[1], x[{speed}], "
        "ref_pos + rr * (n_steps + 1) * 2, 0, steady_k);",
        "        for (k = 0; k < n_steps; k++) {",
        "            const int first = k == 0;",
        f"            for (j = 0; j < {n}; j++)",
        f"                y[j] = noisy ? x[j] + noise[(b * (n_steps + 1) + k) * {n} + j] : x[j];",
        *("        " + line for line in claw.adc),
        "            for (i = 0; i < 2; i++)",
        "                for (j = 0; j < SDTRACK_NDER; j++)",
        "                    for (m = 0; m < SDTRACK_NZ; m++)",
        "                        rr2[i][j][m] = (sdtrack_raw)ref[((rr * (n_steps + 1) + k + i) * 4 "
        "+ j) * 2 + m];",
        "            sdtrack_step(s, yr, (const sdtrack_raw (*)[SDTRACK_NDER][SDTRACK_NZ])rr2,",
        "                         ur);",
        *(f"            u[{j}] = (double)ur[{j}] * {lsb[j]};" for j in range(p)),
        f"            for (j = 0; j < {p}; j++) {{",
        "                const double mm = -lb[j] > u[j] ? -lb[j] : u[j];",
        "                u[j] = lb[j] < mm ? lb[j] : mm;",
        "            }",
        "            hold(x, u, period, hp);",
        "            if (keep) {",
        f"                for (j = 0; j < {p}; j++) inputs[(b * n_steps + k) * {p} + j] = u[j];",
        f"                for (j = 0; j < {n}; j++) states[(b * (n_steps + 1) + k + 1) * {n} + j] "
        "= x[j];",
        "            }",
        "            if (track) {",
        f"                for (j = 0; j < {p}; j++) track_input(acc + b * {5 + p}, j, u[j]);",
        f"                track_state(acc + b * {5 + p}, x[0], x[1], x[{speed}], "
        "ref_pos + rr * (n_steps + 1) * 2, k + 1, steady_k);",
        "            }",
        "        }",
        f"        for (i = 0; i < {nsig}; i++) counts[b * {nsig} + i] += s->overflows[i];",
        "        (void)ignored;",
        "    }",
        "}",
    ]
    return claw.header, claw.source, "\n".join(lines) + "\n"


def compiler_id(cc: str) -> str:
    """The compiler's first ``--version`` line: part of the cache key."""
    out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=False)
    return (out.stdout or out.stderr).splitlines()[0] if (out.stdout or out.stderr) else cc


@cache
def available() -> bool:
    """Whether a C compiler is on this machine (the C engine can run)."""
    from sdtrack.codegen.build import ToolchainError

    try:
        _cc()
    except ToolchainError:
        return False
    return True


def preferred_engine(arithmetic: Any) -> str:
    """The engine the commands use: fixed point on the C engine where a C compiler is found
    (the numba kernel's bits, compiled in a fraction of a second instead of several seconds),
    everything else on the numba kernel."""
    return "c" if arithmetic is not None and available() else "numba"


@cache
def _cc() -> tuple[str, str]:
    from sdtrack.codegen.build import find_cc

    cc = find_cc()
    return cc, compiler_id(cc)


def _build(files: dict[str, str], main: str, key_text: str, flags: tuple[str, ...]) -> Path:
    """Compile ``main`` (with the other ``files`` beside it) into a cached shared library."""
    from sdtrack.codegen.build import run_tool
    from sdtrack.engine.cache import cache_dir

    cc, ident = _cc()
    key = hashlib.sha256("\n".join([__version__, ident, *flags, key_text]).encode())
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    lib = folder / f"sdtrack_c_{key.hexdigest()[:24]}.so"
    if not lib.exists():
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            for name, text in files.items():
                (Path(tmp) / name).write_text(text, encoding="utf-8")
            run_tool([cc, *flags, main, "-o", "kernel.so", "-lm"],
                     "compiling the C engine's kernel", Path(tmp))
            os.replace(Path(tmp) / "kernel.so", lib)  # atomic for concurrent processes
    return lib


def load(lp: LoopProgram) -> Any:
    """``sdtrack_kernel`` of a float program, compiled once into the kernel cache."""
    fn = lp.modules.get("c")
    if fn is not None:
        return fn
    source = kernel_source(lp)
    lib = _build({"kernel.c": source}, "kernel.c", source, FLAGS + DEFINES)
    fn = ctypes.CDLL(str(lib)).sdtrack_kernel
    i64, dp = ctypes.c_int64, ctypes.c_void_p
    fn.argtypes = [i64, i64, dp, dp, i64, dp, dp, i64, dp, dp, i64, dp, i64, ctypes.c_double,
                   dp, dp, i64, dp, i64, i64]
    fn.restype = None
    lp.modules["c"] = fn
    return fn


FIXED_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared")


def load_fixed(lp: LoopProgram, controller: Any, plant: Any, fx: Any) -> Any:
    """``sdtrack_kernel_fixed`` for ``fx``'s type table (the layout is compiled in, so a table
    is a library), compiled once into the kernel cache."""
    key = ("c-fixed", tuple(sorted(fx.table.types.items())), fx.cordic_iterations)
    fn = lp.modules.get(key)
    if fn is not None:
        return fn
    header, law, driver = fixed_kernel_source(lp, controller, plant, fx)
    lib = _build({"sdtrack_law.h": header, "sdtrack_law.c": law, "kernel.c": driver},
                 "kernel.c", header + law + driver, FIXED_FLAGS)
    fn = ctypes.CDLL(str(lib)).sdtrack_kernel_fixed
    i64, dp = ctypes.c_int64, ctypes.c_void_p
    fn.argtypes = [i64, i64, dp, dp, i64, dp, dp, i64, dp, dp, i64, dp, i64, ctypes.c_double,
                   dp, dp, i64, dp, i64, i64, dp]
    fn.restype = None
    lp.modules[key] = fn
    return fn


def run_c(lp: LoopProgram, f: Any, states: np.ndarray, inputs: np.ndarray,
          noise: np.ndarray | None, limits: np.ndarray, period: float,
          tracking: Any = None, threads: int = 1, fixed: Any = None,
          counts: np.ndarray | None = None) -> None:
    """Every loop through the C engine (see :func:`sdtrack.engine.run.run_compiled`).

    ``fixed = (controller, plant, FixedPoint)`` runs the fixed-point kernel (``f`` then holds
    the raw reference and parameters) and adds its overflow counts to ``counts (B, n_sig)``.
    With ``threads > 1`` the batch is cut into that many slices run at once (ctypes
    releases the GIL); the loops are independent, so the bits do not change.
    """
    fn = load(lp) if fixed is None else load_fixed(lp, *fixed)
    n_loops = states.shape[0]
    n_steps = f.ref.shape[1] - 1

    def arr(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.float64)

    def iarr(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.int64)

    x0 = arr(states[:, 0])
    ref = arr(f.ref) if fixed is None else iarr(f.ref)
    par = f.params if f.params.size else np.zeros((1, 1))
    par = arr(par) if fixed is None else iarr(par)
    cnt = counts if counts is not None else np.zeros((n_loops, 1), dtype=np.int64)
    if fixed is not None and not (cnt.flags.c_contiguous and cnt.dtype == np.int64):
        raise ValueError("run_c needs C-contiguous int64 overflow counts")
    hp = arr(f.hold_params if f.hold_params.size else np.zeros(1))
    lim = arr(limits)
    w = arr(noise) if noise is not None else None
    ref_pos = arr(tracking.ref_pos) if tracking is not None else np.zeros((1, 1, 2))
    acc = tracking.acc if tracking is not None else np.zeros((n_loops, 1))
    if not (acc.flags.c_contiguous and states.flags.c_contiguous
            and inputs.flags.c_contiguous):
        raise ValueError("run_c needs C-contiguous states, inputs and accumulators")

    def rows(a: np.ndarray, lo: int, hi: int) -> np.ndarray:
        return a[lo:hi] if a.shape[0] > 1 else a  # per-loop rows, or one shared row

    def run(lo: int, hi: int) -> None:
        r, rp = rows(ref, lo, hi), rows(ref_pos, lo, hi)
        pa, li = rows(par, lo, hi), rows(lim, lo, hi)
        wn = w[lo:hi] if w is not None else np.zeros(1)
        fn(hi - lo, n_steps, x0[lo:hi].ctypes.data, r.ctypes.data, r.shape[0],
           rp.ctypes.data, pa.ctypes.data, pa.shape[0], hp.ctypes.data, li.ctypes.data,
           li.shape[0], wn.ctypes.data, int(w is not None), float(period),
           states[lo:hi].ctypes.data, inputs[lo:hi].ctypes.data, int(tracking is None),
           acc[lo:hi].ctypes.data, int(tracking is not None),
           int(tracking.steady_k if tracking is not None else 0),
           *(() if fixed is None else (cnt[lo:hi].ctypes.data,)))

    threads = max(1, min(int(threads), n_loops // LANES or 1))
    if threads == 1:
        run(0, n_loops)
        return
    from concurrent.futures import ThreadPoolExecutor

    cuts = np.linspace(0, n_loops, threads + 1).astype(int)
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(run, cuts[:-1], cuts[1:]))
