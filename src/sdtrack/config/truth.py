"""The ``[truth]`` table of scenario files (``[base.truth]`` in sweep files): the vehicle
apart from the law's model (:mod:`sdtrack.model.truth`), validated at the boundary.

Example (``examples/truth_observer.toml`` has a biased one)::

    [truth]                # the scenario's plant, perturbed; the law keeps its model
    lag = 0.01             # first-order actuators on every input, tau = 10 ms (or by input:
                           # lag = {u1 = 0.01, u2 = 0.02})
    bias = {x4 = 0.5}      # x4' = u2 + 0.5 (a turn-rate bias), by state name
    drag = {x3 = 10.0}     # x3' = u1 - x3 / 10 s, by state name
    initial = {u1_act = 0.0}   # the actuator states' initial values (default 0)

Names are the plant's state and input names; every time constant is > 0 seconds.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(strict=True, ge=-1e9, le=1e9, allow_inf_nan=False)]
Seconds = Annotated[float, Field(strict=True, gt=0, le=1e9, allow_inf_nan=False)]


class TruthConfig(BaseModel):
    """The perturbations of :func:`sdtrack.model.truth.perturb`, as a file gives them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    bias: dict[str, Finite] = Field(default_factory=dict,
                                    description="x_j' += value, by state name")
    drag: dict[str, Seconds] = Field(default_factory=dict,
                                     description="x_j' -= x_j / tau (s), by state name")
    lag: Seconds | dict[str, Seconds] | None = Field(
        None, description="first-order actuator time constant (s), one or by input name")
    initial: dict[str, Finite] = Field(default_factory=dict,
                                       description="initial actuator states, by name")

    def build(self, model: Any):
        """The truth on ``model`` (raises :class:`~sdtrack.errors.ParameterError` naming an
        unknown state or input)."""
        from sdtrack.errors import ParameterError
        from sdtrack.model.truth import perturb

        try:
            return perturb(model, bias=self.bias or None, drag=self.drag or None,
                           lag=self.lag, initial=self.initial or None)
        except ParameterError as err:
            raise ParameterError(f"truth.{err}") from None
