"""Closed loops against independent computations and the paper's claims."""

import numpy as np
import pytest
from independent import simulate_cthold, simulate_sd
from scipy.linalg import expm

from sdtrack.experiments.convergence import DEFAULT_PERIODS, steady_state_errors
from sdtrack.experiments.paper import PAPER_RUNS, paper_horizon, run
from sdtrack.laws import ContinuousLaw, CTHold, EstimatorPredictor, error_transition
from sdtrack.model.references import Circle, FigureEight, Sinusoid
from sdtrack.run.metrics import fit_loglog_slope
from sdtrack.run.simulate import simulate, simulate_continuous

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))


@pytest.fixture(scope="module")
def paper_runs():
    return {spec.tag: run(spec) for spec in PAPER_RUNS}


def test_sd_matches_independent_implementation():
    """Same loop, other code (vector form, DOP853 per hold interval): within 1e-8 m."""
    n = 40
    ours = simulate(EstimatorPredictor(), REF, X0, 0.03, n * 0.03)
    xs, us = simulate_sd(REF, X0, 0.03, n)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ours.states, xs, rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_cthold_delay_matches_independent_implementation(delay):
    n = 100
    ours = simulate(CTHold(delay=delay), REF, X0, 0.005, n * 0.005)
    xs, us = simulate_cthold(REF, X0, 0.005, n, delay=delay)
    np.testing.assert_allclose(ours.states, xs, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-7, atol=1e-7)


def test_sd_with_exact_estimate_reaches_the_target_flat_velocity():
    """With an exact estimate, holding U_k (32) for T lands the flat velocity exactly on the
    target t of (31): speed |e| + (|t| - |e|) and heading atan2(e) + wrap(...)."""
    ref = Circle(radius=15.0, angular_rate=0.7)
    x0 = ref.initial_state((1.0, -2.0))
    T = 0.05
    res = simulate(EstimatorPredictor(estimator="exact"), ref, x0, T, 2.0)
    phi = expm(np.array([[0, 1], [-100.0, -14.0]]) * T)
    for k in range(1, 30):
        x_k, x_k1 = res.states[k], res.states[k + 1]
        d_k, d_k1 = ref.derivatives(k * T), ref.derivatives((k + 1) * T)
        e = x_k[2] * np.array([np.cos(x_k[3]), np.sin(x_k[3])])
        target = d_k1[1] + phi[1, 0] * (x_k[:2] - d_k[0]) + phi[1, 1] * (e - d_k[1])
        reached = x_k1[2] * np.array([np.cos(x_k1[3]), np.sin(x_k1[3])])
        np.testing.assert_allclose(reached, target, rtol=1e-11, atol=1e-10)


def test_ct_loop_has_the_linear_error_dynamics():
    """(28): with zero initial velocity error, z - z_d = e0 e^{-7t} (cos wt + 7/w sin wt),
    w = sqrt(51), for k1 = 14, k2 = 100."""
    res = simulate_continuous(REF, X0, 1.0)
    t = res.times
    w = np.sqrt(51.0)
    shape = np.exp(-7 * t) * (np.cos(w * t) + 7 / w * np.sin(w * t))
    expected = shape[:, None] * np.array([10.0, 2.0])
    got = res.states[:, :2] - res.reference_positions
    np.testing.assert_allclose(got, expected, atol=2e-7)


def test_error_transition_is_expm():
    phi = error_transition(np.array([14.0, 3.0]), 100.0, 0.03)
    for i, k1 in enumerate([14.0, 3.0]):
        np.testing.assert_allclose(phi[i], expm(np.array([[0, 1], [-100, -k1]]) * 0.03))


def test_wrap_angle_half_open_interval():
    from sdtrack.engine import array_math
    from sdtrack.ir import FLOAT64

    a = np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 0.1, 7.0, -7.0])
    w = FLOAT64.wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * a), atol=1e-14)
    np.testing.assert_allclose(w[:2], [np.pi, np.pi])
    assert [array_math.wrap_angle(v) for v in a] == list(w)


