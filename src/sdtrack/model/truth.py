"""The simulated vehicle apart from the law's model: a truth plant and its measurement.

A law is designed on a model, a :class:`~sdtrack.model.plants.base.FlatPlant`. A real vehicle
never is that model: motors lag, drag slows it, a gyro has a bias, a parameter is known to
20 %. :func:`~sdtrack.run.simulate.simulate` with ``truth=`` integrates the *truth* in the
one sampled-data loop and lets the law sample the model's states from it (the loop's
``X`` holds the truth's states; the law reads ``y_k = M x(t_k)``, ``M`` the measurement).

A truth is any plant with a vector field written against ``xp`` (it need not be flat), plus a
measurement map to the model's states: :class:`Truth`. The perturbations a user reaches for
first are :class:`Perturbed` (built by :func:`perturb`): the model's own dynamics (1) with

* ``bias``: a constant added to a state's derivative, ``x_j' = ... + b_j`` (an acceleration
  or turn-rate bias, a constant wind);
* ``drag``: a linear drag on a state, ``x_j' = ... - x_j / tau_j`` (``tau_j > 0`` seconds);
* ``lag``: first-order actuators, ``a_i' = (u_i - a_i) / tau_i``, the plant driven by the
  actuator states ``a_i`` (named ``"<input>_act"``, appended after the model's states) in
  place of ``u_i``.

Its hold is exact where the model's is and the perturbation keeps it so (biases on states
with ``x_a' = u``: the model's exact step with ``u + b``); with every input lagged and no
drag it is the lag-aware model's hold (:func:`~sdtrack.model.plants.actuated.
with_actuator_lag`: the unicycle's is semi-analytic, within ``1e-12`` m of DOP853 over a
period, and short enough to compile quickly); otherwise ``hold_substeps`` classical RK4
steps of the truth's vector field per hold interval, chosen by :func:`rk4_substeps` from the
period and the fastest time constant (a period's hold within ``2e-8`` m of a
tolerance-controlled reference with a 10 ms lag and a 1 s drag at speeds of 20 m/s and
actuator states of 100 m/s^2; ``tests/test_truth.py``). Such a hold unrolls every RK4 step
into the compiled loop: a fast time constant makes a long kernel that takes minutes to
compile.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.model.plants.base import FlatPlant

ACT_SUFFIX = "_act"
"""An actuator state is named after its input: ``u1`` -> ``u1_act``."""

RK4_STEPS_PER_TAU = 48
"""RK4 steps per fastest time constant of a truth (lag or drag). RK4's global error on the
stiff mode ``a' = -a / tau`` is about ``(h / tau)^4 / 120`` relative; at 48 steps per ``tau``
the position error over a 30 ms period stays below ``1e-10`` m on the paper's runs
(``tests/test_truth.py`` measures it against DOP853 at ``rtol = 1e-13``)."""

LARGEST = 1e9
"""The largest magnitude of a bias or time constant (as in scenario files): beyond it the
states overflow to inf within a period."""

MAX_SUBSTEPS = 4096
"""The most RK4 steps a hold interval may take (a lag of ``T / 85`` at 48 steps per ``tau``);
a faster truth is refused, naming the time constant."""


def _pairs(what: str, value: Any, names: tuple[str, ...], *, positive: bool,
           per_loop: bool = True) -> tuple[tuple[str, Any], ...]:
    """``{name: value}`` as sorted pairs, every name in ``names`` and every value finite
    (and > 0 with ``positive``): a number, or with ``per_loop`` an array of one value per
    loop (:func:`_value`)."""
    if value is None:
        return ()
    if not isinstance(value, Mapping):
        raise ParameterError(f"{what} must be a table {{state or input name: value}}, got "
                             f"{type(value).__name__}")
    out = []
    for name, v in value.items():
        if name not in names:
            hint = " (actuator states exist with a lag only)" if not names else ""
            raise ParameterError(f"{what}: unknown name {name!r}; allowed: {list(names)}"
                                 f"{hint}")
        out.append((str(name), _value(f"{what}.{name}", v, positive, per_loop)))
    return tuple(sorted(out))


def _value(what: str, v: Any, positive: bool, per_loop: bool) -> float | np.ndarray:
    """``v`` as a float, or (``per_loop``) as a read-only float64 array of one value per
    loop; every value finite, ``|v| <= LARGEST`` (and > 0 with ``positive``)."""
    from sdtrack.validation import is_number

    rng = (f"in (0, {LARGEST:g}] (seconds)" if positive
           else f"finite, |value| <= {LARGEST:g}")
    if is_number(v):
        a = np.asarray(float(v))
    elif per_loop and isinstance(v, list | tuple | np.ndarray) and not isinstance(v, str):
        try:
            if np.asarray(v).dtype.kind not in "iuf":
                raise TypeError
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError(f"{what} must be a number or an array of numbers (one per "
                                 f"loop), got {v!r}") from None
        if a.ndim == 0 or a.size == 0:
            raise ParameterError(f"{what}: an array of one value per loop must have the "
                                 f"batch's shape, got shape {a.shape}")
    else:
        raise ParameterError(f"{what} must be a number, got {v!r}")
    bad = ~np.isfinite(a) | (np.abs(a) > LARGEST) | ((a <= 0) if positive else False)
    if bad.any():
        if a.ndim == 0:
            raise ParameterError(f"{what} must be {rng}, got {v!r}")
        at = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), a.shape))
        raise ParameterError(f"{what} must be {rng}, got {float(a[at])!r} (loop "
                             f"{at[0] if a.ndim == 1 else at})")
    if a.ndim == 0:
        return float(a)
    a.setflags(write=False)
    return a


def batch_shape(truth: Any) -> tuple[int, ...] | None:
    """The shape of the per-loop values of ``truth`` (a :class:`Perturbed`), None when every
    value is one number shared by all loops."""
    shapes = {np.shape(v) for _, v in _values(truth)} - {()}
    return next(iter(shapes)) if shapes else None


def _values(truth: Any) -> list[tuple[str, Any]]:
    """``(leaf name, value)`` of every perturbation value of ``truth``."""
    return [(f"truth.{kind}.{name}", v) for kind in ("bias", "drag", "lag")
            for name, v in getattr(truth, kind, ())]


class _PerLoop:
    """``xp`` whose parameters ``values`` are the given per-loop arrays (the lag-aware
    model's ``plant.tau`` of a truth whose lags are per loop, on float arrays)."""

    def __init__(self, xp: Any, values: dict[str, Any]) -> None:
        self._xp, self._values = xp, values

    def parameter(self, name: str, value: Any) -> Any:
        return self._xp.parameter(name, self._values.get(name, value))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._xp, name)


