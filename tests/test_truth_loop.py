"""The IR's loop (``xp.repeat``, sdtrack.ir.trace) and the truth's RK4 hold written with it.

The oracles are written here: the loops' results by plain Python loops on numpy floats, the
truth's RK4 hold step by step on the truth's vector field in numpy (the classical tableau in
the order of the plants' RK4 hold), and the unrolled trace of the same hold (every step
written out, as kernels were before the loop). IEEE arithmetic in the same order gives the
same bits, so the comparisons are exact.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from sdtrack.engine import cache, codegen
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.ir import FLOAT64
from sdtrack.ir.program import trace_hold
from sdtrack.ir.trace import TraceError, Tracer, repeat
from sdtrack.laws import CTHold
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
T = 0.03
CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
TIMING = Timing(jitter=0.003, latency=0.01, sample_loss=0.1, seed=2)


def _trace(fn, n_in: int):
    """``fn`` on ``n_in`` leaves ``("x", j)`` traced as a float program, and the tracer."""
    tr = Tracer(literals=True)
    x = tuple(tr.leaf(None, ("x", j)) for j in range(n_in))
    out = fn(tr, x)
    tr.program.outputs = tuple(o.id for o in out)
    return tr.program


def _numpy(program, n_out: int):
    """The program as the reference engine's text: ``f(x) -> outputs`` on numpy values."""
    mod = cache.load(codegen.hold_module_source(program, ()))

    def f(x):
        return tuple(mod.hold(tuple(x), (), 0.0, np.zeros(1)))

    return f


def _scalar_c(program, n_in: int, n: int, tmp_path):
    """The program through the scalar C emitter (the fixed-point loop's and SIL's hold,
    ``c_fixed.scalar_hold``) and the lane-form one (the float64 C engine's ``_lanes``, 8
    lanes), compiled: ``(scalar(x), lanes(X))`` of ``n_in`` inputs and ``n`` outputs (in
    one array of ``n``, as the hold's state)."""
    from sdtrack.engine.c_fixed import scalar_hold
    from sdtrack.engine.c_lanes import FLAGS, _lanes

    def read(source):  # the leaves ("x", j)
        return f"X[{source[1]}][l]"

    lanes = _lanes(program, read, [f"XN[{j}][l]" for j in range(n)], 8)
    src = "\n".join(["#include <math.h>", "#include <string.h>", "#include <stdint.h>",
                     *scalar_hold(program, (), n, 1),
                     f"void scalar(double x[{n}]) {{ double u[1] = {{0.0}}; "
                     "hold(x, u, 0.0, 0); }",
                     f"void lanes(double X[{n}][8]) {{", "    int l;",
                     f"    double XN[{n}][8];", *lanes, "    memcpy(X, XN, sizeof XN);", "}"])
    (tmp_path / "k.c").write_text(src)
    subprocess.run([CC, *FLAGS, "k.c", "-o", "k.so", "-lm"], cwd=tmp_path, check=True)
    lib = ctypes.CDLL(str(tmp_path / "k.so"))

    def scalar(x):
        buf = (ctypes.c_double * n)(*x, *[0.0] * (n - n_in))
        lib.scalar(buf)
        return np.array(buf[:])

    def lane(X):
        buf = np.zeros((n, 8))  # the kernel writes it
        buf[:n_in] = X
        lib.lanes(buf.ctypes.data_as(ctypes.c_void_p))
        return buf

    return scalar, lane


def _newton_and_swap(xp, x):
    """A loop whose body reads a value from before it (``a``), whose carry is passed on,
    swapped and starts from a literal, with a loop inside: ``(s, p, q, c, e, f)`` after 7
    trips of ``s <- (s + a / s) / 2`` (Newton for sqrt(a)), ``(p, q) <- (q, p + s)``,
    ``c <- c + 1`` (3 inner trips of ``+ 1/3``), ``(e, f) <- (f, e)``."""
    a = x[0] * x[0] + 2.0  # before the loop: read by the body

    def body(carry):
        s, p, q, c, e, f = carry
        s = 0.5 * (s + a / s)
        (c,) = repeat(xp, 3, lambda k: (k[0] + 1.0 / 3.0,), (c,))
        # carry entries passed on, some named (a cast: the same value)
        return s, xp.cast(q, "q"), p + s, c, xp.cast(f, "f"), xp.cast(e, "e")

    return repeat(xp, 7, body, (x[1], x[2], 0.0, x[3], x[0], x[1]))


def _newton_by_hand(x):
    a = x[0] * x[0] + 2.0
    s, p, q, c, e, f = x[1], x[2], 0.0, x[3], x[0], x[1]
    for _ in range(7):
        s = 0.5 * (s + a / s)
        for _ in range(3):
            c = c + 1.0 / 3.0
        p, q = q, p + s
        e, f = f, e
    return s, p, q, c, e, f