def test_batch_equals_single_bit_for_bit(rng):
    n = 1000
    err0 = rng.uniform(-10, 10, (n, 2))
    k1 = rng.uniform(8, 20, n)
    k2 = rng.uniform(50, 150, n)
    x0 = REF.initial_state(err0)
    batch = simulate(EstimatorPredictor(k1, k2), REF, x0, 0.03, 1.5)
    for i in (0, 17, 500, 999):
        one = simulate(EstimatorPredictor(k1[i], k2[i]), REF, x0[i], 0.03, 1.5)
        np.testing.assert_array_equal(batch.states[i], one.states)
        np.testing.assert_array_equal(batch.inputs[i], one.inputs)


def test_batch_axes_and_reference_lists():
    x0 = REF.initial_state(np.zeros((2, 3, 2)) + np.array([1.0, 0.5]))
    res = simulate(CTHold(), REF, x0, 0.01, 0.5)
    assert res.states.shape == (2, 3, 51, 4) and res.inputs.shape == (2, 3, 50, 2)
    assert res.metrics(steady_state_from=0.25)["rms_error_m"].shape == (2, 3)
    refs = [REF, Circle(), FigureEight()]
    x0s = np.stack([r.initial_state((1.0, 1.0)) for r in refs])
    many = simulate(EstimatorPredictor(), refs, x0s, 0.02, 1.0)
    for i, r in enumerate(refs):
        one = simulate(EstimatorPredictor(), r, x0s[i], 0.02, 1.0)
        np.testing.assert_array_equal(many.states[i], one.states)
        np.testing.assert_array_equal(many[i].errors, one.errors)


@pytest.mark.parametrize("ctrl", [EstimatorPredictor(), CTHold(delay=1)], ids=["sd", "cthold"])
@pytest.mark.skipif(not __import__("sdtrack.engine.c_build", fromlist=["x"]).available(),
                    reason="the C engine needs a C compiler")
def test_c_and_numpy_engines_agree(ctrl):
    a = simulate(ctrl, REF, X0, 0.005, 2.0, engine="c")
    b = simulate(ctrl, REF, X0, 0.005, 2.0, engine="numpy")
    np.testing.assert_array_equal(a.states, b.states)


def test_paper_claim_sd_tracks_at_30ms(paper_runs):
    assert paper_runs["sd_T30ms"].metrics()["max_error_after_2s_m"] <= 0.07


def test_paper_claim_cthold_fails_at_30ms(paper_runs):
    assert paper_runs["cthold_T30ms"].metrics()["max_error_after_2s_m"] > 1.0


def test_paper_claim_cthold_5ms_worse_than_sd_30ms(paper_runs):
    """Figure 3's remark: CT+Hold needs ~5 ms to come near SD at 30 ms."""
    m = {k: float(v.metrics()["max_error_after_2s_m"]) for k, v in paper_runs.items()}
    assert m["sd_T30ms"] < m["cthold_T5ms"] < 1.0
    assert m["sd_T5ms"] < m["sd_T30ms"]


def test_proposition1_sd_error_is_order_T2():
    errs = steady_state_errors(DEFAULT_PERIODS, "sd", "rk4")
    assert 1.8 <= fit_loglog_slope(np.asarray(DEFAULT_PERIODS), errs) <= 2.2


def test_estimator_order_and_the_closed_loop_error():
    """The estimate is one step from the true sample, so its error is *local*,
    O(T^(q+1)): even Euler keeps the closed loop O(T^2), with a larger constant, while for
    q >= 2 the estimator's share is negligible and RK4 matches the exact estimator (the
    remaining O(T^2) is the averaging of (11)/(32) itself)."""
    periods = np.array([0.002, 0.004, 0.008, 0.016, 0.03])
    e1 = steady_state_errors(periods, "sd", "rk1")
    e4 = steady_state_errors(periods, "sd", "rk4")
    ex = steady_state_errors(periods, "sd", "exact")
    assert 1.8 <= fit_loglog_slope(periods, e1) <= 2.2
    assert np.all(e1 > 1.5 * e4)
    np.testing.assert_allclose(e4, ex, rtol=0.01)


