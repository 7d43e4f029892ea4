"""The predictive law one step at a time, through its one C implementation.

The multistep predictive law (:class:`~sdtrack.laws.predictive.PredictiveSD`) exists only as
C: ``engine/c/predictive.c``, whose ``plan_start``/``plan_step`` are the one loop's
``law_init``/``law_step``. :class:`PredictiveStepper` compiles that file unchanged with a
small wrapper (``predictive_step.c`` beside this module: it includes it and calls the law's
own step for one loop) and feeds it what :func:`sdtrack.engine.predictive_run.run_predictive`
feeds the loop: the reference preview, the per-loop constants and the actuator's limits. It
has :class:`~sdtrack.run.stepper.LawStepper`'s interface; it needs each step's index ``k``
(the preview is read from ``t_k``) and a timing row (the law reads whether the sample is
fresh).
"""

from __future__ import annotations

import ctypes
from importlib import resources
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.run.stepper import StepInput, _limits

WRAPPER = "predictive_step.c"
_LIB: dict[str, Any] = {}


def library() -> Any:
    """The law's C with the wrapper, compiled once into the kernel cache (the flags of the
    simulation's predictive loop: the same bits)."""
    lib = _LIB.get("lib")
    if lib is not None:
        return lib
    from sdtrack.engine import c_predictive
    from sdtrack.engine.c_build import build, native_target, packaged_source

    names = ("predictive.c", "predictive_solver.c", "loop.h", "loop.c", "loop_export.c")
    files = {WRAPPER: resources.files("sdtrack.deploy.ros").joinpath(WRAPPER)
             .read_text(encoding="utf-8"), **{n: packaged_source(n) for n in names}}
    key = "\n".join(files[n] for n in (WRAPPER, *names)) + native_target()
    lib = ctypes.CDLL(str(build(files, WRAPPER, key, c_predictive.FLAGS)))
    lib.sdtrack_pstep_state_size.restype = ctypes.c_int64
    lib.sdtrack_pstep.argtypes = [ctypes.c_void_p] * 5 + [ctypes.c_int64, ctypes.c_void_p]
    lib.sdtrack_pstep.restype = ctypes.c_int64
    lib.sdtrack_pstep_free.argtypes = [ctypes.c_void_p]
    lib.sdtrack_pstep_free.restype = None
    _LIB["lib"] = lib
    return lib


