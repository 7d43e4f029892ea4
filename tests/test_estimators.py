"""Runge-Kutta estimators from Butcher tableaus: order conditions and local error order."""

from fractions import Fraction

import numpy as np
import pytest

from sdtrack.errors import ParameterError
from sdtrack.ir import FLOAT64
from sdtrack.model.estimators import ESTIMATOR_NAMES, TABLEAUS, ButcherTableau, get_estimator
from sdtrack.model.plants import Unicycle

PLANT = Unicycle()
EXACT = PLANT.zoh_step(FLOAT64)


def _order_conditions(tab: ButcherTableau) -> dict[int, bool]:
    """Butcher's order conditions up to order 4 (exact rational arithmetic)."""
    a, b, c = tab.a, tab.b, tab.c
    s = tab.stages
    A = [[a[i][j] if j < i else Fraction(0) for j in range(s)] for i in range(s)]
    Ac = [sum(A[i][j] * c[j] for j in range(s)) for i in range(s)]
    conds = {
        1: sum(b) == 1,
        2: sum(bi * ci for bi, ci in zip(b, c, strict=True)) == Fraction(1, 2),
        3: sum(bi * ci**2 for bi, ci in zip(b, c, strict=True)) == Fraction(1, 3)
        and sum(b[i] * Ac[i] for i in range(s)) == Fraction(1, 6),
        4: sum(bi * ci**3 for bi, ci in zip(b, c, strict=True)) == Fraction(1, 4)
        and sum(b[i] * c[i] * Ac[i] for i in range(s)) == Fraction(1, 8)
        and sum(b[i] * sum(A[i][j] * c[j] ** 2 for j in range(s)) for i in range(s))
        == Fraction(1, 12)
        and sum(b[i] * sum(A[i][j] * Ac[j] for j in range(s)) for i in range(s))
        == Fraction(1, 24),
    }
    return conds


@pytest.mark.parametrize("key", list(TABLEAUS))
def test_tableaus_satisfy_their_order_conditions(key):
    tab = TABLEAUS[key]
    conds = _order_conditions(tab)
    for q in range(1, min(tab.order, 4) + 1):
        assert conds[q], f"{key} fails the order-{q} conditions"
    if tab.order < 4:
        assert not conds[tab.order + 1], f"{key} is of higher order than declared"


class _Coupled:
    """A nonlinear test system with genuinely coupled states (not a quadrature problem)."""

    state_names = ("a", "b")

    def vector_field(self, xp):
        def f(x, u):
            return (x[1] * x[1] + u[0] * xp.sin(x[0]), x[0] * x[1] - xp.cos(x[1]) + u[1])

        return xp.function(f)


def _local_error_slope(key, plant, x, u, exact, hs):
    est = get_estimator(key).build(FLOAT64, plant)
    errs = [np.linalg.norm(np.subtract(est(x, u, h), exact(h))) for h in hs]
    return np.polyfit(np.log(hs), np.log(errs), 1)[0]


@pytest.mark.parametrize("key", list(TABLEAUS))
def test_local_error_is_of_order_q_plus_1(key):
    """||R_q(x, u, h) - x(h)|| = O(h^(q+1)) on a coupled nonlinear system; slope within 0.3.
    The true solution is a DOP853 integration at tolerance 1e-14."""
    from scipy.integrate import solve_ivp

    plant = _Coupled()
    x, u = (0.3, 0.8), (0.2, -0.4)

    def exact(h):
        def f(_, s):
            return [s[1] ** 2 + u[0] * np.sin(s[0]), s[0] * s[1] - np.cos(s[1]) + u[1]]

        return solve_ivp(f, (0, h), x, method="DOP853", rtol=3e-14, atol=1e-15).y[:, -1]

    q = TABLEAUS[key].order
    hs = np.array([0.2, 0.1, 0.05, 0.025])
    slope = _local_error_slope(key, plant, x, u, exact, hs)
    assert abs(slope - (q + 1)) < 0.3, (key, slope)


def _quadrature_order(tab):
    p = 0
    while sum(b * c**p for b, c in zip(tab.b, tab.c, strict=True)) == Fraction(1, p + 1):
        p += 1
    return p


@pytest.mark.parametrize("key", list(TABLEAUS))
def test_unicycle_local_error_follows_the_quadrature_order(key):
    """On the unicycle, speed and heading are linear in time under a held input, so one RK
    step is the quadrature rule (b, c) applied to x3 (cos x4, sin x4): the local error is
    O(h^(p+1)) with p the quadrature order (Euler 1, Heun 2, Kutta3/RK4 4 (Simpson), DOPRI5
    6), compared with the exact ZOH step."""
    x = (1.0, -0.5, 8.0, 0.4)
    u = (2.0, 3.0)
    p = _quadrature_order(TABLEAUS[key])
    hs = np.array([0.4, 0.2, 0.1, 0.05]) if p >= 4 else np.array([0.1, 0.05, 0.025, 0.0125])
    slope = _local_error_slope(key, PLANT, x, u, lambda h: EXACT(x, u, h), hs)
    assert abs(slope - (p + 1)) < 0.3, (key, p, slope)


def test_every_estimator_compiled_agrees_with_numpy_reference():
    """The traced law of each estimator, compiled, against the same program on numpy
    (libm and numpy's sin/cos may differ in the last ulp: 1e-12 over 30 stable steps)."""
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate

    ref = Sinusoid.paper()
    x0 = ref.initial_state(np.random.default_rng(3).uniform(-5, 5, (8, 2)))
    for key in ESTIMATOR_NAMES:
        law = EstimatorPredictor(estimator=key)
        a = simulate(law, ref, x0, 0.01, 0.3)
        b = simulate(law, ref, x0, 0.01, 0.3, engine="numpy")
        np.testing.assert_allclose(a.states, b.states, rtol=1e-12, atol=1e-12, err_msg=key)


def test_exact_and_ideal_estimators():
    x = (1.0, 2.0, 3.0, 0.5)
    u = (0.3, -1.2)
    ex = get_estimator("exact")
    np.testing.assert_array_equal(ex.build(FLOAT64, PLANT)(x, u, 0.03), EXACT(x, u, 0.03))
    ideal = get_estimator("ideal")
    assert ideal.lag == 0 and ex.lag == 1
    assert ideal.build(FLOAT64, PLANT)(x, u, 0.03) == x


def test_named_signals_appear_in_the_traced_law():
    from sdtrack.ir.program import trace_loop
    from sdtrack.laws import EstimatorPredictor

    signals = trace_loop(EstimatorPredictor(estimator="rk4"), PLANT, fixed=True).signals
    assert {"estimator.stage.x4", "estimate.x1", "estimator.coef.1/6"} <= set(signals)


def test_unknown_estimator():
    with pytest.raises(ParameterError, match="estimator must be one of"):
        get_estimator("rk9")


def test_inconsistent_tableau_rejected():
    with pytest.raises(ValueError, match="tableau"):
        ButcherTableau("bad", 1, ((),), (Fraction(1, 2),), (Fraction(0),))
