"""The curvature unicycle (g1 = diag(1, v)) compiled: the general SD law with a fixed Gauss
rule for its one quadrature (QuadratureSD), CT+Hold, 16-bit fixed point, against the numpy
laws and against independent computations."""

from dataclasses import dataclass

import numpy as np
import pytest
from averaging_cases import random_steering_cases
from scipy.integrate import quad

from sdtrack.errors import ParameterError
from sdtrack.laws.flat import (
    FlatCTHold,
    FlatEstimatorPredictor,
    LinearizingCTHold,
    QuadratureSD,
    steering_nodes,
)
from sdtrack.model.plants import CurvatureUnicycle
from sdtrack.model.references import FigureEight
from sdtrack.run.simulate import simulate

PLANT = CurvatureUnicycle()
REF = FigureEight(size=20.0, angular_rate=0.4)
X0 = PLANT.beta(REF.derivatives(np.zeros(1))[:, :2])[0] + [1.0, -1.0, 0.0, 0.0]
GAINS = (9.0, 6.0)
T = 0.05


def test_steering_nodes_reproduce_a_cubic_and_its_velocity(rng):
    """A cubic is its own Hermite interpolant: from its endpoint flags the node weights give
    its value and velocity at the Gauss nodes (evaluated here from its coefficients), and
    the weights integrate a degree-(2n-1) polynomial exactly."""
    n = 6
    k, w = steering_nodes(2, n, T)
    s = 0.5 * (np.polynomial.legendre.leggauss(n)[0] + 1.0)
    nu = s * T
    for _ in range(20):
        # p = sum c_i nu^i
        c = rng.normal(size=(4, 2)) * np.array([[1.0], [10.0], [100.0], [1000.0]])
        p = lambda t, c=c: sum(c[i] * t**i for i in range(4))  # noqa: E731
        dp = lambda t, c=c: sum(i * c[i] * t ** (i - 1) for i in range(1, 4))  # noqa: E731
        v = np.stack([dp(0.0), p(T) - p(0.0), dp(T)])  # (3, 2): the law's inputs
        np.testing.assert_allclose(p(0.0) + k[:, 0] @ v, np.array([p(t) for t in nu]),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(k[:, 1] @ v, np.array([dp(t) for t in nu]),
                                   rtol=1e-11, atol=1e-11)
    poly = np.polynomial.Polynomial(rng.normal(size=2 * n))
    np.testing.assert_allclose(w @ poly(nu), poly.integ()(T) - poly.integ()(0.0), rtol=1e-13)


def test_steering_nodes_reproduce_a_quintic_for_order_3(rng):
    """r = 3 (the car's order): a quintic from its flags [z, z', z''] at both ends; value,
    velocity and acceleration at the nodes."""
    n = 5
    k, _ = steering_nodes(3, n, T)
    nu = 0.5 * (np.polynomial.legendre.leggauss(n)[0] + 1.0) * T
    for _ in range(10):
        p = np.polynomial.Polynomial(rng.normal(size=6) * 10.0 ** np.arange(6))
        d1, d2 = p.deriv(1), p.deriv(2)
        v = np.array([d1(0.0), d2(0.0), p(T) - p(0.0), d1(T), d2(T)])
        np.testing.assert_allclose(p(0.0) + k[:, 0] @ v, p(nu), rtol=1e-12)
        np.testing.assert_allclose(k[:, 1] @ v, d1(nu), rtol=1e-11)
        np.testing.assert_allclose(k[:, 2] @ v, d2(nu), rtol=1e-10)


def test_quadrature_law_is_heading_change_over_path_length(rng):
    """One step of the compiled law against (11) computed here: U1 = dv / T and
    U2 = wrap(dtheta) / L, with L the steering cubic's path length by scipy's quad, on the
    generic half of the random cases (the end velocities drawn independently). The rule's
    error is set by how far the steering speed dips (its minimum over its maximum, sampled
    here): where it stays above half, 32 nodes agree to 1e-12 and 16 to 1e-6 (measured
    4e-14 and 2e-8); where it stays above a fifth, the error falls by > 10x per doubling of
    the nodes (measured 19x and 150x). Near a reversal (the speed dipping to ~0) a fixed rule
    converges slowly: that is what the adaptive numpy law is for."""
    start, end, _ = random_steering_cases(rng, 600, T)
    start, end = start[:300], end[:300]
    ratio = np.array([_speed_ratio(s, e) for s, e in zip(start, end, strict=True)])
    want = np.array([_eq11(s, e) for s, e in zip(start, end, strict=True)])
    fair, smooth = {}, {}
    for nodes in (8, 16, 32):
        law = QuadratureSD(np.array(GAINS), FlatEstimatorPredictor().estimator, 2, nodes,
                           (True, False))
        p = law.params(T)
        u = np.array([_one_step(law, p, s, e) for s, e in zip(start, end, strict=True)])
        np.testing.assert_allclose(u[:, 0], want[:, 0], rtol=1e-12, atol=1e-12)
        rel = np.abs(u[:, 1] - want[:, 1]) / np.abs(want[:, 1])
        fair[nodes], smooth[nodes] = np.max(rel[ratio >= 0.2]), np.max(rel[ratio >= 0.5])
    assert np.sum(ratio >= 0.5) > 50
    assert smooth[32] < 1e-12 and smooth[16] < 1e-6
    assert fair[8] > 10 * fair[16] > 100 * fair[32]


def _velocity(start, end, s):
    """The steering cubic's velocity at ``s = nu / T`` (Hermite basis derivatives)."""
    d0, d1, dz = start[1], end[1], end[0] - start[0]
    s = np.asarray(s)[..., None]
    return (6 * s - 6 * s * s) * dz / T + (1 - 4 * s + 3 * s * s) * d0 + (3 * s * s - 2 * s) * d1


def _speed_ratio(start, end):
    speed = np.hypot(*_velocity(start, end, np.linspace(0.0, 1.0, 2001)).T)
    return speed.min() / speed.max()


def _one_step(law, p, start, end):
    """The law's control from the flag ``start`` to the target flag ``end``: the target (31)
    is made the given one by a zero transition and a reference equal to ``end``."""
    from sdtrack.ir import FLOAT64

    p = dict(p)
    for i in range(2):
        for j in range(2):
            p[f"phi.{i}.{j}"] = 0.0
    ref_k = (*(tuple(v) for v in start), (0.0, 0.0), (0.0, 0.0))
    ref_k1 = (*(tuple(v) for v in end), (0.0, 0.0), (0.0, 0.0))
    x = PLANT.beta(start)
    return law._control(FLOAT64, PLANT, tuple(x), ref_k, ref_k1, p)


def _eq11(start, end):
    d0, d1 = start[1], end[1]
    length = quad(lambda nu: np.hypot(*_velocity(start, end, nu / T)), 0.0, T, epsabs=0.0,
                  epsrel=1e-13, limit=200)[0]
    turn = np.angle(np.exp(1j * (np.arctan2(d1[1], d1[0]) - np.arctan2(d0[1], d0[0]))))
    return (np.hypot(*d1) - np.hypot(*d0)) / T, turn / length


def test_compiled_law_matches_the_adaptive_law_in_closed_loop():
    """The figure-eight example: the steering speed stays near the path speed, so 8 nodes
    integrate the path length to rounding and the compiled run stays within 1e-11 m of the
    adaptive numpy law (measured 3e-14)."""
    law = FlatEstimatorPredictor(gains=GAINS, nodes=8)
    assert isinstance(law.traced(PLANT), QuadratureSD)
    compiled = simulate(law, REF, X0, T, 10.0, plant=PLANT)
    adaptive = simulate(FlatEstimatorPredictor(gains=GAINS), REF, X0, T, 10.0, plant=PLANT)
    np.testing.assert_allclose(compiled.states, adaptive.states, rtol=0, atol=1e-11)


def test_rule_error_stays_in_a_large_transient():
    """Initial errors up to 10 m make steering speeds dip in the transient, where 8 nodes
    differ from the adaptive law (measured 2.8e-3 relative in u on these 64 loops); the stable
    loop forgets it: from t = 8 s the inputs agree to 1e-11 (measured 3e-13), the final
    states to 1e-12 m and the steady-state errors to 1e-12 m."""
    rng = np.random.default_rng(0)
    x0 = X0 + np.c_[rng.uniform(-10, 10, (64, 2)), np.zeros((64, 2))]
    adaptive = simulate(FlatEstimatorPredictor(gains=GAINS), REF, x0, T, 10.0, plant=PLANT)
    run = simulate(FlatEstimatorPredictor(gains=GAINS, nodes=8), REF, x0, T, 10.0,
                   plant=PLANT)
    du = np.abs(run.inputs - adaptive.inputs) / np.maximum(1.0, np.abs(adaptive.inputs))
    assert np.max(du) > 1e-4  # the transient does exercise the rule
    assert np.max(du[:, run.times[:-1] >= 8.0]) < 1e-11
    np.testing.assert_allclose(run.states[:, -1], adaptive.states[:, -1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.metrics(5.0)["max_error_after_2s_m"],
                               adaptive.metrics(5.0)["max_error_after_2s_m"], atol=1e-12)


@pytest.mark.parametrize("kind", ["sd", "cthold"])
def test_batch_equals_alone_bit_for_bit(kind, rng):
    law = (FlatEstimatorPredictor(gains=GAINS, nodes=8) if kind == "sd"
           else FlatCTHold(gains=GAINS))
    batch = X0 + rng.normal(scale=0.3, size=(4, 4)) * [1, 1, 0, 0]
    res = simulate(law, REF, batch, T, 2.0, plant=PLANT)
    for i in (0, 3):
        np.testing.assert_array_equal(res.states[i],
                                      simulate(law, REF, batch[i], T, 2.0, plant=PLANT).states)


def test_cthold_compiled_agrees_with_the_numpy_law():
    """The traced linearizing law (u2 = curvature = (z' x z'') / |z'|^3) against the numpy
    law's alpha (an extern of the same loop)."""
    law = FlatCTHold(gains=GAINS)
    assert isinstance(law.traced(PLANT), LinearizingCTHold)
    compiled = simulate(law, REF, X0, T, 10.0, plant=PLANT)
    arrays = simulate(law.with_externs(PLANT), REF, X0, T, 10.0, plant=PLANT)
    np.testing.assert_allclose(compiled.states, arrays.states, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kind", ["sd", "cthold"])
def test_16_bit_fixed_point(kind):
    """Autoscaled 16-bit types: no overflow, tracking within 1.5x the float law's
    steady-state error (measured 1.24x for SD, 1.00x for CT+Hold), and the compiled kernel
    and the numpy reference engine give the same bits."""
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale
    from sdtrack.run.simulate import record_ranges

    law = (FlatEstimatorPredictor(gains=GAINS, nodes=8) if kind == "sd"
           else FlatCTHold(gains=GAINS))
    table = autoscale(record_ranges(law, REF, X0, T, 10.0, plant=PLANT), 16)
    fl = simulate(law, REF, X0, T, 10.0, plant=PLANT).metrics(5.0)["max_error_after_2s_m"]
    fx = simulate(law, REF, X0, T, 10.0, plant=PLANT, arithmetic=FixedPoint(table))
    ref_engine = simulate(law, REF, X0, T, 10.0, plant=PLANT, arithmetic=FixedPoint(table),
                          engine="numpy")
    assert sum(int(v.sum()) for v in fx.overflow_counts.values()) == 0
    assert fx.metrics(5.0)["max_error_after_2s_m"] < 1.5 * fl
    np.testing.assert_array_equal(fx.inputs, ref_engine.inputs)


def test_refusals_name_the_option():
    """Each refusal says what to change, before any work."""
    from sdtrack.model.plants import Unicycle

    cases = [
        (FlatEstimatorPredictor(gains=GAINS, nodes=8, timestamps=True), PLANT,
         "QuadratureSD, whose fixed rule is laid out for T: it does not run with timestamps"),
        (FlatEstimatorPredictor(gains=GAINS, mu=0.5, timestamps=True), PLANT, "no mu"),
    ]
    for law, plant, match in cases:
        x0 = X0 if plant is PLANT else Unicycle().beta(REF.derivatives(np.zeros(1))[:, :2])[0]
        with pytest.raises(ParameterError, match=match):
            simulate(law, REF, x0, T, 1.0, plant=plant)
    for nodes, rows, match in ((1, (True, False), r"nodes must be an integer in \[2, 200\]"),
                               (8, "ab", "unit_rows must be a tuple of booleans"),
                               (8, (True, True), r"does not match the plant"),
                               ):
        with pytest.raises(ParameterError, match=match):
            law = QuadratureSD(np.array(GAINS), "rk4", 2, nodes, rows)
            simulate(law, REF, X0, T, 1.0, plant=PLANT)
    with pytest.raises(ParameterError, match="negative real parts"):
        QuadratureSD(np.array([-9.0, 6.0]), "rk4", 2, 8, (True, False))
    from sdtrack.experiments.paper import shipped_type_table
    from sdtrack.fixed.fixed import FixedPoint

    with pytest.raises(ParameterError, match="nodes=N"):
        simulate(FlatEstimatorPredictor(gains=GAINS), REF, X0, T, 1.0, plant=PLANT,
                 arithmetic=FixedPoint(shipped_type_table("sd")))


@dataclass(frozen=True)
class _RaisingGain(CurvatureUnicycle):
    def input_gain(self, xp, x):
        raise ValueError("boom")


@dataclass(frozen=True)
class _WrongGain(CurvatureUnicycle):
    def input_gain(self, xp, x):  # twice g1's: a different law, if it ran
        return (1.0, 2.0 * x[2])


@dataclass(frozen=True)
class _ConstantGain(CurvatureUnicycle):
    def input_gain(self, xp, x):
        return (1.0, 10.0)


@pytest.mark.parametrize("plant, match", [
    (_RaisingGain(), r"input_gain\(xp, x\) failed on traced values \(ValueError: boom\)"),
    (_WrongGain(), r"input_gain\(xp, x\) is not the diagonal of g1\(x\)"),
    (_ConstantGain(), "a traced expression of x or the float 1.0"),
])
def test_a_plants_input_gain_is_checked_before_any_work(plant, match):
    with pytest.raises(ParameterError, match=match):
        simulate(FlatEstimatorPredictor(gains=GAINS, nodes=8), REF, X0, T, 1.0, plant=plant)