@dataclass(frozen=True)
class Perturbed:
    """The model plant's dynamics (1) with biases, drags and first-order actuator lags.

    Build it with :func:`perturb` (which checks the names and values). Parameters enter the
    compiled hold as runtime data (``truth.bias.<state>``, ``truth.drag.<state>``,
    ``truth.lag.<input>``): truths that differ only in values share one kernel, and a value
    may be an array of one per loop (each loop of a batch its own truth, in one call).

    Parameters
    ----------
    base : FlatPlant
        The model whose dynamics are perturbed (its ``vector_field(xp)`` is used).
    bias, drag, lag : tuple of (name, float or array)
        See the module docstring; ``lag`` by input name, the others by state name; an array
        holds one value per loop (read-only, the batch's shape).
    hold_substeps : int
        RK4 steps per hold interval when the hold is not exact (:func:`rk4_substeps`).
    """

    base: Any
    bias: tuple[tuple[str, float], ...] = ()
    drag: tuple[tuple[str, float], ...] = ()
    lag: tuple[tuple[str, float], ...] = ()
    hold_substeps: int = 16
    initial: tuple[tuple[str, float], ...] = field(default=())
    """Initial values of the truth's own states (the actuator states), default 0."""
    rk4: bool = False
    """Integrate by RK4 even where a closed form exists (for comparisons and benchmarks)."""
    fastest: float | None = None
    """A time constant (s) the RK4 step is chosen for beside the truth's own (a sweep gives
    its fastest: its truths then share one step and one compiled kernel)."""

    name = "perturbed"

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(self.base.state_names) + tuple(f"{u}{ACT_SUFFIX}" for u, _ in self.lag)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(self.base.input_names)

    n_states = FlatPlant.n_states
    n_inputs = FlatPlant.n_inputs

    @property
    def position_states(self) -> tuple[int, ...]:
        return tuple(self.base.position_states)

    @property
    def speed_index(self) -> int:
        return int(self.base.speed_index)

    @property
    def state_labels(self) -> tuple[str, ...]:
        return tuple(self.base.state_labels) + tuple(
            f"actuator {u} [{lab}]" for (u, _), lab in
            zip(self.lag, (self.base.input_labels[self.base.input_names.index(u)]
                           for u, _ in self.lag), strict=True))

    @property
    def input_labels(self) -> tuple[str, ...]:
        return tuple(self.base.input_labels)

    @property
    def heading_index(self) -> int:
        return int(getattr(self.base, "heading_index", 3))

    @property
    def angles(self) -> tuple[int, ...]:
        return tuple(getattr(self.base, "angles", ()))

    @property
    def time_constants(self) -> tuple[float, ...]:
        """The drag and lag time constants (s), every loop's: what the RK4 step is chosen
        from (one step for the batch, so its loops share one kernel)."""
        return (tuple(float(np.min(v)) for _, v in (*self.drag, *self.lag))
                + (() if self.fastest is None else (self.fastest,)))

    @property
    def exact(self) -> bool:
        """True when the hold is the model's exact step with ``u + b``: no drag, no lag, and
        every bias on a state the model drives as ``x_a' = u``."""
        gives = getattr(self.base, "gives", None)
        if self.rk4 or self.drag or self.lag or gives is None or not gives("zoh_step"):
            return False
        if not getattr(self.base, "identity_input_gain", False):
            return not self.bias
        actuated = {self.base.state_names[j] for j in self.base.actuated}
        return all(name in actuated for name, _ in self.bias)

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """``x' = f(x) + G(x) a + b - D x`` and ``a' = (u - a) / tau`` (the module
        docstring), the model's ``vector_field(xp)`` inside."""
        f = self.base.vector_field(xp)
        names = tuple(self.base.state_names)
        n = len(names)
        lagged = {u: i for i, (u, _) in enumerate(self.lag)}
        bias = {names.index(s): xp.parameter(f"truth.bias.{s}", v) for s, v in self.bias}
        drag = {names.index(s): xp.parameter(f"truth.drag.{s}", v) for s, v in self.drag}
        lag = [xp.parameter(f"truth.lag.{u}", v) for u, v in self.lag]
        inputs = tuple(self.base.input_names)

        def field_(x, u):
            drive = tuple(x[n + lagged[name]] if name in lagged else u[i]
                          for i, name in enumerate(inputs))
            dx = list(f(tuple(x[:n]), drive))
            for j, b in bias.items():
                dx[j] = dx[j] + b
            for j, tau in drag.items():
                dx[j] = dx[j] - x[j] / tau
            for i, (name, _) in enumerate(self.lag):
                dx.append((u[inputs.index(name)] - x[n + i]) / lag[i])
            return tuple(dx)

        return xp.function(field_)

    @property
    def lag_model(self) -> Any:
        """The lag-aware plant (:func:`~sdtrack.model.plants.actuated.with_actuator_lag`)
        whose hold is this truth's when every input lags, nothing drags and every bias is on
        a state the model drives as ``x_a' = u``; else None. A bias ``b`` on a state driven
        by the actuator ``a`` is ``x_a' = a + b = a~``, ``a~' = (u + b - a~) / tau``: the
        lag model's hold with ``u + b`` and the actuator state shifted by ``b``."""
        base = self.base
        if (self.rk4 or self.drag or not self.lag or len(self.lag) != self.n_inputs
                or not getattr(base, "identity_input_gain", False)):
            return None
        actuated = {base.state_names[j] for j in base.actuated}
        if any(name not in actuated for name, _ in self.bias):
            return None
        from sdtrack.model.plants.actuated import with_actuator_lag

        try:  # per-loop lags: the hold's structure is every loop's (tau is runtime data)
            return with_actuator_lag(base, tuple(float(np.min(v)) for _, v in self.lag))
        except ParameterError:
            return None

    def zoh_step(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple] | None:
        """The model's exact step with ``u + b`` (see :attr:`exact`), the lag model's hold
        (see :attr:`lag_model`), else None."""
        lagged = self.lag_model
        if lagged is not None:
            return self._lag_step(xp, lagged)
        if not self.exact:
            return None
        step = self.base.zoh_step(xp)
        names = tuple(self.base.state_names)
        inputs_of = {names[j]: i for i, j in enumerate(self.base.actuated)}
        bias = {inputs_of[s]: xp.parameter(f"truth.bias.{s}", v) for s, v in self.bias}

        def exact(x, u, tau):
            return step(x, tuple(u[i] + bias[i] if i in bias else u[i]
                                 for i in range(len(u))), tau)

        return xp.function(exact)

    def _lag_step(self, xp: Any, lagged: Any) -> Callable[[tuple, tuple, Any], tuple]:
        per_loop = {f"plant.tau.{u}": v for u, v in self.lag if np.ndim(v)}
        step = lagged.hold(_PerLoop(xp, per_loop) if per_loop else xp)
        base = self.base
        n = len(base.state_names)
        inputs_of = {base.state_names[j]: i for i, j in enumerate(base.actuated)}
        bias = {inputs_of[s]: xp.parameter(f"truth.bias.{s}", v) for s, v in self.bias}

        def lag_step(x, u, tau):
            shift = [bias.get(i, 0.0) for i in range(len(u))]
            xs = (*x[:n], *(x[n + i] + shift[i] if i in bias else x[n + i]
                            for i in range(len(u))))
            us = tuple(u[i] + shift[i] if i in bias else u[i] for i in range(len(u)))
            out = step(xs, us, tau)
            return (*out[:n], *(out[n + i] - shift[i] if i in bias else out[n + i]
                                for i in range(len(u))))

        return xp.function(lag_step)

    def hold(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple]:
        """The state after holding ``u`` for ``tau``: :meth:`zoh_step` where it exists, else
        ``hold_substeps`` classical RK4 steps of :meth:`vector_field` (the plants' own RK4
        hold, :meth:`~sdtrack.model.plants.base.FlatPlant.hold`)."""

        return FlatPlant.hold(self, xp)

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The vector field on float64 arrays ``(..., n)``, ``(..., p)`` (for references)."""
        from sdtrack.ir import FLOAT64

        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        out = self.vector_field(FLOAT64)(tuple(np.moveaxis(x, -1, 0)),
                                         tuple(np.moveaxis(u, -1, 0)))
        lead = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return np.stack([np.broadcast_to(c, lead) for c in out], axis=-1)

    def skeleton(self) -> tuple[Perturbed, dict[str, float]]:
        """This truth with every perturbation value set to 1, and the values by the name of
        the hold's runtime leaf (``truth.bias.<state>``, ``truth.drag.<state>``,
        ``truth.lag.<input>``, and the lag-aware hold's ``plant.tau.<input>``): truths that
        differ only in values trace to one program (:func:`sdtrack.ir.program.trace_loop`)."""
        values = {f"truth.{kind}.{name}": v for kind in ("bias", "drag", "lag")
                  for name, v in getattr(self, kind)}
        if self.lag_model is not None:  # the lag-aware model's hold reads its own taus
            values.update({f"plant.tau.{name}": v for name, v in self.lag})
        ones = {kind: tuple((name, 1.0) for name, _ in getattr(self, kind))
                for kind in ("bias", "drag", "lag")}
        return replace(self, **ones), values

    def hold_step(self) -> Callable[[tuple, tuple, float], tuple]:
        """:meth:`hold` on float64 numpy arrays."""
        from sdtrack.ir import FLOAT64

        return self.hold(FLOAT64)

    def intersample(self, x: np.ndarray, u: np.ndarray, taus: np.ndarray) -> np.ndarray:
        """Dense output: states at ``taus`` after ``x`` with ``u`` held, ``(..., M, n)``;
        with per-loop values, ``x (*batch, K, n)``: loop ``b``'s ``K`` states by its values."""
        if batch_shape(self) is None:
            return FlatPlant.intersample(self, x, u, taus)
        spread = {kind: tuple((name, np.asarray(v)[..., None] if np.ndim(v) else v)
                              for name, v in getattr(self, kind))
                  for kind in ("bias", "drag", "lag")}
        return FlatPlant.intersample(replace(self, **spread), x, u, taus)

    def for_period(self, period: float) -> Perturbed:
        """This truth with the RK4 step of :func:`rk4_substeps` for ``period``."""
        return replace(self, hold_substeps=rk4_substeps(self, period))

    def __repr__(self) -> str:
        parts = [f"{k}={dict(getattr(self, k))}" for k in ("bias", "drag", "lag")
                 if getattr(self, k)]
        return f"perturb({self.base!r}{''.join(', ' + p for p in parts)})"


