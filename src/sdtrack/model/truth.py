"""The simulated vehicle apart from the law's model: a truth plant and its measurement.

A law is designed on a model, a :class:`~sdtrack.model.plants.base.FlatPlant`. A real vehicle
never is that model: motors lag, drag slows it, a gyro has a bias, a parameter is known to
20 %. :func:`~sdtrack.run.simulate.simulate` with ``truth=`` integrates the *truth* in the
one sampled-data loop and lets the law sample the model's states from it (the loop's
``X`` holds the truth's states; the law reads ``y_k = M x(t_k)``, ``M`` the measurement).

A truth is any plant with a vector field written against ``xp`` (it need not be flat), plus a
measurement map to the model's states: :class:`Truth`. The perturbations a user reaches for
first are :class:`Perturbed` (built by :func:`perturb`), which compose: the model's own
dynamics (1), ``x' = f(x) + G(x) a``, with

* ``gain`` and ``input_bias``: the input the vehicle applies, ``v_i = (1 + e_i) u_i + c_i``
  (a gain error ``e_i > -1``, dimensionless, and an offset ``c_i`` in the input's units);
* ``lag``: first-order actuators, ``a_i' = (v_i - a_i) / tau_i``, the plant driven by the
  actuator states ``a_i`` (named ``"<input>_act"``, appended after the model's states) in
  place of ``v_i`` (without a lag ``a_i = v_i``);
* ``parameters``: model parameter errors, the plant with some of its dataclass fields
  changed (the car's ``wheelbase``, a lagged model's ``tau``); the law keeps the model's;
* ``bias``: a constant added to a state's derivative, ``x_j' = ... + b_j`` (an acceleration
  or turn-rate bias, a constant wind);
* ``drag``: a linear drag on a state, ``x_j' = ... - x_j / tau_j`` (``tau_j > 0`` seconds);
* ``disturbance``: additive disturbances on named states as functions of time,
  ``x_j' = ... + d_j(t)``: a ``constant`` (the ``bias``), ``sine`` waves
  ``A sin(2 pi f t + phi)``, and a seeded random ``gust`` (:func:`gust_components`: a sum of
  sinusoids over a band, of a flat one-sided spectrum ``rms^2 / (f_hi - f_lo)`` there). A
  time-varying disturbance appends the truth state ``t`` (``t' = 1``, ``t(0) = 0``: the
  loop's time), so the loop's hold ``hold(x, u, tau)`` needs no start time;
* ``measurement_bias``: the law samples ``y = M x + b`` (beside ``measurement_noise``), by
  model state name;
* ``rate_limit``: the applied input ``w_i`` (the truth state ``"<input>_applied"``) moves
  towards ``v_i`` at ``|w_i'| <= r_i`` (input units per second), ahead of a lag. Its hold
  splits each interval at the instants the ramps reach their commands and takes
  ``hold_substeps`` RK4 steps on each segment, where the field is smooth;
* ``dead_time``: the vehicle acts on the input the loop applied ``d`` seconds earlier (0
  before ``t = d``), ahead of every other input perturbation. The loop's hold is
  ``hold(x, u, tau)``, one interval with one input, so the truth keeps what the delay needs
  as states: the time ``t`` and a line of the last ``ceil(d / T) + 3`` inputs the loop
  applied and the times it applied them (``sent<k>.<input>``, ``sent<k>.t``, oldest
  first). A hold from ``t`` with ``u`` pushes ``(u, t)`` when ``u`` differs from the newest
  entry (the loop applies a new input at the start of a hold interval, under timing faults
  too), then holds the truth without the dead time on each entry's part of the interval,
  ``[t_k + d, t_k+1 + d)`` (exact where that hold is). The line outlasts ``d`` by three
  entries: a loop whose input changes more often than that within ``d`` (timing faults that
  crowd actuation instants) would drop an entry still due and act on the next one early.

Its hold is exact where the model's is and the perturbation keeps it so (a gain error or an
input bias: the model's exact step with ``v``; biases on states with ``x_a' = u``: with
``v + b``); with every input lagged and no drag or time-varying disturbance it is the
lag-aware model's hold (:func:`~sdtrack.model.plants.actuated.with_actuator_lag`: the
unicycle's is semi-analytic, within ``1e-12`` m of DOP853 over a period, and short enough to
compile quickly); otherwise ``hold_substeps`` classical RK4 steps of the truth's vector field
per hold interval, chosen by :func:`rk4_substeps` from the period and the fastest time
constant (a lag, a drag, or ``1 / (2 pi f)`` of a disturbance's highest frequency ``f``; a
period's hold within ``2e-8`` m of a tolerance-controlled reference with a 10 ms lag and a
1 s drag at speeds of 20 m/s and actuator states of 100 m/s^2; ``tests/test_truth.py``).
The RK4 steps are one loop of the IR (:func:`rk4_steps`, ``xp.repeat``): the compiled hold
writes one step and loops over it, so a fast time constant makes a longer run, not a longer
kernel (a gust's components are still one ``sin`` each in the step).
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

RATE_SUFFIX = "_applied"
"""A rate-limited input's applied value is a truth state named after it: ``u1_applied``."""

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


TIME_STATE = "t"
"""The truth state a time-varying disturbance appends: ``t' = 1`` from ``t(0) = 0``."""

DEAD_TIME_SPARE = 3
"""Entries of a dead time's input line beyond ``ceil(d / T)``: the inputs sent within the last
``d`` (one per period, a few more when timing faults move the actuation instants)."""

MAX_DEAD_ENTRIES = 64
"""The longest input line a dead time may keep (each entry is one hold of the truth in the
compiled loop): a dead time of at most ``MAX_DEAD_ENTRIES - DEAD_TIME_SPARE`` periods."""

SENT_PREFIX = "sent"
"""A dead time's line entry ``k`` (oldest first) is the states ``sent<k>.<input>`` and
``sent<k>.t`` (the input sent and the time it was sent)."""

MAX_GUST_COMPONENTS = 256
"""The most sinusoids a gust may sum (each is a ``sin`` in every RK4 stage of the hold)."""

PER_LOOP = ("bias", "drag", "lag", "gain", "input_bias", "rate_limit")
"""The perturbations whose values may be arrays of one per loop (the hold's runtime
parameters); every other value is one shared by the batch."""

Wave = tuple[str, float, float, float]
"""``(state, amplitude, frequency in Hz, phase in rad)``: ``x_j' += A sin(2 pi f t + phi)``."""


def _is_array(v: Any) -> bool:
    return isinstance(v, list | tuple | np.ndarray) and not isinstance(v, str)


