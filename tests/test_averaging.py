"""The averaging law (11) of the general method: the adaptive quadrature against scipy, the
unicycle's closed form (32) on 1e5 random estimate/target pairs (low-speed ones included),
the issue's example, angle rows, and the reporting of the fallback (8) and of
non-convergence."""

import numpy as np
import pytest
from averaging_cases import closed_form_32, random_steering_cases
from scipy.integrate import quad

from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.averaging import (
    adaptive_integrals,
    endpoint_average,
    fixed_gauss_integrals,
    kronrod_rule,
    solve_average,
)
from sdtrack.laws.flat import FlatEstimatorPredictor, steering_average
from sdtrack.model.plants import CurvatureUnicycle, Unicycle
from sdtrack.model.references import Circle, Sinusoid
from sdtrack.run.simulate import simulate


class _QuadratureUnicycle(Unicycle):
    """The unicycle without the closed-form shortcut: (11) by the adaptive quadrature, which
    these tests measure against (32)."""

    identity_input_gain = False


T = 0.03


def _relative(u, ref):
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(u - ref) / np.abs(ref)


def test_kronrod_rules_are_exact_to_their_degree():
    for points, kronrod_degree, gauss_degree in ((15, 22, 13), (21, 31, 19)):
        x, wk, wg = kronrod_rule(points)
        for d in range(kronrod_degree + 1):
            assert wk @ x**d == pytest.approx(1 / (d + 1), rel=1e-14, abs=1e-15)
        for d in range(gauss_degree + 1):
            assert wg @ x**d == pytest.approx(1 / (d + 1), rel=1e-14, abs=1e-15)
        assert np.count_nonzero(wg) == (points - 1) // 2


def test_adaptive_rule_reaches_hard_integrals_to_tolerance():
    """Lorentzian peaks of widths 1e-5 ... 1e-2 at random places (below that, rounding of
    s - centre limits any rule), a kink and an oscillation, batched; reference:
    scipy.integrate.quad told where the peak is, and the peak's closed form."""
    rng = np.random.default_rng(7)
    width = 10.0 ** rng.uniform(-5, -2, 40)
    centre = rng.uniform(0.05, 0.95, 40)
    freq = rng.uniform(5, 60, 40)

    def f_one(s, i):
        return np.stack([width[i] / ((s - centre[i]) ** 2 + width[i] ** 2),
                         np.sqrt(np.abs(s - centre[i])) + np.cos(freq[i] * s)], -1)

    def integrand(owner, s):
        return f_one(s, owner)

    rtol = 1e-12
    res = adaptive_integrals(integrand, 40, rtol=rtol, max_depth=50, max_intervals=400)
    assert np.all(res.converged)
    exact = np.arctan((1 - centre) / width) + np.arctan(centre / width)
    np.testing.assert_allclose(res.value[:, 0], exact, rtol=2 * rtol, atol=0)
    for i in range(40):
        c, w = centre[i], width[i]
        for q in range(2):
            ref, ref_err = quad(lambda s, i=i, q=q: f_one(np.asarray(s), i)[..., q], 0, 1,
                                points=[c - 10 * w, c, c + 10 * w], epsabs=0, epsrel=2e-14,
                                limit=500)
            assert abs(res.value[i, q] - ref) <= 2 * rtol * res.absolute[i, q] + ref_err
            assert res.error[i, q] <= rtol * res.absolute[i, q]
    # the estimate is an upper bound here, and the fixed 48-node rule misses the peaks
    fixed = fixed_gauss_integrals(integrand, 40, 48)
    assert np.max(np.abs(fixed.value[:, 0] - res.value[:, 0]) / res.value[:, 0]) > 0.5


def test_adaptive_rule_reports_what_it_cannot_reach():
    def integrand(owner, s):  # 1/|s - 1/3|: not integrable
        return (1.0 / np.abs(s - 1 / 3))[..., None]

    res = adaptive_integrals(integrand, 2, rtol=1e-10, max_depth=20)
    assert not np.any(res.converged)
    res = adaptive_integrals(lambda o, s: np.full((*s.shape, 1), np.nan), 3)
    assert not np.any(res.converged) and np.all(np.isnan(res.value))
    with pytest.raises(ValueError, match="rtol"):
        adaptive_integrals(integrand, 1, rtol=1e-16)


def test_general_law_agrees_with_32_on_1e5_random_cases():
    """Requirement: <= 1e-9 relative, per component, on >= 1e5 cases including speed dips
    down to ~1e-6 of the end speed. Measured: 3.9e-10 (the worst at a dip of 6e-6, where
    evaluating alpha(p) near the dip loses ~eps / dip), 1.5e-11 for U1."""
    worst = np.zeros(2)
    low_speed = 0
    for seed in range(10):  # in chunks, to keep the memory small
        start, end, dip = random_steering_cases(np.random.default_rng(seed), 10_000, T)
        u, fallback, _res = steering_average(_QuadratureUnicycle(), start, end, T)
        rel = _relative(u, closed_form_32(start, end, T))
        worst = np.maximum(worst, rel.max(0))
        low_speed += np.sum(dip < 0.05)
        assert not np.any(fallback)
    assert low_speed > 30_000
    assert np.all(worst <= 1e-9), worst


