"""External function calls (``xp.call``, sdtrack.ir.externs): the tracer's one instruction for
what it cannot record, written by the Python emitter as a call of the extern's numpy
implementation (on the batch, or loop by loop), by the C engine as its C symbol, and refused
with one message where the extern has no C form (engine='c', code generation) or in fixed
point."""

from __future__ import annotations

import re

import numpy as np
import pytest
from independent import ct_control, simulate_cthold

from sdtrack.engine import c_build
from sdtrack.errors import ParameterError
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.ir.emit_c import Context, emit_body
from sdtrack.ir.externs import Extern, config_name, no_c_form, register
from sdtrack.ir.program import trace_loop
from sdtrack.ir.trace import TraceError, Tracer
from sdtrack.laws import CTHold
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

REF = Sinusoid(amplitude=(2.0, 0.0), frequency=(1.0, 0.0), velocity=(0.0, 1.0))
X0 = REF.initial_state((0.3, -0.2))
T, N = 0.01, 150
needs_cc = pytest.mark.skipif(not c_build.available(), reason="no C compiler")


def _ct_one_loop(x1, x2, x3, x4, z1, z2, dz1, dz2, ddz1, ddz2, k1, k2):
    """(27) for one loop, by the independent implementation of tests/independent.py."""
    d = np.array([[z1, z2], [dz1, dz2], [ddz1, ddz2]])
    return tuple(ct_control(np.array([x1, x2, x3, x4]), d, k1, k2))


def _ct_batch(x1, x2, x3, x4, z1, z2, dz1, dz2, ddz1, ddz2, k1, k2):
    """(27) on the batch (numpy arrays of one value per loop)."""
    c, s = np.cos(x4), np.sin(x4)
    v1 = ddz1 - k1 * (x3 * c - dz1) - k2 * (x1 - z1)
    v2 = ddz2 - k1 * (x3 * s - dz2) - k2 * (x2 - z2)
    return v1 * c + v2 * s, (v2 * c - v1 * s) / x3


PER_LOOP = register(Extern("test.ct27.per_loop", 12, 2, _ct_one_loop, vectorized=False,
                           title="(27) loop by loop", why_no_c="a test's Python function"))
BATCH = register(Extern("test.ct27.batch", 12, 2, _ct_batch, title="(27) on the batch",
                        why_no_c="a test's Python function"))

SCALE_C = """static void test_scale(const double in[2], double out[2])
{
    out[0] = 0.5 * in[0] + 0.25 * in[1];
    out[1] = in[1] - in[0];
}
"""
SCALE = register(Extern("test.scale", 2, 2, lambda a, b: (0.5 * a + 0.25 * b, b - a),
                        c_symbol="test_scale", c_source=SCALE_C, title="a linear map"))


class ExternCTHold(CTHold):
    """CT+Hold whose law (27) is the extern ``extern`` (a law of the user's own)."""

    name = "extern_cthold"

    def __init__(self, extern: str, delay: int = 1) -> None:
        super().__init__(delay=delay)
        self.extern = extern

    @property
    def structure(self):
        return ("extern-cthold", self.extern, self.delay)

    def kappa(self, xp, plant, y, ref, p):
        return xp.call(self.extern, *y, *ref[0], *ref[1], *ref[2], p["k1"], p["k2"])


class ScaledCTHold(CTHold):
    """CT+Hold with its output mapped by the extern ``test.scale`` (which has a C form)."""

    name = "scaled_cthold"

    @property
    def structure(self):
        return ("scaled-cthold", self.delay)

    def kappa(self, xp, plant, y, ref, p):
        return xp.call("test.scale", *super().kappa(xp, plant, y, ref, p))


