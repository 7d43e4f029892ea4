"""The unicycle (25): exact ZOH step, dense output, flatness maps (26)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sdtrack.engine.run import reference_hold
from sdtrack.errors import SingularFlatOutputError
from sdtrack.ir import FLOAT64
from sdtrack.model.plants import Unicycle

PLANT = Unicycle()
STEP = PLANT.zoh_step(FLOAT64)
STEP_TRACED = reference_hold(PLANT)


def dop853(x0, u, tau):
    def f(_, s):
        return [s[2] * np.cos(s[3]), s[2] * np.sin(s[3]), u[0], u[1]]

    sol = solve_ivp(f, (0.0, tau), x0, method="DOP853", rtol=3e-14, atol=1e-14)
    return sol.y[:, -1]


finite = dict(allow_nan=False, allow_infinity=False)


@given(
    x=st.tuples(
        st.floats(-100, 100, **finite),
        st.floats(-100, 100, **finite),
        st.floats(-50, 50, **finite),
        st.floats(-10, 10, **finite),
    ),
    a=st.floats(-20, 20, **finite),
    wt=st.one_of(st.just(0.0), st.floats(-1e-6, 1e-6, **finite), st.floats(-50, 50, **finite)),
    tau=st.floats(1e-3, 0.5, **finite),
)
def test_exact_step_matches_dop853(x, a, wt, tau):
    """<= 1e-12 relative to the state's scale, u2 = 0 and |u2| tau up to 50 included."""
    u = (a, wt / tau)
    exact = np.array(STEP(x, u, tau))
    ref = dop853(np.array(x), u, tau)
    scale = 1.0 + np.max(np.abs(ref[:2])) + abs(x[2]) * tau + abs(a) * tau**2
    assert np.max(np.abs(exact - ref)) <= 1e-12 * scale


@pytest.mark.parametrize("phi", [0.2, 0.35, 0.45, 0.499, -0.3, -0.49])
def test_series_branch_matches_dop853(phi):
    """Inside the series branch (|phi| < 0.5, where the Hypothesis draws above rarely land
    with |u2| tau up to 50) against DOP853 itself, with the acceleration's bend (0.5 a tau^2
    g(phi)) large: a g series short of a term shows here (about 1e-10 relative near
    |phi| = 0.5), not only as a jump at the switch."""
    tau = 0.5
    x, u = (3.0, -1.0, 12.0, 0.4), (20.0, 2 * phi / tau)
    exact = np.array(STEP(x, u, tau))
    ref = dop853(np.array(x), u, tau)
    scale = 1.0 + np.max(np.abs(ref[:2])) + abs(x[2]) * tau + abs(u[0]) * tau**2
    assert np.max(np.abs(exact - ref)) <= 1e-12 * scale


def test_series_branch_is_continuous_at_switch():
    """sinc/g series and closed forms agree on both sides of |phi| = 0.5."""
    x = (1.0, -2.0, 3.0, 0.7)
    tau = 1.0
    w0 = 1.0  # phi = w tau / 2 = 0.5 exactly: the switch point
    lo = np.array(STEP(x, (1.5, np.nextafter(w0, 0)), tau))
    hi = np.array(STEP(x, (1.5, np.nextafter(w0, 100)), tau))
    assert np.max(np.abs(lo - hi)) < 1e-13


def test_traced_and_numpy_steps_agree(rng):
    """The hold step as the loops run it (traced, emitted, one loop's scalars) is the plant's
    zoh_step on numpy arrays."""
    xs = rng.normal(size=(500, 4)) * [10, 10, 20, 3]
    us = rng.normal(size=(500, 2)) * [5, 30]
    vec = np.stack(STEP(tuple(xs.T), tuple(us.T), 0.03), axis=-1)
    for i in range(0, 500, 50):
        scalar = np.array(STEP_TRACED(tuple(xs[i]), tuple(us[i]), 0.03))
        np.testing.assert_allclose(scalar, vec[i], rtol=1e-14, atol=1e-13)


def test_step_broadcasts_over_batch_axes(rng):
    xs = rng.normal(size=(3, 5, 4))
    us = rng.normal(size=(3, 5, 2))
    out = STEP(tuple(np.moveaxis(xs, -1, 0)), tuple(np.moveaxis(us, -1, 0)), 0.02)
    assert all(np.shape(o) == (3, 5) for o in out)
    one = STEP(tuple(xs[1, 2]), tuple(us[1, 2]), 0.02)
    np.testing.assert_array_equal([o[1, 2] for o in out], one)


def test_intersample_dense_output_is_consistent(rng):
    x = rng.normal(size=4)
    u = rng.normal(size=2) * [1, 10]
    taus = np.linspace(0, 0.05, 11)
    dense = PLANT.intersample(x, u, taus)
    assert dense.shape == (11, 4)
    np.testing.assert_allclose(dense[0], x, atol=1e-15)
    np.testing.assert_allclose(dense[-1], STEP(tuple(x), tuple(u), 0.05), rtol=1e-14)
    # Semigroup property: stepping tau1 then tau2 equals stepping tau1 + tau2.
    mid = STEP(tuple(x), tuple(u), 0.02)
    np.testing.assert_allclose(STEP(mid, tuple(u), 0.03), dense[-1], rtol=1e-13, atol=1e-13)


def test_step_derivative_is_the_vector_field(rng):
    x = rng.normal(size=4)
    u = rng.normal(size=2)
    h = 1e-6
    deriv = (np.array(STEP(tuple(x), tuple(u), h)) - np.array(STEP(tuple(x), tuple(u), -h))) / (
        2 * h
    )
    f = PLANT.vector_field(FLOAT64)(tuple(x), tuple(u))
    np.testing.assert_allclose(deriv, np.broadcast_arrays(*f), rtol=1e-8, atol=1e-8)


@given(
    z=st.tuples(st.floats(-100, 100, **finite), st.floats(-100, 100, **finite)),
    speed=st.floats(0.01, 100, **finite),
    heading=st.floats(-3.14, 3.14, **finite),
    u=st.tuples(st.floats(-50, 50, **finite), st.floats(-50, 50, **finite)),
)
def test_flatness_maps_round_trip(z, speed, heading, u):
    x = np.array([*z, speed, heading])
    zz, dz, ddz = PLANT.state_to_flat(x, np.array(u))
    x_back = PLANT.flat_to_state(zz, dz)
    u_back = PLANT.flat_to_input(dz, ddz)
    np.testing.assert_allclose(x_back, x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u_back, u, rtol=1e-9, atol=1e-9 * (1 + 1 / speed))


def test_flatness_maps_vectorized():
    dz = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 4.0]])
    ddz = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    x = PLANT.flat_to_state(np.zeros((3, 2)), dz)
    np.testing.assert_allclose(x[:, 2], [1, 2, 5])
    np.testing.assert_allclose(x[:, 3], [0, np.pi / 2, np.arctan2(4, -3)])
    u = PLANT.flat_to_input(dz, ddz)
    np.testing.assert_allclose(u, [[0, 1], [0, -0.5], [0, 0]], atol=1e-15)


def test_singular_flat_velocity_is_a_clear_error():
    with pytest.raises(SingularFlatOutputError, match=r"index \(1,\)"):
        PLANT.flat_to_state(np.zeros((2, 2)), np.array([[1.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(SingularFlatOutputError, match="flat velocity"):
        PLANT.flat_to_input(np.array([0.0, 0.0]), np.array([1.0, 0.0]))
    with pytest.raises(SingularFlatOutputError):
        PLANT.flat_to_state(np.zeros(2), np.array([np.nan, 1.0]))