class PredictiveStepper:
    """The predictive law and the loop's saturation, one step at a time, for one loop.

    Parameters
    ----------
    law : PredictiveSD
    plant : FlatSystem
        The unicycle (the law refuses another plant).
    period : float
        Sample period ``T`` (s).
    reference : Reference
        The reference the law previews (``H`` periods past each ``t_k``).
    n_steps : int
        The run's horizon ``N`` (the preview is laid out up to ``N + H`` periods).
    x0 : array (4,)
        The initial state (the law refuses a start below its speed floor).
    input_limits : sequence of float, optional
        The actuator's limits (the law knows them, and the loop clips to them).

    Raises
    ------
    ParameterError
        No C compiler, or what the law refuses (the plant, the horizon, the speed floor).
    """

    timed = True  # the law reads the step's fresh flag (lost_samples = "predict")

    def __init__(self, law: Any, plant: Any, period: float, reference: Any, n_steps: int,
                 x0: Any, input_limits: Any = None) -> None:
        from sdtrack.engine import c_predictive
        from sdtrack.engine import zoh_series as zs
        from sdtrack.engine.predictive_run import c_required
        from sdtrack.laws.predictive import check_speed_bound
        from sdtrack.validation import positive_finite

        problem = c_required()
        if problem:
            raise ParameterError(problem)
        self.period = positive_finite("period", period)
        law.supports(plant)
        law.check_run(int(n_steps), np.asarray(x0, dtype=float))
        check_speed_bound(reference, law.v_min, n_steps * period)
        self.law, self.plant, self.n_steps = law, plant, int(n_steps)
        self.n_inputs = 2
        self._limits = _limits(input_limits, 2)
        # the loop's inputs, as run_predictive lays them out for one reference
        self._zref = law.reference_positions([reference], n_steps, period)
        tv = np.arange(n_steps + law.horizon + 1) * period
        dz = reference.derivatives(tv)[:, 1, :]
        self._zvel = np.ascontiguousarray((dz[:, 0] + 1j * dz[:, 1])[None])
        r0 = reference.derivatives(np.array([0.0, period]))
        self._ref0 = np.ascontiguousarray(np.stack([r0[0, 0], r0[0, 1], r0[1, 1]])[None])
        self._coef = c_predictive._coefficients()
        self._lib = library()
        self._ctx = c_predictive.RunContext(
            self._zref.ctypes.data, self._zvel.ctypes.data, self._ref0.ctypes.data,
            self._coef.ctypes.data, 1, self._zref.shape[1], self._zvel.shape[1],
            float(period), float(law.terminal), float(law.damping),
            float(law.effort * (period * period / 2) ** 2), float(zs.MAX_DV),
            float(zs.MAX_DTH), int(law.points), int(law.horizon), int(law.iterations),
            int(law.first_iterations), int(law.qp_passes or 0),
            int(law.lost_samples == "predict"))
        self._par = self._parameters(law)
        self._state = ctypes.create_string_buffer(int(self._lib.sdtrack_pstep_state_size()))
        self._started = False
        self.steps = 0
        self.qp_capped = 0

    def _parameters(self, law: Any) -> np.ndarray:
        plan = law.plan_rows(self.period, (1,))[0]
        return np.ascontiguousarray(np.concatenate([plan, self._limits]), dtype=float)

    def step(self, inp: StepInput) -> np.ndarray:
        """Step ``inp.k`` of the law (0 starts it); returns the saturated input ``(2,)``."""
        if inp.k is None or not 0 <= inp.k < self.n_steps:
            raise ParameterError(f"the predictive law needs the step's index k in "
                                 f"[0, {self.n_steps - 1}] (its preview), got {inp.k!r}")
        if inp.timing is None:
            raise ParameterError("the predictive law reads the step's timing row "
                                 "(sdtrack.run.stepper.timing_row)")
        y = np.ascontiguousarray(inp.y, dtype=float).reshape(4)
        ti = np.ascontiguousarray(inp.timing, dtype=float)
        u = np.zeros(2)
        k = 0 if not self._started else int(inp.k)
        capped = self._lib.sdtrack_pstep(ctypes.addressof(self._state), y.ctypes.data,
                                         self._par.ctypes.data, ti.ctypes.data,
                                         ctypes.addressof(self._ctx), k, u.ctypes.data)
        if capped < 0:
            raise MemoryError("the predictive law could not allocate its work arrays")
        self._started = True
        self.qp_capped += int(capped)
        self.steps += 1
        return np.minimum(np.maximum(u, -self._limits), self._limits)

    def reset(self) -> None:
        """Forget the law's state: the next step starts it again."""
        if self._started:
            self._lib.sdtrack_pstep_free(ctypes.addressof(self._state))
        self._started = False
        self.steps = 0

    def set_law(self, law: Any) -> None:
        """New gains (and limits of the law) from ``law``, a law with the same horizon and
        options: the plan is kept."""
        same = ("horizon", "points", "iterations", "first_iterations", "lost_samples",
                "qp_passes")
        if any(getattr(law, a) != getattr(self.law, a) for a in same):
            raise ParameterError("the new law has another horizon or options: restart the "
                                 "controller to change them")
        self.law = law
        self._par = self._parameters(law)

    def set_limits(self, input_limits: Any) -> None:
        """New actuator limits (the loop's saturation, and what the law is told)."""
        self._limits = _limits(input_limits, 2)
        self._par = self._parameters(self.law)

    def __del__(self) -> None:
        try:
            self.reset()
        except Exception:  # interpreter shutdown: the process frees it
            pass
