"""The input-disturbance observer on the general SD law (sdtrack.laws.observer, (O4)-(O6)).

The oracle is a plain loop written here from the equations: the lag-aware law's target (31)
by ``expm`` of the 3 x 3 companion matrix and its averaging law (A2) in closed form, the
observer's (O1)-(O3) on the speed and heading rows and its estimate (O6) from the actuator
states shifted by the disturbance, the estimate and the truth (the lagged unicycle with its
biases, written out by hand) both integrated by scipy's DOP853.
"""

from __future__ import annotations

from pathlib import Path

import independent
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from sdtrack.errors import ParameterError
from sdtrack.experiments import lag_observer as lo
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.flat import EndpointSD, FlatEstimatorPredictor, gains_from_poles
from sdtrack.model.plants import CurvatureUnicycle, KinematicCar, Unicycle
from sdtrack.model.plants.actuated import with_actuator_lag
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
REF = Sinusoid.paper()
T = 0.03
POLES = (-7 + 7.14j, -7 - 7.14j, -60.0)
CHAIN = gains_from_poles(list(POLES))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _dop853(field, x, u, period=T):
    sol = solve_ivp(lambda t, s: field(s, u), (0.0, period), x, method="DOP853",
                    rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


def _lag_field(tau, bias=(0.0, 0.0)):
    """The lagged unicycle, the disturbance at the actuators' output (``V' = a + b1``,
    ``theta' = w + b2``)."""
    def field(s, u):
        return np.array([s[2] * np.cos(s[3]), s[2] * np.sin(s[3]), s[4] + bias[0],
                         s[5] + bias[1], (u[0] - s[4]) / tau, (u[1] - s[5]) / tau])
    return field


def _lag_aware_control(xh, k, tau, period=T):
    """The target (31) and the closed-form averaging law (A2) from the estimate ``xh``."""
    poly = np.real(np.poly(np.asarray(POLES)))  # s^3 + p1 s^2 + p2 s + p3
    a_d = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-poly[3], -poly[2], -poly[1]]])
    phi = expm(a_d * period)
    d = REF.derivatives(np.array([k * period, (k + 1) * period]))
    v, th, a, w = xh[2:]
    e, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    flag = np.stack([xh[:2], v * e, a * e + v * w * n])
    target = d[1, :3] + phi @ (flag - d[0, :3])
    t1, t2 = target[1], target[2]
    v_t = np.hypot(*t1)
    a_t = t1 @ t2 / v_t
    w_t = (t1[0] * t2[1] - t1[1] * t2[0]) / v_t**2
    turn = _wrap(np.arctan2(t1[1], t1[0]) - th)
    return np.array([tau * (a_t - a) + v_t - v, tau * (w_t - w) + turn]) / period


def _oracle(model, gain, tau, bias, x0, n):
    """The observer on the lag-aware law, one step at a time from (O1)-(O3) and (O6)."""
    truth, plant = _lag_field(tau, bias), _lag_field(tau)
    xs, us = [np.asarray(x0, float)], []
    s_prev, xa_prev = None, None
    d = np.zeros(2)  # constant: d_k; ramp: the filtered mean f_k
    d_used = np.zeros(2)
    for k in range(n):
        if k == 0:
            x_hat = xs[0]
            sent = _lag_aware_control(x_hat, 0, tau)
        else:
            y_prev = xs[k - 1]
            r = y_prev[2:4] - xa_prev
            r[1] = _wrap(r[1])
            d, d_est, d_comp = independent.observer_update(model, gain, d, d_used, r, T)
            d_used = d_est
            start = y_prev.copy()
            start[4:] += d_est  # (O6): the actuator states in the coordinates a + d
            x_hat = _dop853(plant, start, s_prev + d_est)
            sent = _lag_aware_control(x_hat, k, tau) - d_comp
        xa_prev = x_hat[2:4].copy()
        s_prev = sent
        xs.append(_dop853(truth, xs[k], sent))
        us.append(sent)
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("model", ["constant", "ramp"])
def test_the_observer_on_the_lag_aware_law_is_the_loop_of_its_equations(model):
    n, tau, bias = 60, 0.01, (5.0, 0.5)
    plant = with_actuator_lag(Unicycle(), tau)
    law = FlatEstimatorPredictor(gains=CHAIN, estimator="exact", observer=model,
                                 observer_gain=0.7)
    assert isinstance(law.traced(plant), EndpointSD)
    x0 = lo.initial_state(tau)
    truth = perturb(Unicycle(), lag=tau, bias={"x3": bias[0], "x4": bias[1]})
    ours = simulate(law, REF, x0, T, n * T, plant=plant, truth=truth, engine="numpy")
    xs, us = _oracle(model, 0.7, tau, bias, x0, n)
    # the semi-analytic holds (truth and estimate) are within 1e-11 of DOP853 per period;
    # the stable loop keeps their difference far below a micrometre
    np.testing.assert_allclose(ours.states, xs, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-6, atol=1e-4)


