"""The composable truth perturbations of sdtrack.model.truth (issue 21): input gain errors and
input biases, model parameter errors, a measurement bias, and additive disturbances on
states as functions of time (constant, sine, seeded gust), each against an independent
computation.

The oracle is the plain closed loop of ``tests/test_truth.py``: the paper's SD law of
``tests/independent.py`` (RK4 estimator on the *model*, fed the biased samples) against a
truth written out by hand here, integrated by DOP853 at ``rtol = atol = 1e-12`` on every
hold interval ``[t_k, t_k+1]`` in absolute time (so a time-varying disturbance sees the
interval's start time without the truth's time state). It shares no code with the truth's
traced vector field, its time state or the loop.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import independent
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sdtrack.errors import ParameterError
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.model.plants import KinematicCar, Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import TIME_STATE, gust_components, perturb
from sdtrack.run.simulate import simulate

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
T = 0.03


def _unicycle(gain=(0.0, 0.0), offset=(0.0, 0.0), lag=None, d=None):
    """The unicycle (25) driven by ``v = (1 + e) u + c`` (through first-order actuators
    with ``lag``), with ``d(t)`` (4 values) added to the state derivatives, by hand."""
    def f(t, x, u):
        v = [(1.0 + gain[i]) * u[i] + offset[i] for i in range(2)]
        a, w = (x[4], x[5]) if lag else (v[0], v[1])
        out = [x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), a, w]
        if d is not None:
            out = [o + di for o, di in zip(out, d(t), strict=True)]
        if lag:
            out += [(v[0] - x[4]) / lag, (v[1] - x[5]) / lag]
        return np.array(out)
    return f


def _oracle_sd(field, x0, n, y_bias=(0.0, 0.0, 0.0, 0.0)):
    """The SD loop of tests/independent.py: the law samples ``y = x[:4] + y_bias`` and
    estimates with RK4 on the model; the plant ``field(t, x, u)`` by DOP853 on
    ``[k T, (k + 1) T]``."""
    xs, us, u_prev = [np.asarray(x0, float)], [], np.zeros(2)
    for k in range(n):
        d = REF.derivatives(np.array([k * T, (k + 1) * T]))
        y = xs[max(k - 1, 0)][:4] + np.asarray(y_bias)
        x_hat = y if k == 0 else independent.rk4(y, u_prev, T)
        u = independent.sd_control(x_hat, d[0], d[1], T, 14.0, 100.0)
        sol = solve_ivp(lambda t, s, u=u: field(t, s, u), (k * T, (k + 1) * T), xs[k],
                        method="DOP853", rtol=1e-12, atol=1e-12)
        xs.append(sol.y[:, -1])
        us.append(u)
        u_prev = u
    return np.array(xs), np.array(us)


def _gust_by_hand(rms, lo, hi, seed, k):
    """docs/robustness.md's gust recipe written out: K bins of the band, a uniform frequency
    in each and a uniform phase, from default_rng(seed) (offsets first), amplitude
    rms sqrt(2 / K)."""
    rng = np.random.default_rng(seed)
    r, ph = rng.random(k), rng.uniform(0.0, 2 * np.pi, k)
    f = lo + (np.arange(k) + r) * (hi - lo) / k
    return np.full(k, rms * np.sqrt(2.0 / k)), f, ph


SD = EstimatorPredictor(estimator="rk4")
N = 40  # periods: 1.2 s, the transient from the initial error (10, 2) m included


@pytest.mark.parametrize("lag", [None, 0.01])
def test_gain_errors_and_input_biases_drive_the_truth(lag):
    """``v = (1 + e) u + c`` on both inputs: the exact step with ``v`` (no lag; 3e-13 m
    measured) or the lag-aware model's semi-analytic hold with ``v`` (a 10 ms lag; 5e-11 m),
    against the hand-written truth by DOP853. The bounds are DOP853's 1e-12 amplified by 40
    periods of the closed loop (x 100, and x 2 more for the lag's quadrature)."""
    e, c = (0.1, -0.05), (2.0, 0.3)
    truth = perturb(Unicycle(), gain={"u1": e[0], "u2": e[1]},
                    input_bias={"u1": c[0], "u2": c[1]}, lag=lag)
    assert truth.exact if lag is None else truth.lag_model is not None  # no RK4 here
    ours = simulate(SD, REF, X0, T, N * T, truth=truth, engine="numpy")
    x0 = X0 if lag is None else np.r_[X0, 0.0, 0.0]
    xs, us = _oracle_sd(_unicycle(gain=e, offset=c, lag=lag), x0, N)
    tol = 1e-10 if lag is None else 2e-9
    np.testing.assert_allclose(ours.states, xs, rtol=0, atol=tol)
    np.testing.assert_allclose(ours.inputs, us, rtol=0, atol=100 * tol)
    nominal = simulate(SD, REF, X0, T, N * T, engine="numpy")
    assert np.max(np.abs(nominal.states[:, :2] - ours.states[:, :2])) > 1e-2  # it acts


def test_a_gain_error_alone_scales_the_input_the_model_integrates():
    """One hold of the exact step with ``gain = {u2: -0.5}`` is the model's own step with half
    the turn rate (the unicycle's closed form, an independent path: no perturbation)."""
    x, u = np.array([1.0, 2.0, 3.0, 0.4]), np.array([0.5, 2.0])
    got = perturb(Unicycle(), gain={"u2": -0.5}).hold_step()(tuple(x), tuple(u), 0.2)
    want = Unicycle().hold_step()(tuple(x), (0.5, 1.0), 0.2)
    np.testing.assert_array_equal(np.array(got), np.array(want))


def test_a_measurement_bias_is_what_the_law_samples():
    """``y = x + b`` on every state: the oracle feeds the law the biased samples (the first
    estimate is ``y_0``); the truth is the model, held exactly (1.4e-13 m measured; bound as
    above)."""
    b = np.array([0.05, -0.03, 0.2, 0.01])
    truth = perturb(Unicycle(), measurement_bias=dict(zip(("x1", "x2", "x3", "x4"), b,
                                                          strict=True)))
    ours = simulate(SD, REF, X0, T, N * T, truth=truth, engine="numpy")
    xs, us = _oracle_sd(_unicycle(), X0, N, y_bias=b)
    np.testing.assert_allclose(ours.states, xs, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ours.inputs, us, rtol=0, atol=1e-8)
    nominal = simulate(SD, REF, X0, T, N * T, engine="numpy")
    assert np.max(np.abs(nominal.states[:, :2] - ours.states[:, :2])) > 1e-2


def test_a_measurement_bias_adds_to_the_measurement_noise():
    """Beside the noise: a bias ``b`` with noise ``W`` samples what noise ``W + b`` alone does
    (the same floating-point sum, so the same bits), on both engines."""
    b = {"x2": 0.04, "x4": -0.02}
    rng = np.random.default_rng(8)
    w = rng.normal(0.0, 0.01, (N + 1, 4))
    both = simulate(SD, REF, X0, T, N * T, measurement_noise=w, engine="numpy",
                    truth=perturb(Unicycle(), measurement_bias=b))
    alone = simulate(SD, REF, X0, T, N * T, measurement_noise=w + np.array([0, 0.04, 0, -0.02]),
                     engine="numpy")
    np.testing.assert_array_equal(both.states, alone.states)


def test_disturbances_on_named_states_as_functions_of_time():
    """A constant, a sine and a seeded gust: ``x3' = u1 + 0.5 + gust(t)``, ``x4' = u2 +
    0.3 sin(4 pi t + 0.4)``, the gust built by hand from the documented recipe, integrated
    by DOP853 in absolute time. The truth integrates by RK4 (19 steps per period, from
    ``1 / (2 pi 2 Hz)``) on its time state: 3.1e-8 m and 5.3e-7 in the inputs measured,
    the RK4 step's error in the closed loop (a 16-step RK4 loop is within 1e-7 of the
    closed form, tests/test_truth.py); the time state is the loop's time to rounding."""
    amp, freq, phase = 0.3, 2.0, 0.4
    ga, gf, gp = _gust_by_hand(0.8, 0.2, 1.5, 11, 8)

    def d(t):
        gust = float(np.sum(ga * np.sin(2 * np.pi * gf * t + gp)))
        return (0.0, 0.0, 0.5 + gust, amp * np.sin(2 * np.pi * freq * t + phase))

    truth = perturb(Unicycle(), disturbance={
        "x3": {"constant": 0.5, "gust": {"rms": 0.8, "band": [0.2, 1.5], "seed": 11,
                                         "components": 8}},
        "x4": {"sine": {"amplitude": amp, "frequency": freq, "phase": phase}}})
    assert truth.state_names[-1] == TIME_STATE and not truth.exact
    assert truth.for_period(T).hold_substeps == math.ceil(48 * T * 2 * math.pi * freq)
    ours = simulate(SD, REF, X0, T, N * T, truth=truth, engine="numpy")
    xs, us = _oracle_sd(_unicycle(d=d), X0, N)
    np.testing.assert_allclose(ours.states[:, :4], xs, rtol=0, atol=1e-7)
    np.testing.assert_allclose(ours.inputs, us, rtol=0, atol=2e-6)
    np.testing.assert_allclose(ours.states[:, 4], np.arange(N + 1) * T, rtol=0, atol=1e-13)
    nominal = simulate(SD, REF, X0, T, N * T, engine="numpy")
    assert np.max(np.abs(nominal.states[:, :2] - ours.states[:, :2])) > 1e-2


def test_a_gust_is_its_documented_recipe_and_has_its_spectrum():
    """The components are the recipe's (default_rng(seed): bin offsets, then phases); one
    frequency in each of the K bins of the band; mean square rms^2 (sum of a^2 / 2); the
    same seed the same gust, another seed another one."""
    rms, lo, hi, seed, k = 0.7, 0.1, 2.0, 5, 32
    comps = np.array(gust_components(rms, (lo, hi), seed, k))
    ga, gf, gp = _gust_by_hand(rms, lo, hi, seed, k)
    np.testing.assert_allclose(comps, np.column_stack([ga, gf, gp]), rtol=1e-15, atol=1e-15)
    bins = np.floor((comps[:, 1] - lo) / ((hi - lo) / k))
    np.testing.assert_array_equal(bins, np.arange(k))
    assert np.sum(comps[:, 0] ** 2 / 2) == pytest.approx(rms ** 2, rel=1e-14)
    assert gust_components(rms, (lo, hi), seed, k) == tuple(map(tuple, comps))
    assert not np.allclose(np.array(gust_components(rms, (lo, hi), seed + 1, k)), comps)
    # the time average over 2000 s of the sum, sampled at 20 Hz (10x the band's top): the
    # cross terms of distinct frequencies average out as 1 / (2 pi df t) ~ 1e-3 relative
    t = np.arange(0.0, 2000.0, 0.05)
    g = np.sum(comps[:, :1] * np.sin(2 * np.pi * comps[:, 1:2] * t + comps[:, 2:]), axis=0)
    assert np.mean(g ** 2) == pytest.approx(rms ** 2, rel=0.02)


def test_the_truth_integrates_a_gust_to_its_closed_form():
    """With ``u = 0`` and speed along the heading, ``x3(t) = x3(0) + int_0^t gust``: the
    sum of ``a / (2 pi f) (cos phi - cos(2 pi f t + phi))``; 100 holds of 30 ms by the
    truth's RK4 (48 steps per ``1 / (2 pi f_hi)``: Simpson's error per step on a 2 Hz wave is
    ``~ (h w)^4 / 2880`` relative, below 1e-12 here)."""
    rms, band, seed, k = 0.5, (0.3, 2.0), 3, 12
    truth = perturb(Unicycle(), disturbance={"x3": {"gust": {"rms": rms, "band": list(band),
                                                             "seed": seed, "components": k}}}
                    ).for_period(T)
    step = truth.hold_step()
    x = (0.0, 0.0, 5.0, 0.3, 0.0)
    for _ in range(100):
        x = step(x, (0.0, 0.0), T)
    a, f, ph = _gust_by_hand(rms, *band, seed, k)
    t = 100 * T
    want = 5.0 + np.sum(a / (2 * np.pi * f) * (np.cos(ph) - np.cos(2 * np.pi * f * t + ph)))
    assert x[2] == pytest.approx(want, abs=1e-11)
    assert x[4] == pytest.approx(t, abs=1e-13)


def _car(length):
    """The kinematic bicycle by hand: ``theta' = v tan(phi) / L``."""
    def f(_, x, u):
        return np.array([x[3] * np.cos(x[2]), x[3] * np.sin(x[2]),
                         x[3] * np.tan(x[5]) / length, x[4], u[0], u[1]])
    return f


def test_a_parameter_error_is_the_plant_with_its_field_changed():
    """``parameters = {wheelbase: 2.8}`` on the car (model 2.5 m): the truth's hold is the
    2.8 m bicycle by DOP853 (RK4, 16 steps of a 30 ms period at 8 m/s: within 1e-9 m), and in
    the loop the law keeps its 2.5 m model (the truth given as a plain plant runs the same
    loop; the nominal loop differs)."""
    from sdtrack.laws.flat import FlatEstimatorPredictor

    car = KinematicCar()
    truth = perturb(car, parameters={"wheelbase": 2.8}).for_period(T)
    assert truth.base.wheelbase == 2.8 and truth.parameters == (("wheelbase", 2.8),)
    rng = np.random.default_rng(6)
    xs = np.column_stack([rng.normal(0, 5, (10, 2)), rng.uniform(-3, 3, 10),
                          rng.uniform(1, 8, 10), rng.normal(0, 2, 10), rng.uniform(-.4, .4, 10)])
    us = rng.normal(0, 2, (10, 2))
    got = np.stack(truth.hold_step()(tuple(xs.T), tuple(us.T), T), axis=-1)
    for i in range(10):
        ref = solve_ivp(lambda t, s, i=i: _car(2.8)(t, s, us[i]), (0.0, T), xs[i],
                        method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
        np.testing.assert_allclose(got[i], ref, rtol=0, atol=1e-9)
    law = FlatEstimatorPredictor()
    ref = Sinusoid(amplitude=(2.0, 0.0), frequency=(0.5, 0.0), velocity=(0.0, 3.0))
    x0 = np.r_[np.asarray(ref.initial_state((0.5, 0.2)), float), np.zeros(2)]
    ours = simulate(law, ref, x0, 0.02, 1.0, plant=car, truth=truth, engine="numpy")
    plain = simulate(law, ref, x0, 0.02, 1.0, plant=car, truth=KinematicCar(wheelbase=2.8),
                     engine="numpy")
    np.testing.assert_array_equal(ours.states, plain.states)
    nominal = simulate(law, ref, x0, 0.02, 1.0, plant=car, engine="numpy")
    assert np.max(np.abs(nominal.states - ours.states)) > 1e-6


def test_a_lag_parameter_error_on_the_lag_aware_model():
    """``parameters = {tau: 0.015}`` on ``with_actuator_lag(Unicycle(), 0.01)``: one period's
    hold is the hand-written lagged unicycle with 15 ms by DOP853 (its semi-analytic hold:
    1e-12 m)."""
    from sdtrack.model.plants.actuated import with_actuator_lag

    truth = perturb(with_actuator_lag(Unicycle(), 0.01), parameters={"tau": 0.015})
    x, u = np.array([1.0, 2.0, 6.0, 0.4, 3.0, -1.0]), np.array([20.0, 4.0])
    got = np.array(truth.hold_step()(tuple(x), tuple(u), T))
    ref = solve_ivp(lambda t, s: _unicycle(lag=0.015)(t, s, u), (0.0, T), x, method="DOP853",
                    rtol=1e-13, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11)


def test_the_c_engine_runs_every_perturbation_with_the_numpy_bits():
    """Gain error, input bias, parameter (none on the unicycle: the other five), measurement
    bias, a sine and a gust on a lagged truth under CT+Hold: the same bits on both engines."""
    from sdtrack.engine.compiler import ToolchainError, find_cc

    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    truth = perturb(Unicycle(), gain={"u1": 0.1}, input_bias={"u2": 0.2},
                    measurement_bias={"x4": 0.01},
                    disturbance={"x4": {"sine": {"amplitude": 0.3, "frequency": 2.0}},
                                 "x3": {"gust": {"rms": 0.5, "band": [0.1, 2.0], "seed": 3,
                                                 "components": 4}}})
    law = CTHold(delay=1)
    runs = {e: simulate(law, REF, X0, T, 1.2, truth=truth, engine=e) for e in ("numpy", "c")}
    np.testing.assert_array_equal(runs["numpy"].states, runs["c"].states)
    assert runs["c"].states.shape[-1] == 5


def test_truths_that_differ_in_gust_and_gain_values_share_a_program():
    """The trace memo keys a truth by its skeleton: a second truth of other gain, sine and
    gust values (same components) runs its own values, not the first's."""
    import sdtrack.ir.program as program

    def truth(e, seed, amp):
        return perturb(Unicycle(), gain={"u2": e}, disturbance={
            "x4": {"sine": {"amplitude": amp, "frequency": 1.0},
                   "gust": {"rms": 0.2, "band": [0.1, 1.0], "seed": seed, "components": 3}}})

    simulate(SD, REF, X0, T, 0.6, truth=truth(0.1, 1, 0.2), engine="numpy")
    cached = simulate(SD, REF, X0, T, 0.6, truth=truth(-0.2, 2, 0.5), engine="numpy").states
    program._TRACED.clear()
    fresh = simulate(SD, REF, X0, T, 0.6, truth=truth(-0.2, 2, 0.5), engine="numpy").states
    np.testing.assert_array_equal(cached, fresh)


@pytest.mark.parametrize("kwargs, message", [
    (dict(gain={"u1": -1.0}), r"gain.u1 must be in \(-1, 1e\+09\], got -1.0"),
    (dict(gain={"u1": float("nan")}), r"gain.u1 must be in \(-1"),
    (dict(gain={"w": 0.1}), r"gain: unknown name 'w'; allowed: \['u1', 'u2'\]"),
    (dict(input_bias={"x3": 0.1}), r"input_bias: unknown name 'x3'; allowed: \['u1', 'u2'\]"),
    (dict(input_bias={"u2": "x"}), r"input_bias.u2 must be a number, got 'x'"),
    (dict(measurement_bias={"u1": 1.0}), r"measurement_bias: unknown name 'u1'; allowed: "
                                         r"\['x1', 'x2', 'x3', 'x4'\]"),
    (dict(parameters={"wheelbase": 2.0}), r"parameters: unknown field 'wheelbase' of the "
                                          r"model 'unicycle'; allowed: \['singular_speed'\]"),
    (dict(parameters=[1.0]), r"parameters must be a table"),
    (dict(disturbance={"v": {"constant": 1.0}}), r"disturbance: unknown state 'v'; allowed"),
    (dict(disturbance={"x3": {"ramp": 1.0}}), r"disturbance.x3: unknown key 'ramp'; allowed: "
                                              r"\['constant', 'sine', 'gust'\]"),
    (dict(disturbance={"x3": 1.0}), r"disturbance.x3 must be a table"),
    (dict(disturbance={"x3": {"sine": {"amplitude": 1.0}}}),
     r"disturbance.x3.sine: missing 'frequency'"),
    (dict(disturbance={"x3": {"sine": {"amplitude": 1.0, "frequency": 0.0}}}),
     r"disturbance.x3.sine.frequency must be in \(0, 1e\+09\] \(Hz\), got 0.0"),
    (dict(disturbance={"x3": {"sine": [{"amplitude": 1.0, "frequency": 1.0},
                                       {"amplitude": 1.0, "frequency": -2.0}]}}),
     r"disturbance.x3.sine\[1\].frequency must be in \(0"),
    (dict(disturbance={"x3": {"constant": float("inf")}}),
     r"disturbance.x3.constant must be finite"),
    (dict(disturbance={"x4": {"gust": {"rms": -1.0, "band": [0.1, 1.0]}}}),
     r"disturbance.x4.gust.rms must be in \[0, 1e\+09\]"),
    (dict(disturbance={"x4": {"gust": {"rms": 1.0, "band": [1.0, 0.1]}}}),
     r"disturbance.x4.gust.band must be \[f_lo, f_hi\] with 0 < f_lo < f_hi"),
    (dict(disturbance={"x4": {"gust": {"rms": 1.0, "band": [0.0, 0.1]}}}),
     r"disturbance.x4.gust.band\[0\] must be in \(0"),
    (dict(disturbance={"x4": {"gust": {"rms": 1.0, "band": [0.1, 1.0], "seed": -1}}}),
     r"disturbance.x4.gust.seed must be an integer >= 0, got -1"),
    (dict(disturbance={"x4": {"gust": {"rms": 1.0, "band": [0.1, 1.0], "components": 0}}}),
     r"disturbance.x4.gust.components must be an integer in \[1, 256\], got 0"),
    (dict(disturbance={"x4": {"gust": {"rms": 1.0}}}), r"disturbance.x4.gust: missing 'band'"),
])
def test_bad_perturbations_name_the_parameter_and_the_allowed_range(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        perturb(Unicycle(), **kwargs)


def test_a_bad_parameter_value_is_the_plants_own_refusal_named():
    with pytest.raises(ParameterError, match=r"parameters: wheelbase must be a finite number "
                                             r"> 0 \(m\), got -1.0"):
        perturb(KinematicCar(), parameters={"wheelbase": -1.0})
    with pytest.raises(ParameterError, match=r"parameters.wheelbase must be a number"):
        perturb(KinematicCar(), parameters={"wheelbase": "long"})


def test_a_disturbance_too_fast_for_the_period_is_refused_naming_the_limit():
    """At most 4096 RK4 steps per period, 48 per ``1 / (2 pi f)``: at T = 30 ms,
    f <= 4096 / (2 pi 48 0.03) = 452.7 Hz."""
    with pytest.raises(ParameterError, match=r"a disturbance frequency <= 453 Hz"):
        simulate(SD, REF, X0, 0.03, 0.3, engine="numpy", truth=perturb(
            Unicycle(), disturbance={"x4": {"sine": {"amplitude": 0.1, "frequency": 500.0}}}))


def test_a_model_with_a_state_named_t_refuses_a_time_varying_disturbance():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Timed(Unicycle):
        state_names = ("x1", "x2", "x3", "t")

    with pytest.raises(ParameterError, match=r"appends the truth state 't'"):
        perturb(Timed(), disturbance={"x3": {"sine": {"amplitude": 1.0, "frequency": 1.0}}})
    assert perturb(Timed(), disturbance={"x3": {"constant": 1.0}}).bias == (("x3", 1.0),)


def test_sil_refuses_a_measurement_bias_with_the_reason():
    from sdtrack.deploy.sil import run_sil

    with pytest.raises(ParameterError, match=r"SIL cannot run a measurement bias"):
        run_sil(CTHold(delay=1), REF, X0, T, 0.3, plant=Unicycle(),
                truth=perturb(Unicycle(), measurement_bias={"x4": 0.01}))


def _rate_limited_oracle(rates, w0, n):
    """The SD loop of :func:`_oracle_sd` on the unicycle whose applied input ramps at
    ``+-r_i`` from ``w_i`` towards ``U_k`` and then stays, written as an explicit function of
    time on each hold interval (``w(s) = w0 + sign(U - w0) min(r s, |U - w0|)``) and
    integrated by DOP853 piecewise between the instants the ramps end (no truth state)."""
    xs, us, ws, u_prev = [np.asarray(X0, float)], [], [np.asarray(w0, float)], np.zeros(2)
    r = np.asarray(rates, float)
    for k in range(n):
        d = REF.derivatives(np.array([k * T, (k + 1) * T]))
        y = xs[max(k - 1, 0)]
        x_hat = y if k == 0 else independent.rk4(y, u_prev, T)
        u = independent.sd_control(x_hat, d[0], d[1], T, 14.0, 100.0)
        w, gap = ws[k], u - ws[k]

        def applied(s, w=w, gap=gap):
            return w + np.sign(gap) * np.minimum(r * s, np.abs(gap))

        cuts = sorted({0.0, T, *(min(abs(g) / ri, T) for g, ri in zip(gap, r, strict=True))})
        x = xs[k]
        for a, b in itertools.pairwise(cuts):
            if b > a:
                x = solve_ivp(lambda s, z: independent.unicycle(z, applied(s)), (a, b), x,
                              method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        xs.append(x)
        ws.append(applied(T))
        us.append(u)
        u_prev = u
    return np.array(xs), np.array(ws), np.array(us)


def test_a_rate_limit_ramps_the_applied_input_in_the_loop():
    """Rate limits of 1e4 m/s^3 and 1e4 rad/s^2 from rest (w = 0): the loop's states and
    applied inputs against the oracle above. The truth splits each hold at the instants the
    ramps end and takes 16 RK4 steps on each segment (a smooth field there): 8.7e-9 m and
    1.2e-7 in the applied inputs measured over 40 periods; bounds 10x that."""
    rates = (1e4, 1e4)
    truth = perturb(Unicycle(), rate_limit={"u1": rates[0], "u2": rates[1]})
    assert truth.state_names[4:] == ("u1_applied", "u2_applied")
    ours = simulate(SD, REF, X0, T, N * T, truth=truth, engine="numpy")
    xs, ws, us = _rate_limited_oracle(rates, (0.0, 0.0), N)
    np.testing.assert_allclose(ours.states[:, :4], xs, rtol=0, atol=1e-7)
    np.testing.assert_allclose(ours.states[:, 4:], ws, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours.inputs, us, rtol=0, atol=1e-6)
    assert np.any(np.abs(ws[1:] - us) > 1.0)  # the limit binds: the applied input lags U_k
    nominal = simulate(SD, REF, X0, T, N * T, engine="numpy")
    assert np.max(np.abs(nominal.states[:, :2] - ours.states[:, :2])) > 0.1


def test_one_rate_limited_hold_is_the_piecewise_ramp():
    """One hold from 20 random states, applied inputs and commands, against DOP853 on the
    explicit ramp split at its corners (rtol 1e-13): the ramp ends exactly where it should
    (``w`` to rounding), the position within 1e-10 m (RK4 on the smooth segments)."""
    rng = np.random.default_rng(12)
    r = np.array([50.0, 20.0])
    truth = perturb(Unicycle(), rate_limit={"u1": r[0], "u2": r[1]}).for_period(T)
    step = truth.hold_step()
    for _ in range(20):
        x = np.r_[rng.normal(0, 5, 2), rng.uniform(0.5, 20), rng.uniform(-3, 3),
                  rng.normal(0, 1, 2)]
        u = rng.normal(0, 1.5, 2)
        got = np.array([float(c) for c in step(tuple(x), tuple(u), T)])
        gap = u - x[4:]
        cuts = sorted({0.0, T, *np.minimum(np.abs(gap) / r, T)})
        z = x[:4]
        for a, b in itertools.pairwise(cuts):
            z = solve_ivp(lambda s, q, w0=x[4:], gap=gap: independent.unicycle(
                q, w0 + np.sign(gap) * np.minimum(r * s, np.abs(gap))), (a, b), z,
                method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
        w = x[4:] + np.sign(gap) * np.minimum(r * T, np.abs(gap))
        np.testing.assert_allclose(got[4:], w, rtol=0, atol=1e-14)
        np.testing.assert_allclose(got[:4], z, rtol=0, atol=1e-10)


@pytest.mark.parametrize("kwargs, message", [
    (dict(rate_limit={"u1": 0.0}), r"rate_limit.u1 must be in \(0, 1e\+09\] \(input units "
                                   r"/ s\), got 0.0"),
    (dict(rate_limit={"x3": 1.0}), r"rate_limit: unknown name 'x3'; allowed: \['u1', 'u2'\]"),
    (dict(rate_limit={"u1": 1.0}, initial={"u2_applied": 1.0}),
     r"initial: unknown name 'u2_applied'; allowed: \['u1_applied'\]"),
])
def test_bad_rate_limits_name_the_parameter(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        perturb(Unicycle(), **kwargs)


def test_the_c_engine_runs_a_rate_limit_under_timing_faults_with_the_numpy_bits():
    """Jitter, latency and lost samples split the hold intervals: the rate-limited hold of
    a partial interval, the same bits on both engines, and its initial applied input."""
    from sdtrack.engine.compiler import ToolchainError, find_cc
    from sdtrack.run.timing import Timing

    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    truth = perturb(Unicycle(), rate_limit={"u1": 1e4, "u2": 1e4}, initial={"u1_applied": 2.0})
    timing = Timing(jitter=0.003, latency=0.01, sample_loss=0.1, seed=2)
    law = CTHold(delay=1)
    runs = {e: simulate(law, REF, X0, T, 1.2, truth=truth, engine=e, timing=timing)
            for e in ("numpy", "c")}
    np.testing.assert_array_equal(runs["numpy"].states, runs["c"].states)
    assert runs["c"].states[0, 4] == 2.0 and runs["c"].states[0, 5] == 0.0


def _dead_time_oracle(d, n, field=None, x0=X0):
    """The SD loop of :func:`_oracle_sd` on the unicycle acting on the input applied ``d``
    earlier, by index: on ``[t_k, t_k+1)`` the input sent at ``t_j`` acts from ``t_j + d``;
    before ``d``, 0. DOP853 on each piece (no line of states)."""
    xs, us, u_prev = [np.asarray(x0, float)], [], np.zeros(2)
    field = field or (lambda s, z, v: independent.unicycle(z, v))
    for k in range(n):
        dk = REF.derivatives(np.array([k * T, (k + 1) * T]))
        y = xs[max(k - 1, 0)][:4]
        x_hat = y if k == 0 else independent.rk4(y, u_prev, T)
        u = independent.sd_control(x_hat, dk[0], dk[1], T, 14.0, 100.0)
        us.append(u)
        sent = [(-np.inf, np.zeros(2))] + [(j * T, us[j]) for j in range(k + 1)]
        cuts = sorted({k * T, (k + 1) * T, *(t + d for t, _ in sent
                                             if k * T < t + d < (k + 1) * T)})
        x = xs[k]
        for a, b in itertools.pairwise(cuts):
            active = [v for t, v in sent if t + d <= a + 1e-15][-1]
            x = solve_ivp(lambda s, z, v=active: field(s, z, v), (a, b), x,
                          method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        xs.append(x)
        u_prev = u
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("d", [0.01, 0.045])
def test_a_dead_time_acts_on_the_input_sent_d_earlier(d):
    """A dead time within a period (10 ms) and past one (45 ms: the input of two periods
    back, then of one): the loop against the oracle's indexing. Each piece is the
    unicycle's exact step (DOP853's 1e-12 amplified by the loop, as for the gain test)."""
    truth = perturb(Unicycle(), dead_time=d)
    ours = simulate(SD, REF, X0, T, N * T, truth=truth, engine="numpy")
    xs, us = _dead_time_oracle(d, N)
    np.testing.assert_allclose(ours.states[:, :4], xs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours.inputs, us, rtol=0, atol=1e-7)
    np.testing.assert_allclose(ours.states[:, 4], np.arange(N + 1) * T, rtol=0, atol=1e-13)
    nominal = simulate(SD, REF, X0, T, N * T, engine="numpy")
    assert np.max(np.abs(nominal.states[:, :2] - ours.states[:, :2])) > 1e-2


def test_a_dead_time_runs_on_c_under_timing_faults_with_the_numpy_bits():
    """A dead time ahead of a gain error and an input bias (each piece the exact step),
    under jitter, latency and lost samples (the hold called on partial intervals): the same
    bits on both engines. (A dead time ahead of an RK4 hold, a sine or a drag, unrolls one
    RK4 hold per line entry: its kernel takes minutes to compile.)"""
    from sdtrack.engine.compiler import ToolchainError, find_cc
    from sdtrack.run.timing import Timing

    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    truth = perturb(Unicycle(), dead_time=0.02, gain={"u1": 0.05}, input_bias={"u2": 0.1})
    timing = Timing(jitter=0.003, latency=0.01, sample_loss=0.1, seed=2)
    law = CTHold(delay=1)
    runs = {e: simulate(law, REF, X0, T, 1.2, truth=truth, engine=e, timing=timing)
            for e in ("numpy", "c")}
    np.testing.assert_array_equal(runs["numpy"].states, runs["c"].states)
    assert np.isfinite(runs["c"].states).all()


def test_a_dead_time_ahead_of_a_gain_error_and_a_lag():
    """Composition: the delayed input, 10 % high on u1, drives a 10 ms lag (each piece the
    lag-aware model's semi-analytic hold), against the oracle's indexing with the
    hand-written lagged unicycle. Relative 1e-9 too: the paper's law does not take 45 ms and
    a lag, and the actuator states grow large within 40 periods."""
    d, tau = 0.045, 0.01
    truth = perturb(Unicycle(), dead_time=d, lag=tau, gain={"u1": 0.1})
    assert replace(truth, dead_time=None).lag_model is not None
    ours = simulate(SD, REF, X0, T, N * T, truth=truth, engine="numpy")
    xs, us = _dead_time_oracle(d, N, _unicycle(gain=(0.1, 0.0), lag=tau), np.r_[X0, 0.0, 0.0])
    np.testing.assert_allclose(ours.states[:, :6], xs, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("kwargs, message", [
    (dict(dead_time=0.0), r"dead_time must be in \(0, 1e\+09\] \(seconds, and shorter than "
                          r"the horizon\), got 0.0"),
    (dict(dead_time=-0.01), r"dead_time must be in \(0"),
    (dict(dead_time="1 ms"), r"dead_time must be a number, got '1 ms'"),
])
def test_bad_dead_times_name_the_parameter(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        perturb(Unicycle(), **kwargs)


def test_a_dead_time_beyond_the_horizon_or_the_line_is_refused_before_any_work():
    with pytest.raises(ParameterError, match=r"dead_time = 0.3 s is beyond the horizon "
                                             r"t_end = 0.3 s"):
        simulate(SD, REF, X0, T, 0.3, truth=perturb(Unicycle(), dead_time=0.3))
    # 64 entries at most, 3 spare: 61 periods of 30 ms = 1.83 s
    with pytest.raises(ParameterError, match=r"at most 61 \(dead_time <= 1.83 s"):
        simulate(SD, REF, X0, T, 3.0, truth=perturb(Unicycle(), dead_time=2.0))
    with pytest.raises(ParameterError, match=r"a dead-time truth has no vector field"):
        perturb(Unicycle(), dead_time=0.01).dynamics(np.zeros(4), np.zeros(2))


def test_sil_drives_a_delayed_gain_error_truth_bit_true():
    """The generated C (fixed point, the paper's CT+Hold type table) in the one loop on a
    truth with a 20 ms dead time, a gain error and an input bias: 0 LSB against the
    simulation, and the truth's 17 states (4, the time, a line of 4 entries)."""
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import ToolchainError, find_cc
    from sdtrack.experiments.paper import paper_type_table
    from sdtrack.fixed.fixed import FixedPoint

    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    truth = perturb(Unicycle(), dead_time=0.02, gain={"u1": 0.05}, input_bias={"u2": 0.1})
    res = run_sil(CTHold(delay=1), REF, X0, T, 1.2, plant=Unicycle(), truth=truth,
                  arithmetic=FixedPoint(paper_type_table("cthold")))
    assert res.bit_true
    assert res.states_c.shape[-1] == 4 + 1 + 4 * 3


def test_the_fixed_point_ranges_see_the_measurement_bias():
    """record_ranges (the input of a type table's autoscale) records what the law samples:
    the range of measurement.x1 and .x4 is that of the loop's sampled states plus the bias
    (the same float sums: equal)."""
    from sdtrack.run.simulate import record_ranges

    truth = perturb(Unicycle(), measurement_bias={"x1": 0.5, "x4": 0.01})
    ranges = record_ranges(SD, REF, X0, T, 0.9, truth=truth)
    states = simulate(SD, REF, X0, T, 0.9, truth=truth, engine="numpy").states[:-1]
    for j, (name, b) in enumerate((("x1", 0.5), ("x4", 0.01))):
        col = states[:, 0 if j == 0 else 3] + b
        assert ranges[f"measurement.{name}"] == (col.min(), col.max())
