"""One law, one step at a time: the loop's law and saturation for a caller that owns the loop.

:func:`sdtrack.run.simulate.simulate` runs a law over a whole horizon inside the one loop.
A controller on a robot (the ROS 2 node of :mod:`sdtrack.deploy.ros`) receives its samples
one by one instead: :class:`LawStepper` runs the *same* emitted ``law_init`` / ``law_step``
of the reference loop (:mod:`sdtrack.engine.codegen`, the module the reference engine runs,
one loop: ``B = 1``) and the loop's saturation (:func:`sdtrack.engine.array_math.clip`),
so each step gives the bits of the loop's step on the same sample, reference rows and timing
row. No law, estimator, limit or timing rule is written here.

What the loop does around the law is the caller's: the sample (and, for a lost one, the last
sample again: the loop's lost-sample rule), the reference at ``t_k`` and ``t_{k+1}``, and for
a law that reads timing leaves (the timestamp-aware SD law) the step's timing row
(:func:`timing_row`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.engine.array_math import clip
from sdtrack.engine.run import feed, kernel_module, parameter_matrix
from sdtrack.errors import ParameterError
from sdtrack.ir.columns import COLUMNS
from sdtrack.ir.program import LoopProgram, trace_loop
from sdtrack.laws.contract import DigitalController, GeneralLaw


@dataclass(frozen=True)
class StepInput:
    """What one step of the law is given (one loop).

    Attributes
    ----------
    y : array (n,)
        The sample as the law reads it (the last fresh one on a lost sample).
    ref_now, ref_next : array (4, m)
        ``[z_d, z_d', z_d'', z_d''']`` at ``t_k`` and ``t_{k+1}``.
    timing : array (len(COLUMNS),) or None
        The step's timing row, for a law that reads timing leaves.
    k : int or None
        The step's index: a law that previews its reference (the predictive law) reads row
        ``k`` of the stepper's preview.
    """

    y: np.ndarray
    ref_now: np.ndarray
    ref_next: np.ndarray
    timing: np.ndarray | None = None
    k: int | None = None


def timing_row(interval: float, remaining: float, fresh: bool, delay: float) -> np.ndarray:
    """A timing row (:data:`sdtrack.ir.columns.COLUMNS`) with the four columns a
    timestamp-aware law reads, as the board measures them.

    Parameters
    ----------
    interval : float
        Board time since the sample of the last step the law ran (s); ``T`` at ``k = 0``.
    remaining : float
        Board time from this sample to the next nominal instant, ``(k + 1) T - sigma_k`` (s).
    fresh : bool
        False for a lost (or rejected) sample: the law then reads the last one.
    delay : float
        Board time from the last step's sample to the write of its output (s); 0 at ``k = 0``.
    """
    row = np.zeros(len(COLUMNS))
    row[COLUMNS.index("interval")] = interval
    row[COLUMNS.index("remaining")] = remaining
    row[COLUMNS.index("fresh")] = 1.0 if fresh else 0.0
    row[COLUMNS.index("delay")] = delay
    row[COLUMNS.index("run")] = 1.0
    return row


def engine_law(controller: Any, plant: Any) -> DigitalController:
    """The law the loop runs for ``controller`` on ``plant`` (the general method's traced form
    where the plant allows it), or a :class:`ParameterError` saying why it cannot run one
    step at a time: a law whose externs have no C form (numpy functions, e.g. the general
    SD law's adaptive quadrature) is refused; the predictive law's solver is C."""
    from sdtrack.engine.run import c_refusal
    from sdtrack.ir.program import trace_loop

    controller.supports(plant)
    law = controller.state_machine(plant) if isinstance(controller, GeneralLaw) else controller
    if not isinstance(law, DigitalController):
        raise ParameterError(f"{type(controller).__name__} is not a digital law")
    if c_refusal(trace_loop(law, plant, fixed=False)) is not None:
        from sdtrack.laws.registry import traced_refusal

        why = traced_refusal(controller, plant) or "it is not traced on this plant"
        raise ParameterError(f"{type(controller).__name__} on the plant {plant.name!r} calls "
                             f"numpy functions (externs) in its step, which the node does "
                             f"not run one step at a time: {why}")
    return law


def _preview(program: LoopProgram, preview: Any) -> np.ndarray | None:
    """``preview`` checked against the law: rows of ``program.n_preview`` values for a law that
    previews its reference, None (and refused if given) for every other."""
    if not program.n_preview:
        if preview is not None:
            raise ParameterError("preview: this law does not preview its reference; give "
                                 "preview=None")
        return None
    try:
        rows = np.asarray(preview, dtype=float) if preview is not None else np.zeros((0, 0))
    except (TypeError, ValueError):
        rows = np.zeros((0, 0))
    if rows.ndim == 3 and rows.shape[0] == 1:  # preview_rows of one reference
        rows = rows[0]
    if rows.ndim == 2 and len(rows) and not np.all(np.isfinite(rows)):
        raise ParameterError("preview: every value must be finite (the reference's)")
    if rows.ndim != 2 or rows.shape[1] != program.n_preview or not len(rows):
        raise ParameterError(f"preview: this law reads {program.n_preview} values of reference "
                             f"preview per step: give its rows (N + 1, {program.n_preview}) "
                             f"(law.preview_rows), got shape {rows.shape}")
    return np.ascontiguousarray(rows)


def _limits(input_limits: Any, p: int) -> np.ndarray:
    """``input_limits`` as ``p`` limits (None: none, inf), or a :class:`ParameterError`."""
    if input_limits is None:
        return np.full(p, np.inf)
    try:
        lim = np.asarray(input_limits, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        lim = np.zeros(0)
    if lim.shape != (p,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
        raise ParameterError(f"input_limits must be {p} numbers > 0 (inf for none), got "
                             f"{input_limits!r}")
    return lim


class LawStepper:
    """The loop's law and saturation, one step at a time, for one loop in float64.

    Parameters
    ----------
    controller : DigitalController
        A law as :func:`~sdtrack.run.simulate.simulate` takes it (SD, timestamp-aware SD,
        CT+Hold, the steering and general-method laws where traced, the predictive law with
        its ``preview``).
    plant : FlatSystem
        The plant the law is for.
    period : float
        Sample period ``T`` (s).
    input_limits : sequence of float, optional
        Actuator saturation ``|U_j| <= L_j`` as the loop applies it (None: none).
    preview : array (N + 1, preview_width), optional
        For a law that previews its reference (``preview_width``, the predictive law): its
        per-step rows (:meth:`~sdtrack.laws.predictive.PredictiveSD.preview_rows` of the
        run's reference), row ``k`` read at step ``StepInput.k``.

    Notes
    -----
    ``step`` returns the input the loop writes (``clip(U_k, -L, L)``); the law keeps its own
    unsaturated ``U_k`` in its state, as in the loop (a law told the limits,
    ``reads_saturation``, is given them as in ``simulate()``). The status counters its
    externs count (:data:`sdtrack.laws.status.COUNTERS`) add up in :attr:`counters`.
    """

    def __init__(self, controller: Any, plant: Any, period: float,
                 input_limits: Any = None, preview: Any = None) -> None:
        from sdtrack.validation import positive_finite

        self.period = positive_finite("period", period)
        self.plant = plant
        self.law = engine_law(controller, plant)
        self.program: LoopProgram = trace_loop(self.law, plant, fixed=False)
        self._module = kernel_module(self.program, "numpy")
        self._limits = _limits(input_limits, self.program.n_inputs)
        self._preview = _preview(self.program, preview)
        self._feed = feed(self.program, None, np.zeros((1, 2, 4, 2)), self._params(self.law),
                          np.zeros((1, 0), dtype=np.int64))
        self._c = np.ascontiguousarray(self._feed.params.T)
        self._cnt = np.zeros((len(self.program.signals) + len(self.program.counters), 1),
                             dtype=np.int64)
        self._state: Any = None
        self.steps = 0

    def _params(self, law: Any) -> np.ndarray:
        from sdtrack.run.simulate import law_parameters

        return parameter_matrix(self.program,
                                law_parameters(law, self.period, self._limits[None], ()), ())

    @property
    def counters(self) -> dict[str, int]:
        """The status counters of the law's externs, summed over the steps so far."""
        n_sig = len(self.program.signals)
        return {c: int(self._cnt[n_sig + j].sum()) for j, c in enumerate(self.program.counters)}

    def _rows(self, inp: StepInput) -> tuple[np.ndarray, np.ndarray]:
        """The reference rows of the step: ``ref_now`` (with the preview's row ``k`` after it,
        for a law that reads one) and ``ref_next``, as ``(rows, 2)`` arrays."""
        now = np.asarray(inp.ref_now, dtype=float)
        nxt = np.asarray(inp.ref_next, dtype=float)
        if now.shape != (4, 2) or nxt.shape != (4, 2):
            raise ParameterError(f"ref_now and ref_next must be (4, 2) arrays (z_d and its "
                                 f"three derivatives, by component), got shapes {now.shape} "
                                 f"and {nxt.shape}")
        if self._preview is None:
            return now, nxt
        k = inp.k
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not (
                0 <= k < len(self._preview)):
            raise ParameterError(f"this law previews its reference: give the step's index k "
                                 f"in [0, {len(self._preview) - 1}], got {k!r}")
        pv = self._preview[int(k)].reshape(-1, now.shape[-1])
        return np.concatenate([now, pv]), np.concatenate([nxt, np.zeros_like(pv)])

    @property
    def timed(self) -> bool:
        """True for a law that reads the step's timing row (the timestamp-aware SD law)."""
        return bool(self.program.timing_leaves)

    @property
    def n_inputs(self) -> int:
        return self.program.n_inputs

    def reset(self) -> None:
        """Forget the law's state and counts: the next step is ``k = 0`` (``law_init``)."""
        self._state = None
        self._cnt[:] = 0
        self.steps = 0

    def step(self, inp: StepInput) -> np.ndarray:
        """One step of the law: ``law_init`` at ``k = 0``, ``law_step`` after; returns the
        saturated input ``(p,)`` the loop applies."""
        n = self.program.n_states
        y = np.asarray(inp.y, dtype=float).reshape(-1)
        if y.shape != (n,):
            raise ParameterError(f"y must have {n} values (the plant's states), got shape "
                                 f"{np.shape(inp.y)}")
        ys = tuple(np.array([v]) for v in y)
        now, nxt = self._rows(inp)
        rk, rk1 = now[..., None], nxt[..., None]
        extra: tuple = ()
        if self.timed:
            if inp.timing is None:
                raise ParameterError("this law reads the board's timing: give the step's "
                                     "timing row (sdtrack.run.stepper.timing_row)")
            extra = (np.asarray(inp.timing, dtype=float)[:, None],)
        m, f = self._module, self._feed
        with np.errstate(all="ignore"):
            if self._state is None:
                u, s = m.law_init(ys, rk, rk1, self._c, f.p_init, self._cnt, *extra)
            else:
                u, s = m.law_step(self._state, ys, rk, rk1, self._c, f.p_step, self._cnt,
                                  *extra)
            out = np.array([float(np.asarray(clip(u[j] * f.out_scale[j], self._limits[j]))
                                  .reshape(-1)[0]) for j in range(len(u))])
        self._state = s
        self.steps += 1
        return out

    def set_law(self, controller: Any) -> None:
        """Take the runtime parameters (gains) of ``controller``, a law of the same structure
        (the same program): the law's state is kept."""
        law = engine_law(controller, self.plant)
        program = trace_loop(law, self.plant, fixed=False)
        if program is not self.program:
            raise ParameterError("the new law is another program (estimator, delay or "
                                 "timestamps changed): restart the controller to change it")
        self.law = law
        self._c = np.ascontiguousarray(self._params(law).T)

    def set_limits(self, input_limits: Any) -> None:
        """New actuator limits (as in the constructor; a law told them is told the new
        ones)."""
        self._limits = _limits(input_limits, self.n_inputs)
        self._c = np.ascontiguousarray(self._params(self.law).T)
