"""A truth plant apart from the law's model (sdtrack.model.truth), in the one loop.

The oracle is a plain closed loop written here: the paper's SD law of ``tests/independent.py``
(RK4 estimator on the *model*) against a truth whose perturbed dynamics are written out by
hand below and integrated by DOP853 on every hold interval. It shares no code with the
truth's traced vector field or the loop.
"""

from __future__ import annotations

import independent
import independent_timing
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sdtrack.errors import ParameterError
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import RK4_STEPS_PER_TAU, Truth, perturb, rk4_substeps
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing, TimingTrace

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
T = 0.03


def _truth_field(bias=(0.0, 0.0), drag_v=None, lag=None):
    """The unicycle (25) with an acceleration and turn-rate bias, a speed drag and
    first-order actuators, written out by hand."""
    def f(x, u):
        a, w = (x[4], x[5]) if lag else (u[0], u[1])
        dv = a + bias[0] - (x[2] / drag_v if drag_v else 0.0)
        out = [x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), dv, w + bias[1]]
        if lag:
            out += [(u[0] - x[4]) / lag, (u[1] - x[5]) / lag]
        return np.array(out)
    return f


def _oracle_sd(field, x0, n, k1=14.0, k2=100.0):
    """The SD loop of tests/independent.py, the law on the model, the plant ``field``."""
    xs, us, u_prev = [np.asarray(x0, float)], [], np.zeros(2)
    for k in range(n):
        d = REF.derivatives(np.array([k * T, (k + 1) * T]))
        y_prev = xs[max(k - 1, 0)][:4]
        x_hat = xs[0][:4] if k == 0 else independent.rk4(y_prev, u_prev, T)
        u = independent.sd_control(x_hat, d[0], d[1], T, k1, k2)
        sol = solve_ivp(lambda t, s, u=u: field(s, u), (0.0, T), xs[k], method="DOP853",
                        rtol=1e-12, atol=1e-12)
        xs.append(sol.y[:, -1])
        us.append(u)
        u_prev = u
    return np.array(xs), np.array(us)


CASES = {
    "acceleration bias": (dict(bias={"x3": 5.0}), dict(bias=(5.0, 0.0))),
    "turn-rate bias": (dict(bias={"x4": 0.5}), dict(bias=(0.0, 0.5))),
    "speed drag": (dict(drag={"x3": 1.0}), dict(drag_v=1.0)),
    "actuator lag": (dict(lag=0.01), dict(lag=0.01)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_loop_drives_the_truth_and_the_law_samples_the_model(case):
    """States and inputs agree with the hand-written truth integrated by DOP853 (the law's
    own arithmetic is the same float64 formulas: the bound is the truth's integration,
    RK4 at 48 steps per time constant, amplified by the closed loop over 40 periods)."""
    ours_kw, theirs_kw = CASES[case]
    n = 40
    ours = simulate(EstimatorPredictor(estimator="rk4"), REF, X0, T, n * T,
                    truth=perturb(Unicycle(), **ours_kw))
    x0 = np.concatenate([X0, np.zeros(2)]) if "lag" in theirs_kw else X0
    xs, us = _oracle_sd(_truth_field(**theirs_kw), x0, n)
    assert ours.states.shape == xs.shape
    np.testing.assert_allclose(ours.states, xs, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-7, atol=1e-7)
    nominal = simulate(EstimatorPredictor(estimator="rk4"), REF, X0, T, n * T)
    assert np.max(np.abs(nominal.states[:, :2] - ours.states[:, :2])) > 1e-3  # it acts


@pytest.mark.parametrize("tau", [0.005, 0.01, 0.02])
def test_a_lag_truth_holds_a_period_to_1e_9_m(tau):
    """The issue's accuracy: the hold over one period of a lagged truth within 1e-9 m of
    DOP853 at rtol = 1e-13 (the lag-aware model's semi-analytic hold; a 5 ms lag at
    T = 30 ms is T / tau = 6, where a coarse RK4 goes unstable)."""
    assert perturb(Unicycle(), lag=tau).lag_model is not None
    truth = perturb(Unicycle(), lag=tau).for_period(T)
    assert truth.hold_substeps == Unicycle.hold_substeps  # no RK4 steps on its lag rows
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.normal(0, 5, (20, 2)), rng.uniform(0.5, 20, 20),
                         rng.uniform(-3, 3, 20), rng.normal(0, 30, (20, 2))])
    u = np.column_stack([rng.normal(0, 50, 20), rng.normal(0, 10, 20)])
    step = truth.hold_step()
    got = np.stack(step(tuple(x.T), tuple(u.T), T), axis=-1)
    field = _truth_field(lag=tau)
    for i in range(20):
        ref = solve_ivp(lambda t, s, i=i: field(s, u[i]), (0.0, T), x[i], method="DOP853",
                        rtol=1e-13, atol=1e-13).y[:, -1]
        assert np.max(np.abs(got[i, :2] - ref[:2])) < 1e-9


