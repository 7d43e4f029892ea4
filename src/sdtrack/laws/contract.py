"""What every digital controller provides: a law as an explicit state machine.

A law is written once against an arithmetic backend ``xp`` (float64 on numpy, a tracer that
records it for the compiled float and fixed-point kernels and the C emitter) as two
functions (the diffrax pattern of explicit solver state)::

    init(xp, plant, y, ref_now, ref_next, p) -> (u, state)          # k = 0
    step(xp, plant, state, y, ref_now, ref_next, p) -> (u, state)   # k >= 1

* ``y``: the sample ``y_k = x(t_k)`` (plus noise), one value per plant state, as the
  law's ADC delivers it. Causality is the law's business: a law that may only use
  ``y_{k-1}`` keeps ``y_k`` in its state for the next step.
* ``ref_now``, ``ref_next``: the reference at ``t_k`` and ``t_{k+1}``,
  ``ref[j][c]`` = component ``c`` of the ``j``-th derivative ``z_d^(j)``, ``j = 0 ... 3``.
* ``p``: the law's runtime parameters by name (``p["k1"]``), one value per loop, from
  :meth:`DigitalController.params`.
* ``u``: ``U_k``, one value per plant input; ``state``: a tuple of values, the same signals
  at every step (in fixed point each must be a named signal: a cast or a measurement).

Every value a law computes that the board would store is named with
``xp.cast(value, "signal")``; constants are either parameters (runtime data) or
``xp.constant(value, "signal")`` (typed in fixed point). A law never branches on a value.
What it cannot write with ``xp`` (a solver, an adaptive quadrature, a map defined on numpy
arrays) it calls as an extern, ``xp.call(name, *args)`` (:mod:`sdtrack.ir.externs`): float64
on the numpy reference engine, or C where the extern has a C form.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError

MAX_GAIN = 1e12
"""The largest gain a law takes. A coefficient ``c_0 = w^r`` of the error dynamics places an
``r``-fold pole at ``w``: 1e12 is 1e4 rad/s at ``r = 3`` (the car), 1e6 rad/s at ``r = 2``,
far past any sample rate; gains near 1e300 made ``e^{A_d T}`` NaN."""


def gain_array(name: str, value: Any) -> np.ndarray:
    """A gain as a float array (scalar or batch-shaped), each in ``(0, MAX_GAIN]``."""
    from sdtrack.validation import finite_array

    try:
        arr = finite_array(name, value)
    except ParameterError:
        raise ParameterError(f"{name} must be a number in (0, {MAX_GAIN:g}] (or an array of "
                             f"them), got {value!r}") from None
    if np.any(arr <= 0) or np.any(arr > MAX_GAIN):
        raise ParameterError(f"{name} must be in (0, {MAX_GAIN:g}], got {value!r}")
    return arr


COMMON_SIGNALS = {
    "measurement": "the sample y_k = x(t_k), through the ADC",
    "reference": "z_d and its derivatives at t_k and t_{k+1}",
    "estimator": "a stage of the estimator R_q(y_{k-1}, U_{k-1}, T) (29)",
    "estimate": "the estimate x_hat_k = R_q(y_{k-1}, U_{k-1}, T) (29)",
    "timing": "the board's timestamps (docs/timing.md)",
    "model": "the plant model (1) inside the estimator (29)",
    "plant": "a plant parameter",
}
"""What the signals every law shares are (see :meth:`DigitalController.equation`)."""


class DigitalController(ABC):
    """A law evaluated once per period and held by the ZOH (see the module docstring).

    To add a law, subclass and give:

    ``name`` : str
        The ``controller`` column of ``metrics.csv``.
    ``param_names`` : tuple of str
        The names :meth:`params` returns, in a fixed order.
    :attr:`structure` : tuple
        Everything *other than parameter values* that changes the law's program (e.g. the
        estimator, a delay). Two controllers with equal structure must trace to the same
        program; the compiled kernel is shared between them.
    :meth:`params`
        The runtime parameters for a sample period, arrays broadcastable to the batch.
    :meth:`init`, :meth:`step`
        The state machine.
    ``requires`` : frozenset of str
        The plant capabilities the law needs (:data:`~sdtrack.model.plants.capabilities.
        CAPABILITIES`, e.g. ``{"xp_flag", "xp_beta"}``); ``docs/architecture.md`` tabulates
        them for the shipped laws.
    :meth:`supports`
        Refuse a plant the law is not written for, before any work: at least
        ``registry.require_plant(self, plant)`` (one message naming the missing capability).
    :meth:`gains`
        The batch-shaped arrays among the parameters (for the batch shape).
    ``equations`` : dict, optional
        Signal name (or the prefix before a ``.``) -> what it is, with its equation number;
        the comments of generated C (:mod:`sdtrack.deploy`) quote it.
    ``timing_inputs`` : tuple of str, optional
        The board's timestamps the law reads (``p["timing.<name>"]``,
        :data:`sdtrack.ir.columns.LAW_COLUMNS`).
    ``preview_width`` : int, optional
        Values of reference preview the law reads per step (even; ``p["preview"]``), which
        the run gives as rows after ``z_d'''`` from the law's ``preview_rows(refs,
        n_steps, period)`` (the predictive law's horizon).
    ``reads_saturation`` : bool, optional
        The run tells the law the actuator's limits, as parameters ``saturation.<j>`` (its
        :meth:`params` gives their default).
    """

    name: str
    param_names: tuple[str, ...]
    requires: frozenset[str] = frozenset()
    """The plant capabilities the law requires (:mod:`sdtrack.model.plants.capabilities`),
    checked by :func:`sdtrack.laws.registry.require_plant`."""
    equations: dict[str, str] = {}  # noqa: RUF012 - read-only class data

    def equation(self, signal: str) -> str:
        """What ``signal`` is, from :attr:`equations` (the longest matching prefix)."""
        parts = signal.split(".")
        for n in range(len(parts), 0, -1):
            hit = self.equations.get(".".join(parts[:n]))
            if hit is not None:
                return hit
        return COMMON_SIGNALS.get(parts[0], "intermediate")

    def counter_events(self, totals: dict[str, int]) -> list[str]:
        """The run's events for its nonzero status counters (``totals``: counter -> count over
        every loop; :data:`sdtrack.laws.status.COUNTERS`), one line each; a law whose externs
        count says more by overriding this."""
        from sdtrack.laws.status import COUNTERS

        return [f"{COUNTERS[name]}: {total}" for name, total in totals.items() if total]

    def signal_equation(self, signal: str, plant: Any = None) -> str:
        """:meth:`equation`, else what the plant's flatness maps say (``plant.equations``)."""
        found = self.equation(signal)
        if found == "intermediate" and plant is not None:
            found = getattr(plant, "equations", {}).get(signal.split(".")[0], found)
        return found

    @property
    @abstractmethod
    def structure(self) -> tuple:
        """What determines the traced program (not the numeric parameters)."""

    @abstractmethod
    def params(self, period: float) -> dict[str, np.ndarray]:
        """The runtime parameters by name, arrays broadcastable to the batch shape."""

    @abstractmethod
    def init(self, xp: Any, plant: Any, y: tuple, ref_now: tuple, ref_next: tuple,
             p: Any) -> tuple[tuple, tuple]:
        """``(U_0, state)`` from the first sample."""

    @abstractmethod
    def step(self, xp: Any, plant: Any, state: tuple, y: tuple, ref_now: tuple,
             ref_next: tuple, p: Any) -> tuple[tuple, tuple]:
        """``(U_k, state)`` at ``k >= 1``."""

    @abstractmethod
    def supports(self, plant: Any) -> None:
        """Raise :class:`~sdtrack.errors.ParameterError` naming the law and the plant if the
        law cannot control ``plant`` (checked before any work)."""

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The broadcast shape of the gains (``()`` for scalar gains)."""
        return np.broadcast_shapes(*(np.shape(g) for g in self.gains()))

    @abstractmethod
    def gains(self) -> tuple[np.ndarray, ...]: ...


class GeneralLaw(ABC):
    """A law of the general method of Section III (:mod:`sdtrack.laws.flat`) as the user
    configures it: on each plant it is one state machine of the one loop,
    :meth:`state_machine`. That is a law the tracer records to the end where the plant
    allows (:meth:`traced`), else the same law with its non-traceable part (the adaptive
    quadrature of (11), flatness maps defined on numpy arrays) an extern
    (:mod:`sdtrack.ir.externs`), run on the numpy reference engine in float64.
    """

    name: str
    requires: frozenset[str] = frozenset()
    """The plant capabilities the law requires in its extern form (none: every plant of
    (1))."""

    def supports(self, plant: Any) -> None:
        """Every plant of the class (1), i.e. every :class:`~sdtrack.model.plants.FlatPlant`."""
        from sdtrack.model.plants.base import FlatPlant

        if not isinstance(plant, FlatPlant):
            raise ParameterError(f"{type(self).__name__} needs a FlatPlant, got {plant!r}")
        from sdtrack.laws.registry import require_plant

        require_plant(self, plant)

    @abstractmethod
    def state_machine(self, plant: Any) -> DigitalController:
        """The state machine the loop runs on ``plant``: :meth:`traced`, else the law with
        externs."""

    def traced(self, plant: Any) -> DigitalController | None:
        """The same law as a state machine the tracer records to the end (no extern), or
        None (see :meth:`traced_refusal`)."""
        return None

    def traced_refusal(self, plant: Any) -> str | None:
        """Why :meth:`traced` gives None on ``plant`` (the option or the plant capability
        its traced form lacks), or None when it gives a law."""
        return f"{type(self).__name__} has no traced form"

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return ()
