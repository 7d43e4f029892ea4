"""A traced law one step at a time in C: the C engine's kernel of its program, per step.

:class:`CompiledLawStepper` is :class:`~sdtrack.run.stepper.LawStepper` on the C engine: it
compiles the law's kernel as the C engine writes it
(:func:`sdtrack.engine.c_lanes.kernel_source`, unchanged) with a small wrapper
(``law_step.c`` beside this module) that calls its one-lane ``law_init``/``law_step`` and the
loop's saturation for one loop. The C engine gives the reference loop's bits, so both
steppers give the same inputs; this one takes microseconds instead of the Python module's
fraction of a millisecond. :func:`law_stepper` chooses as the engines are chosen: C where a
compiler works (unless ``$SDTRACK_ENGINE=numpy``), else the Python module.
"""

from __future__ import annotations

import ctypes
import os
from importlib import resources
from typing import Any

import numpy as np

from sdtrack.run.stepper import LawStepper, StepInput, timing_row

WRAPPER = "law_step.c"


def _library(program: Any) -> Any:
    lib = program.modules.get("ros-step")
    if lib is not None:
        return lib
    from sdtrack.engine.c_build import build, native_target, packaged_source
    from sdtrack.engine.c_lanes import LOOP_FILES, flags_for, kernel_libraries, kernel_source

    source = kernel_source(program)
    files = {WRAPPER: resources.files("sdtrack.deploy.ros").joinpath(WRAPPER)
             .read_text(encoding="utf-8"), "kernel.c": source,
             **{n: packaged_source(n) for n in LOOP_FILES}}
    lib = ctypes.CDLL(str(build(files, WRAPPER, "".join(files.values()) + native_target(),
                                flags_for(source), kernel_libraries(program))))
    lib.sdtrack_law_state_size.restype = ctypes.c_int64
    lib.sdtrack_law_step.argtypes = [ctypes.c_void_p] * 7 + [ctypes.c_int64, ctypes.c_void_p,
                                                              ctypes.c_void_p]
    lib.sdtrack_law_step.restype = None
    program.modules["ros-step"] = lib
    return lib


class CompiledLawStepper(LawStepper):
    """:class:`~sdtrack.run.stepper.LawStepper` on the C engine (the same parameters)."""

    def __init__(self, controller: Any, plant: Any, period: float,
                 input_limits: Any = None, preview: Any = None) -> None:
        super().__init__(controller, plant, period, input_limits, preview)
        self._lib = _library(self.program)
        self._cstate = ctypes.create_string_buffer(int(self._lib.sdtrack_law_state_size()))
        self._no_timing = timing_row(self.period, self.period, True, 0.0)
        self._row = np.zeros(self._cnt.shape[0], dtype=np.int64)  # one step's counts

    def step(self, inp: StepInput) -> np.ndarray:
        """One step of the law (``law_init`` at ``k = 0``); the saturated input ``(p,)``."""
        from sdtrack.errors import ParameterError

        y = np.ascontiguousarray(inp.y, dtype=float).reshape(-1)
        if y.shape != (self.program.n_states,):
            raise ParameterError(f"y must have {self.program.n_states} values (the plant's "
                                 f"states), got shape {np.shape(inp.y)}")
        if self.timed and inp.timing is None:
            raise ParameterError("this law reads the board's timing: give the step's "
                                 "timing row (sdtrack.run.stepper.timing_row)")
        now, nxt = self._rows(inp)
        rk = np.ascontiguousarray(now, dtype=float).reshape(-1)
        rk1 = np.ascontiguousarray(nxt, dtype=float).reshape(-1)
        ti = np.ascontiguousarray(self._no_timing if inp.timing is None else inp.timing,
                                  dtype=float)
        par = np.ascontiguousarray(self._c[:, 0])
        lim = np.ascontiguousarray(self._limits)
        u = np.empty(self.program.n_inputs)
        self._lib.sdtrack_law_step(ctypes.addressof(self._cstate), y.ctypes.data,
                                   rk.ctypes.data, rk1.ctypes.data, par.ctypes.data,
                                   ti.ctypes.data, lim.ctypes.data, 0 if self.steps == 0 else 1,
                                   u.ctypes.data, self._row.ctypes.data)
        self._cnt[:, 0] += self._row
        self._row[:] = 0
        self.steps += 1
        return u

    def reset(self) -> None:
        """Forget the law's state: the next step is ``k = 0`` (``law_init``)."""
        super().reset()


def law_stepper(controller: Any, plant: Any, period: float, input_limits: Any = None,
                preview: Any = None) -> Any:
    """The law one step at a time on the engine ``simulate()`` would choose: C where a
    compiler works (the kernel of :class:`CompiledLawStepper`), else (or with
    ``$SDTRACK_ENGINE=numpy``) the reference loop's module (:class:`LawStepper`).
    ``preview``: a previewing law's rows (:class:`~sdtrack.run.stepper.LawStepper`)."""
    from sdtrack.engine.c_build import ENGINE_VAR, auto_engine
    from sdtrack.engine.compiler import ToolchainError

    if os.environ.get(ENGINE_VAR, "") != "numpy" and auto_engine() == "c":
        try:
            return CompiledLawStepper(controller, plant, period, input_limits, preview)
        except (ToolchainError, OSError):
            if os.environ.get(ENGINE_VAR, "") == "c":
                raise
    return LawStepper(controller, plant, period, input_limits, preview)
