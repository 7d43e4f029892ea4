"""One-step state estimators ``x_hat_k = R_q(y_{k-1}, U_{k-1}, T)`` (paper eqs. 12, 29).

A Runge-Kutta method is data, a :class:`ButcherTableau`, plus :class:`RungeKutta`, which
turns the tableau into one straight-line elementwise step function for a plant's vector field
and an arithmetic backend (so the same step runs on numpy arrays, inside the traced loop, or in
fixed point, where every stage is a named signal). Adding a method is adding a tableau.

Besides the explicit RK family (``rk1`` ... ``rk5``), :class:`ExactEstimator` uses the plant's
closed-form zero-order-hold step (no estimation error) and :class:`IdealEstimator` uses the
current sample ``y_k`` itself (non-causal; for analysis only).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from sdtrack.errors import ParameterError


def _f(v: str | int | float | Fraction) -> Fraction:
    return Fraction(v) if not isinstance(v, Fraction) else v


@dataclass(frozen=True)
class ButcherTableau:
    """An explicit Runge-Kutta method.

    Parameters
    ----------
    name : str
    order : int
        Global order ``q``; the local (one-step) error is ``O(T^(q+1))``.
    a : tuple of tuples
        Strictly lower-triangular stage matrix, row ``i`` has ``i`` entries.
    b : tuple
        Weights.
    c : tuple
        Nodes, ``c_i = sum_j a_ij``.
    """

    name: str
    order: int
    a: tuple[tuple[Fraction, ...], ...]
    b: tuple[Fraction, ...]
    c: tuple[Fraction, ...]

    def __post_init__(self) -> None:
        s = len(self.b)
        if len(self.c) != s or len(self.a) != s or any(len(r) != i for i, r in enumerate(self.a)):
            raise ValueError(f"{self.name}: inconsistent tableau shapes")
        if sum(self.b) != 1 or any(sum(r) != ci for r, ci in zip(self.a, self.c, strict=True)):
            raise ValueError(f"{self.name}: tableau violates sum(b) = 1 or c_i = sum_j a_ij")

    @property
    def stages(self) -> int:
        return len(self.b)


def _tableau(name: str, order: int, a: list[list], b: list, c: list) -> ButcherTableau:
    return ButcherTableau(
        name,
        order,
        tuple(tuple(_f(v) for v in row) for row in a),
        tuple(_f(v) for v in b),
        tuple(_f(v) for v in c),
    )


EULER = _tableau("Euler", 1, [[]], [1], [0])
HEUN = _tableau("Heun", 2, [[], [1]], ["1/2", "1/2"], [0, 1])
KUTTA3 = _tableau("Kutta 3", 3, [[], ["1/2"], [-1, 2]], ["1/6", "2/3", "1/6"], [0, "1/2", 1])
RK4 = _tableau(
    "classical RK4",
    4,
    [[], ["1/2"], [0, "1/2"], [0, 0, 1]],
    ["1/6", "1/3", "1/3", "1/6"],
    [0, "1/2", "1/2", 1],
)
# Dormand-Prince 5(4): the 5th-order solution (its 7th stage has weight 0 and is dropped).
DOPRI5 = _tableau(
    "Dormand-Prince 5",
    5,
    [
        [],
        ["1/5"],
        ["3/40", "9/40"],
        ["44/45", "-56/15", "32/9"],
        ["19372/6561", "-25360/2187", "64448/6561", "-212/729"],
        ["9017/3168", "-355/33", "46732/5247", "49/176", "-5103/18656"],
    ],
    ["35/384", 0, "500/1113", "125/192", "-2187/6784", "11/84"],
    [0, "1/5", "3/10", "4/5", "8/9", 1],
)

TABLEAUS: dict[str, ButcherTableau] = {
    "rk1": EULER,
    "rk2": HEUN,
    "rk3": KUTTA3,
    "rk4": RK4,
    "rk5": DOPRI5,
}


class Estimator(ABC):
    """A one-step estimator of the current state.

    Attributes
    ----------
    name : str
    lag : int
        Which sample the estimate is built from: ``y_{k-lag}`` (1 for causal estimators).
    order : int or None
        Local error ``O(T^(order+1))``; ``None`` if exact.
    """

    name: str
    lag: int = 1
    order: int | None

    @property
    def structure(self) -> tuple:
        """What determines the traced step (never a free-text name alone)."""
        return (type(self).__name__,)

    @abstractmethod
    def build(self, xp: Any, plant: Any) -> Callable[[tuple, tuple, Any], tuple]:
        """Elementwise ``x_hat = R(y, u, h)`` for ``plant`` on backend ``xp``."""


class RungeKutta(Estimator):
    """One explicit Runge-Kutta step of the model with the held input (eq. 29)."""

    def __init__(self, tableau: ButcherTableau, key: str | None = None) -> None:
        self.tableau = tableau
        self.name = key or tableau.name
        self.order = tableau.order

    def __repr__(self) -> str:
        return f"RungeKutta({self.tableau.name})"

    @property
    def structure(self) -> tuple:
        return ("rk", self.tableau)

    @staticmethod
    def coefficient_name(value: Fraction) -> str:
        """Signal name of a tableau coefficient: named by its value, so equal coefficients
        are one constant (and equal stage arguments one computation)."""
        return f"estimator.coef.{value}"

    @staticmethod
    def _identifier(name: str) -> str:
        return "c_" + name.rsplit(".", 1)[-1].replace("/", "_").replace("-", "m")

    def coefficients(self) -> dict[str, float]:
        """The distinct non-zero coefficients ``a_ij``, ``b_j`` by signal name."""
        tab = self.tableau
        values = {v for row in tab.a for v in row if v != 0} | {v for v in tab.b if v != 0}
        return {self.coefficient_name(v): float(v) for v in sorted(values)}

    def build(self, xp: Any, plant: Any) -> Callable[[tuple, tuple, Any], tuple]:
        """The straight-line step ``x + h sum_i b_i k_i``, ``k_i = f(x + h sum_j a_ij k_j, u)``.

        Coefficients enter as constants named by their value, so equal coefficients are one
        constant and equal stage arguments one computation; the stage arguments of one state
        component share the signal ``estimator.stage.<component>``, the result
        ``estimate.<component>``."""
        tab = self.tableau
        names = plant.state_names
        f = plant.vector_field(xp)
        coef = {v: xp.constant(float(v), self.coefficient_name(v))
                for v in {*(v for row in tab.a for v in row), *tab.b} if v != 0}

        def combine(x, h, weights, ks, signal):
            out = []
            for j, name in enumerate(names):
                terms = [coef[w] * k[j] for w, k in zip(weights, ks, strict=False) if w != 0]
                acc = terms[0]
                for t in terms[1:]:
                    acc = acc + t
                out.append(xp.cast(x[j] + h * acc, f"{signal}.{name}"))
            return tuple(out)

        def rk_step(x, u, h):
            ks: list[tuple] = []
            for i in range(tab.stages):
                arg = x if i == 0 else combine(x, h, tab.a[i], ks, "estimator.stage")
                ks.append(f(arg, u))
            return combine(x, h, tab.b, ks, "estimate")

        return xp.function(rk_step)


class ExactEstimator(Estimator):
    """The plant's own hold step as the estimator (no estimation error against the
    simulated plant): the closed-form ZOH step, or the plant's fixed RK4 substeps. On a plant
    with first-order actuators (:mod:`sdtrack.model.plants.actuated`) it is the hold that
    solves the actuator mode exactly, so it stays stable and accurate where the actuator is
    stiff (``T / tau`` = 6 at T = 30 ms, tau = 5 ms, where one ``rk4`` step takes
    ``e^{-6}`` for 31)."""

    name = "exact"
    order = None

    def build(self, xp: Any, plant: Any) -> Callable[[tuple, tuple, Any], tuple]:
        return plant.hold(xp)


class IdealEstimator(Estimator):
    """``x_hat_k = y_k``: the current sample, not causally available (analysis only)."""

    name = "ideal"
    lag = 0
    order = None

    def build(self, xp: Any, plant: Any) -> Callable[[tuple, tuple, Any], tuple]:
        def identity(y, u, h):
            return y

        return xp.function(identity)


ESTIMATOR_NAMES = (*TABLEAUS, "exact", "ideal")
EXACT_IN_FLOAT64_ONLY = ("'exact' (the closed-form ZOH step, with its series switch) runs in "
                         "float64 only; in fixed point use one of 'rk1' ... 'rk5' (the "
                         "paper's is 'rk4')")
"""Why the exact estimator is refused with fixed-point arithmetic, wherever it is asked for
(``simulate()``, scenario and sweep files), after the name of the field."""


def get_estimator(name: str | Estimator) -> Estimator:
    """Look an estimator up by name: ``rk1`` ... ``rk5``, ``exact`` or ``ideal``."""
    if isinstance(name, Estimator):
        return name
    key = str(name).lower()
    if key in TABLEAUS:
        return RungeKutta(TABLEAUS[key], key)
    if key == "exact":
        return ExactEstimator()
    if key == "ideal":
        return IdealEstimator()
    raise ParameterError(f"estimator must be one of {list(ESTIMATOR_NAMES)}, got {name!r}")