def rk4_substeps(truth: Any, period: float) -> int:
    """RK4 steps per hold interval for ``truth`` at sample period ``period``: at least the
    model's own ``hold_substeps`` and :data:`RK4_STEPS_PER_TAU` per fastest time constant
    (a hold interval is at most about one period long)."""
    base = int(getattr(getattr(truth, "base", truth), "hold_substeps", 16))
    taus = getattr(truth, "time_constants", ())
    if not taus:
        return base
    need = math.ceil(RK4_STEPS_PER_TAU * period / min(taus))
    if need > MAX_SUBSTEPS:
        raise ParameterError(f"truth: a time constant of {min(taus):g} s is too fast for the "
                             f"sample period {period:g} s (it needs {need} RK4 steps per "
                             f"period; at most {MAX_SUBSTEPS}: a time constant >= "
                             f"{RK4_STEPS_PER_TAU * period / MAX_SUBSTEPS:.3g} s)")
    return max(base, need)


def perturb(model: Any, *, bias: Mapping[str, float] | None = None,
            drag: Mapping[str, float] | None = None,
            lag: float | Mapping[str, float] | None = None,
            initial: Mapping[str, float] | None = None, hold: str = "auto") -> Perturbed:
    """The truth ``model`` perturbed (see the module docstring).

    Parameters
    ----------
    model : FlatPlant
        The law's model; it must write its ``vector_field`` against ``xp``.
    bias : {state: value}, optional
        ``x_j' += value`` (units of the state per second).
    drag : {state: tau}, optional
        ``x_j' -= x_j / tau``, ``tau > 0`` seconds.
    lag : float, array or {input: tau}, optional
        First-order actuators with time constant ``tau > 0`` s: one for every input, or by
        input name.

        Every value of ``bias``, ``drag`` and ``lag`` is a number shared by all loops, or an
        array of one value per loop, of the batch's shape (:func:`~sdtrack.run.simulate.
        simulate` checks it): each loop its own truth, all in one call and one compiled
        kernel (the values are runtime data; an RK4 hold takes the step of the fastest time
        constant of all loops).
    initial : {actuator state: value}, optional
        Initial actuator states (default 0).
    hold : {"auto", "rk4"}
        The truth's hold: the closed form where one exists (module docstring), or RK4
        always (for comparisons: its kernel unrolls every RK4 step and compiles slowly).

    Raises
    ------
    ParameterError
        Naming the parameter: an unknown state or input name, a non-finite bias, a drag or
        lag time constant that is not > 0, per-loop arrays of different shapes, a model
        without ``vector_field(xp)``.
    """

    if not all(hasattr(model, a) for a in ("state_names", "input_names", "vector_field")):
        raise ParameterError(f"perturb: model must be a plant (with state_names, input_names "
                             f"and vector_field(xp)), got {type(model).__name__}")
    if isinstance(model, FlatPlant) and not model.gives("vector_field"):
        raise ParameterError(f"truth: plant {model.name!r} defines its dynamics on numpy "
                             "arrays only; a truth needs vector_field(xp)")
    states = tuple(model.state_names)
    inputs = tuple(model.input_names)
    if lag is not None and not isinstance(lag, Mapping):
        lag = {u: lag for u in inputs}
    have = [f"{u}{ACT_SUFFIX}" for u in (lag or {}) if f"{u}{ACT_SUFFIX}" in states]
    if have:
        raise ParameterError(f"lag: the model already has the actuator states {have}; a "
                             "truth lags a model without them (perturb the model's base "
                             "plant, or give the lag-aware model as the plant)")
    lags = _pairs("lag", lag, inputs, positive=True)
    lags = tuple(sorted(lags, key=lambda p: inputs.index(p[0])))  # in input order
    act = tuple(f"{u}{ACT_SUFFIX}" for u, _ in lags)
    if hold not in ("auto", "rk4"):
        raise ParameterError(f"hold must be 'auto' or 'rk4', got {hold!r}")
    out = Perturbed(model, _pairs("bias", bias, states, positive=False),
                    _pairs("drag", drag, states, positive=True), lags,
                    initial=_pairs("initial", initial, act, positive=False, per_loop=False),
                    rk4=hold == "rk4")
    shapes = {name: np.shape(v) for name, v in _values(out) if np.ndim(v)}
    if len(set(shapes.values())) > 1:
        raise ParameterError(f"perturb: the per-loop values must have one shape (the "
                             f"batch's), got {shapes}")
    return out