def test_the_rk4_hold_of_a_lag_with_drag_stays_within_2e_8_m():
    """Drag and lag together have no closed form: RK4 at 48 steps per time constant."""
    truth = perturb(Unicycle(), lag=0.01, drag={"x3": 1.0}).for_period(T)
    assert truth.lag_model is None
    rng = np.random.default_rng(4)
    x = np.column_stack([rng.normal(0, 5, (10, 2)), rng.uniform(0.5, 20, 10),
                         rng.uniform(-3, 3, 10), rng.normal(0, 30, (10, 2))])
    u = np.column_stack([rng.normal(0, 50, 10), rng.normal(0, 10, 10)])
    got = np.stack(truth.hold_step()(tuple(x.T), tuple(u.T), T), axis=-1)
    field = _truth_field(drag_v=1.0, lag=0.01)
    for i in range(10):
        ref = solve_ivp(lambda t, s, i=i: field(s, u[i]), (0.0, T), x[i], method="DOP853",
                        rtol=1e-13, atol=1e-13).y[:, -1]
        assert np.max(np.abs(got[i, :2] - ref[:2])) < 2e-8


def test_a_lag_faster_than_rk4_could_take_runs_on_the_semi_analytic_hold():
    """A 0.3 ms lag at T = 30 ms (T / tau = 100) would need 4800 RK4 steps per period, more
    than :data:`MAX_SUBSTEPS`; its hold has none on the lag rows, and it holds to 1e-9 m."""
    truth = perturb(Unicycle(), lag=0.0003).for_period(T)
    x, u = np.array([1.0, 2.0, 8.0, 0.4, 20.0, -1.0]), np.array([30.0, 2.0])
    got = np.array(truth.hold_step()(tuple(x), tuple(u), T))
    ref = solve_ivp(lambda t, s: _truth_field(lag=0.0003)(s, u), (0.0, T), x,
                    method="Radau", rtol=1e-13, atol=1e-13).y[:, -1]
    assert np.max(np.abs(got[:2] - ref[:2])) < 1e-9


def test_rk4_on_a_lag_aware_model_steps_for_the_models_own_time_constant():
    """A perturbation that takes a lag-aware model off its closed form (a bias on a position)
    integrates the model's stiff actuator rows by RK4: its step follows the model's tau."""
    from sdtrack.model.plants.actuated import with_actuator_lag

    model = with_actuator_lag(Unicycle(), 0.01)
    truth = perturb(model, bias={"x1": 0.0}).for_period(T)
    assert truth.hold_substeps == int(np.ceil(RK4_STEPS_PER_TAU * T / 0.01))
    x, u = np.array([1.0, 2.0, 20.0, 0.3, 100.0, 5.0]), np.array([50.0, -3.0])
    got = np.array(truth.hold_step()(tuple(x), tuple(u), T))
    ref = model.dop853_step(x, u, T)[0]
    assert np.max(np.abs(got[:2] - ref[:2])) < 2e-8  # 9e-5 m at the model's 16 steps


