"""Plants defined once: the numpy maps derived from the ``xp`` maps, checked against
independent computations, and the declared position states read by the loop's results.

* the unicycle's and the curvature unicycle's derived ``f``, ``g1``, ``flat_output``,
  ``beta``, ``alpha`` against the closed forms of eq. (25)/(26) written here;
* the car's against finite differences of the flat output along a DOP853 trajectory of its
  equations written here (with ``tan``, not the plant's ``sin / cos``);
* a unicycle with its states permuted (position in states 2 and 3) tracks exactly as the
  unicycle does: the metrics read the declared ``position_states``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sdtrack.errors import ParameterError, SingularFlatOutputError
from sdtrack.laws.flat import FlatCTHold, FlatEstimatorPredictor
from sdtrack.model.plants import CurvatureUnicycle, FlatPlant, KinematicCar, Unicycle
from sdtrack.model.plants.base import check_dimensions
from sdtrack.model.references import FigureEight
from sdtrack.run.simulate import simulate

RNG = np.random.default_rng(7)
EPS = np.finfo(float).eps


def _unicycle_points(b=64):
    x = RNG.normal(size=(b, 4)) * [10.0, 10.0, 3.0, 2.0] + [0.0, 0.0, 5.0, 0.0]
    flag = RNG.normal(size=(b, 3, 2)) * 4.0 + [[0.0, 0.0], [3.0, 1.0], [0.0, 0.0]]
    return x, flag


def test_unicycle_maps_are_eq_25_26():
    """Derived maps against (25)/(26) in closed form. Where the arithmetic is the same
    operation for operation (f, g1, flat_output, beta's heading) the bits are equal; beta's
    speed is sqrt(z'.z') (the law's arithmetic) against np.hypot and alpha's u2 divides by
    sqrt(s)^2 against s: each a few roundings apart, so 8 eps relative bounds them (a wrong
    formula misses by O(1))."""
    plant = Unicycle()
    x, flag = _unicycle_points()
    v, th = x[:, 2], x[:, 3]
    np.testing.assert_array_equal(
        plant.f(x), np.stack([v * np.cos(th), v * np.sin(th), 0 * v, 0 * v], -1))
    np.testing.assert_array_equal(plant.g1(x), np.broadcast_to(np.eye(2), (len(x), 2, 2)))
    np.testing.assert_array_equal(
        plant.flat_output(x), np.stack([x[:, :2], np.stack([v * np.cos(th), v * np.sin(th)],
                                                            -1)], -2))
    dz, ddz = flag[:, 1], flag[:, 2]
    speed = np.hypot(dz[:, 0], dz[:, 1])
    beta = plant.beta(flag[:, :2])
    np.testing.assert_array_equal(beta[:, :2], flag[:, 0])
    np.testing.assert_allclose(beta[:, 2], speed, rtol=8 * EPS, atol=0)
    np.testing.assert_array_equal(beta[:, 3], np.arctan2(dz[:, 1], dz[:, 0]))
    u1 = (dz * ddz).sum(-1) / speed
    u2 = (dz[:, 0] * ddz[:, 1] - dz[:, 1] * ddz[:, 0]) / speed**2
    scale = np.hypot(ddz[:, 0], ddz[:, 1]) / np.minimum(speed, 1.0)
    alpha = plant.alpha(flag)
    np.testing.assert_allclose(alpha[:, 0], u1, rtol=0, atol=8 * EPS * float(np.max(scale)))
    np.testing.assert_allclose(alpha[:, 1], u2, rtol=0, atol=8 * EPS * float(np.max(scale
                                                                             / speed)))
    # (1): dynamics = f + g1 u, derived from vector_field(xp) on arrays
    u = RNG.normal(size=(len(x), 2))
    np.testing.assert_array_equal(plant.dynamics(x, u),
                                  np.stack([v * np.cos(th), v * np.sin(th), u[:, 0], u[:, 1]],
                                           -1))


def test_curvature_unicycle_maps_are_its_closed_forms():
    """g1 = diag(1, x3) and u2 = (z' x z'') / |z'|^3 (the curvature), the rest as (26); the
    tolerance as for the unicycle (division by sqrt(s)^2 sqrt(s) against s^1.5)."""
    plant = CurvatureUnicycle()
    x, flag = _unicycle_points()
    g = plant.g1(x)
    np.testing.assert_array_equal(g[:, 0, 0], 1.0)
    np.testing.assert_array_equal(g[:, 1, 1], x[:, 2])
    np.testing.assert_array_equal(g[:, [0, 1], [1, 0]], 0.0)
    dz, ddz = flag[:, 1], flag[:, 2]
    s = (dz**2).sum(-1)
    want = (dz[:, 0] * ddz[:, 1] - dz[:, 1] * ddz[:, 0]) / s**1.5
    np.testing.assert_allclose(plant.alpha(flag)[:, 1], want, rtol=0,
                               atol=16 * EPS * float(np.max(np.abs(ddz).max(-1) / s)))
    u = RNG.normal(size=(len(x), 2))
    np.testing.assert_array_equal(plant.dynamics(x, u)[:, 3], x[:, 2] * u[:, 1])


def test_the_singular_flat_velocity_is_refused_by_the_derived_maps():
    for plant in (Unicycle(), CurvatureUnicycle()):
        flag = np.zeros((2, 3, 2))
        flag[0, 1] = (1.0, 0.0)
        with pytest.raises(SingularFlatOutputError, match=r"beta: the flat velocity .* index "
                                                          r"\(1,\)"):
            plant.beta(flag[:, :2])
        with pytest.raises(SingularFlatOutputError, match="alpha: the flat velocity"):
            plant.alpha(flag)
        assert not np.isfinite(plant.alpha(flag, check=False)[1]).all()


def _car_rhs(wheelbase, u_of_t):
    def rhs(t, s):  # the car's equations, written independently (tan, not sin / cos)
        th, v, a, phi = s[2], s[3], s[4], s[5]
        j, w = u_of_t(t)
        return [v * np.cos(th), v * np.sin(th), v * np.tan(phi) / wheelbase, a, j, w]

    return rhs


def _derivative(fun, t, h):
    """Fourth-order central difference: truncation h^4 |f^(5)| / 30."""
    return (-fun(t + 2 * h) + 8 * fun(t + h) - 8 * fun(t - h) + fun(t - 2 * h)) / (12 * h)


def test_car_maps_match_finite_differences_along_a_dop853_trajectory():
    """Along a trajectory of the car's equations (DOP853, rtol = atol = 1e-12, the input
    u(t) known): the derived flat_output's rows z', z'' are the finite differences of z, the
    derived beta maps the flag back to the state, the derived alpha with z''' (differences
    of z'') gives back u(t), and the derived dynamics is the right-hand side. With h = 1e-3
    the truncation (h^4 |z^(5)| / 30) is below 1e-12 and the dense output's error
    (~1e-12 m) divided by h is ~1e-9: 1e-6 relative to the scale is safe and still far below
    any wrong map (O(1))."""
    plant = KinematicCar(wheelbase=2.7)

    def u_of_t(t):
        return np.array([0.4 * np.sin(1.3 * t), 0.1 * np.cos(0.7 * t)])

    x0 = [1.0, -2.0, 0.3, 4.0, 0.2, 0.05]
    sol = solve_ivp(_car_rhs(2.7, u_of_t), (0.0, 3.0), x0, method="DOP853", rtol=1e-12,
                    atol=1e-12, dense_output=True)
    ts = np.linspace(0.5, 2.5, 9)
    xs = sol.sol(ts).T
    flag = plant.flat_output(xs)
    h = 1e-3

    def z(t):
        return sol.sol(t)[:2].T

    def ddz(t):
        return plant.flat_output(sol.sol(t).T)[..., 2, :]

    dz_fd = _derivative(z, ts, h)
    ddz_fd = _derivative(lambda t: _derivative(z, t, h), ts, h)
    np.testing.assert_array_equal(flag[:, 0], xs[:, :2])
    np.testing.assert_allclose(flag[:, 1], dz_fd, rtol=0, atol=1e-6 * np.max(np.abs(dz_fd)))
    np.testing.assert_allclose(flag[:, 2], ddz_fd, rtol=0, atol=1e-5 * np.max(np.abs(ddz_fd)))
    back = plant.beta(flag)
    np.testing.assert_allclose(back, xs, rtol=0, atol=1e-12 * np.max(np.abs(xs)))
    d3 = _derivative(ddz, ts, h)
    full = np.concatenate([flag, d3[:, None, :]], axis=-2)
    u = np.stack([u_of_t(t) for t in ts])
    np.testing.assert_allclose(plant.alpha(full), u, rtol=0, atol=1e-6)
    rhs = np.stack([_car_rhs(2.7, u_of_t)(t, s) for t, s in zip(ts, xs, strict=True)])
    np.testing.assert_allclose(plant.dynamics(xs, u), rhs, rtol=4 * EPS, atol=4 * EPS)
    np.testing.assert_array_equal(plant.g1(xs), np.broadcast_to(np.eye(2), (len(ts), 2, 2)))


@dataclass(frozen=True)
class PermutedUnicycle(FlatPlant):
    """The unicycle (25) with its states in the order (speed, heading, px, py)."""

    name = "permuted_unicycle"
    state_names = ("v", "theta", "px", "py")
    input_names = ("u1", "u2")
    flat_order = 2
    actuated = (0, 1)
    angles = (1,)
    position_states = (2, 3)
    speed_index = 0
    heading_index = 1
    identity_input_gain = True

    def vector_field(self, xp):
        inner = Unicycle().vector_field(xp)
        return xp.function(lambda x, u: _to_permuted(inner(_from_permuted(x), u)))

    def zoh_step(self, xp):
        inner = Unicycle().zoh_step(xp)
        return xp.function(lambda x, u, tau: _to_permuted(inner(_from_permuted(x), u, tau)))

    def flat_flag(self, xp, x):
        return Unicycle().flat_flag(xp, _from_permuted(x))

    def state_from_flag(self, xp, flag):
        return _to_permuted(Unicycle().state_from_flag(xp, flag))

    def input_from_flag(self, xp, flag):
        return Unicycle().input_from_flag(xp, flag)


def _from_permuted(x):
    return (x[2], x[3], x[0], x[1])


def _to_permuted(x):
    return (x[2], x[3], x[0], x[1])


PERM = [2, 3, 0, 1]  # the permutation between the two state orders (its own inverse)


@pytest.mark.parametrize("law", [FlatEstimatorPredictor(gains=(100.0, 14.0)),
                                 FlatCTHold(gains=(100.0, 14.0)),
                                 FlatEstimatorPredictor(gains=(100.0, 14.0), nodes=8)],
                         ids=["sd-traced", "cthold-traced", "sd-numpy"])
def test_a_plant_with_its_position_elsewhere_tracks_as_the_unicycle(law):
    """The same loop with the states permuted: the same states (permuted back) bit for bit,
    so the same metrics, which must read the position from states (2, 3) (states (0, 1) are
    the speed and heading there: metrics read from them would be tens of metres off)."""
    ref = FigureEight(size=20.0, angular_rate=0.4)
    uni, perm = Unicycle(), PermutedUnicycle()
    check_dimensions(perm)
    x0 = uni.beta(ref.derivatives(np.zeros(1))[:, :2])[0] + [1.0, -0.5, 0.2, 0.1]
    a = simulate(law, ref, x0, 0.02, 6.0, plant=uni, steady_state_from=3.0)
    b = simulate(law, ref, x0[PERM], 0.02, 6.0, plant=perm, steady_state_from=3.0)
    np.testing.assert_array_equal(b.states[:, PERM], a.states)
    ma, mb = a.metrics(3.0), b.metrics(3.0)
    assert set(ma) == set(mb)
    for k in ma:
        assert float(ma[k]) == float(mb[k]), k
    assert float(ma["max_error_after_2s_m"]) < 0.05  # and the loop does track
    np.testing.assert_array_equal(a.errors, b.errors)


def test_declared_dimensions_are_checked():
    for plant in (Unicycle(), CurvatureUnicycle(), KinematicCar()):
        check_dimensions(plant)
        assert plant.flat_dim == plant.n_inputs == plant.flat_output(
            np.ones(plant.n_states))[..., 0, :].shape[-1]

    @dataclass(frozen=True)
    class BadPosition(PermutedUnicycle):
        position_states = (2, 2)

    @dataclass(frozen=True)
    class BadDim(PermutedUnicycle):
        flat_dim = 3

    with pytest.raises(ParameterError, match=r"position_states must be 2 distinct state "
                                             r"indices in \[0, 4\), got \(2, 2\)"):
        check_dimensions(BadPosition())
    with pytest.raises(ParameterError, match="flat_dim = 3 must equal the number of inputs 2"):
        check_dimensions(BadDim())


def test_a_metrics_only_run_reads_the_declared_position_states():
    ref = FigureEight(size=20.0, angular_rate=0.4)
    x0 = Unicycle().beta(ref.derivatives(np.zeros(1))[:, :2])[0] + [1.0, -0.5, 0.2, 0.1]
    law = FlatEstimatorPredictor(gains=(100.0, 14.0))
    for engine in ("auto", "numpy"):  # the C loop (POS_X, POS_Y) and the reference loop
        run = {keep: simulate(law, ref, x0[PERM], 0.02, 6.0, plant=PermutedUnicycle(),
                              steady_state_from=3.0, keep=keep, engine=engine).metrics(3.0)
               for keep in ("trajectories", "metrics")}
        for k, v in run["trajectories"].items():
            np.testing.assert_allclose(run["metrics"][k], v, rtol=1e-12, err_msg=k)