@dataclass(frozen=True)
class Truth:
    """A truth plant and the measurement that gives the model's states from it.

    Parameters
    ----------
    plant : object
        Any plant with ``state_names``, ``input_names`` (the model's, in its order),
        ``position_states``, ``speed_index`` and a ``hold(xp)`` (a :class:`Perturbed`, or any
        :class:`~sdtrack.model.plants.base.FlatPlant`: another parameter value of the model).
    measure : tuple of (model state, truth state), optional
        The truth state each model state is measured as; by default the state of the same
        name.
    """

    plant: Any
    measure: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        m = self.measure
        if isinstance(m, Mapping):
            m = tuple(sorted(m.items()))
        if not isinstance(m, tuple) or not all(
                isinstance(p, tuple) and len(p) == 2 and all(isinstance(s, str) for s in p)
                for p in m):
            raise ParameterError(f"truth: measure must be a table {{model state: truth "
                                 f"state}} of names, got {self.measure!r}")
        object.__setattr__(self, "measure", m)

    def indices(self, model: Any) -> tuple[int, ...]:
        """The truth state each of ``model``'s states reads, in the model's order."""
        given = dict(self.measure)
        names = tuple(self.plant.state_names)
        unknown = [s for s in given if s not in model.state_names]
        if unknown:
            raise ParameterError(f"truth: measure names {unknown}, not states of the model "
                                 f"(its states are {list(model.state_names)})")
        out = []
        for s in model.state_names:
            t = given.get(s, s)
            if t not in names:
                what = (f"maps the model's state {s!r} to {t!r}, not a truth state"
                        if s in given else f"does not cover the model's state {s!r}")
                raise ParameterError(f"truth: the measurement {what} (the truth's states are "
                                     f"{list(names)}; map it with measure = "
                                     f"{{{s!r} = '<truth state>'}})")
            out.append(names.index(t))
        return tuple(out)

    def initial_state(self, model: Any, x0: np.ndarray) -> np.ndarray:
        """The truth's initial state from the model's ``x0 (..., n)``: the measured states
        from ``x0``, the truth's own states from its ``initial`` values (default 0)."""
        x0 = np.asarray(x0, dtype=float)
        own = dict(getattr(self.plant, "initial", ()))
        out = np.zeros((*x0.shape[:-1], len(self.plant.state_names)))
        for j, name in enumerate(self.plant.state_names):
            out[..., j] = own.get(name, 0.0)
        out[..., list(self.indices(model))] = x0
        return out


