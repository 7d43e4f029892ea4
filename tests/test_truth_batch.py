"""Per-loop truth parameters (issue 21): ``perturb`` with arrays, one loop per value.

A batch whose loops carry their own truth values must give, loop by loop, the bits each
loop gives alone (a loop's result does not depend on the batch it runs in), on every engine
and arithmetic, with and without timing faults; and two loops with different values must
agree with the truth written out by hand below and integrated by DOP853 around a plain law
loop (``tests/independent.py``), which shares no code with the traced truth or the loop.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import independent
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sdtrack.errors import ParameterError
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import RK4_STEPS_PER_TAU, perturb, rk4_substeps
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing

REF = Sinusoid.paper()
T = 0.03
B = 9
"""Loops of a batch: with engine="c-vector", a block of 8 lanes and a partly filled one."""
RNG = np.random.default_rng(21)
LAGS = RNG.uniform(0.007, 0.013, B)
BIAS = RNG.uniform(-0.4, 0.4, B)
ERRORS = RNG.uniform(-0.5, 0.5, (B, 2))
X0 = np.stack([REF.initial_state(tuple(e)) for e in ERRORS])


def _timing(rows: slice | None) -> Timing:
    """Timing faults drawn per loop from its id: loop ``b`` draws the same alone or in the
    batch."""
    ids = np.arange(B) if rows is None else np.arange(B)[rows]
    return Timing(jitter=0.003, latency=0.01, sample_loss=0.1, seed=2, loop_ids=ids)


def _fixed() -> FixedPoint:
    from sdtrack.experiments.paper import paper_type_table

    return FixedPoint(paper_type_table("cthold"))


@pytest.mark.parametrize("timed", [False, True], ids=["nominal", "timing faults"])
@pytest.mark.parametrize("arithmetic", ["float64", "fixed"])
@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_a_batch_of_lag_truths_is_each_loop_alone(engine, arithmetic, timed):
    """Each loop's own lag and turn-rate bias (the lag-aware hold, ``plant.tau`` and
    ``truth.bias`` per loop): states, inputs and overflow counts are each loop's alone."""
    law = CTHold(delay=1)
    fx = _fixed() if arithmetic == "fixed" else None
    common = dict(engine=engine, arithmetic=fx)
    batch = simulate(law, REF, X0, T, 0.9, truth=perturb(Unicycle(), lag=LAGS,
                                                         bias={"x4": BIAS}),
                     timing=_timing(None) if timed else None, **common)
    assert batch.states.shape == (B, 31, 6)
    assert np.isfinite(batch.states).all()
    for b in range(B):
        one = simulate(law, REF, X0[b], T, 0.9,
                       truth=perturb(Unicycle(), lag=float(LAGS[b]),
                                     bias={"x4": float(BIAS[b])}),
                       timing=_timing(slice(b, b + 1)) if timed else None, **common)
        np.testing.assert_array_equal(batch.states[b], one.states)
        np.testing.assert_array_equal(batch.inputs[b], one.inputs)
        for s, counts in one.overflow_counts.items():
            assert batch.overflow_counts[s][b] == counts
    # the loops differ: each ran its own values
    assert np.min(np.abs(np.diff(batch.states[:, -1, 3]))) > 1e-6


@pytest.mark.parametrize("timed", [False, True], ids=["nominal", "timing faults"])
@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_a_batch_of_rk4_truths_shares_the_fastest_step_and_is_each_loop_alone(engine, timed):
    """Lag, speed drag and acceleration bias per loop (the RK4 hold, ``truth.*`` per loop):
    the batch takes the RK4 step of its fastest lag, and each loop, alone with that step
    (``fastest``), gives the same bits."""
    lags = np.linspace(0.05, 0.08, B)
    drag = np.linspace(3.0, 9.0, B)[::-1]
    bias = np.linspace(-2.0, 2.0, B)
    truth = perturb(Unicycle(), lag=lags, drag={"x3": drag}, bias={"x3": bias})
    need = max(16, int(np.ceil(RK4_STEPS_PER_TAU * T / lags.min())))
    assert rk4_substeps(truth, T) == need  # the fastest loop's, for every loop
    law = EstimatorPredictor(estimator="rk4")
    batch = simulate(law, REF, X0, T, 0.6, truth=truth, engine=engine,
                     timing=_timing(None) if timed else None)
    for b in range(B):
        alone = perturb(Unicycle(), lag=float(lags[b]), drag={"x3": float(drag[b])},
                        bias={"x3": float(bias[b])})
        alone = replace(alone, fastest=float(lags.min()))
        assert rk4_substeps(alone, T) == need
        one = simulate(law, REF, X0[b], T, 0.6, truth=alone, engine=engine,
                       timing=_timing(slice(b, b + 1)) if timed else None)
        np.testing.assert_array_equal(batch.states[b], one.states)
        np.testing.assert_array_equal(batch.inputs[b], one.inputs)