@pytest.mark.parametrize("model", ["constant", "ramp"])
def test_on_the_unicycle_the_general_observer_is_the_paper_law_s(model):
    """(O6) with no actuator states is (29) with the disturbance: the general law on the
    unicycle (r = 2, the paper's gains) is the paper law's observer (a separate code path:
    (29)-(32) in closed form), to rounding."""
    x0 = REF.initial_state((10.0, 2.0))
    truth = perturb(Unicycle(), bias={"x3": 5.0, "x4": 0.5})
    general = simulate(FlatEstimatorPredictor(estimator="rk4", observer=model,
                                              observer_gain=(0.7, 0.4)), REF, x0, T, 2.4,
                       truth=truth)
    paper = simulate(EstimatorPredictor(estimator="rk4", observer=model,
                                        observer_gain=(0.7, 0.4)), REF, x0, T, 2.4,
                     truth=truth)
    np.testing.assert_allclose(general.states, paper.states, rtol=0, atol=1e-9)


def test_issue_21_lag_and_turn_rate_bias_together_within_0_15_m():
    """Lag 10 ms and turn-rate bias 0.5 rad/s: the lag-aware law alone 1.02 m, with either
    observer the lag's own error (0.090 m, the bias removed exactly), target <= 0.15 m."""
    both = perturb(Unicycle(), lag=0.01, bias={"x4": 0.5})
    alone = lo.run(lo.law(), both)
    nominal = lo.run(lo.law(), None)
    assert alone > 0.9
    for model in ("constant", "ramp"):
        for gain in (1.0, 0.25):
            err = lo.run(lo.law(model, gain), both)
            assert err <= lo.COMBINED_TARGET_M
            assert err == pytest.approx(nominal, abs=1e-6)
    text = (ROOT / "docs" / "robustness.md").read_text()
    section = text[text.index("## The observer on the lag-aware law"):]
    assert f"the lag-aware law alone {alone:.3f} m" in section
    assert f"{nominal:.3f} m, the lag's own error" in section


def test_the_monte_carlo_the_observer_does_not_help_a_wrong_lag():
    """The law's lag 10 ms, the truth's uniform in 7-13 ms (50 loops drawn as
    experiments/lag_observer.py draws its 1000): the law alone keeps every loop within
    0.25 m; no observer gain lowers its 99th percentile (the lag's error is dynamics, a
    residual proportional to the commanded actuator change, not an offset); the law told
    each loop's lag does (0.12 m); and with a turn-rate bias on top the observer is what
    keeps the loops tracking, its errors those of the bias-free loops. (The ramp model's
    rows are the experiment's; here the loops take milliseconds each, the kernels the
    time.)"""
    loops = 50
    rows = {r.label: r for r in lo.monte_carlo(loops, observers=(
        (None, 1.0), ("constant", 0.1), ("constant", 1.0)))}
    base = rows["lag-aware SD"]
    assert base.share == 1.0 and base.p99 <= lo.TARGET_M
    for label, row in rows.items():
        if "observer" in label:
            assert row.p99 > base.p99, label
    assert rows["lag-aware SD, the law told each loop's tau"].p99 < 0.6 * base.p99
    biased = {r.label: r for r in lo.monte_carlo(loops, observers=((None, 1.0),
                                                                   ("constant", 0.1)),
                                                 bias=True, told=None)}
    assert biased["lag-aware SD"].share < 0.5
    # gain 0.1 leaves 0.9^67 ~ 1e-3 of a bias of up to 0.5 rad/s at t = 2 s (5e-4 rad/s,
    # a heading error of ~1e-4 rad over a period's 0.3 m): the errors within 5e-4 m
    np.testing.assert_allclose(biased["+ constant observer, gain 0.1"].errors,
                               rows["+ constant observer, gain 0.1"].errors, atol=5e-4)


def test_fixed_point_engines_and_bit_true_generated_c_on_the_lagged_unicycle():
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import ToolchainError, find_cc
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale
    from sdtrack.run.simulate import record_ranges

    tau = 0.02  # RK4, the estimator fixed point runs, is stable at T / tau = 1.5
    plant = with_actuator_lag(Unicycle(), tau)
    x0 = lo.initial_state(tau)
    truth = perturb(Unicycle(), lag=tau, bias={"x4": 0.5})
    law = FlatEstimatorPredictor(gains=CHAIN, estimator="rk4", observer="constant",
                                 observer_gain=0.5)
    flt = simulate(law, REF, x0, T, 1.5, plant=plant, truth=truth)
    bare = simulate(FlatEstimatorPredictor(gains=CHAIN, estimator="rk4"), REF, x0, T, 1.5,
                    plant=plant, truth=truth)
    err = np.hypot(*(flt.states[:, :2] - flt.reference[:, 0]).T)[-10:]
    err_bare = np.hypot(*(bare.states[:, :2] - bare.reference[:, 0]).T)[-10:]
    assert err.max() < 0.5 * err_bare.max()  # the observer acts
    numpy = simulate(law, REF, x0, T, 1.5, plant=plant, truth=truth, engine="numpy")
    np.testing.assert_array_equal(numpy.states, flt.states)
    table = autoscale(record_ranges(law, REF, x0, T, 1.5, plant=plant, truth=truth), 24, 2.0)
    fx = FixedPoint(table)
    fixed = simulate(law, REF, x0, T, 1.5, plant=plant, truth=truth, arithmetic=fx)
    assert 0 < np.max(np.abs(fixed.states[:, :2] - flt.states[:, :2])) < 1e-3
    assert sum(int(np.sum(v)) for v in fixed.overflow_counts.values()) == 0
    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    assert run_sil(law, REF, x0, T, 1.5, plant=plant, truth=truth, arithmetic=fx).bit_true