def test_a_bias_on_an_integrator_is_the_exact_step_with_a_shifted_input():
    truth = perturb(Unicycle(), bias={"x3": 5.0, "x4": -0.5})
    assert truth.exact
    x, u = np.array([1.0, 2.0, 3.0, 0.4]), np.array([0.5, 0.2])
    got = np.array(truth.hold_step()(tuple(x), tuple(u), 0.2))
    ref = solve_ivp(lambda t, s: _truth_field(bias=(5.0, -0.5))(s, u), (0.0, 0.2), x,
                    method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11)
    assert not perturb(Unicycle(), drag={"x3": 2.0}).exact


def test_substeps_follow_the_fastest_time_constant_and_refuse_an_absurd_one():
    assert rk4_substeps(perturb(Unicycle(), bias={"x3": 1.0}), T) == Unicycle.hold_substeps
    assert rk4_substeps(perturb(Unicycle(), drag={"x3": 0.01}, lag=0.005), T) == 288
    with pytest.raises(ParameterError, match="time constant of 1e-06 s is too fast"):
        rk4_substeps(perturb(Unicycle(), lag=1e-6), T)


@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_engines_and_arithmetics_run_the_truth(engine):
    """The same bits on both engines (float64 and fixed point) and under timing faults;
    fixed point stays within quantization of float64 on the lagged truth."""
    truth = perturb(Unicycle(), lag=0.01, bias={"x4": 0.3})
    law = CTHold(delay=1)
    timing = Timing(jitter=0.003, latency=0.01, sample_loss=0.1, seed=2)
    runs = {e: simulate(law, REF, X0, T, 1.2, truth=truth, engine=e, timing=timing)
            for e in ("numpy", engine)}
    np.testing.assert_array_equal(runs["numpy"].states, runs[engine].states)
    assert runs[engine].states.shape[-1] == 6
    from sdtrack.experiments.paper import paper_type_table

    fx = FixedPoint(paper_type_table("cthold"))
    biased = perturb(Unicycle(), bias={"x4": 0.3})  # a loop that stays near the reference
    fixed = simulate(law, REF, X0, T, 1.2, truth=biased, engine=engine, arithmetic=fx)
    flt = simulate(law, REF, X0, T, 1.2, truth=biased, engine=engine)
    nominal = np.max(np.abs(simulate(law, REF, X0, T, 1.2, arithmetic=fx).states[:, :2]
                            - simulate(law, REF, X0, T, 1.2).states[:, :2]))
    assert np.max(np.abs(fixed.states[:, :2] - flt.states[:, :2])) < 3 * nominal + 1e-3
    lagged = {e: simulate(law, REF, X0, T, 1.2, truth=truth, engine=e, arithmetic=fx,
                          timing=timing) for e in ("numpy", engine)}
    np.testing.assert_array_equal(lagged["numpy"].states, lagged[engine].states)
    assert np.isfinite(lagged[engine].states).all()