def test_a_traced_loop_is_its_body_run_count_times_in_python():
    prog = _trace(_newton_and_swap, 4)
    ops = [i.op for i in prog.instructions]
    assert ops.count("loop") == 2 and ops.count("carried") == 7  # traced once each
    f = _numpy(prog, 6)
    rng = np.random.default_rng(1)
    for x in rng.uniform(0.5, 3.0, (20, 4)):  # e, f start from x0, x1
        got = f([np.float64(v) for v in x])
        assert [float(v) for v in got] == [float(v) for v in _newton_by_hand(x)]
    # on numpy arrays (the batch): the same values element by element
    X = rng.uniform(0.5, 3.0, (4, 9))
    got = np.array(f(list(X)))
    want = np.array([_newton_by_hand(X[:, b]) for b in range(9)]).T
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(got[4], X[1]) and np.array_equal(got[5], X[0])  # 7 swaps


@needs_cc
def test_the_c_emitters_write_the_loop_with_the_same_bits(tmp_path):
    prog = _trace(_newton_and_swap, 4)
    scalar, lanes = _scalar_c(prog, 4, 6, tmp_path)
    rng = np.random.default_rng(2)
    X = rng.uniform(0.5, 3.0, (4, 8))
    want = np.array([_newton_by_hand(X[:, b]) for b in range(8)]).T
    np.testing.assert_array_equal(lanes(X), want)
    for b in range(8):
        np.testing.assert_array_equal(scalar(X[:, b]), want[:, b])


def test_a_result_computed_once_in_the_body_reaches_the_carry():
    """A body result that does not read the carry (computed before the loop) and a carry
    entry that is a number."""
    def fn(xp, x):
        return repeat(xp, 3, lambda c: (c[0] * x[1], x[1] * 2.0, c[2] + 1.0), (x[0], 0.0, 1))

    got = _numpy(_trace(fn, 2), 3)([np.float64(1.5), np.float64(3.0)])
    assert [float(v) for v in got] == [1.5 * 3.0 * 3.0 * 3.0, 6.0, 4.0]


def test_zero_trips_leave_the_carry_and_bad_loops_are_refused():
    prog = _trace(lambda xp, x: repeat(xp, 0, lambda c: (c[0] * 2.0, c[1] + 1.0), x), 2)
    assert [float(v) for v in _numpy(prog, 2)([np.float64(3.0), np.float64(4.0)])] == [3.0,
                                                                                       4.0]
    tr = Tracer(literals=True)
    x = tr.leaf(None, ("x", 0))
    with pytest.raises(TraceError, match="trip count must be an integer >= 0"):
        tr.repeat(2.5, lambda c: c, (x,))
    with pytest.raises(TraceError, match="a carry of 1 values"):
        tr.repeat(2, lambda c: (c[0], c[0]), (x,))
    inside = []

    def leak(c):
        inside.append(c[0] * 3.0)
        return (inside[-1] + 1.0,)

    tr.repeat(2, leak, (x,))
    with pytest.raises(TraceError, match="used after the loop"):
        _ = inside[0] + 1.0


def test_a_fixed_point_trace_unrolls_the_loop():
    """Fixed point types every cast of every trip: the tracer writes the body out."""
    tr = Tracer(literals=False)
    x = tr.leaf("a", ("x", 0))
    (y,) = tr.repeat(3, lambda c: (tr.cast(c[0] * c[0], "b"),), (x,))
    ins = tr.program.instructions
    assert [i.op for i in ins].count("cast") == 3 and "loop" not in [i.op for i in ins]
    chain = [y.id]
    while ins[chain[-1]].op != "leaf":  # cast <- mul <- cast <- ... <- the leaf a
        chain.append(ins[chain[-1]].args[0])
    assert [ins[i].op for i in chain] == ["cast", "mul"] * 3 + ["leaf"]


# ---- the truth's RK4 hold ------------------------------------------------------------------

TRUTHS = {
    "drag + lag": dict(lag=0.01, drag={"x3": 1.0}),
    "dead time ahead of drag + lag": dict(dead_time=0.02, lag=0.01, drag={"x3": 1.0}),
    "rate limit ahead of a lag": dict(rate_limit={"u1": 50.0, "u2": 20.0}, lag=0.02),
}


