"""The kernel module of a traced loop: the law, the hold step and the one sampled-data loop.

:func:`module_source` writes a :class:`~sdtrack.engine.program.LoopProgram` as the text of a
Python module with four functions:

``law_init(y, rk, rk1, c, P, cnt) -> (u, state)`` and ``law_step(state, y, rk, rk1, c, P, cnt)``
    the law's state machine: ``y`` the sample as the law reads it, ``rk``/``rk1`` the
    reference ``[z_d, z_d', z_d'', z_d''']`` at ``t_k``/``t_{k+1}``, ``c`` the per-loop
    parameters, ``P`` the fixed-point layout (unused in float), ``cnt`` the overflow counters;
``hold(x, u, tau, h)``
    the plant over one hold interval, in float64;
``run_loop(X, U, R, Z, acc, c, Pi, Ps, h, cnt, W, L, out_scale, period, noisy, track, ...)``
    the loop (sampler -> noise -> law -> saturation -> hold -> plant) for ``X[k, j]`` the
    state ``j`` at ``t_k``: written once, it runs compiled on one loop's scalars, and on numpy
    arrays with the batch as a trailing axis (the reference engine). With ``track`` it folds
    the tracking metrics into ``acc`` as it goes (``Z``: the reference positions), and ``X``,
    ``U`` may then be rings of 2 and 1 rows: a metrics-only run keeps no trajectory;
``kernel(...)``, ``kernel_parallel(...)``
    the compiled drivers over the loops of a batch, serial or on every core (numba's
    threads, ``NUMBA_NUM_THREADS``); the loops are independent, so both give the same bits.

Flavours differ only in the header (which primitives ``M`` and ``I`` are, and whether
``jit`` compiles with numba's on-disk cache): ``numba``, ``numpy``, ``strict`` (numpy,
raising at the first fixed-point overflow) and ``record`` (numpy, float, recording every
signal's range).
"""

from __future__ import annotations

from sdtrack import __version__
from sdtrack.arith.fixedtypes import NumericType
from sdtrack.arith.formats import TypeTable
from sdtrack.arith.trace import Layout, Program, TraceError, propagate
from sdtrack.engine.emit import emit_function
from sdtrack.engine.program import LoopProgram

FLAVOURS = ("numba", "numpy", "strict", "record")



def _numpy_header(intops: str) -> str:
    return ("import numpy as np\n\n"
            f"{intops}\n"
            "from sdtrack.engine import array_math as M\n\n"
            "prange = range\n\n\n"
            "def jit(f):\n    return f\n\n\n"
            "pjit = jit\n")


_HEADERS = {
    "numba": ("import numpy as np\nfrom numba import njit, prange\n\n"
              "from sdtrack.arith.intops import NUMBA_INTOPS as I\n"
              "from sdtrack.engine import scalar_math as M\n\n"
              "jit = njit(cache=True, error_model='numpy')\n"
              "pjit = njit(cache=True, error_model='numpy', parallel=True)\n"),
    "numpy": _numpy_header("from sdtrack.arith.intops import NUMPY_INTOPS as I"),
    "strict": _numpy_header("from sdtrack.arith.fixed import STRICT_INTOPS as I"),
}
_HEADERS["record"] = _HEADERS["numpy"]


def layouts(lp: LoopProgram, table: TypeTable | None, iterations: int = 1) -> tuple[Layout,
                                                                                    Layout]:
    """The fixed-point layouts of ``init`` and ``step`` under ``table`` (None: 32-bit
    placeholders; the slots, hence the emitted text, do not depend on the types)."""
    if table is None:
        table = TypeTable({s: NumericType(True, 32, 16) for s in lp.signals})
    index = lp.signal_index
    return (propagate(lp.init, table, index, iterations),
            propagate(lp.step, table, index, iterations))


def _tuple(items: list[str]) -> str:
    return "(" + "".join(f"{v}, " for v in items) + ")"