def test_a_metrics_only_batch_of_truths_is_each_loop_alone():
    """keep='metrics' (how sweeps run): each loop's metrics are its own run's."""
    law = EstimatorPredictor(estimator="rk4")
    batch = simulate(law, REF, X0, T, 2.4, truth=perturb(Unicycle(), lag=LAGS),
                     keep="metrics", engine="c")
    for b in (0, 5, 8):
        one = simulate(law, REF, X0[b], T, 2.4, truth=perturb(Unicycle(), lag=float(LAGS[b])),
                       keep="metrics", engine="c")
        for k, v in one.values.items():
            assert batch.values[k][b] == v, k


def _field(lag: float, bias_w: float):
    """The unicycle (25) with first-order actuators of time constant ``lag`` on both inputs
    and a turn-rate bias, written out by hand."""
    def f(_t, x, u):
        return [x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), x[4], x[5] + bias_w,
                (u[0] - x[4]) / lag, (u[1] - x[5]) / lag]
    return f


def _oracle(lag: float, bias_w: float, x0: np.ndarray, n: int) -> tuple:
    """The SD law of tests/independent.py (RK4 estimator on the model) on the hand-written
    truth, each hold interval integrated by DOP853."""
    xs, us, u_prev = [np.concatenate([x0, np.zeros(2)])], [], np.zeros(2)
    f = _field(lag, bias_w)
    for k in range(n):
        d = REF.derivatives(np.array([k * T, (k + 1) * T]))
        x_hat = xs[0][:4] if k == 0 else independent.rk4(xs[k - 1][:4], u_prev, T)
        u = independent.sd_control(x_hat, d[0], d[1], T, 14.0, 100.0)
        sol = solve_ivp(f, (0.0, T), xs[k], method="DOP853", args=(u,), rtol=1e-12,
                        atol=1e-12)
        xs.append(sol.y[:, -1])
        us.append(u)
        u_prev = u
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_two_loops_with_their_own_truth_follow_the_hand_written_truth(engine):
    """Two loops, a lag of 8 ms with a turn-rate bias of 0.3 rad/s and 12 ms with -0.2,
    in one call: each agrees with its own hand-written truth under DOP853 (the bound of
    tests/test_truth.py), and the two differ by far more."""
    lags, bias, n = np.array([0.008, 0.012]), np.array([0.3, -0.2]), 40
    x0 = X0[:2]
    ours = simulate(EstimatorPredictor(estimator="rk4"), REF, x0, T, n * T,
                    truth=perturb(Unicycle(), lag=lags, bias={"x4": bias}), engine=engine)
    for b in range(2):
        xs, us = _oracle(float(lags[b]), float(bias[b]), x0[b], n)
        np.testing.assert_allclose(ours.states[b], xs, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(ours.inputs[b], us, rtol=1e-7, atol=1e-7)
    other, _ = _oracle(float(lags[1]), float(bias[1]), x0[0], n)
    assert np.max(np.abs(other[:, :2] - ours.states[0, :, :2])) > 1e-3


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"lag": [0.01, 0.0]}, "lag.u1 must be in (0, 1e+09] (seconds), got 0.0 (loop 1)"),
    ({"lag": np.array([0.01, -1.0])}, "lag.u1 must be in (0, 1e+09]"),
    ({"drag": {"x3": [1.0, np.inf]}}, "drag.x3 must be in (0, 1e+09]"),
    ({"bias": {"x4": [0.1, np.nan]}}, "bias.x4 must be finite"),
    ({"bias": {"x4": [0.1, 2e9]}}, "bias.x4 must be finite, |value| <= 1e+09"),
    ({"bias": {"x4": [True, False]}}, "bias.x4 must be a number or an array of numbers"),
    ({"bias": {"x4": ["a", "b"]}}, "bias.x4 must be a number or an array of numbers"),
    ({"bias": {"x4": []}}, "bias.x4: an array of one value per loop must have the batch's"),
    ({"bias": {"x4": [0.1, 0.2]}, "lag": [0.01, 0.02, 0.03]},
     "perturb: the per-loop values must have one shape"),
    ({"initial": {"u1_act": [0.0, 1.0]}, "lag": 0.01}, "initial.u1_act must be a number"),
])
def test_bad_per_loop_values_name_the_parameter(kwargs, message):
    with pytest.raises(ParameterError) as err:
        perturb(Unicycle(), **kwargs)
    assert message in str(err.value)


