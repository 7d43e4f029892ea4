"""The Python reference loop: a traced loop's law, hold step and sampled-data loop as a module.

:func:`module_source` writes a :class:`~sdtrack.ir.program.LoopProgram` as the text of a
Python module with three functions, run on numpy arrays with the batch as a trailing axis
(the reference engine, ``engine="numpy"``). Its C twin is the C engine's loop
(:mod:`sdtrack.engine.c_lanes`, :mod:`sdtrack.engine.c_fixed`), which gives its bits
(``tests/test_engine.py``):

``law_init(y, rk, rk1, c, P, cnt) -> (u, state)`` and ``law_step(state, y, rk, rk1, c, P, cnt)``
    the law's state machine: ``y`` the sample as the law reads it, ``rk``/``rk1`` the
    reference ``[z_d, z_d', z_d'', z_d''']`` at ``t_k``/``t_{k+1}``, ``c`` the per-loop
    parameters, ``P`` the fixed-point layout (unused in float), ``cnt`` the overflow counters
    (then the rows of the status counters its externs count, :mod:`sdtrack.ir.externs`);
``hold(x, u, tau, h)``
    the plant over one hold interval, in float64 (``hold_arrays`` on the batch; a batch of
    one loop runs it on numpy floats, :func:`sdtrack.engine.array_math.one_loop`);
``run_loop(X, U, R, Z, acc, c, Pi, Ps, h, cnt, W, L, out_scale, period, noisy, track,
steady_k, TM, timed, XS)``
    the loop (sampler -> noise -> law -> saturation -> hold -> plant) for ``X[k, j]`` the
    state ``j`` at ``t_k``, every loop of the batch at once. With ``track`` it folds
    the tracking metrics into ``acc`` as it goes (``Z``: the reference positions), and ``X``,
    ``U`` may then be rings of 2 and 1 rows: a metrics-only run keeps no trajectory. With
    ``timed`` it follows the loop's timing table ``TM`` (:data:`sdtrack.run.timing.COLUMNS`):
    actual sample instants, the hold split at the actuation instant, skipped and discarded
    steps, lost samples and actuator messages; ``X`` stays on the nominal grid ``k T`` and
    ``U[k]`` is the input applied at the end of step ``k``; ``XS[k]`` the state at the actual
    sample instant ``s_k``. Without it the loop is the nominal
    one, operation for operation. A law that reads timing leaves (``("ti", c)``) takes the
    step's row ``TM[k]`` as a last argument ``ti`` and always runs timed.

Flavours differ only in the header (which primitives ``M`` and ``I`` are): ``numpy``,
``strict`` (raising at the first fixed-point overflow) and ``record`` (float, recording
every signal's range).
"""

from __future__ import annotations

from sdtrack import __version__
from sdtrack.fixed.fixedtypes import NumericType
from sdtrack.fixed.formats import TypeTable
from sdtrack.ir.columns import COLUMNS
from sdtrack.ir.emit import emit_function
from sdtrack.ir.program import LoopProgram
from sdtrack.ir.trace import Layout, Program, TraceError, propagate

FLAVOURS = ("numpy", "strict", "record")
_TM = {name.upper(): j for j, name in enumerate(COLUMNS)}
"""Columns of the timing table, by name (``{OFFSET}`` in the loop's text)."""



def _numpy_header(intops: str) -> str:
    return ("import numpy as np\n\n"
            f"{intops}\n"
            "from sdtrack.engine import array_math as M\n"
            "from sdtrack.ir import externs as X\n")