def test_paper_horizon():
    assert round(paper_horizon(0.03) / 0.03) == 133
    assert paper_horizon(0.005) == pytest.approx(4.0)


def test_ct_gain_batch():
    res = simulate_continuous(REF, X0, 0.5, law=ContinuousLaw(k1=np.array([14.0, 20.0])))
    assert res.states.shape[0] == 2


def test_dense_output_between_samples():
    """The intersample path is the plant under the held input: it passes through every sample
    and agrees with DOP853 integration of (25) between them."""
    from independent import hold

    res = simulate(EstimatorPredictor(), REF, X0, 0.03, 0.6)
    times, states, zd = res.dense(6)
    assert states.shape == (121, 4) and times[-1] == pytest.approx(0.6)
    np.testing.assert_allclose(states[::6], res.states, rtol=1e-12, atol=1e-12)
    k, j = 7, 4
    np.testing.assert_allclose(states[6 * k + j], hold(res.states[k], res.inputs[k], j * 0.005),
                               rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(zd, REF(times))
    assert res.intersample_max_error(0.3) >= res.metrics(0.3)["max_error_after_2s_m"] - 1e-15


def test_measurement_noise_enters_the_sample():
    """CT+Hold with d = 0: U_k = kappa(x(t_k) + n_k, t_k), checked with the independent law."""
    from independent import ct_control

    rng = np.random.default_rng(3)
    n = rng.normal(size=(41, 4)) * [0.1, 0.1, 0.05, 0.01]
    res = simulate(CTHold(delay=0), REF, X0, 0.005, 0.2, measurement_noise=n)
    for k in (0, 7, 39):
        u = ct_control(res.states[k] + n[k], REF.derivatives(k * 0.005), 14.0, 100.0)
        np.testing.assert_allclose(res.inputs[k], u, rtol=1e-12)
    quiet = simulate(CTHold(delay=0), REF, X0, 0.005, 0.2, measurement_noise=np.zeros((41, 4)))
    np.testing.assert_array_equal(quiet.states, simulate(CTHold(delay=0), REF, X0, 0.005,
                                                         0.2).states)


def test_noise_std_is_reproducible_and_engines_agree():
    kw = dict(noise_std=[0.05, 0.05, 0.02, 0.002], seed=11)
    a = simulate(EstimatorPredictor(), REF, np.tile(X0, (3, 1)), 0.03, 1.5, **kw)
    b = simulate(EstimatorPredictor(), REF, np.tile(X0, (3, 1)), 0.03, 1.5, **kw)
    c = simulate(EstimatorPredictor(), REF, np.tile(X0, (3, 1)), 0.03, 1.5, engine="numpy",
                 **kw)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_allclose(a.states, c.states, rtol=1e-9, atol=1e-9)
    assert not np.array_equal(a.states[0], a.states[1])  # loops get their own noise


def test_actuator_saturation():
    lim = [200.0, 20.0]
    res = simulate(EstimatorPredictor(), REF, X0, 0.03, 3.99, input_limits=lim)
    assert np.all(np.abs(res.inputs) <= np.array(lim))
    assert np.any(np.abs(res.inputs[:, 0]) == 200.0)
    free = simulate(EstimatorPredictor(), REF, X0, 0.03, 3.99, input_limits=[np.inf, np.inf])
    np.testing.assert_array_equal(free.states,
                                  simulate(EstimatorPredictor(), REF, X0, 0.03, 3.99).states)
    with pytest.raises(Exception, match="input_limits"):
        simulate(EstimatorPredictor(), REF, X0, 0.03, 0.3, input_limits=[0.0, 1.0])