@pytest.mark.parametrize("extern", ["test.ct27.per_loop", "test.ct27.batch"])
def test_a_law_calling_an_extern_runs_in_the_one_loop(extern):
    """The loop around the extern is the loop's: CT+Hold with (27) as an extern follows the
    independent CT+Hold loop of tests/independent.py (DOP853 holds at rtol 1e-12; measured
    difference ~1e-11 m over 150 steps), on the numpy reference engine, and engine='auto'
    (a C compiler or not) runs it there with the same bits."""
    law = ExternCTHold(extern)
    ours = simulate(law, REF, X0, T, N * T, engine="numpy")
    want, _ = simulate_cthold(REF, X0, T, N)
    np.testing.assert_allclose(ours.states, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(simulate(law, REF, X0, T, N * T).states, ours.states)


def test_a_batch_runs_the_extern_loop_by_loop_or_at_once_with_the_same_bits():
    """Per loop or vectorized, each loop's states are what it gives alone."""
    batch = X0 + np.array([[0.0, 0, 0, 0], [0.2, -0.1, 0, 0], [-0.3, 0.1, 0, 0]])
    runs = {e: simulate(ExternCTHold(e), REF, batch, T, 40 * T, engine="numpy").states
            for e in ("test.ct27.per_loop", "test.ct27.batch")}
    alone = simulate(ExternCTHold("test.ct27.batch"), REF, batch[1], T, 40 * T,
                     engine="numpy").states
    np.testing.assert_array_equal(runs["test.ct27.batch"][1], alone)
    np.testing.assert_allclose(runs["test.ct27.per_loop"], runs["test.ct27.batch"],
                               rtol=1e-12, atol=1e-12)


def test_an_extern_without_a_c_form_is_refused_by_c_with_one_message():
    """engine='c' and 'c-vector' before any work, the C emitter of code generation, and the
    C engine's lane writer: the message of no_c_form, naming the extern and the way out."""
    law = ExternCTHold("test.ct27.batch")
    message = no_c_form(BATCH)
    assert "'test.ct27.batch'" in message and "engine='auto' or 'numpy'" in message
    for engine in ("c", "c-vector"):
        with pytest.raises(ParameterError, match=re.escape(message)):
            simulate(law, REF, X0, T, N * T, engine=engine)
    lp = trace_loop(law, Unicycle(), fixed=False)
    ctx = Context(read=lambda src: "0.0", parameter=lambda name: "1.0", table=None,
                  equation=lambda s: "")
    with pytest.raises(TraceError, match=re.escape(message)):
        emit_body(lp.step, ctx, None)
    from sdtrack.engine.c_lanes import kernel_source

    with pytest.raises(TraceError, match=re.escape(message)):
        kernel_source(lp)


def test_fixed_point_refuses_a_law_that_calls_an_extern():
    from sdtrack.experiments.paper import shipped_type_table

    with pytest.raises(ParameterError, match="computes in float64"):
        simulate(ExternCTHold("test.ct27.batch"), REF, X0, T, N * T,
                 arithmetic=FixedPoint(shipped_type_table("cthold")))


@needs_cc
def test_an_extern_with_a_c_form_runs_in_the_c_engine_with_the_reference_bits():
    """The C engine calls the extern's C symbol lane by lane: the states are the numpy
    reference engine's bits (the map is exact in IEEE arithmetic either way), and the map
    reaches the plant (the run differs from plain CT+Hold)."""
    law = ScaledCTHold()
    c = simulate(law, REF, X0, T, 60 * T, engine="c")
    ref_engine = simulate(law, REF, X0, T, 60 * T, engine="numpy")
    np.testing.assert_array_equal(c.states, ref_engine.states)
    assert np.max(np.abs(c.states - simulate(CTHold(), REF, X0, T, 60 * T).states)) > 1e-3


def test_the_tracer_checks_a_call_at_the_boundary():
    tr = Tracer(literals=True)
    x = tr.leaf(None, ("x", 0))
    with pytest.raises(ParameterError, match="no extern named 'nope'"):
        tr.call("nope", x)
    with pytest.raises(TraceError, match="takes 2 inputs, got 1"):
        tr.call("test.scale", x)
    with pytest.raises(TraceError, match="computes in float64"):
        Tracer(literals=False).call("test.scale", x, x)
    a, _ = tr.call("test.scale", x, 1.5)  # numbers enter as literals
    assert tr.program.instructions[tr.program.instructions[a.id].args[0]].op == "call"
    assert tr.program.instructions[a.id].op == "out"
    with pytest.raises(ParameterError, match="n_out must be an integer >= 1"):
        Extern("bad", 1, 0, lambda a: ())
    assert config_name("k", Unicycle()) == config_name("k", Unicycle())
    assert config_name("k", Unicycle()) != config_name("k", Unicycle(), 1)


@needs_cc
def test_the_generated_c_calls_an_extern_s_c_form_and_sil_agrees(tmp_path):
    """Code generation writes the extern's C definition and its call; SIL (the generated C
    in closed loop) agrees with the simulation to 1e-12 (double, the same operations; the
    SIL tolerance of docs/codegen.md for float64)."""
    from sdtrack.deploy.sil import run_sil

    law = ScaledCTHold()
    res = run_sil(law, REF, X0, T, 60 * T, plant=Unicycle(), workdir=tmp_path)
    assert "test_scale(" in (tmp_path / "sdtrack_law.c").read_text()
    assert max(res.mismatch().values()) <= 1e-12
    np.testing.assert_allclose(res.states_c, res.states_sim, rtol=1e-12, atol=1e-12)


CLAMP_C = """static void test_clamp(const double in[1], double out[2])
{
    out[0] = in[0] > 50.0 ? 50.0 : in[0];
    out[1] = in[0] > 50.0 ? 1.0 : 0.0; /* the count: a clamped step */
}
"""
CLAMP = register(Extern("test.clamp", 1, 1,
                        lambda a: (np.minimum(a, 50.0), (a > 50.0).astype(np.int64)),
                        c_symbol="test_clamp", c_source=CLAMP_C, counters=("averaging_fallback",),
                        title="a clamp that counts"))


class ClampedCTHold(CTHold):
    """CT+Hold whose first input is clamped at 50 by the counting extern ``test.clamp``."""

    name = "clamped_cthold"

    @property
    def structure(self):
        return ("clamped-cthold", self.delay)

    def kappa(self, xp, plant, y, ref, p):
        u1, u2 = super().kappa(xp, plant, y, ref, p)
        (c,) = xp.call("test.clamp", u1)
        return c, u2


@needs_cc
@pytest.mark.parametrize("engine", ["c", "c-vector"])
def test_an_extern_s_c_form_counts_into_the_loop_s_status_channel(engine):
    """A C extern writes its counts after its outputs and the C loop adds them to the loop's
    counters: per loop, the number of steps whose input (27) was above 50, as the numpy
    implementation counts them on the reference engine and as the inputs themselves show
    (the applied u1 equals 50 exactly at those steps, independent of either count)."""
    batch = X0 + np.array([[0.0, 0, 0, 0], [1.5, -0.5, 0, 0], [-2.0, 1.0, 0, 0]])
    on_c = simulate(ClampedCTHold(), REF, batch, T, N * T, engine=engine)
    on_numpy = simulate(ClampedCTHold(), REF, batch, T, N * T, engine="numpy")
    counted = on_c.counters["averaging_fallback"]
    # CT+Hold holds U_k from step k + 1 (delay 1): the clamped inputs of steps 0 ... N - 2
    clamped = (on_numpy.inputs[:, 1:, 0] == 50.0).sum(axis=1)
    assert counted.tolist() == on_numpy.counters["averaging_fallback"].tolist()
    assert counted.tolist() == clamped.tolist() and counted.max() > 0