def test_timing_faults_on_a_truth_match_the_event_driven_oracle(monkeypatch):
    """The event-driven oracle of tests/independent_timing.py with its plant swapped for the
    hand-written lagged truth: grid states and sample-instant states agree."""
    field = _truth_field(lag=0.008, bias=(0.0, 0.2))

    def hold(x, u, h, rtol=1e-12, atol=1e-12):
        return solve_ivp(lambda t, s: field(s, u), (0.0, h), x, method="DOP853",
                         rtol=rtol, atol=atol).y[:, -1]

    monkeypatch.setattr(independent_timing, "hold", hold)
    n, period = 30, 0.01
    ref = Sinusoid(amplitude=(2.0, 0.0), frequency=(1.0, 0.0), velocity=(0.0, 1.0))
    x0 = ref.initial_state((0.3, -0.2))
    rng = np.random.default_rng(5)
    times = np.arange(n + 1) * period + np.r_[0.0, rng.uniform(-0.002, 0.002, n)]
    comp = rng.uniform(0.001, 0.004, n + 1)
    lost_s, lost_a = rng.random(n + 1) < 0.1, rng.random(n + 1) < 0.1
    lost_s[0] = lost_a[0] = False
    timing = Timing(trace=TimingTrace(times, comp, lost_s, lost_a), overrun_policy="skip")
    truth = perturb(Unicycle(), lag=0.008, bias={"x4": 0.2})
    ours = simulate(CTHold(delay=0), ref, x0, period, n * period, timing=timing, truth=truth)
    law = independent_timing.cthold0(ref, period=period)
    grid, at_samples = independent_timing.simulate_timed(
        lambda y, k, s, last: law(y[:4], k, s, last), ref, np.concatenate([x0, [0.0, 0.0]]),
        period, n, times, comp, lost_s, lost_a, "skip")
    np.testing.assert_allclose(ours.states, grid, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(ours.sample_states, at_samples, rtol=1e-8, atol=1e-9)


def test_a_truth_may_be_another_parameter_value_and_measure_renamed_states():
    """A truth that is the model with another parameter is the model's own loop there; a
    measurement map reads the model's states from differently ordered truth states."""
    from dataclasses import dataclass

    from sdtrack.laws.flat import FlatEstimatorPredictor
    from sdtrack.model.plants import KinematicCar

    car = KinematicCar()
    wrong = KinematicCar(wheelbase=1.2 * car.wheelbase)
    law = FlatEstimatorPredictor()
    ref = Sinusoid(amplitude=(2.0, 0.0), frequency=(0.5, 0.0), velocity=(0.0, 3.0))
    x0 = np.asarray(ref.initial_state((0.5, 0.2)), float)
    x0c = np.concatenate([x0, np.zeros(car.n_states - 4)])
    mismatched = simulate(law, ref, x0c, 0.02, 1.0, plant=car, truth=wrong)
    itself = simulate(law, ref, x0c, 0.02, 1.0, plant=wrong)
    assert np.max(np.abs(mismatched.states - itself.states)) > 1e-6  # the law's model differs

    @dataclass(frozen=True)
    class Swapped(Unicycle):  # heading and speed stored the other way round
        name = "swapped"
        state_names = ("x1", "x2", "heading", "speed")

        def vector_field(self, xp):
            f = Unicycle.vector_field(self, xp)
            return xp.function(lambda x, u: _swap(f(_swap(x), u)))

        def zoh_step(self, xp):
            return None

    swapped = Truth(Swapped(), measure=(("x3", "speed"), ("x4", "heading")))
    sd = EstimatorPredictor()
    a = simulate(sd, REF, X0, T, 0.9, truth=swapped)
    b = simulate(sd, REF, X0, T, 0.9)
    # the swapped truth has no exact step: 16 RK4 steps per period against (25)'s closed form
    np.testing.assert_allclose(a.states[:, [0, 1, 3, 2]], b.states, rtol=1e-7, atol=1e-7)


def _swap(x):
    return (x[0], x[1], x[3], x[2])


@pytest.mark.parametrize("kwargs, message", [
    (dict(truth=perturb(Unicycle(), lag=0.01)), None),
    (dict(truth="a truck"), "truth must be a plant"),
    (dict(truth=Truth(perturb(Unicycle(), lag=0.01), measure=(("x3", "nope"),))),
     "maps the model's state 'x3' to 'nope'"),
])
def test_bad_truths_are_refused_before_any_work(kwargs, message):
    if message is None:
        simulate(EstimatorPredictor(), REF, X0, T, 0.09, **kwargs)
        return
    with pytest.raises(ParameterError, match=message):
        simulate(EstimatorPredictor(), REF, X0, T, 0.09, **kwargs)


@pytest.mark.parametrize("kwargs, message", [
    (dict(lag=0.0), r"lag.u1 must be in \(0, 1e\+09\] \(seconds\), got 0.0"),
    (dict(lag=-1.0), r"lag.u1 must be in \(0"),
    (dict(lag=True), r"lag.u1 must be a number, got True"),
    (dict(lag="0.1"), r"lag.u1 must be a number, got '0.1'"),
    (dict(drag={"x3": float("inf")}), r"drag.x3 must be in \(0"),
    (dict(bias={"x1": 1e308}), r"bias.x1 must be finite, \|value\| <= 1e\+09"),
    (dict(bias={"speed": 1.0}), r"bias: unknown name 'speed'; allowed: \['x1'"),
    (dict(lag={"u3": 0.01}), r"lag: unknown name 'u3'"),
    (dict(bias={"x3": "fast"}), r"bias.x3 must be a number"),
    (dict(bias=[1.0]), r"bias must be a table"),
])
def test_bad_perturbations_name_the_parameter(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        perturb(Unicycle(), **kwargs)


def test_bad_models_and_measurements_are_refused_with_their_names():
    from sdtrack.model.plants.actuated import with_actuator_lag

    with pytest.raises(ParameterError, match="perturb: model must be a plant"):
        perturb(5, lag=0.01)
    with pytest.raises(ParameterError, match=r"already has the actuator states \['u1_act'"):
        perturb(with_actuator_lag(Unicycle(), 0.01), lag=0.02)
    lagged = perturb(Unicycle(), lag=0.01)
    assert Truth(lagged, measure={"x1": "x1"}).measure == (("x1", "x1"),)
    with pytest.raises(ParameterError, match=r"measure names \['q'\], not states"):
        Truth(lagged, measure={"q": "x1"}).indices(Unicycle())
    with pytest.raises(ParameterError, match=r"maps the model's state 'x1' to 'zz'"):
        Truth(lagged, measure={"x1": "zz"}).indices(Unicycle())
    with pytest.raises(ParameterError, match="measure must be a table"):
        Truth(lagged, measure=[1, 2])


LIMITS = (400.0, 60.0)  # examples/predictive.toml's: the paper's reference runs at 100 m/s


def _oracle_predictive(law, field, x0, n):
    """The predictive law's loop written here: the estimate (29) by DOP853 on the *model*
    (``independent.hold``) from the last sample and input, the plan shifted and improved by
    the law's Gauss-Newton solver (checked against KKT, SLSQP and IPOPT in
    tests/test_predictive.py and tests/test_nmpc.py; here the loop around it is under test),
    the truth ``field`` integrated by DOP853 over every period."""
    from sdtrack.engine import c_predictive as pk

    m, h = law.points, law.horizon
    z = REF.derivatives(np.arange((n + h) * m + 1) * (T / m))[:, 0, :]
    zref = np.ascontiguousarray(z[:, 0] + 1j * z[:, 1])
    dz = REF.derivatives(np.arange(n + h + 1) * T)[:, 1, :]
    zvel = np.ascontiguousarray(dz[:, 0] + 1j * dz[:, 1])
    weight = law.effort * (T * T / 2) ** 2
    xs, us = [np.asarray(x0, float)], []
    y_prev = u_prev = None  # the last sample and input the law read and sent
    for k in range(n):
        y = xs[k][:4]
        if k == 0:
            d = REF.derivatives(np.array([0.0, T]))
            plan = np.tile(independent.sd_control(y, d[0], d[1], T, 14.0, 100.0), h)
            x_hat, its = y, law.first_iterations
        else:
            x_hat, its = independent.hold(y_prev, u_prev, T), law.iterations
            plan[:-2] = plan[2:].copy()
        pk.gauss_newton(np.asarray(x_hat, float), plan, zref, zvel, k * m, T, m, its,
                        law.damping, weight, law.terminal, *law.limits, -np.inf)
        u = plan[:2].copy()
        sol = solve_ivp(lambda t, s, u=u: field(s, u), (0.0, T), xs[k], method="DOP853",
                        rtol=1e-12, atol=1e-12)
        xs.append(sol.y[:, -1])
        us.append(u)
        y_prev, u_prev = y, u
    return np.array(xs), np.array(us)


@pytest.mark.parametrize(("ours_kw", "theirs_kw"), [
    (dict(bias={"x4": 0.5}, lag=0.01), dict(bias=(0.0, 0.5), lag=0.01)),
    (dict(drag={"x3": 1.0}, bias={"x3": 5.0}), dict(drag_v=1.0, bias=(5.0, 0.0))),
], ids=["lag-and-turn-bias", "drag-and-acceleration-bias"])
def test_the_predictive_law_drives_a_truth_and_predicts_with_its_model(ours_kw, theirs_kw):
    """The predictive law in the one loop on a truth (it used to be refused): states and
    inputs agree with the loop written here on the hand-written truth.

    Tolerance: DOP853 at rtol 1e-12 against the truth's own hold (semi-analytic lag; RK4 at
    48 steps per time constant for drag), through the closed loop and the solver's active
    set over 40 periods: measured at most 7.6e-7 on states up to 400 (the lagged actuators)
    and 8.3e-7 on inputs up to 400; rtol 1e-7 with atol 1e-6 leaves ten or more."""
    x0 = REF.initial_state((0.3, -0.2))
    law = PredictiveSD(10, limits=LIMITS)
    n = 40
    ours = simulate(law, REF, x0, T, n * T, truth=perturb(Unicycle(), **ours_kw))
    start = np.concatenate([x0, np.zeros(2)]) if "lag" in theirs_kw else x0
    xs, us = _oracle_predictive(law, _truth_field(**theirs_kw), start, n)
    assert ours.states.shape == xs.shape
    np.testing.assert_allclose(ours.states, xs, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-7, atol=1e-6)
    nominal = simulate(law, REF, x0, T, n * T)
    assert np.max(np.abs(nominal.states[:, :2] - ours.states[:, :2])) > 0.1  # it acts


def test_the_predictive_law_runs_each_loop_s_own_truth():
    """Per-loop truth values (a sweep's truth axes) on the predictive law: each loop of the
    batch is, bit for bit, the loop alone with its own truth; faults and metrics-only runs
    come from the same loop."""
    x0 = np.broadcast_to(REF.initial_state((0.3, -0.2)), (3, 4))
    law = PredictiveSD(5, limits=LIMITS)
    bias, lag = np.array([0.0, 0.3, -0.4]), np.array([0.005, 0.01, 0.015])
    batch = simulate(law, REF, x0, T, 0.6, truth=perturb(Unicycle(), bias={"x4": bias},
                                                          lag=lag))
    for i in range(3):
        alone = simulate(law, REF, x0[i], T, 0.6,
                         truth=perturb(Unicycle(), bias={"x4": float(bias[i])},
                                       lag=float(lag[i])))
        np.testing.assert_array_equal(batch.states[i], alone.states)
    metrics = simulate(law, REF, x0, T, 0.6, keep="metrics", steady_state_from=0.3,
                       truth=perturb(Unicycle(), bias={"x4": bias}, lag=lag))
    np.testing.assert_allclose(metrics.values["rms_error_m"],
                               batch.metrics(0.3)["rms_error_m"], rtol=1e-12)


def test_a_scenario_truth_table_is_the_truth_simulate_gets(tmp_path):
    """examples/truth_observer.toml through the CLI writes the metrics of simulate(truth=...),
    and the numbers its comment quotes: 0.059 m with the observer, 0.88 m without."""
    import csv
    from pathlib import Path

    from typer.testing import CliRunner

    from sdtrack.cli.main import app

    example = Path(__file__).parent.parent / "examples" / "truth_observer.toml"
    r = CliRunner().invoke(app, ["simulate", str(example), "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(open(next(tmp_path.glob("*.metrics.csv")))))
    truth = perturb(Unicycle(), bias={"x3": 5.0, "x4": 0.5})
    ours = simulate(EstimatorPredictor(estimator="rk4", observer="constant"), REF, X0, T, 7.98,
                    truth=truth)
    expected = float(ours.metrics(4.0)["max_error_after_2s_m"])
    assert float(rows[0]["max_error_after_2s_m"]) == pytest.approx(expected, rel=1e-12)
    assert round(expected, 3) == 0.059
    without = simulate(EstimatorPredictor(estimator="rk4"), REF, X0, T, 7.98, truth=truth)
    assert round(float(without.metrics(4.0)["max_error_after_2s_m"]), 2) == 0.88


@pytest.mark.parametrize("truth, message", [
    ({"lag": 0.0}, r"truth.lag"),
    ({"lag": {"u9": 0.01}}, r"lag: unknown name 'u9'"),
    ({"drag": {"x3": -1.0}}, r"truth.drag.x3"),
    ({"bias": {"x4": "high"}}, r"truth.bias.x4"),
    ({"wind": 3.0}, r"truth.wind"),
    # a union field's error is one line in the file's names, not one per member pydantic tried
    ({"lag": -1.0}, r"\n  truth.lag: Input should be greater than 0 \(got -1.0\)$"),
    ({"lag": "x"}, r"\n  truth.lag: Input should be a valid number or a valid dictionary"
                   r" \(got 'x'\)$"),
    ({"disturbance": {"x4": {"sine": {"amplitude": 1.0, "frequency": -1.0}}}},
     r"\n  truth.disturbance.x4.sine.frequency: Input should be greater than 0 \(got -1.0\)$"),
    ({"parameters": {"singular_speed": "a"}},
     r"\n  truth.parameters.singular_speed: Input should be a valid number or a valid list"),
])
def test_a_bad_truth_table_is_refused_naming_the_field(truth, message):
    from sdtrack.config.scenario import check_scenario, parse_scenario
    from sdtrack.errors import ConfigError

    body = {"name": "x", "period": T, "t_end": 0.3, "steady_state_from": 0.1, "truth": truth}
    with pytest.raises(ConfigError, match=message) as err:
        check_scenario(parse_scenario(body))
    assert "invalid scenario" not in str(err.value) or str(err.value).count("\n") == 1


def test_the_predictive_law_on_any_truth_and_what_it_refuses():
    """The predictive law is a law of the one loop: on a truth whose hold has no C form (a
    plant on numpy arrays only) it runs on the reference engine, as every law does, and
    engine='c' is refused with the one message of an extern without a C form; PIL on a truth
    (the board integrates the law's model) is refused before any work, saying what to do; a
    truth whose hold wraps angles runs (the float loop writes sd_wrap_angle)."""
    import importlib.util
    from dataclasses import dataclass
    from pathlib import Path

    from sdtrack.deploy.pil import run_pil

    spec = importlib.util.spec_from_file_location(
        "my_plant", Path(__file__).resolve().parents[1] / "examples" / "my_plant.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    law = PredictiveSD(5, limits=LIMITS)
    dragged = simulate(law, REF, X0, T, 0.3, truth=mod.DraggedUnicycle())
    free = simulate(law, REF, X0, T, 0.3)
    gap = np.abs(dragged.states - free.states).max()
    assert np.isfinite(dragged.states).all() and gap > 1e-3  # the truth's drag acts
    with pytest.raises(ParameterError, match="which has no C form"):
        simulate(law, REF, X0, T, 0.3, truth=mod.DraggedUnicycle(), engine="c")
    with pytest.raises(ParameterError, match="remove the \\[truth\\] table for sdtrack pil"):
        run_pil(law, REF, X0, T, 0.3, plant=Unicycle(), arithmetic=None,
                truth=perturb(Unicycle(), lag=0.01))

    @dataclass(frozen=True)
    class Wrapping(Unicycle):  # the unicycle, its heading wrapped before cos and sin
        def vector_field(self, xp):
            def f(x, u):
                th = xp.wrap_angle(x[3])
                return (x[2] * xp.cos(th), x[2] * xp.sin(th), u[0], u[1])
            return xp.function(f)

        def zoh_step(self, xp):
            return None

    wrapped = simulate(law, REF, X0, T, 0.3, truth=Wrapping())
    nominal = simulate(law, REF, X0, T, 0.3)
    np.testing.assert_allclose(wrapped.states, nominal.states, rtol=1e-6, atol=1e-6)


def test_a_predictive_scenario_runs_its_truth_table():
    """A predictive scenario's [truth] reaches the loop: its run is simulate(truth=...)'s."""
    from sdtrack.config.scenario import digital_run, parse_scenario, run_scenario

    sc = parse_scenario({"name": "x", "period": T, "t_end": 0.3, "steady_state_from": 0.1,
                         "controller": {"kind": "predictive", "horizon": 5},
                         "truth": {"lag": 0.01, "bias": {"x4": 0.5}}})
    run = digital_run(sc)
    want = simulate(PredictiveSD(5), run.reference, run.x0, T, 0.3,
                    truth=perturb(Unicycle(), lag=0.01, bias={"x4": 0.5}))
    got = run_scenario(sc)
    assert got.states.shape[-1] == 6
    np.testing.assert_array_equal(got.states, want.states)


def test_sil_drives_the_truth_with_the_generated_c():
    """The generated C (fixed point) in the one loop on a lagged truth: 0 LSB and the same
    overflow counts as the simulation on that truth."""
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import ToolchainError, find_cc
    from sdtrack.experiments.paper import paper_type_table

    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    truth = perturb(Unicycle(), lag=0.01, bias={"x4": 0.3})
    res = run_sil(CTHold(delay=1), REF, X0, T, 1.2, plant=Unicycle(), truth=truth,
                  arithmetic=FixedPoint(paper_type_table("cthold")))
    assert res.bit_true
    assert res.states_c.shape[-1] == 6


def test_sil_drives_a_truth_with_the_generated_predictive_law(tmp_path):
    """The predictive deliverable in the one loop on a lagged, biased truth (the truth's
    traced hold, as in the simulation): the simulation's inputs and states to 1e-12 (the
    tolerance of every float SIL)."""
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import ToolchainError, find_cc

    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    truth = perturb(Unicycle(), lag=0.01, bias={"x4": 0.3})
    res = run_sil(PredictiveSD(5, limits=LIMITS), REF, X0, T, 1.2, plant=Unicycle(),
                  truth=truth, input_limits=LIMITS, workdir=tmp_path)
    assert res.states_c.shape[-1] == 6
    assert max(res.mismatch().values()) <= 1e-12
    np.testing.assert_allclose(res.states_c, res.states_sim, rtol=1e-12, atol=1e-12)


def test_truths_that_differ_in_values_share_a_program_and_run_their_own_values():
    """The trace memo keys a truth by its skeleton and fills in its values: a lag truth (held
    by the lag-aware model's step, whose time constants are named plant.tau.*) must run its
    own lag, not the one traced first."""
    import sdtrack.ir.program as program

    law = EstimatorPredictor(estimator="rk4")
    first = perturb(Unicycle(), lag=0.01, bias={"x4": 0.3})
    second = perturb(Unicycle(), lag=0.013, bias={"x4": -0.2})
    simulate(law, REF, X0, T, 0.9, truth=first, engine="numpy")
    cached = simulate(law, REF, X0, T, 0.9, truth=second, engine="numpy").states
    program._TRACED.clear()
    fresh = simulate(law, REF, X0, T, 0.9, truth=second, engine="numpy").states
    np.testing.assert_array_equal(cached, fresh)
