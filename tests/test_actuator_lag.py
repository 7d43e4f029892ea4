"""Plants with first-order actuators (``with_actuator_lag``, the shipped ``unicycle_lag``).

Every check is against something computed apart from the code under test: the averaging
law (11) by scipy's ``quad`` along a Hermite steering polynomial built here, the flatness
maps against the unicycle's kinematics differentiated by hand, the hold against
``solve_ivp``, and the closed loop of issue 21's second table against a plain numpy loop
written here (the closed form (A2) of the averaging law, RK4 with 200 substeps per period
for the plant, ``scipy.linalg.expm`` for the target).
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.linalg import expm

from sdtrack.config.scenario import parse_scenario, run_scenario
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.ir import FLOAT64
from sdtrack.ir.program import trace_hold
from sdtrack.laws.flat import (
    EndpointSD,
    FlatEstimatorPredictor,
    gains_from_poles,
    steering_average,
)
from sdtrack.model.plants import (
    PLANTS,
    ActuatedPlant,
    ActuatedUnicycle,
    CurvatureUnicycle,
    KinematicCar,
    Unicycle,
    with_actuator_lag,
)
from sdtrack.model.plants.actuated import expm1_neg
from sdtrack.model.plants.capabilities import capabilities
from sdtrack.model.plants.tangent import Jet, TangentBackend
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]

T = 0.03
TAUS = (0.005, 0.01, 0.02)
POLES = {-60.0: (0.13, 0.13, 0.2), -100.0: (0.13, 0.13, 0.2)}  # issue 21's targets


def _wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


# ---- the forward-mode derivatives the maps are built from ---------------------------------


def test_jets_differentiate_every_backend_operation():
    xp = TangentBackend(FLOAT64)
    x0, y0, eps = 0.7, -1.3, 1e-6

    def f(x, y):
        r = xp.sqrt(x * x + y * y)
        return (xp.atan2(y, x) * r / (2.0 + xp.cos(x)) - xp.sin(y) * 3.0
                + xp.abs(y) - xp.where(x > 0.0, x * y, y) + 1.0 / r)

    got = f(Jet(x0, 1.0), Jet(y0, 0.5))
    value = f(x0, y0).value
    fd = (f(x0 + eps, y0 + 0.5 * eps).value - f(x0 - eps, y0 - 0.5 * eps).value) / (2 * eps)
    assert got.value == pytest.approx(value, abs=0.0)
    # central differences: error O(eps^2) ~ 1e-12 times the third derivative, plus rounding
    # 1e-16 / eps ~ 1e-10
    assert got.rate == pytest.approx(float(fd), rel=1e-8)


# ---- the flatness maps ---------------------------------------------------------------------


def _random_states(rng, count):
    return np.column_stack([rng.uniform(-50, 50, (count, 2)), rng.uniform(0.5, 100, count),
                            rng.uniform(-np.pi, np.pi, count), rng.uniform(-500, 500, count),
                            rng.uniform(-50, 50, count)])


@pytest.mark.parametrize("tau", [(0.005, 0.005), (0.01, 0.02)])
def test_unicycle_flag_and_maps_are_the_kinematics_differentiated(rng, tau):
    plant = with_actuator_lag(Unicycle(), tau)
    x = _random_states(rng, 64)
    u = rng.uniform(-300, 300, (64, 2))
    v, th, a, w = x[:, 2], x[:, 3], x[:, 4], x[:, 5]
    e = np.stack([np.cos(th), np.sin(th)], -1)
    n = np.stack([-np.sin(th), np.cos(th)], -1)
    # z' = V e, z'' = a e + V w n, z''' = (a' - V w^2) e + (2 a w + V w') n
    da, dw = (u[:, 0] - a) / tau[0], (u[:, 1] - w) / tau[1]
    want = np.stack([x[:, :2], v[:, None] * e, a[:, None] * e + (v * w)[:, None] * n], -2)
    third = (da - v * w * w)[:, None] * e + (2 * a * w + v * dw)[:, None] * n
    flag = plant.flat_output(x)
    np.testing.assert_allclose(flag, want, rtol=1e-13, atol=1e-10)
    back = plant.beta(flag)
    np.testing.assert_allclose(back[:, [0, 1, 2, 4, 5]], x[:, [0, 1, 2, 4, 5]], rtol=1e-12,
                               atol=1e-9)
    np.testing.assert_allclose(_wrap(back[:, 3] - x[:, 3]), 0.0, atol=1e-12)
    u_back = plant.alpha(np.concatenate([flag, third[:, None, :]], -2))
    np.testing.assert_allclose(u_back, u, rtol=1e-9, atol=1e-9)


def test_car_maps_round_trip_with_the_flag_rate_by_central_differences(rng):
    plant = with_actuator_lag(KinematicCar(), (0.01, 0.02))
    x = np.column_stack([rng.uniform(-5, 5, (16, 2)), rng.uniform(-3, 3, 16),
                         rng.uniform(2, 20, 16), rng.uniform(-3, 3, 16),
                         rng.uniform(-0.4, 0.4, 16), rng.uniform(-20, 20, 16),
                         rng.uniform(-1, 1, 16)])
    u = rng.uniform(-20, 20, (16, 2))
    flag = plant.flat_output(x)
    back = plant.beta(flag)
    np.testing.assert_allclose(back[:, 3:], x[:, 3:], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_wrap(back[:, 2] - x[:, 2]), 0.0, atol=1e-12)
    # z^(4) = d/dt z'''(x) along x' = f(x, u): central differences, error O(h^2)
    h = 1e-5
    dx = plant.dynamics(x, u)
    fourth = (plant.flat_output(x + h * dx)[:, 3] - plant.flat_output(x - h * dx)[:, 3]) / (2 * h)
    got = plant.alpha(np.concatenate([flag, fourth[:, None, :]], -2))
    np.testing.assert_allclose(got, u, rtol=1e-5, atol=1e-5)


def test_names_dimensions_and_the_state_contract():
    uni = with_actuator_lag(Unicycle(), 0.01)
    assert isinstance(uni, ActuatedUnicycle) and PLANTS["unicycle_lag"] is ActuatedUnicycle
    assert uni == ActuatedUnicycle() and uni.name == "unicycle_lag"
    assert uni.state_names == ("x1", "x2", "x3", "x4", "u1_act", "u2_act")
    assert (uni.flat_order, uni.actuated, uni.angles, uni.position_states) == (3, (4, 5), (3,),
                                                                              (0, 1))
    car = with_actuator_lag(KinematicCar(), 0.02)
    assert type(car) is ActuatedPlant and car.name == "car_lag" and car.flat_order == 4
    assert car.state_names[-2:] == ("jerk_act", "steer_rate_act") and car.tau == (0.02, 0.02)
    # g1 = diag(1/tau) with the drift -a/tau on the actuator states, read off the dynamics
    x = _random_states(np.random.default_rng(0), 4)
    np.testing.assert_allclose(uni.g1(x), np.broadcast_to(np.eye(2) / 0.01, (4, 2, 2)),
                               rtol=1e-12)
    np.testing.assert_allclose(uni.f(x)[:, 4:], -x[:, 4:] / 0.01, rtol=1e-12)
    for plant in (uni, car):
        assert {"xp_dynamics", "xp_flag", "xp_beta", "xp_alpha",
                "endpoint_averaging"} <= capabilities(plant)
        assert "identity_input_gain" not in capabilities(plant)
    lag_curv = with_actuator_lag(CurvatureUnicycle(), 0.01)
    assert "endpoint_averaging" not in capabilities(lag_curv)  # no closed form: numpy law
    assert FlatEstimatorPredictor().traced(lag_curv) is None


def test_the_time_constants_are_runtime_parameters_of_one_program():
    a, pa = trace_hold(with_actuator_lag(Unicycle(), 0.005))
    b, pb = trace_hold(with_actuator_lag(Unicycle(), (0.02, 0.03)))
    assert [(i.op, i.args, i.value) for i in a.instructions] == [
        (i.op, i.args, i.value) for i in b.instructions]
    assert dict(pa) == {"plant.tau.u1": 0.005, "plant.tau.u2": 0.005}
    assert dict(pb) == {"plant.tau.u1": 0.02, "plant.tau.u2": 0.03}


# ---- the averaging law (11) ----------------------------------------------------------------


def _hermite(start, end, period):
    """Per component the quintic matching z, z', z'' at 0 (start) and at T (end), as numpy
    polynomials in nu."""
    basis = np.zeros((6, 6))
    for j in range(3):
        for i in range(6):
            basis[j, i] = math.perm(i, j) * (0.0 if i != j else 1.0)
            basis[3 + j, i] = math.perm(i, j) * period ** (i - j) if i >= j else 0.0
    out = []
    for c in range(2):
        rhs = np.concatenate([start[:, c], end[:, c]])
        out.append(np.polynomial.Polynomial(np.linalg.solve(basis, rhs)))
    return out


def _lag_input(polys, nu, tau):
    """u = a + tau a' along the polynomial, with V' = a = z'.z''/|z'| and theta' = w =
    (z1' z2'' - z2' z1'') / |z'|^2 (the unicycle's kinematics), a' and w' by hand."""
    d1 = np.array([p.deriv(1)(nu) for p in polys])
    d2 = np.array([p.deriv(2)(nu) for p in polys])
    d3 = np.array([p.deriv(3)(nu) for p in polys])
    s2 = d1 @ d1
    s = math.sqrt(s2)
    dot, cross = d1 @ d2, d1[0] * d2[1] - d1[1] * d2[0]
    a = dot / s
    w = cross / s2
    da = (d2 @ d2 + d1 @ d3) / s - dot * dot / s**3
    dw = (d1[0] * d3[1] - d1[1] * d3[0]) / s2 - 2 * cross * dot / s2**2
    return a + tau[0] * da, w + tau[1] * dw


@pytest.mark.parametrize("tau", [(0.005, 0.005), (0.01, 0.02)])
def test_the_closed_form_average_is_the_quadrature_of_11(rng, tau):
    plant = with_actuator_lag(Unicycle(), tau)
    worst = 0.0
    for case in range(24):
        x_e = _random_states(rng, 1)[0]
        x_e[2] = rng.uniform(5, 60)
        if case == 0:
            x_e[3] = 3.0  # the target heading across +-pi: (11) takes the shortest turn
        x_t = x_e + np.array([0, 0, rng.uniform(-3, 3), rng.uniform(-0.3, 0.3),
                              rng.uniform(-100, 100), rng.uniform(-10, 10)])
        if case == 0:
            x_t[3] = -3.0
        start, end = plant.flat_output(np.stack([x_e, x_t]))
        end[0] = start[0] + T * 0.5 * (start[1] + end[1])  # the position a period later
        polys = _hermite(start, end, T)
        want = [quad(lambda nu, j=j, p=polys: _lag_input(p, nu, tau)[j], 0.0, T, epsabs=1e-13,
                     epsrel=1e-12, limit=200)[0] / T for j in range(2)]
        xe, xt = plant.beta(start), plant.beta(end)
        got = plant.endpoint_average(FLOAT64, tuple(xe), tuple(xt), 1.0 / T)
        scale = max(abs(want[0]), abs(want[1]), 1.0)
        worst = max(worst, max(abs(float(g) - w) for g, w in zip(got, want, strict=True))
                    / scale)
        # the library's adaptive Gauss-Kronrod rule on the numpy maps (the numpy law)
        numpy_law, fallback, res = steering_average(plant, start[None], end[None], T)
        assert not fallback[0] and res.converged[0]
        np.testing.assert_allclose(numpy_law[0], want, rtol=1e-9, atol=1e-9 * scale)
    # quad to 1e-12; (A2) exact but for the rounding of beta and of the differences
    assert worst < 1e-10


# ---- the hold and the estimator ------------------------------------------------------------


def _unicycle_lag_field(tau):
    def f(_, s, u):
        return [s[2] * np.cos(s[3]), s[2] * np.sin(s[3]), s[4], s[5],
                (u[0] - s[4]) / tau[0], (u[1] - s[5]) / tau[1]]
    return f


@pytest.mark.parametrize("tau", TAUS)
def test_the_semi_analytic_hold_is_within_1e9_m_of_solve_ivp(rng, tau):
    """Issue 21: <= 1e-9 m per period against a fine reference, with T / tau up to 6, speeds
    to 100 m/s and heading rates to 300 rad/s (several radians per period)."""
    plant = with_actuator_lag(Unicycle(), tau)
    step = plant.hold(FLOAT64)
    f = _unicycle_lag_field((tau, tau))
    worst = np.zeros(6)
    for _ in range(40):
        x = _random_states(rng, 1)[0]
        x[4:] = rng.uniform(-2000, 2000), rng.uniform(-300, 300)
        u = np.array([rng.uniform(-2000, 2000), rng.uniform(-300, 300)])
        got = np.array(step(tuple(x), tuple(u), T), dtype=float)
        ref = solve_ivp(f, (0.0, T), x, args=(u,), method="DOP853", rtol=1e-13,
                        atol=1e-13).y[:, -1]
        worst = np.maximum(worst, np.abs(got - ref))
    assert worst[:2].max() <= 2e-11  # position, m (asked: 1e-9; DOP853's own error ~1e-12)
    assert worst[2] <= 1e-10 and worst[3] <= 1e-11  # closed form: the reference's error
    assert worst[4] <= 1e-9 * 2000 and worst[5] <= 1e-9 * 300
    # a hold of zero length is the identity; dense output agrees with two half holds
    x, u = tuple(_random_states(rng, 1)[0]), (12.0, -3.0)
    np.testing.assert_allclose(np.array(step(x, u, 0.0), dtype=float), x, atol=0.0)
    half = step(step(x, u, T / 2), u, T / 2)
    np.testing.assert_allclose(np.array(half, dtype=float), np.array(step(x, u, T), float),
                               rtol=1e-12, atol=1e-10)


def test_the_exponential_function_without_an_exponential():
    x = np.concatenate([[0.0, 1e-300, 1e-12, 1e-6], np.geomspace(1e-3, 127.0, 200), [200.0]])
    got = expm1_neg(FLOAT64)(x)
    want = np.expm1(-x)
    np.testing.assert_allclose(got, want, rtol=4e-15, atol=0.0)


@dataclass(frozen=True)
class _FinerActuatedPlant(ActuatedPlant):
    hold_substeps = 32


def test_the_general_hold_is_fourth_order_and_stable_at_t_over_tau_6(rng):
    car = with_actuator_lag(KinematicCar(), 0.005)
    finer = _FinerActuatedPlant(KinematicCar(), 0.005)
    errors = {16: 0.0, 32: 0.0}
    for _ in range(12):
        x = np.array([0.0, 0.0, rng.uniform(-3, 3), rng.uniform(2, 30), rng.uniform(-5, 5),
                      rng.uniform(-0.5, 0.5), rng.uniform(-50, 50), rng.uniform(-2, 2)])
        u = np.array([rng.uniform(-50, 50), rng.uniform(-2, 2)])
        ref = car.dop853_step(x[None], u[None], T)[0]
        for m, plant in ((16, car), (32, finer)):
            got = np.array(plant.hold(FLOAT64)(tuple(x), tuple(u), T), dtype=float)
            errors[m] = max(errors[m], float(np.max(np.abs(got[:4] - ref[:4]))))
    assert errors[16] < 2e-8
    # classical RK4: halving the substep divides the error by 2^4 = 16 (12 to 20 here,
    # the reference's own error being below 1e-12)
    assert 12 < errors[16] / errors[32] < 20


# ---- the closed loop of issue 21's second table --------------------------------------------


def _independent_loop(ref, x0, period, n_steps, tau, chain, substeps=200):
    """The lag-aware SD law in plain numpy: the target (31) by expm of the 3 x 3 companion
    matrix, the closed form (A2) of (11), the plant (and the estimate: the model is the
    truth) by RK4 with ``substeps`` per period. Returns the states at the samples."""
    a_d = np.zeros((3, 3))
    a_d[0, 1] = a_d[1, 2] = 1.0
    a_d[2] = -np.asarray(chain)
    phi = expm(a_d * period)
    d = ref.derivatives(np.arange(n_steps + 1) * period)

    def field(s, u):
        return np.array([s[2] * np.cos(s[3]), s[2] * np.sin(s[3]), s[4], s[5],
                         (u[0] - s[4]) / tau, (u[1] - s[5]) / tau])

    def hold(s, u):
        h = period / substeps
        for _ in range(substeps):
            k1 = field(s, u)
            k2 = field(s + h / 2 * k1, u)
            k3 = field(s + h / 2 * k2, u)
            k4 = field(s + h * k3, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return s

    def control(xh, k):
        v, th, a, w = xh[2:]
        e, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
        flag = np.stack([xh[:2], v * e, a * e + v * w * n])
        target = d[k + 1, :3] + phi @ (flag - d[k, :3])
        t1, t2 = target[1], target[2]
        v_t = np.hypot(*t1)
        a_t = t1 @ t2 / v_t
        w_t = (t1[0] * t2[1] - t1[1] * t2[0]) / v_t**2
        turn = _wrap(np.arctan2(t1[1], t1[0]) - th)
        return np.array([tau * (a_t - a) + v_t - v, tau * (w_t - w) + turn]) / period

    xs = [np.asarray(x0, float)]
    for k in range(n_steps):
        xs.append(hold(xs[k], control(xs[k], k)))  # x_hat_k = R(y_{k-1}, U_{k-1}) = x_k
    return np.array(xs)


def _max_error_after(states, ref, period, start=2.0):
    t = np.arange(len(states)) * period
    err = np.hypot(*(states[:, :2] - ref.derivatives(t)[:, 0]).T)
    return float(err[t >= start - 1e-9].max())


def test_the_lag_aware_law_meets_issue_21s_targets_against_an_independent_loop():
    ref = Sinusoid.paper()
    n_steps = 133  # t_end = 3.99 s
    got, oracle = {}, {}
    for pole, targets in POLES.items():
        chain = gains_from_poles([-7 + 7.14j, -7 - 7.14j, pole])
        law = FlatEstimatorPredictor(gains=chain, estimator="exact")
        for tau, target in zip(TAUS, targets, strict=True):
            plant = with_actuator_lag(Unicycle(), tau)
            assert isinstance(law.traced(plant), EndpointSD)
            x0 = plant.beta(ref.derivatives(0.0)[:3][None])[0]
            x0[:2] += (10.0, 2.0)
            res = simulate(law, ref, x0, T, n_steps * T, plant=plant)  # C where it can
            got[pole, tau] = float(res.metrics()["max_error_after_2s_m"])
            assert got[pole, tau] <= target
            indep = _independent_loop(ref, x0, T, n_steps, tau, chain)
            oracle[pole, tau] = _max_error_after(indep, ref, T)
            # the stable loop keeps the two holds' difference (1e-11 m per period against
            # RK4's ~1e-10 at 200 substeps) far below a micrometre
            np.testing.assert_allclose(res.states[:, :2], indep[:, :2], rtol=0, atol=1e-6)
            assert got[pole, tau] == pytest.approx(oracle[pole, tau], abs=1e-6)
    # the table of docs/bring_your_own_plant.md, to the digits it gives
    text = (ROOT / "docs" / "bring_your_own_plant.md").read_text()
    for pole in POLES:
        row = re.search(rf"\| \(-7 \+- 7\.14j, {int(pole)}\) \| ([\d.]+) m \| ([\d.]+) m "
                        rf"\| ([\d.]+) m \|", text)
        assert row, f"docs/bring_your_own_plant.md: no row for the pole {pole}"
        for tau, quoted in zip(TAUS, row.groups(), strict=True):
            assert round(got[pole, tau], 3) == float(quoted), (pole, tau, got[pole, tau])


def test_both_engines_give_the_same_bits_and_rk4_diverges_on_the_stiff_mode():
    ref = Sinusoid.paper()
    plant = with_actuator_lag(Unicycle(), 0.005)
    x0 = plant.beta(ref.derivatives(0.0)[:3][None])[0] + np.array([10.0, 2.0, 0, 0, 0, 0])
    chain = gains_from_poles([-7 + 7.14j, -7 - 7.14j, -60.0])
    law = FlatEstimatorPredictor(gains=chain, estimator="exact")
    c = simulate(law, ref, x0, T, 3.99, plant=plant, engine="c")
    ref_loop = simulate(law, ref, x0, T, 3.99, plant=plant, engine="numpy")
    assert np.array_equal(c.states, ref_loop.states)
    # RK4 on a' = (u - a) / tau at T / tau = 6 multiplies the actuator error by
    # |1 - 6 + 6^2/2 - 6^3/6 + 6^4/24| = 31 per period (the issue: it diverges)
    rk4 = simulate(FlatEstimatorPredictor(gains=chain, estimator="rk4"), ref, x0, T, 3.99,
                   plant=plant, engine="numpy")
    assert bool(rk4.diverged[()]) or rk4.metrics()["max_error_after_2s_m"] > 10.0


def test_timing_faults_fixed_point_and_generated_c_on_the_lagged_unicycle():
    from sdtrack.deploy.sil import run_sil
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale
    from sdtrack.run.simulate import record_ranges
    from sdtrack.run.timing import Timing

    ref = Sinusoid.paper()
    plant = with_actuator_lag(Unicycle(), 0.02)
    x0 = plant.beta(ref.derivatives(0.0)[:3][None])[0] + np.array([10.0, 2.0, 0, 0, 0, 0])
    chain = gains_from_poles([-7 + 7.14j, -7 - 7.14j, -60.0])
    law = FlatEstimatorPredictor(gains=chain, estimator="exact")
    nominal = simulate(law, ref, x0, T, 3.99, plant=plant)
    jitter = Timing(jitter=0.1 * T, seed=3)
    timed = [simulate(law, ref, x0, T, 3.99, plant=plant, timing=jitter, engine=e)
             for e in ("c", "numpy")]
    assert np.array_equal(timed[0].states, timed[1].states)
    assert not np.array_equal(timed[0].states, nominal.states)
    assert timed[0].metrics()["max_error_after_2s_m"] < 0.5  # still tracking
    # fixed point (RK4 estimator: T / tau = 1.5 is within its stability), autoscaled 24-bit
    # types: within 1e-3 m of float64 (2^-23 of signal ranges of ~100, amplified by the
    # loop), no overflow
    rk4 = FlatEstimatorPredictor(gains=chain, estimator="rk4")
    table = autoscale(record_ranges(rk4, ref, x0, T, 3.99, plant=plant), 24, 2.0)
    fixed = simulate(rk4, ref, x0, T, 3.99, plant=plant, arithmetic=FixedPoint(table))
    floating = simulate(rk4, ref, x0, T, 3.99, plant=plant)
    assert np.max(np.abs(fixed.states[:, :2] - floating.states[:, :2])) < 1e-3
    assert sum(int(np.sum(v)) for v in fixed.overflow_counts.values()) == 0
    with pytest.raises(ParameterError, match=r"estimator 'exact'.*runs in float64 only"):
        simulate(law, ref, x0, T, 3.99, plant=plant, arithmetic=FixedPoint(table))
    # the generated C in closed loop: IEEE double in the program's order, the same libm
    sil = run_sil(law, ref, x0, T, 3.99, plant=plant)
    assert max(sil.mismatch().values()) <= 1e-12


# ---- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize("tau", [0.0, -0.01, float("nan"), float("inf"), "5 ms", True,
                                 (0.01, 0.02, 0.03), (0.01, 0.0), ()])
def test_a_bad_lag_is_refused_naming_tau(tau):
    with pytest.raises(ParameterError, match=r"tau must be a finite number > 0 \(s, the "
                                             r"actuators' time constant\) or one per input"):
        with_actuator_lag(Unicycle(), tau)
    with pytest.raises(ParameterError, match=r"tau must be a finite number > 0"):
        ActuatedUnicycle(tau=tau)


def test_plants_that_cannot_take_actuators_are_refused_naming_the_plant():
    sys.path.insert(0, str(ROOT / "examples"))
    from my_plant import DraggedUnicycle

    with pytest.raises(ParameterError, match=r"'dragged_unicycle': first-order actuators "
                                             r"need its maps written against xp; it does not "
                                             r"give vector_field, flat_flag"):
        with_actuator_lag(DraggedUnicycle(), 0.01)
    with pytest.raises(ParameterError, match=r"'unicycle_lag' already has first-order "
                                             r"actuators \(u1_act, u2_act\)"):
        with_actuator_lag(ActuatedUnicycle(), 0.01)
    with pytest.raises(ParameterError, match=r"plant must be a FlatPlant"):
        with_actuator_lag("unicycle", 0.01)
    with pytest.raises(ParameterError, match=r"nodes must be an integer in \[4, 64\]"):
        ActuatedUnicycle(nodes=3)
    with pytest.raises(ParameterError, match=r"base must be the Unicycle"):
        ActuatedUnicycle(base=KinematicCar())
    with pytest.raises(ParameterError, match=r"nodes excludes it: \(11\) is exact there"):
        simulate(FlatEstimatorPredictor(nodes=8, timestamps=True), Sinusoid.paper(),
                 ActuatedUnicycle().beta(Sinusoid.paper().derivatives(0.0)[:3][None])[0],
                 T, 0.3, plant=ActuatedUnicycle())


SCENARIO = {"period": 0.03, "t_end": 3.99, "initial_error": [10.0, 2.0],
            "controller": {"kind": "sd", "estimator": "exact",
                           "gains": list(gains_from_poles([-7 + 7.14j, -7 - 7.14j, -100.0]))}}


def test_scenarios_name_the_lagged_plant_and_its_parameters():
    res = run_scenario(parse_scenario({**SCENARIO, "plant": "unicycle_lag",
                                       "plant_parameters": {"tau": 0.005}}))
    assert round(float(res.metrics()["max_error_after_2s_m"]), 3) == 0.051
    same = run_scenario(parse_scenario({**SCENARIO, "plant": "unicycle",
                                        "plant_parameters": {"actuator_lag": [0.005, 0.005]}}))
    assert np.array_equal(res.states, same.states)


@pytest.mark.parametrize(("plant", "parameters", "message"), [
    ("unicycle_lag", {"tau": 0.0}, r"plant_parameters\.tau must be a finite number > 0"),
    ("unicycle_lag", {"tau": -0.005}, r"plant_parameters\.tau must be a finite number > 0"),
    ("unicycle_lag", {"tau": [0.01, 0.02, 0.03]}, r"plant_parameters\.tau must be .* one "
                                                  r"per input \('u1', 'u2'\)"),
    ("unicycle_lag", {"lag": 0.01}, r"plant_parameters\.lag is not a parameter of "
                                    r"ActuatedUnicycle \(its parameters: tau, nodes"),
    ("car", {"actuator_lag": 0.0}, r"plant_parameters\.actuator_lag must be a finite number "
                                   r"> 0"),
    ("unicycle", {"actuator_lag": -1.0}, r"plant_parameters\.actuator_lag must be"),
    ("unicycle_lag", {"actuator_lag": 0.01}, r"already has first-order actuators"),
])
def test_a_scenario_with_a_bad_lag_is_refused_before_any_work(plant, parameters, message):
    sc = parse_scenario({**SCENARIO, "plant": plant, "plant_parameters": parameters})
    with pytest.raises(ConfigError, match=message):
        run_scenario(sc)