def _rk4_by_hand(truth, x, u, tau):
    """``hold_substeps`` classical RK4 steps of the truth's vector field on numpy arrays
    ``(B, n)``, in the order of the plants' RK4 hold."""
    m = truth.hold_substeps
    h = tau * (1.0 / m)
    x = np.array(x, dtype=float)
    for _ in range(m):
        k1 = truth.dynamics(x, u)
        k2 = truth.dynamics(x + 0.5 * h[:, None] * k1, u)
        k3 = truth.dynamics(x + 0.5 * h[:, None] * k2, u)
        k4 = truth.dynamics(x + h[:, None] * k3, u)
        x = x + h[:, None] * (1.0 / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def _batch(truth, seed=5, b=16):
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 3.0, (b, truth.n_states))
    x[:, 2] = rng.uniform(0.5, 20.0, b)
    u = np.column_stack([rng.normal(0, 50, b), rng.normal(0, 10, b)])
    return x, u, rng.uniform(0.0, T, b)


def test_the_looped_rk4_hold_is_the_step_by_step_rk4_bit_for_bit():
    truth = perturb(Unicycle(), lag=0.01, drag={"x3": 1.0}).for_period(T)
    assert truth.hold_substeps == 144 and truth.zoh_step(FLOAT64) is None
    x, u, tau = _batch(truth)
    want = _rk4_by_hand(truth, x, u, tau)
    got = np.stack(truth.hold_step()(tuple(x.T), tuple(u.T), tau), axis=-1)
    np.testing.assert_array_equal(got, want)
    program, params = trace_hold(truth)
    mod = cache.load(codegen.hold_module_source(program, params))
    h = np.array([v for _, v in params])
    traced = np.stack(mod.hold(tuple(x.T), tuple(u.T), tau, h), axis=-1)
    np.testing.assert_array_equal(traced, want)


@pytest.mark.parametrize("name", list(TRUTHS))
def test_the_looped_hold_traces_short_and_gives_the_unrolled_bits(name):
    """The looped and the unrolled trace on the reference engine's text: the same bits; the
    looped one's length does not grow with the RK4 steps."""
    truth = perturb(Unicycle(), **TRUTHS[name]).for_period(T)
    looped, params = trace_hold(truth)
    unrolled, params_u = trace_hold(truth, unrolled=True)
    assert params == params_u
    more = trace_hold(replace(truth, hold_substeps=4 * truth.hold_substeps))[0]
    assert len(more.instructions) == len(looped.instructions)
    assert len(unrolled.instructions) > 20 * len(looped.instructions)
    x, u, tau = _batch(truth, seed=6)
    if truth.dead_time is not None:  # a line of inputs sent before t (some still due)
        t = truth.state_names.index("t")
        x[:, t] = 0.1
        for k in range(truth.dead_entries):
            x[:, truth.state_names.index(f"sent{k}.t")] = 0.1 - (truth.dead_entries - k) * 0.01
    h = np.array([v for _, v in params])
    out = [np.stack(cache.load(codegen.hold_module_source(p, params)).hold(
        tuple(x.T), tuple(u.T), tau, h), axis=-1) for p in (looped, unrolled)]
    np.testing.assert_array_equal(out[0], out[1])
    np.testing.assert_array_equal(
        out[0], np.stack(truth.hold(FLOAT64, unrolled=True)(tuple(x.T), tuple(u.T), tau),
                         axis=-1))
    assert np.isfinite(out[0]).all()


@needs_cc
@pytest.mark.parametrize("name", list(TRUTHS))
def test_the_c_engine_runs_looped_rk4_truths_with_the_numpy_bits(name):
    """Compiled (a dead time or a rate limit ahead of an RK4 hold ran on numpy only: its
    unrolled kernel did not compile in the compiler's time limit), nominal and under timing
    faults: the same bits on both engines."""
    truth = perturb(Unicycle(), **TRUTHS[name])
    law = CTHold(delay=1)
    for timing in (None, TIMING):
        runs = {e: simulate(law, REF, X0, T, 1.2, truth=truth, engine=e, timing=timing)
                for e in ("numpy", "c")}
        np.testing.assert_array_equal(runs["numpy"].states, runs["c"].states)
        assert np.isfinite(runs["c"].states).all()


@needs_cc
def test_fixed_point_runs_and_sil_keep_the_looped_hold_bit_true():
    """The fixed-point C loop and SIL write the hold with the scalar C emitter: the numpy
    engine's bits, and 0 LSB in SIL, on a dead time ahead of drag + lag."""
    from sdtrack.deploy.sil import run_sil
    from sdtrack.experiments.paper import paper_type_table

    truth = perturb(Unicycle(), **TRUTHS["dead time ahead of drag + lag"])
    law = CTHold(delay=1)
    fx = FixedPoint(paper_type_table("cthold"))
    runs = {e: simulate(law, REF, X0, T, 1.2, truth=truth, engine=e, arithmetic=fx,
                        timing=TIMING) for e in ("numpy", "c")}
    np.testing.assert_array_equal(runs["numpy"].states, runs["c"].states)
    res = run_sil(law, REF, X0, T, 1.2, plant=Unicycle(), truth=truth, arithmetic=fx)
    assert res.bit_true