def test_per_loop_values_of_another_shape_than_the_batch_are_refused():
    truth = perturb(Unicycle(), lag=LAGS[:3], bias={"x4": BIAS[:3]})
    with pytest.raises(ParameterError) as err:
        simulate(CTHold(delay=1), REF, X0, T, 0.3, truth=truth, engine="numpy")
    msg = str(err.value)
    assert "truth.lag.u1" in msg and "truth.bias.x4" in msg
    assert "shape (3,)" in msg and "batch's shape (9,)" in msg


def test_a_two_dimensional_batch_reads_its_values_in_the_batch_order():
    """Per-loop values of a (3, 3) batch: loop (i, j) runs value (i, j)."""
    law = CTHold(delay=1)
    lags = LAGS.reshape(3, 3)
    batch = simulate(law, REF, X0.reshape(3, 3, 4), T, 0.3,
                     truth=perturb(Unicycle(), lag=lags), engine="numpy")
    one = simulate(law, REF, X0[5], T, 0.3, truth=perturb(Unicycle(), lag=float(LAGS[5])),
                   engine="numpy")
    np.testing.assert_array_equal(batch.states[1, 2], one.states)


def test_a_sweep_chunk_of_drawn_truths_is_one_call_with_per_loop_values(monkeypatch):
    """A chunk whose loops draw their own lag and drag runs as one ``simulate`` call whose
    truth carries each loop's values (in the chunk's order), and its rows are the ones that
    call gives."""
    calls, rows = _counting_chunk(monkeypatch, {
        "lag": {"u1": {"distribution": "uniform", "low": 0.04, "high": 0.06}},
        "drag": {"x3": {"distribution": "uniform", "low": 5.0, "high": 10.0}}}, {"lag": 0.05})
    assert len(calls) == 1 and len(rows) == 4
    truth = calls[0]
    np.testing.assert_array_equal(dict(truth.lag)["u1"], rows["truth.lag.u1_value"])
    np.testing.assert_array_equal(dict(truth.drag)["x3"], rows["truth.drag.x3_value"])
    assert dict(truth.lag)["u2"] == 0.05  # the base truth's, shared
    assert len(set(rows["truth.lag.u1_value"])) == 4


def test_threaded_slices_read_their_own_loops_values(monkeypatch):
    """A batch cut into slices run at once on the C engine (each slice its rows of the
    hold's parameters) gives the numpy engine's bits, loop by loop."""
    from sdtrack.engine import c_build

    monkeypatch.setattr(c_build, "PARALLEL_FROM", 16)
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    n = 40
    lags = np.random.default_rng(4).uniform(0.007, 0.013, n)
    x0 = np.broadcast_to(X0[0], (n, 4))
    law = CTHold(delay=1)
    truth = perturb(Unicycle(), lag=lags, bias={"x4": np.linspace(-0.3, 0.3, n)})
    runs = {e: simulate(law, REF, x0, T, 0.6, truth=truth, engine=e) for e in ("numpy", "c")}
    np.testing.assert_array_equal(runs["c"].states, runs["numpy"].states)
    assert len({float(s) for s in runs["c"].states[:, -1, 0]}) == n