def _number(what: str, v: Any) -> float:
    from sdtrack.validation import is_number

    if not is_number(v):
        if _is_array(v):
            raise ParameterError(f"{what} must be a number, one value shared by the batch "
                                 f"(per-loop arrays are for {', '.join(PER_LOOP)}), got "
                                 f"{v!r}")
        raise ParameterError(f"{what} must be a number, got {v!r}")
    return float(v)


def _pairs(what: str, value: Any, names: tuple[str, ...], *, positive: bool,
           above: float | None = None, unit: str = "seconds", per_loop: bool = False
           ) -> tuple[tuple[str, Any], ...]:
    """``{name: value}`` as sorted pairs, every name in ``names`` and every value finite
    (and > 0 with ``positive``, > ``above`` if given): a number, or with ``per_loop`` an
    array of one value per loop (:func:`_value`)."""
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
        low = 0.0 if positive else above
        rng = (f"in (0, {LARGEST:g}] ({unit})" if positive
               else f"in ({low:g}, {LARGEST:g}]" if low is not None
               else f"finite, |value| <= {LARGEST:g}")
        out.append((str(name), _value(f"{what}.{name}", v, low, rng, per_loop)))
    return tuple(sorted(out))


def _value(what: str, v: Any, low: float | None, rng: str, per_loop: bool
           ) -> float | np.ndarray:
    """``v`` as a float, or (``per_loop``) as a read-only float64 array of one value per
    loop; every value finite, ``|v| <= LARGEST`` (and > ``low`` if given); ``rng`` says so."""
    from sdtrack.validation import is_number

    if is_number(v):
        a = np.asarray(float(v))
    elif per_loop and _is_array(v):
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
        a = np.asarray(_number(what, v))
    bad = ~np.isfinite(a) | (np.abs(a) > LARGEST) | ((a <= low) if low is not None else False)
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
    """``(leaf name, value)`` of every value of ``truth`` that may be per loop."""
    return [(f"truth.{kind}.{name}", v) for kind in PER_LOOP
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


def gust_components(rms: float, band: tuple[float, float], seed: int, components: int
                    ) -> tuple[tuple[float, float, float], ...]:
    """The sinusoids ``(amplitude, frequency Hz, phase rad)`` of a seeded random gust.

    ``K = components`` sinusoids of one amplitude ``rms sqrt(2 / K)``, the ``k``-th at a
    frequency drawn uniformly in the ``k``-th of ``K`` equal bins of ``band = (f_lo, f_hi)``
    and a phase drawn uniformly in ``[0, 2 pi)``, from ``numpy.random.default_rng(seed)``
    (first the ``K`` bin offsets, then the ``K`` phases). Its mean square over a long time is
    ``rms^2`` (the frequencies differ); its expected one-sided power spectral density is
    flat, ``rms^2 / (f_hi - f_lo)`` per Hz on the band, and zero outside it.

    Parameters
    ----------
    rms : float
        The gust's root mean square (units of the state per second), >= 0.
    band : (float, float)
        ``0 < f_lo < f_hi`` (Hz).
    seed : int
        >= 0: one seed, one gust.
    components : int
        ``K``, in ``[1, MAX_GUST_COMPONENTS]``.
    """
    lo, hi = band
    rng = np.random.default_rng(seed)
    offsets = rng.random(components)
    phases = rng.uniform(0.0, 2.0 * math.pi, components)
    width = (hi - lo) / components
    amp = rms * math.sqrt(2.0 / components)
    return tuple((amp, lo + (k + float(offsets[k])) * width, float(phases[k]))
                 for k in range(components))


@dataclass(frozen=True)
class Perturbed:
    """The model plant's dynamics (1) with the composable perturbations of the module
    docstring.

    Build it with :func:`perturb` (which checks the names and values). Parameters enter the
    compiled hold as runtime data (``truth.bias.<state>``, ``truth.drag.<state>``,
    ``truth.lag.<input>``, ``truth.gain.<input>``, ``truth.input_bias.<input>``,
    ``truth.rate_limit.<input>``, ``truth.wave.<state>.<k>.<amplitude|frequency|phase>``):
    truths that differ only in values share one kernel, and a value of ``bias``, ``drag``,
    ``lag``, ``gain``, ``input_bias`` or ``rate_limit`` may be an array of one per loop
    (each loop of a batch its own truth, in one call).

    Parameters
    ----------
    base : FlatPlant
        The plant whose dynamics are perturbed (its ``vector_field(xp)`` is used): the model,
        or the model with ``parameters`` changed.
    bias, drag, lag : tuple of (name, float or array)
        See the module docstring; ``lag`` by input name, the others by state name; an array
        holds one value per loop (read-only, the batch's shape).
    hold_substeps : int
        RK4 steps per hold interval when the hold is not exact (:func:`rk4_substeps`).
    gain, input_bias, rate_limit : tuple of (input, float)
        ``e_i``, ``c_i`` and ``r_i`` of the module docstring, by input name.
    parameters : tuple of (field, value)
        The model's dataclass fields ``base`` has changed (for the record).
    waves, gusts : tuple
        The sinusoidal disturbances (:data:`Wave`, the gusts' components included) and the
        gusts as given.
    measurement_bias : tuple of (model state, float)
        ``b_j`` of ``y = M x + b``.
    dead_time : float or None
        The input dead time (s); ``dead_entries`` its line's length, set by
        :meth:`for_period`.
    """

    base: Any
    bias: tuple[tuple[str, float], ...] = ()
    drag: tuple[tuple[str, float], ...] = ()
    lag: tuple[tuple[str, float], ...] = ()
    hold_substeps: int = 16
    initial: tuple[tuple[str, float], ...] = field(default=())
    """Initial values of the truth's own states (actuator and applied-input states),
    default 0."""
    rk4: bool = False
    """Integrate by RK4 even where a closed form exists (for comparisons and benchmarks)."""
    fastest: float | None = None
    """A time constant (s) the RK4 step is chosen for beside the truth's own (a sweep gives
    its fastest: its truths then share one step and one compiled kernel)."""
    gain: tuple[tuple[str, float], ...] = ()
    """Input gain errors ``e_i`` by input name: the vehicle applies ``(1 + e_i) u_i``."""
    input_bias: tuple[tuple[str, float], ...] = ()
    """Input offsets ``c_i`` by input name: the vehicle applies ``(1 + e_i) u_i + c_i``."""
    parameters: tuple[tuple[str, Any], ...] = ()
    """The model's dataclass fields ``base`` changes (for the record: ``base`` has them)."""
    waves: tuple[Wave, ...] = ()
    """Sinusoidal disturbances on state derivatives (``sine``, and every ``gust``'s
    components), in the order given."""
    gusts: tuple[tuple[str, float, float, float, int, int], ...] = ()
    """The gusts as given, ``(state, rms, f_lo, f_hi, seed, components)`` (their components
    are in ``waves``)."""
    measurement_bias: tuple[tuple[str, float], ...] = ()
    """``y_j = x_j + b_j`` on the law's samples, by model state name."""
    rate_limit: tuple[tuple[str, float], ...] = ()
    """Input rate limits ``r_i > 0`` by input name (input units per second), in input
    order: the applied input ``w_i`` (state ``<input>_applied``) moves towards ``v_i`` at
    ``|w_i'| <= r_i``."""
    dead_time: float | None = None
    """An input dead time ``d > 0`` (s): the vehicle acts on the input the loop applied
    ``d`` earlier (before ``t = d``: on 0)."""
    dead_entries: int = 0
    """The length of the dead time's input line (set by :meth:`for_period`:
    ``ceil(d / T) + DEAD_TIME_SPARE``)."""

    name = "perturbed"

    @property
    def state_names(self) -> tuple[str, ...]:
        timed = bool(self.waves) or self.dead_time is not None
        return (tuple(self.base.state_names) + tuple(f"{u}{ACT_SUFFIX}" for u, _ in self.lag)
                + tuple(f"{u}{RATE_SUFFIX}" for u, _ in self.rate_limit)
                + ((TIME_STATE,) if timed else ()) + self._line_names())

    def _line_names(self) -> tuple[str, ...]:
        return tuple(f"{SENT_PREFIX}{k}.{name}" for k in range(self.dead_entries)
                     for name in (*self.base.input_names, TIME_STATE))

    def initial_values(self) -> dict[str, float]:
        """The initial values of the truth's own states: ``initial``'s (default 0), and a
        dead time's line all sent at ``-d`` (so ``0`` acts from ``t = 0``)."""
        out = {f"{SENT_PREFIX}{k}.{TIME_STATE}": -float(self.dead_time)
               for k in range(self.dead_entries)}
        out.update(dict(self.initial))
        return out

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
                           for u, _ in self.lag), strict=True)) + tuple(
            f"applied {self.base.input_labels[self.base.input_names.index(u)]}"
            for u, _ in self.rate_limit) + (
            ("time [s]",) if self.waves or self.dead_time is not None else ()) + tuple(
            f"input line {n}" for n in self._line_names())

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
        """The drag and lag time constants, every loop's, and ``1 / (2 pi f)`` of every
        disturbance frequency ``f`` (s), and a lag-aware model's own actuator time constants
        (its stiff rows are in the vector field RK4 integrates): what the RK4 step is chosen
        from (one step for the batch, so its loops share one kernel)."""
        from sdtrack.model.plants.actuated import ActuatedPlant

        own = tuple(self.base.tau) if isinstance(self.base, ActuatedPlant) else ()
        return (own + tuple(float(np.min(v)) for _, v in (*self.drag, *self.lag))
                + tuple(1.0 / (2.0 * math.pi * f) for _, _, f, _ in self.waves)
                + (() if self.fastest is None else (self.fastest,)))

    def _bias_on_inputs(self) -> bool:
        """Every state bias is on a state the model drives as ``x_a' = u`` (or none)."""
        if not self.bias:
            return True
        if not getattr(self.base, "identity_input_gain", False):
            return False
        actuated = {self.base.state_names[j] for j in self.base.actuated}
        return all(name in actuated for name, _ in self.bias)

    @property
    def exact(self) -> bool:
        """True when the hold is the model's exact step with the applied input: no drag, no
        lag, no time-varying disturbance, and every bias on a state the model drives as
        ``x_a' = u``."""
        gives = getattr(self.base, "gives", None)
        if (self.rk4 or self.drag or self.lag or self.waves or self.rate_limit
                or gives is None or not gives("zoh_step")):
            return False
        return self._bias_on_inputs()

    def _applied(self, xp: Any) -> Callable[[tuple], tuple]:
        """``v = (1 + e) u + c``: the input the vehicle applies (the gain errors and input
        biases as runtime leaves)."""
        inputs = tuple(self.base.input_names)
        gain = {inputs.index(n): xp.parameter(f"truth.gain.{n}", v) for n, v in self.gain}
        offset = {inputs.index(n): xp.parameter(f"truth.input_bias.{n}", v)
                  for n, v in self.input_bias}

        def applied(u: tuple) -> tuple:
            out = []
            for i, ui in enumerate(u):
                v = ui + gain[i] * ui if i in gain else ui
                out.append(v + offset[i] if i in offset else v)
            return tuple(out)

        return applied

    def _wave_leaves(self, xp: Any) -> list[tuple[int, Any, Any, Any]]:
        names = tuple(self.base.state_names)
        count: dict[str, int] = {}
        out = []
        for s, a, f, ph in self.waves:
            k = count[s] = count.get(s, -1) + 1
            leaf = f"truth.wave.{s}.{k}"
            out.append((names.index(s), xp.parameter(f"{leaf}.amplitude", a),
                        xp.parameter(f"{leaf}.frequency", f), xp.parameter(f"{leaf}.phase", ph)))
        return out

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """``x' = f(x) + G(x) a + b + d(t) - D x``, ``a' = (w - a) / tau``, ``w' = r
        sign(v - w)`` (``w = v`` without a rate limit), ``v = (1 + e) u + c`` and ``t' = 1``
        (the module docstring), the model's ``vector_field(xp)`` inside. A dead-time truth
        has none (the input it acts on is its line's, pushed at each hold)."""
        if self.dead_time is not None:
            raise ParameterError("truth: a dead-time truth has no vector field of (x, u): "
                                 "the input it acts on is the one its line holds; use its "
                                 "hold")
        field_ = self._field(xp)
        limits = [xp.parameter(f"truth.rate_limit.{n}", v) for n, v in self.rate_limit]
        applied = self._applied(xp)
        inputs = tuple(self.base.input_names)
        first = len(self.base.state_names) + len(self.lag)

        def with_rates(x, u):
            v = applied(tuple(u))
            rates = []
            for i, (name, _) in enumerate(self.rate_limit):
                gap = v[inputs.index(name)] - x[first + i]
                rates.append(xp.where(gap > 0.0, limits[i],
                                      xp.where(gap < 0.0, -1.0 * limits[i], 0.0 * gap)))
            return field_(x, u, tuple(rates))

        return xp.function(with_rates)

    def _field(self, xp: Any) -> Callable[[tuple, tuple, tuple], tuple]:
        """The vector field with the rate-limited inputs' rates ``w_i'`` given (constant on
        each segment of a rate-limited hold)."""
        f = self.base.vector_field(xp)
        names = tuple(self.base.state_names)
        n = len(names)
        lagged = {u: i for i, (u, _) in enumerate(self.lag)}
        limited = {u: i for i, (u, _) in enumerate(self.rate_limit)}
        bias = {names.index(s): xp.parameter(f"truth.bias.{s}", v) for s, v in self.bias}
        drag = {names.index(s): xp.parameter(f"truth.drag.{s}", v) for s, v in self.drag}
        lag = [xp.parameter(f"truth.lag.{u}", v) for u, v in self.lag]
        waves = self._wave_leaves(xp)
        applied = self._applied(xp)
        inputs = tuple(self.base.input_names)
        first = n + len(self.lag)  # the applied (rate-limited) inputs, then the time
        t_index = first + len(self.rate_limit)

        def field_(x, u, rates):
            v = applied(tuple(u))
            w = tuple(x[first + limited[name]] if name in limited else v[i]
                      for i, name in enumerate(inputs))
            drive = tuple(x[n + lagged[name]] if name in lagged else w[i]
                          for i, name in enumerate(inputs))
            dx = list(f(tuple(x[:n]), drive))
            for j, b in bias.items():
                dx[j] = dx[j] + b
            for j, amp, freq, phase in waves:
                dx[j] = dx[j] + amp * xp.sin((2.0 * math.pi) * freq * x[t_index] + phase)
            for j, tau in drag.items():
                dx[j] = dx[j] - x[j] / tau
            for i, (name, _) in enumerate(self.lag):
                dx.append((w[inputs.index(name)] - x[n + i]) / lag[i])
            dx += list(rates)
            if waves:
                dx.append(1.0)  # t' = 1
            return tuple(dx)

        return field_

    def _rate_limited_hold(self, xp: Any, unrolled: bool = False
                           ) -> Callable[[tuple, tuple, Any], tuple]:
        """The hold with rate-limited inputs: each applied input ``w_i`` ramps at ``+-r_i``
        until it reaches ``v_i`` (at ``s_i = min(|v_i - w_i| / r_i, tau)``), then stays. The
        interval is split at the sorted ``s_i``; on each segment every ``w_i'`` is constant
        (``+-r_i`` or 0), the field smooth, and ``hold_substeps`` RK4 steps integrate it;
        each ``w_i`` ends exactly at ``v_i`` or ``w_i + r_i tau``."""
        field_ = self._field(xp)
        limits = [xp.parameter(f"truth.rate_limit.{n}", v) for n, v in self.rate_limit]
        applied = self._applied(xp)
        inputs = tuple(self.base.input_names)
        first = len(self.base.state_names) + len(self.lag)
        m, nx = self.hold_substeps, self.n_states

        def rk4(x, u, rates, length):
            return rk4_steps(xp, lambda y: field_(y, u, rates), x, length * (1.0 / m), m,
                             unrolled)

        def lesser(a, b):
            return xp.where(a < b, a, b)

        def greater(a, b):
            return xp.where(a < b, b, a)

        def hold(x, u, tau):
            v = applied(tuple(u))
            target, w0, slope, ends = [], [], [], []
            for i, (name, _) in enumerate(self.rate_limit):
                vi, wi = v[inputs.index(name)], x[first + i]
                gap = vi - wi
                target.append(vi)
                w0.append(wi)
                slope.append(xp.where(gap > 0.0, limits[i], -1.0 * limits[i]))
                ends.append(lesser(xp.abs(gap) / limits[i], tau))
            cuts = list(ends)  # sorted by a bubble network of min / max
            for a in range(len(cuts)):
                for b in range(len(cuts) - 1 - a):
                    cuts[b], cuts[b + 1] = lesser(cuts[b], cuts[b + 1]), greater(cuts[b],
                                                                                   cuts[b + 1])
            start = 0.0 * tau
            for end in (*cuts, tau):
                rates = tuple(xp.where(ends[i] < end, 0.0 * slope[i], slope[i])
                              for i in range(len(ends)))
                x = rk4(x, u, rates, end - start)
                start = end
            reached = [xp.abs(target[i] - w0[i]) <= limits[i] * tau for i in range(len(ends))]
            return tuple(xp.where(reached[j - first], target[j - first],
                                  w0[j - first] + slope[j - first] * tau)
                         if first <= j < first + len(ends) else x[j] for j in range(nx))

        return xp.function(hold)

    @property
    def lag_model(self) -> Any:
        """The lag-aware plant (:func:`~sdtrack.model.plants.actuated.with_actuator_lag`)
        whose hold is this truth's when every input lags, nothing drags, no disturbance
        varies in time and every bias is on a state the model drives as ``x_a' = u``; else
        None. A bias ``b`` on a state driven by the actuator ``a`` is ``x_a' = a + b = a~``,
        ``a~' = (v + b - a~) / tau``: the lag model's hold with ``v + b`` and the actuator
        state shifted by ``b``."""
        base = self.base
        if (self.rk4 or self.drag or self.waves or self.rate_limit or not self.lag
                or len(self.lag) != self.n_inputs
                or not getattr(base, "identity_input_gain", False)):
            return None
        if not self._bias_on_inputs():
            return None
        from sdtrack.model.plants.actuated import with_actuator_lag

        try:  # per-loop lags: the hold's structure is every loop's (tau is runtime data)
            return with_actuator_lag(base, tuple(float(np.min(v)) for _, v in self.lag))
        except ParameterError:
            return None

    def zoh_step(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple] | None:
        """The model's exact step with the applied input (see :attr:`exact`), the lag
        model's hold (see :attr:`lag_model`), else None."""
        lagged = self.lag_model
        if lagged is not None:
            return self._lag_step(xp, lagged)
        if not self.exact:
            return None
        step = self.base.zoh_step(xp)
        names = tuple(self.base.state_names)
        inputs_of = {names[j]: i for i, j in enumerate(self.base.actuated)}
        bias = {inputs_of[s]: xp.parameter(f"truth.bias.{s}", v) for s, v in self.bias}
        applied = self._applied(xp)

        def exact(x, u, tau):
            v = applied(tuple(u))
            return step(x, tuple(v[i] + bias[i] if i in bias else v[i]
                                 for i in range(len(v))), tau)

        return xp.function(exact)

    def _lag_step(self, xp: Any, lagged: Any) -> Callable[[tuple, tuple, Any], tuple]:
        per_loop = {f"plant.tau.{u}": v for u, v in self.lag if np.ndim(v)}
        step = lagged.hold(_PerLoop(xp, per_loop) if per_loop else xp)
        base = self.base
        n = len(base.state_names)
        inputs_of = {base.state_names[j]: i for i, j in enumerate(base.actuated)}
        bias = {inputs_of[s]: xp.parameter(f"truth.bias.{s}", v) for s, v in self.bias}
        applied = self._applied(xp)

        def lag_step(x, u, tau):
            v = applied(tuple(u))
            shift = [bias.get(i, 0.0) for i in range(len(v))]
            xs = (*x[:n], *(x[n + i] + shift[i] if i in bias else x[n + i]
                            for i in range(len(v))))
            us = tuple(v[i] + shift[i] if i in bias else v[i] for i in range(len(v)))
            out = step(xs, us, tau)
            return (*out[:n], *(out[n + i] - shift[i] if i in bias else out[n + i]
                                for i in range(len(v))))

        return xp.function(lag_step)

    def hold(self, xp: Any, unrolled: bool = False) -> Callable[[tuple, tuple, Any], tuple]:
        """The state after holding ``u`` for ``tau``: :meth:`zoh_step` where it exists, else
        ``hold_substeps`` classical RK4 steps of :meth:`vector_field` (the operations of the
        plants' own RK4 hold, :meth:`~sdtrack.model.plants.base.FlatPlant.hold`); with a rate
        limit, RK4 on the segments between the instants the applied inputs reach their
        commands.

        Parameters
        ----------
        xp : backend
        unrolled : bool
            False (the default): the RK4 steps are one ``xp.repeat`` loop (:func:`rk4_steps`):
            traced once, a C ``for`` loop in the compiled hold. True: written out one after
            another, as the plants' own RK4 hold traces (the same operations in the same
            order, hence the same values; for comparisons and benchmarks).

        Returns
        -------
        callable
            ``step(x, u, tau) -> x(tau)`` on tuples of ``xp`` values.
        """
        if self.dead_time is not None:
            return self._dead_time_hold(xp, unrolled)
        if self.rate_limit:
            return self._rate_limited_hold(xp, unrolled)
        if unrolled:
            return FlatPlant.hold(self, xp)
        exact = self.zoh_step(xp)
        if exact is not None:
            return exact
        f = self.vector_field(xp)
        m = self.hold_substeps

        def step(x, u, tau):
            return rk4_steps(xp, lambda y: f(y, u), tuple(x), tau * (1.0 / m), m)

        return xp.function(step)

    def _dead_time_hold(self, xp: Any, unrolled: bool = False
                        ) -> Callable[[tuple, tuple, Any], tuple]:
        """The hold of a dead time ``d``. The truth keeps a line of the last
        ``dead_entries`` inputs the loop applied and the times they were applied (oldest
        first). A hold from ``t`` with ``u`` pushes ``(u, t)`` when ``u`` differs from the
        newest entry; entry ``k`` acts on ``[t_k + d, t_k+1 + d)`` (the oldest from ``t``),
        and the interval ``[t, t + tau]`` is held by the truth without the dead time
        (:meth:`hold` of it: exact where that is) on each entry's part of it, in order."""
        if not self.dead_entries:
            raise ParameterError("truth: a dead time needs the sample period to size its "
                                 "input line (for_period(period), which simulate() calls)")
        inner = replace(self, dead_time=None, dead_entries=0)
        step = inner.hold(xp, unrolled)
        d = xp.parameter("truth.dead_time", self.dead_time)
        n_in, p, K = inner.n_states, self.n_inputs, self.dead_entries
        t_index = n_in - 1 if self.waves else n_in  # the inner truth's own time, or ours
        line = t_index + 1

        def lesser(a, b):
            return xp.where(a < b, a, b)

        def greater(a, b):
            return xp.where(a < b, b, a)

        def hold(x, u, tau):
            t = x[t_index]
            vals = [[x[line + k * (p + 1) + i] for i in range(p)] for k in range(K)]
            sent = [x[line + k * (p + 1) + p] for k in range(K)]
            change = xp.abs(u[0] - vals[-1][0])
            for i in range(1, p):
                change = change + xp.abs(u[i] - vals[-1][i])
            moved = change > 0.0
            vals = [[xp.where(moved, (vals[k + 1][i] if k < K - 1 else u[i]), vals[k][i])
                     for i in range(p)] for k in range(K)]
            sent = [xp.where(moved, (sent[k + 1] if k < K - 1 else t), sent[k])
                    for k in range(K)]
            end = t + tau
            starts = [t] + [lesser(greater(sent[k] + d, t), end) for k in range(1, K)]
            y = tuple(x[:n_in])
            for k in range(K):
                y = step(y, tuple(vals[k]), (starts[k + 1] if k < K - 1 else end) - starts[k])
            y = (*y[:t_index], end) if not self.waves else (*y[:t_index], end,
                                                           *y[t_index + 1:])
            return (*y, *(c for k in range(K) for c in (*vals[k], sent[k])))

        return xp.function(hold)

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
        ``truth.lag.<input>``, ``truth.gain.<input>``, ``truth.input_bias.<input>``,
        ``truth.rate_limit.<input>``, ``truth.wave.<state>.<k>.*``, and the lag-aware
        hold's ``plant.tau.<input>``): truths that differ only in values trace to one
        program (:func:`sdtrack.ir.program.trace_loop`). The measurement bias is not in the
        hold."""
        values = {f"truth.{kind}.{name}": v for kind in PER_LOOP
                  for name, v in getattr(self, kind)}
        count: dict[str, int] = {}
        for s, a, f, ph in self.waves:
            k = count[s] = count.get(s, -1) + 1
            values.update({f"truth.wave.{s}.{k}.amplitude": a,
                           f"truth.wave.{s}.{k}.frequency": f,
                           f"truth.wave.{s}.{k}.phase": ph})
        if self.lag_model is not None:  # the lag-aware model's hold reads its own taus
            values.update({f"plant.tau.{name}": v for name, v in self.lag})
        ones: dict[str, Any] = {kind: tuple((name, 1.0) for name, _ in getattr(self, kind))
                                for kind in PER_LOOP}
        ones["waves"] = tuple((s, 1.0, 1.0, 1.0) for s, *_ in self.waves)
        ones["gusts"] = tuple((g[0], 1.0, 1.0, 1.0, 0, g[5]) for g in self.gusts)
        ones["measurement_bias"] = tuple((name, 1.0) for name, _ in self.measurement_bias)
        if self.dead_time is not None:
            values["truth.dead_time"] = self.dead_time
            ones["dead_time"] = 1.0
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
                  for kind in PER_LOOP}
        return FlatPlant.intersample(replace(self, **spread), x, u, taus)

    def for_period(self, period: float) -> Perturbed:
        """This truth with the RK4 step of :func:`rk4_substeps` for ``period`` (and a dead
        time's input line sized for it)."""
        entries = 0
        if self.dead_time is not None:
            entries = math.ceil(self.dead_time / period) + DEAD_TIME_SPARE
            if entries > MAX_DEAD_ENTRIES:
                most = (MAX_DEAD_ENTRIES - DEAD_TIME_SPARE) * period
                raise ParameterError(f"truth: dead_time = {self.dead_time:g} s is "
                                     f"{self.dead_time / period:.4g} sample periods; at most "
                                     f"{MAX_DEAD_ENTRIES - DEAD_TIME_SPARE} (dead_time <= "
                                     f"{most:g} s at the period {period:g} s)")
        if self.lag_model is not None or self.exact:  # the hold of zoh_step: no RK4 steps
            return replace(self, dead_entries=entries)
        return replace(self, hold_substeps=rk4_substeps(self, period), dead_entries=entries)

    def check_horizon(self, horizon: float) -> None:
        """Refuse a dead time not shorter than the horizon (no input would act)."""
        if self.dead_time is not None and self.dead_time >= horizon:
            raise ParameterError(f"truth: dead_time = {self.dead_time:g} s is beyond the "
                                 f"horizon t_end = {horizon:g} s: no input would reach the "
                                 "vehicle; give dead_time < t_end")

    def __repr__(self) -> str:
        kinds = ("parameters", "gain", "input_bias", "rate_limit", "bias", "drag", "lag",
                 "measurement_bias")
        parts = [f"{k}={dict(getattr(self, k))}" for k in kinds if getattr(self, k)]
        if self.dead_time is not None:
            parts.append(f"dead_time={self.dead_time!r}")
        sines = [w for w in self.waves if not self.gusts or w not in self._gust_waves()]
        if sines:
            parts.append(f"sines={list(sines)}")
        if self.gusts:
            parts.append(f"gusts={list(self.gusts)}")
        return f"perturb({self.base!r}{''.join(', ' + p for p in parts)})"

    def _gust_waves(self) -> tuple[Wave, ...]:
        return tuple((g[0], *c) for g in self.gusts
                     for c in gust_components(g[1], (g[2], g[3]), g[4], g[5]))


def rk4_steps(xp: Any, f: Callable[[tuple], tuple], x: tuple, h: Any, m: int,
              unrolled: bool = False) -> tuple:
    """``m`` classical RK4 steps of length ``h`` of ``x' = f(x)`` from ``x``, on the backend
    ``xp``.

    One step is ``k1 = f(x)``, ``k2 = f(x + 0.5 h k1)``, ``k3 = f(x + 0.5 h k2)``,
    ``k4 = f(x + h k3)``, ``x + h (1/6) (k1 + 2 k2 + 2 k3 + k4)``, componentwise in that
    order (the operations of :meth:`~sdtrack.model.plants.base.FlatPlant.hold`). The steps
    are one :func:`~sdtrack.ir.trace.repeat` loop whose carry is ``x``: a traced hold records
    one step and the compiled one loops over it.

    Parameters
    ----------
    xp : backend
    f : callable
        ``f(x) -> x'`` on tuples of ``xp`` values.
    x : tuple
        The state at the start.
    h : value
        The step length (an ``xp`` value or a number).
    m : int
        Steps (>= 0, known when tracing).
    unrolled : bool
        Write the steps out one after another (a Python loop) instead of one loop.

    Returns
    -------
    tuple
        The state after the ``m`` steps.
    """
    from sdtrack.ir.trace import repeat

    n = len(x)

    def one(x):
        k1 = f(x)
        k2 = f(tuple(x[j] + 0.5 * h * k1[j] for j in range(n)))
        k3 = f(tuple(x[j] + 0.5 * h * k2[j] for j in range(n)))
        k4 = f(tuple(x[j] + h * k3[j] for j in range(n)))
        return tuple(x[j] + h * (1.0 / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                     for j in range(n))

    if unrolled:
        for _ in range(m):
            x = one(x)
        return tuple(x)
    return repeat(xp, m, one, tuple(x))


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
                             f"{RK4_STEPS_PER_TAU * period / MAX_SUBSTEPS:.3g} s, a "
                             f"disturbance frequency <= "
                             f"{MAX_SUBSTEPS / (2 * math.pi * RK4_STEPS_PER_TAU * period):.3g}"
                             " Hz)")
    return max(base, need)


def _model_fields(model: Any) -> dict[str, Any]:
    """The model's dataclass fields a truth may change: those holding a number or a tuple
    of numbers (not a flag, an integer count or a nested plant)."""
    import dataclasses

    if not dataclasses.is_dataclass(model):
        return {}
    out = {}
    for f in dataclasses.fields(model):
        v = getattr(model, f.name)
        if isinstance(v, float) or (isinstance(v, tuple) and v and all(
                isinstance(e, float) for e in v)):
            out[f.name] = v
    return out


def _parameters(model: Any, value: Any) -> tuple[Any, tuple[tuple[str, Any], ...]]:
    """The model with the dataclass fields of ``value`` changed, and those as pairs."""
    if value is None or (isinstance(value, Mapping) and not value):
        return model, ()
    if not isinstance(value, Mapping):
        raise ParameterError(f"parameters must be a table {{field name: value}}, got "
                             f"{type(value).__name__}")
    allowed = _model_fields(model)
    name = getattr(model, "name", type(model).__name__)
    pairs = []
    for key, v in value.items():
        if key not in allowed:
            raise ParameterError(f"parameters: unknown field {key!r} of the model {name!r}; "
                                 f"allowed: {sorted(allowed)}")
        if isinstance(allowed[key], tuple) and isinstance(v, list | tuple):
            vals = tuple(_number(f"parameters.{key}", e) for e in v)
        else:
            vals = (_number(f"parameters.{key}", v),)
        if not all(math.isfinite(e) and abs(e) <= LARGEST for e in vals):
            raise ParameterError(f"parameters.{key} must be finite, |value| <= {LARGEST:g}, "
                                 f"got {v!r}")
        pairs.append((str(key), vals if isinstance(allowed[key], tuple) and len(vals) > 1
                      else vals[0]))
    try:
        changed = replace(model, **dict(pairs))
    except ParameterError as err:
        raise ParameterError(f"parameters: {err}") from None
    return changed, tuple(sorted(pairs))


_SINE_KEYS = ("amplitude", "frequency", "phase")
_GUST_KEYS = ("rms", "band", "seed", "components")


def _frequency(what: str, v: Any) -> float:
    f = _number(what, v)
    if not (math.isfinite(f) and 0 < f <= LARGEST):
        raise ParameterError(f"{what} must be in (0, {LARGEST:g}] (Hz), got {v!r}")
    return f


def _finite(what: str, v: Any, *, nonnegative: bool = False) -> float:
    f = _number(what, v)
    if not math.isfinite(f) or abs(f) > LARGEST or (nonnegative and f < 0):
        rng = f"in [0, {LARGEST:g}]" if nonnegative else f"finite, |value| <= {LARGEST:g}"
        raise ParameterError(f"{what} must be {rng}, got {v!r}")
    return f


def _table(what: str, v: Any, keys: tuple[str, ...], required: tuple[str, ...]) -> Mapping:
    if not isinstance(v, Mapping):
        raise ParameterError(f"{what} must be a table with {list(keys)}, got "
                             f"{type(v).__name__}")
    unknown = [k for k in v if k not in keys]
    if unknown:
        raise ParameterError(f"{what}: unknown key {unknown[0]!r}; allowed: {list(keys)}")
    missing = [k for k in required if k not in v]
    if missing:
        raise ParameterError(f"{what}: missing {missing[0]!r} (it needs {list(required)})")
    return v


def _disturbances(value: Any, states: tuple[str, ...]
                  ) -> tuple[dict[str, float], tuple[Wave, ...], tuple]:
    """``{state: {"constant": c, "sine": {...} or [{...}], "gust": {...}}}`` as the constant
    biases, the sinusoids (the gusts' components included) and the gusts."""
    if value is None:
        return {}, (), ()
    if not isinstance(value, Mapping):
        raise ParameterError(f"disturbance must be a table {{state name: {{constant, sine, "
                             f"gust}}}}, got {type(value).__name__}")
    constants: dict[str, float] = {}
    waves: list[Wave] = []
    gusts = []
    for s, spec in value.items():
        what = f"disturbance.{s}"
        if s not in states:
            raise ParameterError(f"disturbance: unknown state {s!r}; allowed: {list(states)}")
        spec = _table(what, spec, ("constant", "sine", "gust"), ())
        if spec.get("constant") is not None:
            constants[s] = _finite(f"{what}.constant", spec["constant"])
        sines = spec.get("sine")
        sines = [] if sines is None else sines if isinstance(sines, list | tuple) else [sines]
        for i, sine in enumerate(sines):
            w = f"{what}.sine" + (f"[{i}]" if len(sines) > 1 else "")
            sine = _table(w, sine, _SINE_KEYS, ("amplitude", "frequency"))
            waves.append((s, _finite(f"{w}.amplitude", sine["amplitude"]),
                          _frequency(f"{w}.frequency", sine["frequency"]),
                          _finite(f"{w}.phase", sine.get("phase", 0.0))))
        if spec.get("gust") is not None:
            g = _table(f"{what}.gust", spec["gust"], _GUST_KEYS, ("rms", "band"))
            rms = _finite(f"{what}.gust.rms", g["rms"], nonnegative=True)
            band = g["band"]
            if not (isinstance(band, list | tuple) and len(band) == 2):
                raise ParameterError(f"{what}.gust.band must be [f_lo, f_hi] (Hz), got "
                                     f"{band!r}")
            lo = _frequency(f"{what}.gust.band[0]", band[0])
            hi = _frequency(f"{what}.gust.band[1]", band[1])
            if not lo < hi:
                raise ParameterError(f"{what}.gust.band must be [f_lo, f_hi] with "
                                     f"0 < f_lo < f_hi (Hz), got {list(band)!r}")
            seed, k = g.get("seed", 0), g.get("components", 16)
            for key, v, top in (("seed", seed, None), ("components", k, MAX_GUST_COMPONENTS)):
                ok = (isinstance(v, int | np.integer) and not isinstance(v, bool)
                      and v >= (0 if key == "seed" else 1) and (top is None or v <= top))
                if not ok:
                    rng = ("an integer >= 0" if top is None
                           else f"an integer in [1, {MAX_GUST_COMPONENTS}]")
                    raise ParameterError(f"{what}.gust.{key} must be {rng}, got {v!r}")
            gusts.append((s, rms, lo, hi, int(seed), int(k)))
            waves += [(s, *c) for c in gust_components(rms, (lo, hi), int(seed), int(k))]
    return constants, tuple(waves), tuple(gusts)


def perturb(model: Any, *, bias: Mapping[str, float] | None = None,
            drag: Mapping[str, float] | None = None,
            lag: float | Mapping[str, float] | None = None,
            initial: Mapping[str, float] | None = None, hold: str = "auto",
            gain: Mapping[str, float] | None = None,
            input_bias: Mapping[str, float] | None = None,
            parameters: Mapping[str, Any] | None = None,
            disturbance: Mapping[str, Mapping[str, Any]] | None = None,
            measurement_bias: Mapping[str, float] | None = None,
            rate_limit: Mapping[str, float] | None = None,
            dead_time: float | None = None) -> Perturbed:
    """The truth ``model`` perturbed (see the module docstring); the perturbations compose.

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
    initial : {actuator or applied-input state: value}, optional
        Initial values of the truth's own states, ``<input>_act`` and ``<input>_applied``
        (default 0).
    hold : {"auto", "rk4"}
        The truth's hold: the closed form where one exists (module docstring), or RK4
        always (for comparisons).
    gain : {input: e}, optional
        Input gain errors, ``e > -1`` (dimensionless): the vehicle applies ``(1 + e) u``.
    input_bias : {input: c}, optional
        Input offsets (the input's units): the vehicle applies ``(1 + e) u + c``.
    parameters : {field: value}, optional
        Model parameter errors: the truth is ``dataclasses.replace(model, **parameters)``
        (e.g. ``{"wheelbase": 2.8}`` on the car); the law keeps the model's. The fields a
        model allows are its dataclass fields that hold numbers.
    disturbance : {state: {"constant": c, "sine": {...} or [{...}], "gust": {...}}}, optional
        ``x_j' += d_j(t)``, the sum of: ``constant`` (state units per second); ``sine``
        tables ``{amplitude, frequency (Hz, > 0), phase (rad, default 0)}``,
        ``amplitude * sin(2 pi frequency t + phase)``; a ``gust`` table ``{rms (>= 0), band
        = [f_lo, f_hi] (Hz), seed (default 0), components (default 16)}``
        (:func:`gust_components`). ``t`` is the loop's time (s), ``t_0 = 0``.
    measurement_bias : {model state: b}, optional
        The law samples ``y_j = x_j + b_j`` (state units), beside any measurement noise.
    rate_limit : {input: r}, optional
        Input rate limits ``r > 0`` (input units per second): the applied input ``w``
        (the truth state ``<input>_applied``, initial value from ``initial``, default 0)
        moves towards ``v = (1 + e) u + c`` at ``|w'| <= r``; a lag acts after it.
    dead_time : float, optional
        An input dead time (transport delay) ``d > 0`` s, shorter than the run's horizon:
        the vehicle acts on the input the loop applied ``d`` earlier (on 0 before ``t =
        d``), ahead of every other input perturbation. It appends the time state ``t`` and
        a line of the last ``ceil(d / T) + 3`` inputs and their times (``sent<k>.<input>``,
        ``sent<k>.t``) to the truth's states.

    Every value of ``bias``, ``drag``, ``lag``, ``gain``, ``input_bias`` and ``rate_limit``
    is a number shared by all loops, or an array of one value per loop, of the batch's shape
    (:func:`~sdtrack.run.simulate.simulate` checks it): each loop its own truth, all in one
    call and one compiled kernel (the values are runtime data; an RK4 hold takes the step of
    the fastest time constant of all loops). ``parameters``, ``disturbance``,
    ``measurement_bias``, ``dead_time`` and ``initial`` take one value shared by the batch
    (an array is refused, naming the parameter).

    Raises
    ------
    ParameterError
        Naming the parameter: an unknown state, input or field name, a non-finite value, a
        drag or lag time constant, a rate limit or a dead time that is not > 0, a gain error
        <= -1, a frequency that is not > 0, per-loop arrays of different shapes, an array for
        a value that is one shared by the batch (``parameters``, ``disturbance``,
        ``measurement_bias``, ``dead_time``, ``initial``), a model without
        ``vector_field(xp)``. (A dead time not shorter than the horizon is refused by
        :meth:`Truth.check_horizon`, which ``simulate`` calls.)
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
    lags = _pairs("lag", lag, inputs, positive=True, per_loop=True)
    lags = tuple(sorted(lags, key=lambda p: inputs.index(p[0])))  # in input order
    rates = _pairs("rate_limit", rate_limit, inputs, positive=True, unit="input units / s",
                   per_loop=True)
    rates = tuple(sorted(rates, key=lambda p: inputs.index(p[0])))
    act = (tuple(f"{u}{ACT_SUFFIX}" for u, _ in lags)
           + tuple(f"{u}{RATE_SUFFIX}" for u, _ in rates))
    clash = [a for a in act if a in states]
    if clash:
        raise ParameterError(f"rate_limit: the model already has the states {clash}")
    if hold not in ("auto", "rk4"):
        raise ParameterError(f"hold must be 'auto' or 'rk4', got {hold!r}")
    gains = _pairs("gain", gain, inputs, positive=False, above=-1.0,
                   per_loop=True)
    offsets = _pairs("input_bias", input_bias, inputs, positive=False, per_loop=True)
    biases = dict(_pairs("bias", bias, states, positive=False, per_loop=True))
    drags = _pairs("drag", drag, states, positive=True, per_loop=True)
    constants, waves, gusts = _disturbances(disturbance, states)
    if waves and TIME_STATE in states:
        raise ParameterError(f"disturbance: a time-varying disturbance appends the truth "
                             f"state {TIME_STATE!r}, which the model {states} already has")
    if dead_time is not None:
        dead_time = _number("dead_time", dead_time)
        if not (math.isfinite(dead_time) and 0 < dead_time <= LARGEST):
            raise ParameterError(f"dead_time must be in (0, {LARGEST:g}] (seconds, and "
                                 f"shorter than the horizon), got {dead_time!r}")
        if TIME_STATE in states:
            raise ParameterError(f"dead_time: a dead time appends the truth state "
                                 f"{TIME_STATE!r}, which the model {states} already has")
    for s, c in constants.items():
        biases[s] = biases.get(s, 0.0) + c
        if np.ndim(biases[s]):
            biases[s].setflags(write=False)  # as the per-loop arrays of _value
    measured = _pairs("measurement_bias", measurement_bias, states, positive=False)
    initials = _pairs("initial", initial, act, positive=False)
    base, params = _parameters(model, parameters)
    out = Perturbed(base, tuple(sorted(biases.items())), drags, lags,
                    initial=initials, rk4=hold == "rk4", gain=gains, input_bias=offsets,
                    parameters=params, waves=waves, gusts=gusts,
                    measurement_bias=measured, rate_limit=rates, dead_time=dead_time)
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

    def check_horizon(self, horizon: float) -> None:
        """Refuse a truth the run's horizon (s) cannot hold: a dead time not shorter than it
        (:meth:`Perturbed.check_horizon`)."""
        check = getattr(self.plant, "check_horizon", None)
        if callable(check):
            check(horizon)

    def measurement_offset(self, model: Any) -> np.ndarray | None:
        """The measurement bias ``b`` of ``y = M x + b`` in ``model``'s state order (the
        plant's ``measurement_bias``), or None when it has none."""
        given = dict(getattr(self.plant, "measurement_bias", ()))
        if not given:
            return None
        return np.array([given.get(s, 0.0) for s in model.state_names], dtype=float)

    def sampled(self, model: Any, noise: np.ndarray | None, n_loops: int, n_steps: int
                ) -> np.ndarray | None:
        """The loop's additive measurement term ``(n_loops, n_steps + 1, n)``: ``noise`` plus
        the measurement bias (``noise`` itself without one)."""
        b = self.measurement_offset(model)
        if b is None:
            return noise
        if noise is None:
            return np.ascontiguousarray(np.broadcast_to(b, (n_loops, n_steps + 1, b.size)))
        return np.ascontiguousarray(noise + b)

    def initial_state(self, model: Any, x0: np.ndarray) -> np.ndarray:
        """The truth's initial state from the model's ``x0 (..., n)``: the measured states
        from ``x0``, the truth's own states from its ``initial`` values (default 0)."""
        x0 = np.asarray(x0, dtype=float)
        values = getattr(self.plant, "initial_values", None)
        own = values() if callable(values) else dict(getattr(self.plant, "initial", ()))
        out = np.zeros((*x0.shape[:-1], len(self.plant.state_names)))
        for j, name in enumerate(self.plant.state_names):
            out[..., j] = own.get(name, 0.0)
        out[..., list(self.indices(model))] = x0
        return out


def as_truth(model: Any, truth: Any, period: float,
             batch: tuple[int, ...] | None = None) -> Truth | None:
    """``truth`` (a plant or a :class:`Truth`) checked against ``model`` and made ready
    for ``period`` (the RK4 step of a :class:`Perturbed`, its dead time's line); None for
    ``truth=None``. With ``batch``, per-loop values must have that shape.
    (:meth:`Truth.check_horizon` checks it against the run's horizon.)"""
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