@pytest.mark.parametrize("kwargs, message", [
    (dict(observer="kalman"), r"observer must be None or one of \('constant', 'ramp'\)"),
    (dict(observer="constant", observer_gain=0.0), r"observer_gain must be in \(0, 1\]"),
    (dict(observer="ramp", observer_gain=(0.5, 1.5)), r"observer_gain must be in \(0, 1\]"),
    (dict(observer="ramp", observer_gain="high"), r"a number or one per input in \(0, 1\]"),
    (dict(observer="ramp", observer_gain=()), r"a number or one per input in \(0, 1\]"),
    (dict(observer="constant", estimator="ideal"), r"needs a causal estimator"),
    (dict(observer="constant", timestamps=True), r"nominal timing options"),
    (dict(observer="constant", lost_samples="predict"), r"nominal timing options"),
    (dict(observer_gain=0.5), r"observer_gain = 0.5 needs an observer"),
])
def test_bad_observer_arguments_name_the_parameter(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        FlatEstimatorPredictor(**kwargs)
    rest = dict(kwargs)
    estimator = rest.pop("estimator", "rk4")
    with pytest.raises(ParameterError, match=message):
        EndpointSD(np.array([100.0, 14.0]), estimator, 2, **rest)


@pytest.mark.parametrize("plant", [CurvatureUnicycle(), with_actuator_lag(CurvatureUnicycle(),
                                                                          0.01)],
                         ids=["curvature_unicycle", "curvature_unicycle_lag"])
def test_plants_where_the_residual_is_not_t_times_d_are_refused_with_one_message(plant):
    """``g1`` depends on the state (``theta' = V u2``): (O5) does not hold."""
    law = FlatEstimatorPredictor(gains=(CHAIN if plant.flat_order == 3 else None),
                                 nodes=8, observer="constant")
    with pytest.raises(ParameterError, match=(
            rf"FlatEstimatorPredictor with an observer cannot control the plant "
            rf"'{plant.name}' \({type(plant).__name__}\): it requires the plant capability "
            r"'input_disturbance', .*x_D' = v \+ d.*with_actuator_lag\(plant, tau\) on such "
            r"a plant")):
        law.supports(plant)


def test_the_observer_needs_the_traced_law_and_the_nominal_loop():
    with pytest.raises(ParameterError, match=r"integral and observer are two answers to one "
                                             r"disturbance: give one of them"):
        FlatEstimatorPredictor(integral=-10.0, observer="constant")
    from sdtrack.laws.integral import check_integral

    with pytest.raises(ParameterError, match=r"integral and observer are two answers"):
        EndpointSD(np.array([100.0, 14.0]), "rk4", 2, observer="constant",
                   integral=check_integral(-10.0, None, True, False, None))
    car = KinematicCar()
    FlatEstimatorPredictor(observer="ramp").supports(car)  # x_a' = u: it applies
    with pytest.raises(ParameterError, match=r"observer_gain must be a number or 2 numbers "
                                             r"in \(0, 1\] for the plant 'unicycle' \(2 "
                                             r"inputs\), got \(0.5, 0.5, 0.5\)"):
        FlatEstimatorPredictor(observer="ramp", observer_gain=(0.5,) * 3).supports(Unicycle())
    with pytest.raises(ParameterError, match=r"observer needs the traced general SD law: mu "
                                             r"excludes it"):
        FlatEstimatorPredictor(mu=0.5, observer="constant").supports(Unicycle())
    with pytest.raises(ParameterError, match=r"observer needs the traced general SD law: .*"
                                             r"nodes excludes it"):
        FlatEstimatorPredictor(nodes=8, observer="constant").supports(Unicycle())
    with pytest.raises(ParameterError, match=r"observer runs in the traced law only"):
        FlatEstimatorPredictor(observer="constant").with_externs(Unicycle())
    law = FlatEstimatorPredictor(observer="constant")
    x0 = REF.initial_state((10.0, 2.0))
    with pytest.raises(ParameterError, match="input_limits with an observer"):
        simulate(law, REF, x0, T, 0.3, input_limits=(30.0, 30.0))
    from sdtrack.run.timing import Timing

    with pytest.raises(ParameterError, match="timing faults with an observer"):
        simulate(law, REF, x0, T, 0.3, timing=Timing(sample_loss=0.1))
    assert "observer='constant'" in repr(law)