def test_fixed_rule_fails_where_the_adaptive_one_does_not():
    start, end, _dip = random_steering_cases(np.random.default_rng(11), 2000, T)
    ref = closed_form_32(start, end, T)
    old, _, _ = steering_average(_QuadratureUnicycle(), start, end, T, nodes=48)
    new, _, _ = steering_average(_QuadratureUnicycle(), start, end, T)
    assert np.max(_relative(old, ref)) > 1.0
    assert np.max(_relative(new, ref)) < 1e-9


def test_issue_example_step_26():
    """Initial error (40, -30), paper gains and reference, T = 30 ms: at step 26 the 48-node
    rule gave (40.80, 74.92) against (37.88, 104.41) from (32)."""
    ref = Sinusoid.paper()
    x0 = ref.initial_state((40.0, -30.0))
    closed = simulate(EstimatorPredictor(), ref, x0, T, 3.99)
    gen = simulate(FlatEstimatorPredictor(), ref, x0, T, 3.99, plant=_QuadratureUnicycle())
    np.testing.assert_allclose(closed.inputs[26], [37.87927959, 104.41405816], rtol=1e-9)
    np.testing.assert_allclose(gen.inputs[26], closed.inputs[26], rtol=1e-9)
    assert np.max(np.abs(gen.states - closed.states)) < 1e-8
    old = simulate(FlatEstimatorPredictor(nodes=48), ref, x0, T, 3.99,
                   plant=_QuadratureUnicycle())
    np.testing.assert_allclose(old.inputs[26], [40.79847249, 74.91788303], rtol=1e-6)
    assert not any("did not reach" in e for e in gen.events)


class _LiteralHeading(_QuadratureUnicycle):
    """The unicycle with the heading not declared an angle: (11) then keeps the turn along
    the polynomial as it is."""

    angles = ()


def test_angle_rows_take_the_shortest_turn_as_32_does():
    """Where the steering velocity passes close to the origin the polynomial's heading can
    turn by more than pi; the literal (11) then differs from (32) by whole turns 2 pi / T,
    and the law removes them."""
    start, end, _dip = random_steering_cases(np.random.default_rng(3), 4000, T)
    ref = closed_form_32(start, end, T)
    literal, _, _ = steering_average(_LiteralHeading(), start, end, T)
    wrapped, _, _ = steering_average(_QuadratureUnicycle(), start, end, T)
    turns = (literal[:, 1] - ref[:, 1]) * T / (2 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-8)
    assert 50 < np.count_nonzero(np.round(turns)) < 2000
    assert np.max(_relative(wrapped, ref)) < 1e-9
    np.testing.assert_allclose(literal[:, 0], wrapped[:, 0], rtol=0, atol=0)


def test_plants_with_x_a_prime_equal_u_can_use_the_closed_form():
    start, end, _ = random_steering_cases(np.random.default_rng(5), 1000, T)
    ref = closed_form_32(start, end, T)
    u, fallback, _res = steering_average(Unicycle(), start, end, T)
    assert np.max(_relative(u, ref)) < 1e-12 and not np.any(fallback)
    x = [Unicycle().beta(f)[:, 2:] for f in (start, end)]
    np.testing.assert_array_equal(endpoint_average(*x, T, (1,)), u)


def test_fallback_8_is_taken_and_reported():
    g = np.array([[[1.0, 0.0], [0.0, 2.0]], [[1.0, 0.0], [0.0, 1e-14]]])
    gu = np.array([[1.0, 4.0], [1.0, 4.0]])
    ui = np.array([[3.0, 6.0], [3.0, 6.0]])
    u, fallback = solve_average(g, gu, ui, 0.5, max_condition=1e10)
    np.testing.assert_array_equal(fallback, [False, True])
    np.testing.assert_allclose(u, [[1.0, 2.0], [6.0, 12.0]])
    # the curvature unicycle at rest: int g1 = diag(T, int v) is near-singular at the start
    plant = CurvatureUnicycle()
    start = np.array([[[10.5, 0.0], [0.0, 0.0]]])
    end = np.array([[[10.5, 0.05], [0.0, 1.0]]])
    u, fallback, _ = steering_average(plant, start, end, 0.1, max_condition=1.0 + 1e-9)
    assert fallback.all() and np.all(np.isfinite(u))
    ctrl = FlatEstimatorPredictor(gains=(25.0, 10.0), max_condition=1.0 + 1e-9)
    res = simulate(ctrl, Circle(radius=10.0, angular_rate=0.5), np.array([10.5, 0, 0, 1.0]),
                   0.1, 0.3, plant=plant)
    assert any("fallback (8)" in e for e in res.events)


def test_non_convergence_is_reported_in_the_events():
    ref = Sinusoid.paper()
    x0 = ref.initial_state((40.0, -30.0))
    res = simulate(FlatEstimatorPredictor(max_depth=2), ref, x0, T, 0.99,
                   plant=_QuadratureUnicycle())
    msg = [e for e in res.events if "did not reach" in e]
    assert len(msg) == 1 and "max_depth=2" in msg[0]
    assert FlatEstimatorPredictor(max_depth=2).key != FlatEstimatorPredictor().key