def test_dense_output_and_the_float_hold_read_each_loops_values():
    """Off the compiled loop, on float arrays: the truth's hold steps each loop by its own
    values (the loop's next states), and a result's dense output is each loop's alone."""
    law = EstimatorPredictor(estimator="rk4")
    lags, bias = LAGS[:3], BIAS[:3]
    truth = perturb(Unicycle(), lag=lags, bias={"x4": bias})
    res = simulate(law, REF, X0[:3], T, 0.6, truth=truth, engine="numpy")
    step = truth.for_period(T).hold_step()
    k = 7
    after = step(tuple(res.states[:, k].T), tuple(res.inputs[:, k].T), T)
    np.testing.assert_array_equal(np.stack(after, axis=-1), res.states[:, k + 1])
    _, dense, _ = res.dense(4)
    for b in range(3):
        one = simulate(law, REF, X0[b], T, 0.6, engine="numpy",
                       truth=perturb(Unicycle(), lag=float(lags[b]),
                                     bias={"x4": float(bias[b])}))
        np.testing.assert_array_equal(dense[b], one.dense(4)[1])


def test_the_vector_engine_reads_each_loops_values():
    """engine='c-vector' (libmvec's sin/cos, <= 4 ulp): a batch of per-loop truths agrees
    with the C engine to 1e-12 relative, and each loop gives its bits alone."""
    law = CTHold(delay=1)
    truth = perturb(Unicycle(), lag=LAGS, bias={"x4": BIAS})
    v = simulate(law, REF, X0, T, 0.9, truth=truth, engine="c-vector")
    c = simulate(law, REF, X0, T, 0.9, truth=truth, engine="c")
    np.testing.assert_allclose(v.states, c.states, rtol=1e-12, atol=1e-12)
    for b in (0, 8):  # a loop of the 8-lane block; the last, in a block of its own
        one = simulate(law, REF, X0[b], T, 0.9, engine="c-vector",
                       truth=perturb(Unicycle(), lag=float(LAGS[b]),
                                     bias={"x4": float(BIAS[b])}))
        np.testing.assert_array_equal(v.states[b], one.states)


# ---- the composable perturbations (merged from main) -----------------------------------------

@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_a_batch_of_gain_input_bias_and_rate_limit_truths_is_each_loop_alone(engine):
    """Input gain errors, input offsets and rate limits per loop (runtime leaves of the hold,
    ``truth.gain``, ``truth.input_bias``, ``truth.rate_limit``), beside a shared dead time
    and measurement bias: each loop gives its bits alone, and the loops differ."""
    n = 3
    gain = np.array([-0.2, 0.0, 0.15])
    offset = np.array([0.1, -0.05, 0.0])
    rate = np.array([40.0, 60.0, 80.0])
    shared = dict(dead_time=0.05, measurement_bias={"x1": 0.01})
    law = CTHold(delay=1)
    truth = perturb(Unicycle(), gain={"u1": gain}, input_bias={"u2": offset},
                    rate_limit={"u1": rate}, **shared)
    batch = simulate(law, REF, X0[:n], T, 0.6, truth=truth, engine=engine)
    assert np.isfinite(batch.states).all()
    for b in range(n):
        alone = perturb(Unicycle(), gain={"u1": float(gain[b])},
                        input_bias={"u2": float(offset[b])},
                        rate_limit={"u1": float(rate[b])}, **shared)
        one = simulate(law, REF, X0[b], T, 0.6, truth=alone, engine=engine)
        np.testing.assert_array_equal(batch.states[b], one.states)
        np.testing.assert_array_equal(batch.inputs[b], one.inputs)
    assert np.min(np.abs(np.diff(batch.states[:, -1, 0]))) > 1e-9


