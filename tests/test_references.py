"""References: analytic derivatives against numerical differentiation; validation."""

import numpy as np
import pytest

from sdtrack.errors import ParameterError
from sdtrack.model.references import CallableReference, Circle, FigureEight, Sinusoid, Spline

REFS = [
    Sinusoid.paper(),
    Sinusoid(amplitude=(3.0, 2.0), frequency=(0.7, 1.3), phase=(0.2, -1.0), velocity=(1, 0.5),
             offset=(4, -4)),
    Circle(radius=12.0, angular_rate=-0.8, center=(1, 2), phase=0.3),
    FigureEight(size=15.0, angular_rate=0.6, center=(-2, 1)),
    Spline(times=(0, 1, 2.5, 4), waypoints=((0, 0), (3, 1), (5, -2), (9, 0))),
]


@pytest.mark.parametrize("ref", REFS, ids=lambda r: type(r).__name__)
def test_derivatives_match_central_differences(ref):
    t = np.linspace(0.1, 3.9, 23)
    h = 1e-5
    d = ref.derivatives(t)
    dp, dm = ref.derivatives(t + h), ref.derivatives(t - h)
    for j in range(3):
        fd = (dp[:, j] - dm[:, j]) / (2 * h)
        scale = 1 + np.max(np.abs(d[:, j + 1]))
        np.testing.assert_allclose(d[:, j + 1], fd, atol=1e-6 * scale * (1 + 10 * j))


def test_shapes_are_vectorized():
    ref = Sinusoid.paper()
    assert ref.derivatives(np.zeros((3, 5))).shape == (3, 5, 4, 2)
    assert ref(1.0).shape == (2,)
    np.testing.assert_allclose(ref(np.pi / 4), [50.0, np.pi / 4])


def test_paper_initial_state():
    x0 = Sinusoid.paper().initial_state((10, 2))
    np.testing.assert_allclose(x0, [10, 2, np.hypot(100, 1), np.arctan2(1, 100)])
    batch = Sinusoid.paper().initial_state(np.zeros((7, 2)))
    assert batch.shape == (7, 4)


def test_spline_interpolates_waypoints():
    t = (0.0, 1.0, 2.5, 4.0)
    p = ((0, 0), (3, 1), (5, -2), (9, 0))
    s = Spline(times=t, waypoints=p, start_velocity=(1, 0))
    np.testing.assert_allclose(s(np.array(t)), p, atol=1e-12)
    np.testing.assert_allclose(s.derivatives(0.0)[1], [1, 0], atol=1e-12)


def test_figure_eight_flat_velocity_never_vanishes():
    t = np.linspace(0, 60, 20001)
    v = np.linalg.norm(FigureEight(angular_rate=0.5).derivatives(t)[:, 1], axis=-1)
    assert v.min() > 0.2 * 20 * 0.5


def test_callable_reference_is_checked():
    def good(t):
        out = np.zeros((*np.shape(t), 4, 2))
        out[..., 0, 0] = t
        out[..., 1, 0] = 1.0
        return out

    ref = CallableReference(good)
    assert ref.derivatives(np.arange(3.0)).shape == (3, 4, 2)
    with pytest.raises(ParameterError, match="shape"):
        CallableReference(lambda t: np.zeros(3)).derivatives(np.arange(3.0))
    with pytest.raises(ParameterError, match="not finite"):
        CallableReference(lambda t: np.full((*np.shape(t), 4, 2), np.nan)).derivatives(1.0)
    with pytest.raises(ParameterError, match="callable"):
        CallableReference(3)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Circle(radius=-1), "radius"),
        (lambda: Circle(angular_rate=0.0), "angular_rate"),
        (lambda: Sinusoid(amplitude=(np.nan, 1)), "amplitude"),
        (lambda: Spline(times=(0, 2, 1), waypoints=((0, 0), (1, 1), (2, 2))), "increasing"),
        (lambda: Spline(times=(0, 1, 2), waypoints=((0, 0), (1, 1))), "waypoints"),
    ],
)
def test_bad_reference_parameters(make, match):
    with pytest.raises(ParameterError, match=match):
        make()


def _paper_array_fn(t):
    """The paper's reference written for float arrays, as CallableReference documents."""
    t = np.asarray(t, dtype=float)
    z = np.stack([50 * np.sin(2 * t), t], -1)
    dz = np.stack([100 * np.cos(2 * t), np.ones_like(t)], -1)
    ddz = np.stack([-200 * np.sin(2 * t), np.zeros_like(t)], -1)
    dddz = np.stack([-400 * np.cos(2 * t), np.zeros_like(t)], -1)
    return np.stack([z, dz, ddz, dddz], -2)


def test_ct_run_with_a_callable_reference():
    """The CT run evaluates a CallableReference between its output instants the way the
    class documents it (a float array in): the same states as the built-in Sinusoid it
    copies (the same formulas: 1e-9 m, the integrator's tolerance), and a reference that is
    not finite only between the 5 ms output instants is refused by name, not integrated."""
    from sdtrack.run.simulate import simulate_continuous

    paper = Sinusoid.paper()
    x0 = paper.initial_state((1.0, 0.5))
    a = simulate_continuous(CallableReference(_paper_array_fn), x0, 1.0)
    b = simulate_continuous(paper, x0, 1.0)
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)

    def gaps(t):
        out = _paper_array_fn(t)
        off_grid = np.abs(np.asarray(t) * 1000 % 5 - 2.5) < 0.1  # 2.4-2.6 ms past each
        return np.where(off_grid[..., None, None], np.nan, out)

    with pytest.raises(ParameterError, match="not finite"):
        simulate_continuous(CallableReference(gaps), x0, 1.0)