def _loop_lines(n: int, p: int, speed: int) -> list[str]:
    def sample(k: str) -> list[str]:
        return [
            "    if noisy:",
            f"        y = {_tuple([f'x[{j}] + W[{k}, {j}]' for j in range(n)])}",
            "    else:",
            "        y = x",
        ]

    def apply(k: str, indent: str) -> list[str]:
        out = [f"{indent}U[{k} % KU, {j}] = M.clip(u[{j}] * out_scale[{j}], L[{j}])"
               for j in range(p)]
        out.append(f"{indent}x = hold(x, {_tuple([f'U[{k} % KU, {j}]' for j in range(p)])}, "
                   "period, h)")
        out += [f"{indent}X[({k} + 1) % KX, {j}] = x[{j}]" for j in range(n)]
        out += [f"{indent}if track:",
                *(f"{indent}    M.track_input(acc, {j}, U[{k} % KU, {j}])" for j in range(p)),
                f"{indent}    M.track_state(acc, x[0], x[1], x[{speed}], Z, {k} + 1, steady_k)"]
        return out

    body = [
        "@jit",
        "def run_loop(X, U, R, Z, acc, c, Pi, Ps, h, cnt, W, L, out_scale, period, noisy,",
        "             track, steady_k):",
        "    KX = X.shape[0]  # N+1, or 2 when only the metrics are kept",
        "    KU = U.shape[0]",
        f"    x = {_tuple([f'X[0, {j}]' for j in range(n)])}",
        "    if track:",
        f"        M.track_state(acc, x[0], x[1], x[{speed}], Z, 0, steady_k)",
        *sample("0"),
        "    u, s = law_init(y, R[0], R[1], c, Pi, cnt)",
        *apply("0", "    "),
        "    for k in range(1, R.shape[0] - 1):",
    ]
    body += ["    " + line for line in sample("k")]
    body += ["        u, s = law_step(s, y, R[k], R[k + 1], c, Ps, cnt)", *apply("k", "        ")]
    body += [
        "",
        "",
        "@jit",
        "def kernel(states, inputs, ref, ref_pos, acc, c, Pi, Ps, h, counts, noise, limits,",
        "           out_scale, period, noisy, track, steady_k):",
        "    for b in range(states.shape[0]):",
        "        rb = min(b, ref.shape[0] - 1)  # one shared reference, or one per loop",
        "        run_loop(states[b], inputs[b], ref[rb], ref_pos[rb], acc[b],",
        "                 c[min(b, c.shape[0] - 1)], Pi, Ps, h, counts[b],",
        "                 noise[min(b, noise.shape[0] - 1)], limits[min(b, limits.shape[0] - 1)],",
        "                 out_scale, period, noisy, track, steady_k)",
        "",
        "",
        "@pjit",
        "def kernel_parallel(states, inputs, ref, ref_pos, acc, c, Pi, Ps, h, counts, noise,",
        "                    limits, out_scale, period, noisy, track, steady_k):",
        "    for i in prange(states.shape[0]):  # loops are independent: the same bits",
        "        b = np.int64(i)  # prange may count unsigned; keep index arithmetic signed",
        "        rb = min(b, ref.shape[0] - 1)  # one shared reference, or one per loop",
        "        run_loop(states[b], inputs[b], ref[rb], ref_pos[rb], acc[b],",
        "                 c[min(b, c.shape[0] - 1)], Pi, Ps, h, counts[b],",
        "                 noise[min(b, noise.shape[0] - 1)], limits[min(b, limits.shape[0] - 1)],",
        "                 out_scale, period, noisy, track, steady_k)",
    ]
    return body


def module_source(lp: LoopProgram, flavour: str) -> str:
    """The module text of ``lp`` in ``flavour`` (see the module docstring)."""
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    fixed = lp.fixed
    lay_init, lay_step = layouts(lp, None) if fixed else (None, None)
    record = flavour == "record"
    common = dict(param_index=lp.param_index, signal_index=lp.signal_index, record=record,
                  returns=(lp.n_inputs, lp.n_state))
    lines = [
        f'"""Kernel generated by sdtrack {__version__} ({"fixed point" if fixed else "float64"},'
        f' {flavour}).',
        "",
        "Do not edit: the file is named by the hash of its text and rewritten when missing.",
        '"""',
        "",
        _HEADERS[flavour],
        "",
        "@jit",
        *emit_function(lp.init, "law_init", "y, rk, rk1, c, P, cnt", layout=lay_init,
                       **common),
        "",
        "",
        "@jit",
        *emit_function(lp.step, "law_step", "s, y, rk, rk1, c, P, cnt", layout=lay_step,
                       **common),
        "",
        "",
        "@jit",
    ]
    lines += _hold_lines(lp.hold, lp.hold_params)
    lines += ["", "", *_loop_lines(lp.n_states, lp.n_inputs, lp.speed_index)]
    return "\n".join(lines) + "\n"


def _hold_lines(hold: Program | None, params: tuple[tuple[str, float], ...]) -> list[str]:
    if hold is None:
        raise TraceError("the plant's hold step cannot be traced: write its vector_field(xp) "
                         "(or zoh_step(xp)) against xp to compile it")
    index = {name: i for i, (name, _) in enumerate(params)}
    return emit_function(hold, "hold", "x, u, tau, h", param_index=index, signal_index={},
                         param_vector="h")


def hold_module_source(hold: Program, params: tuple[tuple[str, float], ...],
                       flavour: str = "numba") -> str:
    """A module with the hold step alone (for tools and tests)."""
    return "\n".join(['"""Hold step generated by sdtrack."""', "", _HEADERS[flavour], "",
                      "@jit", *_hold_lines(hold, params)]) + "\n"