def test_the_float_hold_reads_each_loops_gain_and_rate_limit():
    """Off the compiled loop: the float hold and the dense output step each loop by its own
    gain error and rate limit."""
    law = CTHold(delay=1)
    gain, rate = np.array([-0.1, 0.2]), np.array([30.0, 70.0])
    truth = perturb(Unicycle(), gain={"u2": gain}, rate_limit={"u1": rate})
    res = simulate(law, REF, X0[:2], T, 0.3, truth=truth, engine="numpy")
    step = truth.for_period(T).hold_step()
    k = 4
    after = step(tuple(res.states[:, k].T), tuple(res.inputs[:, k].T), T)
    np.testing.assert_allclose(np.stack(after, axis=-1), res.states[:, k + 1], rtol=0,
                               atol=1e-12)
    _, dense, _ = res.dense(3)
    for b in range(2):
        one = simulate(law, REF, X0[b], T, 0.3, engine="numpy",
                       truth=perturb(Unicycle(), gain={"u2": float(gain[b])},
                                     rate_limit={"u1": float(rate[b])}))
        np.testing.assert_allclose(dense[b], one.dense(3)[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"gain": {"u1": [0.1, -1.0]}}, "gain.u1 must be in (-1, 1e+09], got -1.0 (loop 1)"),
    ({"rate_limit": {"u2": [1.0, 0.0]}}, "rate_limit.u2 must be in (0, 1e+09]"),
    ({"input_bias": {"u1": [0.1, np.nan]}}, "input_bias.u1 must be finite"),
    ({"gain": {"u1": [0.1, 0.2]}, "rate_limit": {"u1": [1.0, 2.0, 3.0]}},
     "perturb: the per-loop values must have one shape"),
    ({"measurement_bias": {"x1": [0.1, 0.2]}},
     "measurement_bias.x1 must be a number, one value shared by the batch"),
    ({"dead_time": [0.05, 0.06]}, "dead_time must be a number, one value shared by the batch"),
    ({"parameters": {"singular_speed": [1e-9, 2e-9]}},
     "parameters.singular_speed must be a number, one value shared by the batch"),
    ({"disturbance": {"x4": {"constant": [0.1, 0.2]}}},
     "disturbance.x4.constant must be a number, one value shared by the batch"),
    ({"disturbance": {"x4": {"sine": {"amplitude": [0.1, 0.2], "frequency": 1.0}}}},
     "disturbance.x4.sine.amplitude must be a number, one value shared by the batch"),
])
def test_per_loop_values_of_the_new_kinds_are_checked_or_refused(kwargs, message):
    with pytest.raises(ParameterError) as err:
        perturb(Unicycle(), **kwargs)
    assert message in str(err.value)


def _counting_chunk(monkeypatch, truth_axes: dict, base_truth: dict) -> tuple[list, Any]:
    import sdtrack.run.simulate as sim
    from sdtrack.config.sweep import parse_sweep
    from sdtrack.experiments.sweep.execute import run_chunk

    spec = parse_sweep({
        "name": "truth", "seed": 5, "t_end": 0.6, "steady_state_from": 0.3, "chunk_size": 4,
        "engine": "numpy", "base": {"controller": "sd", "period": T, "truth": base_truth},
        "random": {"samples": 4, "truth": truth_axes}})
    calls = []
    real = sim.simulate

    def counting(*args, **kwargs):
        calls.append(kwargs["truth"])
        return real(*args, **kwargs)

    monkeypatch.setattr(sim, "simulate", counting)
    return calls, run_chunk(spec.model_dump_json(), 0)


def test_a_sweep_chunk_of_drawn_gains_and_rate_limits_is_one_call(monkeypatch):
    calls, rows = _counting_chunk(monkeypatch, {
        "gain": {"u1": {"distribution": "uniform", "low": -0.2, "high": 0.2}},
        "rate_limit": {"u2": {"distribution": "uniform", "low": 20.0, "high": 40.0}}},
        {"lag": 0.05})
    assert len(calls) == 1 and len(rows) == 4
    np.testing.assert_array_equal(dict(calls[0].gain)["u1"], rows["truth.gain.u1_value"])
    np.testing.assert_array_equal(dict(calls[0].rate_limit)["u2"],
                                  rows["truth.rate_limit.u2_value"])


def test_a_sweep_chunk_of_drawn_dead_times_runs_one_call_per_value(monkeypatch):
    """A dead time (one value shared by a call's loops) cannot be stacked: the chunk falls
    back to one call per distinct draw, and each row is its own draw's run."""
    calls, rows = _counting_chunk(monkeypatch, {
        "dead_time": {"distribution": "uniform", "low": 0.03, "high": 0.09}}, {"lag": 0.05})
    assert len(calls) == 4 and len(rows) == 4
    assert sorted(c.dead_time for c in calls) == sorted(rows["truth.dead_time_value"])
    assert len(set(rows["max_error_after_2s_m"])) == 4
