"""Flat plants with first-order actuators on their inputs: the law's model of a lagging vehicle.

A plant of the class (1), ``x' = f(x) + G(x) v``, whose input ``v`` is the state of
first-order actuators driven by the commanded input ``u``::

    x' = f(x) + G(x) a,      a_j' = (u_j - a_j) / tau_j,      tau_j > 0          (A1)

is again of the class (1): the new states ``a`` (one per input, named ``<input>_act``,
appended after the plant's own states in input order) are the actuated ones, with
``g1 = diag(1 / tau)`` and the drift ``-a / tau`` on them. It is flat with the same flat
output and order ``r + 1``: ``a = alpha(z, ..., z^(r))`` is the plant's own input map (2),
so::

    beta_A(z, ..., z^(r))      = (beta(z, ..., z^(r-1)), alpha(z, ..., z^(r)))
    alpha_A(z, ..., z^(r+1))   = a + tau a',   a' = d/dt alpha(z, ..., z^(r))
    flag_A(x, a)               = (flag(x), d/dt z^(r-1)(x) along (1) with v = a)

(the two derivatives by forward-mode differentiation of the plant's own maps,
:mod:`sdtrack.model.plants.tangent`).

**Averaging (11) in closed form.** With ``g1`` constant, (11) is the time average
``U = (1/T) int u``, and along any steering trajectory ``u = a + tau a'``, so
``int u = int a + tau (a(T) - a(0))``. Where the plant's actuated states obey
``x_a' = v`` (``identity_input_gain``: the unicycle, the car) ``int a = x_a(T) - x_a(0)``;
for the unicycle with states ``(x1, x2, V, theta, a, w)``::

    U1 = (tau_1 (a_t - a_e) + V_t - V_e) / T
    U2 = (tau_2 (w_t - w_e) + wrap(theta_t - theta_e)) / T                       (A2)

from the estimate's (e) and the target's (t) endpoint states, exact with no quadrature
(:meth:`ActuatedPlant.endpoint_average`; the heading change is the shortest turn as in
(32)). A plant with its own closed-form rule gives ``int a`` through it.

**Hold.** The actuator states are linear with the input held: ``a(s) = u + (a_0 - u)
e^{-s/tau}``, computed exactly (:func:`expm1_neg`, without the tracer needing an
exponential). :class:`ActuatedUnicycle` integrates the speed and heading in closed form and
the position by a Gauss-Legendre rule (semi-analytic, :meth:`ActuatedUnicycle.zoh_step`);
any other plant integrates its own states by classical RK4 substeps driven by the exact
actuator trajectory (:meth:`ActuatedPlant.hold`), so the actuator mode is never stiff for the
integrator, whatever ``T / tau``. The ``exact`` estimator is this hold.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.model.plants.base import FlatPlant, check_dimensions
from sdtrack.model.plants.tangent import Jet, TangentBackend, rate_or_zero
from sdtrack.model.plants.unicycle import Unicycle

EXPM1_HALVINGS = 8
"""``expm1_neg`` evaluates its series at ``x / 2^8`` and doubles back 8 times."""
EXPM1_LARGEST = 0.5 * 2.0**EXPM1_HALVINGS
"""Arguments beyond this (128, where ``e^{-x}`` < 3e-56) are clamped to it."""
_EXPM1_SERIES = tuple((-1.0) ** n / math.factorial(n) for n in range(1, 17))
XP_MAPS = ("vector_field", "flat_flag", "state_from_flag", "input_from_flag")
"""The maps a plant must write against ``xp`` to get first-order actuators."""


def expm1_neg(xp: Any) -> Callable[[Any], Any]:
    """``x -> e^{-x} - 1`` for ``x >= 0`` with the operations every float backend has.

    The Taylor series (16 terms) at ``y = x / 2^8 <= 1/2`` (truncation below 1e-18
    relative), then ``m(2y) = m(y) (m(y) + 2)`` eight times: the relative error of ``m``
    grows by about one rounding per doubling, so ``e^{-x} - 1`` is accurate to ~1e-15
    relative for every ``x``, small ones included (no cancellation in ``1 - e^{-x}``).
    Arguments above :data:`EXPM1_LARGEST` are clamped to it (``e^{-x}`` is then below
    3e-56).
    """

    def expm1(x):
        x = xp.where(x < EXPM1_LARGEST, x, EXPM1_LARGEST)
        y = x * (1.0 / 2.0**EXPM1_HALVINGS)
        acc = _EXPM1_SERIES[-1]
        for c in _EXPM1_SERIES[-2::-1]:
            acc = acc * y + c
        m = acc * y
        for _ in range(EXPM1_HALVINGS):
            m = m * (m + 2.0)
        return m

    return xp.function(expm1)


MIRROR_FLOOR = 1e-8
"""Below this ``e^{-s/tau}`` (a lag much faster than the period) the hold takes a mirrored
node's ``m(h - s) = e^{-(h - s)/tau} - 1`` as -1: ``m`` is accurate to 1e-16 absolute, which
``(m(h) - m(s)) / (1 + m(s))`` would divide by, and ``e^{-(h - s)/tau} <= e^{-s/tau}``
(``h - s >= s``), so either way the error in ``m`` is below about 1e-8."""


def _mirror(xp: Any, m_end: Any, m_first: Any) -> Any:
    """``m(h - s) = e^{-(h - s)/tau} - 1`` from the node ``s <= h / 2``: ``(m(h) - m(s)) /
    (1 + m(s))`` while ``e^{-s/tau} >= MIRROR_FLOOR``, else -1 (see there)."""
    one_plus = 1.0 + m_first
    keep = one_plus >= MIRROR_FLOOR
    return xp.where(keep, (m_end - m_first) / xp.where(keep, one_plus, 1.0), -1.0)


def _check_base(plant: Any) -> None:
    if not isinstance(plant, FlatPlant):
        raise ParameterError(f"plant must be a FlatPlant (a plant of the class (1)), got "
                             f"{type(plant).__name__}")
    if isinstance(plant, ActuatedPlant):
        raise ParameterError(f"plant {plant.name!r} already has first-order actuators "
                             f"({', '.join(plant.actuator_names)}); give the plant without "
                             "them")
    missing = [m for m in XP_MAPS if not plant.gives(m)]
    if missing:
        raise ParameterError(f"plant {plant.name!r}: first-order actuators need its maps "
                             f"written against xp; it does not give {', '.join(missing)}")
    check_dimensions(plant)


def _check_tau(tau: Any, inputs: tuple[str, ...]) -> tuple[float, ...]:
    allowed = (f"tau must be a finite number > 0 (s, the actuators' time constant) or one "
               f"per input {inputs}")
    values = np.atleast_1d(np.asarray(tau, dtype=object))
    if values.ndim != 1 or len(values) not in (1, len(inputs)):
        raise ParameterError(f"{allowed}, got {tau!r}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise ParameterError(f"{allowed}, got {tau!r}")
        if not (math.isfinite(float(v)) and float(v) > 0.0):
            raise ParameterError(f"{allowed}, got {tau!r}")
        out.append(float(v))
    return tuple(out * len(inputs)) if len(out) == 1 else tuple(out)


@dataclass(frozen=True)
class ActuatedPlant(FlatPlant):
    """A flat plant with first-order actuators on its inputs, eq. (A1) (module docstring).

    Build it with :func:`with_actuator_lag`.

    Parameters
    ----------
    base : FlatPlant
        The plant driven by the actuators; its maps written against ``xp``.
    tau : float or sequence of float, > 0 (s)
        The actuators' time constants: one for all inputs, or one per input.

    Notes
    -----
    The states are the plant's, then ``<input>_act`` per input (the actuators' outputs,
    what the plant receives); the inputs keep their names; the flat output is the plant's,
    of order ``r + 1``. The time constants enter compiled programs as the runtime parameters
    ``plant.tau.<input>``.
    """

    base: FlatPlant
    tau: float | tuple[float, ...] = 0.01

    hold_substeps = 16

    def __post_init__(self) -> None:
        _check_base(self.base)
        object.__setattr__(self, "tau", _check_tau(self.tau, self.base.input_names))

    # ---- the dimensions, from the plant's -------------------------------------------------

    @property
    def name(self) -> str:
        return f"{self.base.name}_lag"

    @property
    def actuator_names(self) -> tuple[str, ...]:
        """``<input>_act`` per input: the actuator states, in input order."""
        return tuple(f"{u}_act" for u in self.base.input_names)

    @property
    def state_names(self) -> tuple[str, ...]:
        return (*self.base.state_names, *self.actuator_names)

    @property
    def input_names(self) -> tuple[str, ...]:
        return self.base.input_names

    @property
    def state_labels(self) -> tuple[str, ...]:
        return (*self.base.state_labels, *(f"actuator {u}" for u in self.base.input_labels))

    @property
    def input_labels(self) -> tuple[str, ...]:
        return self.base.input_labels

    @property
    def flat_order(self) -> int:
        return self.base.flat_order + 1

    @property
    def actuated(self) -> tuple[int, ...]:
        n = self.base.n_states
        return tuple(range(n, n + self.base.n_inputs))

    @property
    def angles(self) -> tuple[int, ...]:
        return self.base.angles

    @property
    def position_states(self) -> tuple[int, ...]:
        return self.base.position_states

    @property
    def flat_dim(self) -> int:
        return self.base.flat_dim

    @property
    def speed_index(self) -> int:
        return self.base.speed_index

    @property
    def heading_index(self) -> int:
        return self.base.heading_index

    @property
    def endpoint_averaging(self) -> bool:
        """Whether (11) is closed form from the two ends (:meth:`endpoint_average`): where
        the plant's own is (``x_a' = v``, or its own rule)."""
        from sdtrack.model.plants.capabilities import capabilities

        return "endpoint_averaging" in capabilities(self.base)

    def time_constants(self, xp: Any) -> tuple[Any, ...]:
        """``tau_j`` as the runtime parameters ``plant.tau.<input>``."""
        return tuple(xp.parameter(f"plant.tau.{u}", t)
                     for u, t in zip(self.base.input_names, self.tau, strict=True))

    # ---- the maps, against xp -------------------------------------------------------------

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """Eq. (A1): the plant's field with the actuator states as its input, and
        ``a_j' = (u_j - a_j) / tau_j``."""
        inner = self.base.vector_field(xp)
        n = self.base.n_states
        names = self.base.input_names

        def field(x, u):
            taus = self.time_constants(xp)
            a = x[n:]
            rates = tuple(xp.cast((u[j] - a[j]) / taus[j], f"model.actuator_rate.{names[j]}")
                          for j in range(len(names)))
            return (*inner(x[:n], a), *rates)

        return xp.function(field)

    def flat_flag(self, xp: Any, x: tuple) -> tuple:
        """``[z, ..., z^(r-1), z^(r)]``: the plant's flag of ``x`` and the derivative of its
        last row along (1) with the actuator states as the input."""
        n, r = self.base.n_states, self.base.flat_order
        rates = self.base.vector_field(xp)(x[:n], x[n:])
        jets = tuple(Jet(x[i], rates[i]) for i in range(n))
        flag = self.base.flat_flag(TangentBackend(xp), jets)
        rows = tuple(tuple(c.value if isinstance(c, Jet) else c for c in row) for row in flag)
        top = tuple(_cast(xp, rate_or_zero(c), f"flag.{r}.{m + 1}")
                    for m, c in enumerate(flag[r - 1]))
        return (*rows[:r], top)

    def state_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``(beta(z ... z^(r-1)), alpha(z ... z^(r)))``: the actuators hold the plant's
        input."""
        r = self.base.flat_order
        return (*self.base.state_from_flag(xp, flag[:r]),
                *self.base.input_from_flag(xp, flag[: r + 1]))

    def input_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``u = a + tau a'`` with ``a = alpha(z ... z^(r))`` and ``a'`` its derivative along
        the flag (``z^(j)' = z^(j+1)``)."""
        r = self.base.flat_order
        jets = tuple(tuple(Jet(flag[j][m], flag[j + 1][m]) for m in range(len(flag[j])))
                     for j in range(r + 1))
        a = self.base.input_from_flag(TangentBackend(xp), jets)
        taus = self.time_constants(xp)
        return tuple(xp.cast(a[j].value + taus[j] * rate_or_zero(a[j]), u)
                     for j, u in enumerate(self.input_names))

    def endpoint_average(self, xp: Any, x_e: tuple, x_t: tuple, inv_period: Any) -> tuple:
        """The averaging law (11) in closed form from the estimate's and the target's states,
        eq. (A2): ``U_j = (int a_j + tau_j (a_j,t - a_j,e)) / T`` with ``int a_j`` the change
        of the plant's actuated state (the shortest turn on angle rows), or the plant's own
        rule."""
        base, n = self.base, self.base.n_states
        taus = self.time_constants(xp)
        if base.identity_input_gain:
            moves = []
            for a in base.actuated:
                d = x_t[a] - x_e[a]
                if a in base.angles:
                    d = xp.cast(xp.wrap_angle(d), f"turn.{base.state_names[a]}")
                moves.append(d)
        else:
            moves = None
            own = base.endpoint_average(xp, x_e[:n], x_t[:n], inv_period)
        out = []
        for j, u in enumerate(self.input_names):
            lag = xp.cast(x_t[n + j] - x_e[n + j], f"lag.change.{u}")
            if moves is not None:
                out.append(xp.cast((moves[j] + taus[j] * lag) * inv_period, u))
            else:
                out.append(xp.cast(own[j] + taus[j] * lag * inv_period, u))
        return tuple(out)

    def check_flag(self, flag: np.ndarray, what: str) -> None:
        """The plant's own domain of (2) (e.g. the unicycle's ``|z'| > 0``)."""
        self.base.check_flag(flag, what)

    # ---- the hold -------------------------------------------------------------------------

    def hold(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple]:
        """The state after holding ``u`` for ``h``: :meth:`zoh_step` where the plant has one
        (:class:`ActuatedUnicycle`), else an exponential integrator: the actuators exactly,
        ``a(s) = u + (a_0 - u) e^{-s/tau}``; where the plant's actuated states obey
        ``x_a' = v`` (``identity_input_gain``) those too, ``x_a(s) = x_a,0 + u s - tau (a_0 -
        u) (e^{-s/tau} - 1)``; the plant's other states by ``hold_substeps`` classical RK4
        steps with these at each stage's time. The stiff actuator mode is solved, not
        integrated: stable for every ``T / tau``, and 4th order in ``h / hold_substeps``
        (the car at T = 30 ms, tau = 5 ms, 16 substeps: within 2e-8 m of DOP853, the error
        falling 16-fold with twice the substeps, ``tests/test_actuator_lag.py``)."""
        exact = self.zoh_step(xp)
        if exact is not None:
            return exact
        inner = self.base.vector_field(xp)
        expm1 = expm1_neg(xp)
        n, p, m = self.base.n_states, self.base.n_inputs, self.hold_substeps
        solved = tuple(self.base.actuated) if self.base.identity_input_gain else ()
        rest = tuple(i for i in range(n) if i not in solved)

        def step(x, u, h):
            taus = self.time_constants(xp)
            half = h * (0.5 / m)
            decay = [1.0 + expm1(half / taus[j]) for j in range(p)]  # e^{-h / (2 m tau)}
            gap = [x[n + j] - u[j] for j in range(p)]  # a - u at s = 0
            powers = [[1.0] for _ in range(p)]  # e^{-k h / (2 m tau)}, k = 0 ... 2m
            for j in range(p):
                for _ in range(2 * m):
                    powers[j].append(powers[j][-1] * decay[j])

            def act(k):  # the actuator states at s = k h / (2 m)
                return tuple(u[j] + gap[j] * powers[j][k] for j in range(p))

            def full(xr, k):  # the plant's state from its other states, at s = k h / (2 m)
                out = dict(zip(rest, xr, strict=True))
                for j, i in enumerate(solved):
                    out[i] = (x[i] + u[j] * (half * k)
                              - taus[j] * gap[j] * (powers[j][k] - 1.0))
                return tuple(out[i] for i in range(n))

            def rates(xr, k):
                f = inner(full(xr, k), act(k))
                return tuple(f[i] for i in rest)

            xr = tuple(x[i] for i in rest)
            dt = h * (1.0 / m)
            q = len(rest)
            for i in range(m):
                k1 = rates(xr, 2 * i)
                k2 = rates(tuple(xr[j] + half * k1[j] for j in range(q)), 2 * i + 1)
                k3 = rates(tuple(xr[j] + half * k2[j] for j in range(q)), 2 * i + 1)
                k4 = rates(tuple(xr[j] + dt * k3[j] for j in range(q)), 2 * i + 2)
                xr = tuple(xr[j] + dt * (1.0 / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                           for j in range(q))
            return (*full(xr, 2 * m), *act(2 * m))

        return xp.function(step)


def _cast(xp: Any, value: Any, signal: str) -> Any:
    return value if isinstance(value, int | float) else xp.cast(value, signal)


@dataclass(frozen=True)
class ActuatedUnicycle(ActuatedPlant):
    """The unicycle (25) with first-order actuators: states ``(x1, x2, V, theta, u1_act,
    u2_act)`` = (position, speed, heading, acceleration ``a``, heading rate ``w``)::

        x1' = V cos theta,  x2' = V sin theta,  V' = a,  theta' = w,
        a' = (u1 - a) / tau_1,  w' = (u2 - w) / tau_2

    flat output ``z = (x1, x2)`` of order ``r = 3``, averaging law (A2), and the
    semi-analytic hold :meth:`zoh_step`.

    Parameters
    ----------
    tau : float or (float, float), > 0 (s)
        The actuators' time constants (default 10 ms).
    nodes : int in [4, 64]
        Gauss-Legendre nodes of the hold's position integral (default 16).
    base : Unicycle
        The unicycle driven (its ``singular_speed``).
    """

    base: Unicycle = field(default_factory=Unicycle)
    tau: float | tuple[float, ...] = 0.01
    nodes: int = 16

    def __post_init__(self) -> None:
        if type(self.base) is not Unicycle:
            raise ParameterError(f"ActuatedUnicycle: base must be the Unicycle, got "
                                 f"{type(self.base).__name__}; use with_actuator_lag(plant, "
                                 "tau) for other plants")
        if (isinstance(self.nodes, bool) or not isinstance(self.nodes, int | np.integer)
                or not 4 <= self.nodes <= 64):
            raise ParameterError(f"nodes must be an integer in [4, 64] (Gauss-Legendre nodes "
                                 f"of the hold's position integral), got {self.nodes!r}")
        object.__setattr__(self, "nodes", int(self.nodes))
        super().__post_init__()

    def zoh_step(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple]:
        """The state after holding ``u`` for ``h``, semi-analytic.

        With ``E_j(s) = e^{-s / tau_j}`` and ``m_j = E_j - 1`` (:func:`expm1_neg`)::

            a(s)     = a_0 + (a_0 - u1) m_1(s),      w(s) = w_0 + (w_0 - u2) m_2(s)
            V(s)     = V_0 + u1 s - tau_1 (a_0 - u1) m_1(s)
            theta(s) = theta_0 + u2 s - tau_2 (w_0 - u2) m_2(s)

        exactly, and ``x1(h) = x1 + int_0^h V cos theta``, ``x2(h) = x2 + int_0^h V sin
        theta`` by the ``nodes``-point Gauss-Legendre rule (the integrand is analytic; 16
        nodes are within 2e-11 m of DOP853 at T = 30 ms with heading changes of several
        radians per period, ``tests/test_actuator_lag.py``). The nodes come in pairs
        ``s, h - s``; ``e^{-x}`` is evaluated at the first of each and at ``h``, the second
        from them, ``m(h - s) = (m(h) - m(s)) / (1 + m(s))`` (no cancellation: ``h - s >=
        h / 2``; -1 where ``e^{-s/tau}`` is below :data:`MIRROR_FLOOR`, a lag much faster
        than the period, :func:`_mirror`). The heading is not wrapped. ``1 + ceil(nodes /
        2)`` evaluations of ``e^{-x}`` per actuator and ``nodes`` of ``sin, cos``.
        """
        expm1 = expm1_neg(xp)
        gx, gw = np.polynomial.legendre.leggauss(self.nodes)
        where = tuple(float(v) for v in 0.5 * (gx + 1.0))  # ascending, symmetric about 1/2
        weight = tuple(float(v) for v in 0.5 * gw)
        last = self.nodes - 1

        def state_at(x, u, s, m, taus):  # (V, theta, a, w) at s from m_j(s) = e^{-s/tau_j} - 1
            g1, g2 = x[4] - u[0], x[5] - u[1]
            return (x[2] + u[0] * s - taus[0] * g1 * m[0],
                    x[3] + u[1] * s - taus[1] * g2 * m[1],
                    x[4] + g1 * m[0], x[5] + g2 * m[1])

        def step(x, u, h):
            taus = self.time_constants(xp)
            m_end = tuple(expm1(h / t) for t in taus)
            m_at: dict[int, tuple] = {}
            east = north = None
            for i, (c, w) in enumerate(zip(where, weight, strict=True)):
                if i <= last - i:
                    m_at[i] = tuple(expm1((h * c) / t) for t in taus)
                else:  # the mirror of node last - i
                    first = m_at[last - i]
                    m_at[i] = tuple(_mirror(xp, m_end[j], first[j]) for j in range(2))
                v, th, _, _ = state_at(x, u, h * c, m_at[i], taus)
                ce = w * v * xp.cos(th)
                no = w * v * xp.sin(th)
                east = ce if east is None else east + ce
                north = no if north is None else north + no
            v, th, a, om = state_at(x, u, h, m_end, taus)
            return (x[0] + h * east, x[1] + h * north, v, th, a, om)

        return xp.function(step)


def with_actuator_lag(plant: FlatPlant, tau: Any) -> ActuatedPlant:
    """``plant`` with first-order actuators on its inputs, eq. (A1): flat with ``r + 1``.

    Parameters
    ----------
    plant : FlatPlant
        A plant of the class (1) whose maps are written against ``xp`` (``vector_field``,
        ``flat_flag``, ``state_from_flag``, ``input_from_flag``), without actuators already.
    tau : float or sequence of float, > 0 (s)
        One time constant for every input, or one per input.

    Returns
    -------
    ActuatedPlant
        :class:`ActuatedUnicycle` for the :class:`~sdtrack.model.plants.Unicycle` (its
        semi-analytic hold), else an :class:`ActuatedPlant`.

    Raises
    ------
    ParameterError
        Naming ``tau`` (not a number > 0, or not one per input) or the plant (not a
        :class:`FlatPlant`, maps on numpy arrays only, actuators already).
    """
    _check_base(plant)
    if type(plant) is Unicycle:
        return ActuatedUnicycle(base=plant, tau=tau)
    return ActuatedPlant(plant, tau)
