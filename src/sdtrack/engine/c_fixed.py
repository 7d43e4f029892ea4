"""The C engine's fixed-point loop: the text :mod:`sdtrack.engine.c_kernel` compiles.

The generated integer-only law of :mod:`sdtrack.deploy` (parameters read at run time, the
deliverable's own ``sdtrack_step``) as the state machine of the one loop
``engine/c/loop.c``, the ADC, the exact float64 hold with the C library's scalar
``sin``/``cos`` (so the states are the reference engine's bits), one loop after the other
(CORDIC does not vectorize): the nominal loop and every timing fault, as in float64.
"""

from __future__ import annotations

from typing import Any

from sdtrack import __version__
from sdtrack.ir.columns import COLUMNS
from sdtrack.ir.program import LoopProgram
from sdtrack.ir.trace import TraceError


def scalar_hold(hold: Any, hold_params: Any, n: int, p: int, wraps: bool = False) -> list[str]:
    """The plant's traced hold step as the scalar C function ``hold(x, u, tau, hp)`` (``x``
    updated in place, ``hp`` the values of ``hold_params``), with the C library's scalar
    ``sin``/``cos``: the reference engine's bits. ``wraps``: the text it goes into defines
    the float ``sd_wrap_angle`` (:func:`sdtrack.ir.emit_c.wrap_angle_source`), so a hold
    that wraps angles may be written."""
    from sdtrack.ir.emit_c import Context, emit_body

    if hold is None:
        raise TraceError("the plant's hold step cannot be traced: write its vector_field(xp) "
                         "against xp to compile it")
    if not wraps and any(hold.instructions[i].op == "wrap" for i in hold.every()):
        raise TraceError("the C engine's fixed-point loop cannot write a hold step that "
                         "wraps angles; use engine='numpy'")
    hold_index = {name: i for i, (name, _) in enumerate(hold_params)}

    def hold_read(source: tuple) -> str:  # a state, an input, the hold's length
        kind, *idx = source
        return "tau" if kind == "tau" else f"{kind}[{idx[0]}]"

    ctx = Context(read=hold_read, parameter=lambda name: f"hp[{hold_index[name]}]", table=None,
                  equation=str)
    body, outs = emit_body(hold, ctx, None)
    return [f"static void hold(double x[{n}], const double u[{p}], double tau, const double *hp)",
            "{",
            *body,
            *(f"    const double xn{j} = {o};" for j, o in enumerate(outs)),
            *(f"    x[{j}] = xn{j};" for j in range(n)),
            "    (void)u; (void)tau; (void)hp;",
            "}"]


LANE_HOLD = (
    "typedef struct { const double *row[W]; } UNIT(hold_par); /* each lane's row of hp */",
    "",
    "static void UNIT(hold_load)(const double *hp, int64_t hs, const int64_t b[W],",
    "                            UNIT(hold_par) *H)",
    "{",
    "    int l;",
    "    for (l = 0; l < W; l++) H->row[l] = hp + b[l] * hs;",
    "}",
    "",
    "static void UNIT(hold)(double X[N_X][W], const double UA[N_U][W], const double TAU[W],",
    "                       const UNIT(hold_par) *H)",
    "{",
    "    double x[N_X], u[N_U];",
    "    int l, j;",
    "    for (l = 0; l < W; l++) {",
    "        for (j = 0; j < N_X; j++) x[j] = X[j][l];",
    "        for (j = 0; j < N_U; j++) u[j] = UA[j][l];",
    "        hold(x, u, TAU[l], H->row[l]);",
    "        for (j = 0; j < N_X; j++) X[j][l] = x[j];",
    "    }",
    "}",
    "",
)
"""``UNIT(hold_par)``, ``UNIT(hold_load)`` and ``UNIT(hold)`` of ``engine/c/loop.c`` over the
lanes of a block by :func:`scalar_hold` (``hp``: each lane's row of the hold's parameters)."""