_HEADERS = {
    "numpy": _numpy_header("from sdtrack.fixed.intops import NUMPY_INTOPS as I"),
    "strict": _numpy_header("from sdtrack.fixed.fixed import STRICT_INTOPS as I"),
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


def _sel(cond: str, a: str, b: str, m: int) -> str:
    """The tuple ``a if cond else b``, component by component (branch-free on numpy)."""
    return _tuple([f"M.select({cond}, {a}[{j}], {b}[{j}])" for j in range(m)])


def _timed_lines(n: int, p: int, speed: int, law_ti: bool,
                 pos: tuple[int, int] = (0, 1), meas: tuple[int, ...] | None = None
                 ) -> list[str]:
    """The loop under a timing table ``TM`` (:mod:`sdtrack.run.timing`), steps ``k = 0 ... N-1``.

    Per step: a late output may be written at the release ``s_k`` (``pre``); the law runs
    (or its state and output are discarded, ``run``) on the sample, or on the previous one if
    it is lost (``fresh``); the applied input is held ``d1``, the pending output reaches the
    plant (``apply``), and that is held ``d2``. The plant state at each grid instant ``g T``
    that lies in the step (``(g - k - 1) T < offset_{k+1}``; up to ``grid`` of them, none or
    several under clock drift) is the exact hold from the start of the segment that contains
    it, and the instants after the last sample are held from it, one instant to the next (a
    hold of about ``T`` each, where a fixed-step RK hold is accurate): ``X[g]`` and the metrics are
    on the nominal grid, written in the grid's order. ``glo`` is the next instant to write
    (per loop: an array on numpy).
    """
    ti0, tik = (", TM[0]", ", tk") if law_ti else ("", "")
    meas = tuple(range(n)) if meas is None else meas
    clean = "x" if meas == tuple(range(n)) else _tuple([f"x[{i}]" for i in meas])
    # XS[k]: the plant at the sample instant s_k (a ring of 1 row in metrics-only runs)

    def seg(tau: str, into: str, ind: str) -> list[str]:
        """``into``: the hold from the start of the segment of step ``k`` holding ``s_k + tau``
        (before the actuation: from ``xa`` with ``aa``; after: from ``xb`` with ``a``)."""
        return [f"{ind}inb = {tau} >= tk[{{D1}}]",
                f"{ind}{into} = hold({_sel('inb', 'xb', 'xa', n)}, "
                f"{_sel('inb', 'a', 'aa', p)}, M.select(inb, {tau} - tk[{{D1}}], {tau}), h)"]

    def put(ind: str, g: str, value: str, inside: str) -> list[str]:
        """``X[g] = value`` and its metrics, where ``inside`` (loop by loop on numpy)."""
        return [*(f"{ind}M.put(X, {g} % KX, {j}, {value}[{j}], {inside})" for j in range(n)),
                f"{ind}if track:",
                f"{ind}    M.track_state_at(acc, {value}[{pos[0]}], {value}[{pos[1]}], "
                f"{value}[{speed}], Z, "
                f"{g}, steady_k, {inside})"]

    pending = _tuple([f"M.clip(u[{j}] * out_scale[{j}], L[{j}])" for j in range(p)])
    lines = [
        "    if timed:",
        f"        u, s = law_init(y, R[0], R[1], c, Pi, cnt{ti0})",
        f"        q = {pending}  # the pending output",
        "        a = q  # the applied input: U_0 until the first actuation",
        "        N = R.shape[0] - 1",
        "        KS = XS.shape[0]",
        "        MG = M.most(TM[0, {GRID}])  # grid instants one step may hold",
        "        glo = M.like_int(TM[0, {GRID}], 1)  # the next grid instant to write",
        "        for k in range(N):",
        "            tk = TM[k]",
        "            if k > 0:",
        f"                a = {_sel('tk[{PRE}] > 0.5', 'q', 'a', p)}",
        "                fresh = tk[{FRESH}] > 0.5",
        "                if noisy:",
        f"                    yn = {_tuple([f'x[{i}] + W[k, {j}]' for j, i in enumerate(meas)])}",
        "                else:",
        f"                    yn = {clean}",
        f"                y = {_sel('fresh', 'yn', 'y', len(meas))}",
        f"                u, sn = law_step(s, y, R[k], R[k + 1], c, Ps, cnt{tik})",
        "                ran = tk[{RUN}] > 0.5",
        "                s = _keep_state(ran, sn, s)",
        f"                qn = {pending}",
        f"                q = {_sel('ran', 'qn', 'q', p)}",
        *(f"            XS[k % KS, {j}] = x[{j}]" for j in range(n)),
        "            xa = x",
        "            aa = a",
        "            x = hold(x, a, tk[{D1}], h)",
        "            xb = x",
        f"            a = {_sel('tk[{APPLY}] > 0.5', 'q', 'a', p)}",
        "            x = hold(x, a, tk[{D2}], h)",
        "            g0 = glo",
        "            for m in range(MG):",
        "                g = g0 + m",
        "                inside = M.both(g <= N, (g - k - 1) * period - TM[k + 1, {OFFSET}] < 0.0)",
        "                tau = (g - k) * period - tk[{OFFSET}]",
        *seg("tau", "xe", " " * 16),
        *put(" " * 16, "g", "xe", "inside"),
        "                glo = M.select(inside, glo + 1, glo)",
        *(f"            U[k % KU, {j}] = a[{j}]" for j in range(p)),
        "            if track:",
        *(f"                M.track_input(acc, {j}, a[{j}])" for j in range(p)),
        *(f"        XS[N % KS, {j}] = x[{j}]" for j in range(n)),
        "        eN = TM[N, {OFFSET}]",
        "        xf = x  # after the last sample: held from it, instant to instant",
        "        tf = 0.0 * eN  # the time of xf after s_N",
        "        for g in range(M.least(glo), N + 1):",
        "            tau = (g - N) * period - eN",
        "            xe = hold(xf, a, tau - tf, h)",
        "            inside = g >= glo",
        *put(" " * 12, "g", "xe", "inside"),
        f"            xf = {_sel('inside', 'xe', 'xf', n)}",
        "            tf = M.select(inside, tau, tf)",
        "        return",
    ]
    return [line.format_map(_TM) for line in lines]


def _keep_lines(m: int) -> list[str]:
    return ["def _keep_state(ran, new, old):",
            f"    return {_sel('ran', 'new', 'old', m)}" if m else "    return old",
            "", ""]


def _loop_lines(n: int, p: int, speed: int, law_ti: bool = False,
                pos: tuple[int, int] = (0, 1), meas: tuple[int, ...] | None = None
                ) -> list[str]:
    ti = ", TM[0]" if law_ti else ""  # never reached: a law that reads timing runs timed
    meas = tuple(range(n)) if meas is None else meas  # y_j = x[meas[j]] (a truth's states)

    def sample(k: str) -> list[str]:
        clean = "x" if meas == tuple(range(n)) else _tuple([f"x[{i}]" for i in meas])
        return [
            "    if noisy:",
            f"        y = {_tuple([f'x[{i}] + W[{k}, {j}]' for j, i in enumerate(meas)])}",
            "    else:",
            f"        y = {clean}",
        ]

    def apply(k: str, indent: str) -> list[str]:
        out = [f"{indent}U[{k} % KU, {j}] = M.clip(u[{j}] * out_scale[{j}], L[{j}])"
               for j in range(p)]
        out.append(f"{indent}x = hold(x, {_tuple([f'U[{k} % KU, {j}]' for j in range(p)])}, "
                   "period, h)")
        out += [f"{indent}X[({k} + 1) % KX, {j}] = x[{j}]" for j in range(n)]
        out += [f"{indent}if track:",
                *(f"{indent}    M.track_input(acc, {j}, U[{k} % KU, {j}])" for j in range(p)),
                f"{indent}    M.track_state(acc, x[{pos[0]}], x[{pos[1]}], x[{speed}], Z, "
                f"{k} + 1, steady_k)"]
        return out

    body = [
        "def run_loop(X, U, R, Z, acc, c, Pi, Ps, h, cnt, W, L, out_scale, period, noisy,",
        "             track, steady_k, TM, timed, XS):",
        "    KX = X.shape[0]  # N+1, or 2 when only the metrics are kept",
        "    KU = U.shape[0]",
        f"    x = {_tuple([f'X[0, {j}]' for j in range(n)])}",
        "    if track:",
        f"        M.track_state(acc, x[{pos[0]}], x[{pos[1]}], x[{speed}], Z, 0, steady_k)",
        *sample("0"),
        *_timed_lines(n, p, speed, law_ti, pos, meas),
        f"    u, s = law_init(y, R[0], R[1], c, Pi, cnt{ti})",
        *apply("0", "    "),
        "    for k in range(1, R.shape[0] - 1):",
    ]
    body += ["    " + line for line in sample("k")]
    body += [f"        u, s = law_step(s, y, R[k], R[k + 1], c, Ps, cnt{ti})",
             *apply("k", "        ")]
    return body


def module_source(lp: LoopProgram, flavour: str) -> str:
    """The module text of ``lp`` in ``flavour`` (see the module docstring)."""
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    fixed = lp.fixed
    lay_init, lay_step = layouts(lp, None) if fixed else (None, None)
    record = flavour == "record"
    common = dict(param_index=lp.param_index, signal_index=lp.signal_index, record=record,
                  returns=(lp.n_inputs, lp.n_state), counter_index=lp.counter_index)
    ti = ", ti" if lp.timing_leaves else ""
    lines = [
        f'"""Kernel generated by sdtrack {__version__} ({"fixed point" if fixed else "float64"},'
        f' {flavour}).',
        "",
        "Do not edit: the file is named by the hash of its text and rewritten when missing.",
        '"""',
        "",
        _HEADERS[flavour],
        "",
        *emit_function(lp.init, "law_init", f"y, rk, rk1, c, P, cnt{ti}", layout=lay_init,
                       **common),
        "",
        "",
        *emit_function(lp.step, "law_step", f"s, y, rk, rk1, c, P, cnt{ti}", layout=lay_step,
                       **common),
        "",
        "",
    ]
    lines += _hold_lines(lp.hold, lp.hold_params, "hold_arrays")
    lines += ["", "", "hold = M.one_loop(hold_arrays)  # a batch of one loop: on numpy floats",
              "", "", *_keep_lines(lp.n_state),
              *_loop_lines(lp.n_states, lp.n_inputs, lp.speed_index, bool(lp.timing_leaves),
                           lp.position_index, lp.sample_index)]
    return "\n".join(lines) + "\n"


def _hold_lines(hold: Program | None, params: tuple[tuple[str, float], ...],
                name: str = "hold") -> list[str]:
    if hold is None:
        raise TraceError("the plant's hold step cannot be traced: write its vector_field(xp) "
                         "(or zoh_step(xp)) against xp to compile it")
    index = {name: i for i, (name, _) in enumerate(params)}
    return emit_function(hold, name, "x, u, tau, h", param_index=index, signal_index={},
                         param_vector="h")


def hold_module_source(hold: Program, params: tuple[tuple[str, float], ...],
                       flavour: str = "numpy") -> str:
    """A module with the hold step alone (for tools and tests)."""
    return "\n".join(['"""Hold step generated by sdtrack."""', "", _HEADERS[flavour], "",
                      *_hold_lines(hold, params)]) + "\n"