def as_truth(model: Any, truth: Any, period: float,
             batch: tuple[int, ...] | None = None) -> Truth | None:
    """``truth`` (a plant or a :class:`Truth`) checked against ``model`` and made ready
    for ``period`` (the RK4 step of a :class:`Perturbed`); None for ``truth=None``. With
    ``batch``, per-loop values must have that shape."""
    if truth is None:
        return None
    if not isinstance(truth, Truth):
        truth = Truth(truth)
    plant = truth.plant
    for attr in ("state_names", "input_names", "hold"):
        if not hasattr(plant, attr):
            raise ParameterError(f"truth must be a plant (with state_names, input_names and "
                                 f"hold(xp)) or a Truth, got {type(plant).__name__}")
    if tuple(plant.input_names) != tuple(model.input_names):
        raise ParameterError(f"truth: its inputs {list(plant.input_names)} must be the "
                             f"model's {list(model.input_names)}, in that order")
    if isinstance(plant, Perturbed):
        truth = replace(truth, plant=plant.for_period(period))
        shape = batch_shape(plant)
        if batch is not None and shape is not None and shape != tuple(batch):
            names = [n for n, v in _values(plant) if np.ndim(v)]
            raise ParameterError(f"truth: the per-loop values {names} have shape {shape}; "
                                 f"they must have the batch's shape {tuple(batch)} (one value "
                                 "per loop), or be numbers shared by all loops")
    truth.indices(model)
    return truth