def fixed_kernel_source(lp: LoopProgram, controller: Any, plant: Any,
                        fx: Any) -> tuple[str, str, str]:
    """The C of a fixed-point loop: the generated integer-only law (:mod:`sdtrack.deploy`,
    parameters at run time) as the state machine ``engine/c/loop.c`` calls, with the ADC and
    the timestamps before each step, the exact float64 hold with the C library's scalar
    ``sin``/``cos`` (so the states are the reference engine's bits), one loop after the other
    (CORDIC does not vectorize), nominal or under a timing table. Returns the law's header,
    its source and the kernel's text."""
    from sdtrack.deploy.law import generate
    from sdtrack.engine.c_lanes import export_lines, loop_defines, unit_begin, unit_end

    claw = generate(controller, plant, 1.0, fx, runtime_parameters=True)
    p = lp.n_inputs
    nsig = len(lp.signals)
    lsb = [repr(t.lsb) for t in claw.input_types]
    ti = [COLUMNS.index(name) for name in lp.timing_leaves]
    stamps = ([f"        const double ti[{len(ti)}] = {{"
               + ", ".join(f"TI[{c}][l]" for c in ti) + "};",
               "        sdtrack_set_timestamps(s, ti);"] if ti else [])
    step = [  # one lane's step on SN->s[l], as the deliverable runs it on a board
        "        double y[N_Y];",
        "        sdtrack_raw yr[N_Y], rr2[2][SDTRACK_NDER][SDTRACK_NZ], ur[N_U];",
        "        uint32_t ignored = 0u;",
        "        int i, j, m;",
        "        for (j = 0; j < N_Y; j++) y[j] = Y[j][l];",
        *("    " + line for line in claw.adc),
        "        for (j = 0; j < SDTRACK_NDER; j++)",
        "            for (m = 0; m < SDTRACK_NZ; m++) {",
        "                rr2[0][j][m] = (sdtrack_raw)RK[j * 2 + m][l];",
        "                rr2[1][j][m] = (sdtrack_raw)RK1[j * 2 + m][l];",
        "            }",
        *stamps,
        "        sdtrack_step(s, yr, (const sdtrack_raw (*)[SDTRACK_NDER][SDTRACK_NZ])rr2, ur);",
        *(f"        UN[{j}][l] = (double)ur[{j}] * {lsb[j]};" for j in range(p)),
        "        (void)ignored; (void)i;",
    ]
    args = ("const double Y[N_Y][W], const REF_T RK[N_REF][W], const REF_T RK1[N_REF][W], "
            "const PAR_T P[N_P][W]")
    lines = [
        f"/* Generated by sdtrack {__version__}: the C engine's fixed-point loop. */",
        "#include <math.h>",
        "#include <stdint.h>",
        "#include <string.h>",
        "",
        '#include "sdtrack_law.c"',
        "",
        *scalar_hold(lp.hold, lp.hold_params, lp.n_states, p),
        "",
        *loop_defines(lp, "int64_t", "int64_t"),
        *unit_begin(1),
        "#define LAW_IN_PLACE",
        "typedef struct { sdtrack_state s[W]; } law_state;",
        "",
        f"static void UNIT(law_init)({args},",
        "                            const double TI[N_TM][W], law_state *SN, double UN[N_U][W],",
        "                            const void *ctx, const int64_t b[W], int64_t k)",
        "{",
        "    int l, jp;",
        "    for (l = 0; l < W; l++) {",
        "        sdtrack_state *s = &SN->s[l];",
        "        sdtrack_init(s);",
        f"        for (jp = 0; jp < {len(lp.param_names)}; jp++)",
        "            s->par[jp] = (sdtrack_raw)P[jp][l];",
        "        {",
        *("    " + line for line in step),
        "        }",
        "    }",
        "    (void)ctx; (void)b; (void)k;",
        "}",
        "",
        f"static void UNIT(law_step)({args},",
        "                            const law_state *S, const double TI[N_TM][W], law_state *SN,",
        "                            double UN[N_U][W], const void *ctx, const int64_t b[W],",
        "                            int64_t k)",
        "{",
        "    int l;",
        "    for (l = 0; l < W; l++) {",
        "        sdtrack_state *s = &SN->s[l];",
        "        if (S != SN) *s = S->s[l];",
        "        {",
        *("    " + line for line in step),
        "        }",
        "    }",
        "    (void)P; (void)ctx; (void)b; (void)k;",
        "}",

        "",
        "static void UNIT(law_keep)(const int ran[W], const law_state *SN, law_state *S)",
        "{",
        "    int l;",
        "    for (l = 0; l < W; l++)",
        "        if (ran[l]) S->s[l] = SN->s[l];",
        "}",
        "",
        "/* The overflows the last call counted, into the loops' counters (discarded runs",
        " * included, as the reference loop counts them), and zero in SN. */",
        "static void UNIT(law_counts)(law_state *SN, int64_t *counts, const int64_t b[W], int nl)",
        "{",
        "    int l, i;",
        "    for (l = 0; l < nl; l++)",
        f"        for (i = 0; i < {nsig}; i++) {{",
        f"            counts[b[l] * {nsig} + i] += (int64_t)SN->s[l].overflows[i];",
        "            SN->s[l].overflows[i] = 0u;",
        "        }",
        "}",
        "",
        *LANE_HOLD,
        *unit_end(),
        "#undef LAW_IN_PLACE",
        *export_lines((1,)),
    ]
    return claw.header, claw.source, "\n".join(lines) + "\n"
