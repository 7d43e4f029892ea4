"""The ``[truth]`` table of scenario files (``[base.truth]`` in sweep files): the vehicle
apart from the law's model (:mod:`sdtrack.model.truth`), validated at the boundary.

Example (``examples/truth_observer.toml`` has a biased one)::

    [truth]                # the scenario's plant, perturbed; the law keeps its model
    lag = 0.01             # first-order actuators on every input, tau = 10 ms (or by input:
                           # lag = {u1 = 0.01, u2 = 0.02})
    bias = {x4 = 0.5}      # x4' = u2 + 0.5 (a turn-rate bias), by state name
    drag = {x3 = 10.0}     # x3' = u1 - x3 / 10 s, by state name
    initial = {u1_act = 0.0}   # the actuator and applied-input states' initial values
                               # (default 0)
    gain = {u1 = -0.1}     # the vehicle applies 0.9 u1 (a gain error e > -1), by input name
    input_bias = {u2 = 0.02}   # ... and u2 + 0.02 (the input's units), by input name
    parameters = {}        # model parameter errors: the plant's dataclass fields changed
                           # (the car: parameters = {wheelbase = 2.8})
    measurement_bias = {x4 = 0.01}   # the law samples y4 = x4 + 0.01, by model state
    rate_limit = {u1 = 1e4}    # the applied u1 (state u1_applied) moves at <= 1e4 m/s^3
    dead_time = 0.045          # the vehicle acts on the input applied 45 ms earlier

    [truth.disturbance.x3]     # x3' += d(t), t the loop's time (s), the sum of:
    constant = 0.5
    sine = {amplitude = 1.0, frequency = 0.5, phase = 0.0}  # 1.0 sin(2 pi 0.5 t), Hz, rad
    gust = {rms = 0.3, band = [0.1, 2.0], seed = 7, components = 16}

(``sine`` may be a list of such tables.) Names are the plant's state and input names and its
dataclass fields; every time constant is > 0 seconds, every frequency > 0 Hz.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(strict=True, ge=-1e9, le=1e9, allow_inf_nan=False)]
Seconds = Annotated[float, Field(strict=True, gt=0, le=1e9, allow_inf_nan=False)]
Hertz = Annotated[float, Field(strict=True, gt=0, le=1e9, allow_inf_nan=False)]
PerSecond = Annotated[float, Field(strict=True, gt=0, le=1e9, allow_inf_nan=False)]
GainError = Annotated[float, Field(strict=True, gt=-1, le=1e9, allow_inf_nan=False)]


class SineConfig(BaseModel):
    """``amplitude * sin(2 pi frequency t + phase)`` on a state's derivative."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    amplitude: Finite = Field(description="state units per second")
    frequency: Hertz = Field(description="Hz, > 0")
    phase: Finite = Field(0.0, description="rad")


class GustConfig(BaseModel):
    """A seeded random gust (:func:`sdtrack.model.truth.gust_components`): a flat one-sided
    spectrum ``rms^2 / (f_hi - f_lo)`` on ``band``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rms: Annotated[float, Field(strict=True, ge=0, le=1e9, allow_inf_nan=False)] = Field(
        description="root mean square, state units per second")
    band: tuple[Hertz, Hertz] = Field(description="[f_lo, f_hi] (Hz), 0 < f_lo < f_hi")
    seed: Annotated[int, Field(strict=True, ge=0)] = 0
    components: Annotated[int, Field(strict=True, ge=1, le=256)] = 16


class DisturbanceConfig(BaseModel):
    """The additive disturbance ``d(t)`` on one state's derivative: the sum of its parts."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    constant: Finite | None = None
    sine: SineConfig | list[SineConfig] | None = None
    gust: GustConfig | None = None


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
    gain: dict[str, GainError] = Field(
        default_factory=dict, description="input gain error e > -1: (1 + e) u, by input name")
    input_bias: dict[str, Finite] = Field(
        default_factory=dict, description="input offset c: (1 + e) u + c, by input name")
    parameters: dict[str, Finite | list[Finite]] = Field(
        default_factory=dict, description="the plant's dataclass fields changed")
    disturbance: dict[str, DisturbanceConfig] = Field(
        default_factory=dict, description="x_j' += d_j(t), by state name")
    measurement_bias: dict[str, Finite] = Field(
        default_factory=dict, description="y_j = x_j + b_j, by model state name")
    rate_limit: dict[str, PerSecond] = Field(
        default_factory=dict, description="|w_i'| <= r_i (input units / s), by input name")
    dead_time: Seconds | None = Field(
        None, description="input dead time d (s), < t_end: the vehicle acts on u(t - d)")

    def build(self, model: Any):
        """The truth on ``model`` (raises :class:`~sdtrack.errors.ParameterError` naming an
        unknown state, input or field)."""
        from sdtrack.errors import ParameterError
        from sdtrack.model.truth import perturb

        disturbance = {s: d.model_dump(exclude_none=True) for s, d in self.disturbance.items()}
        try:
            return perturb(model, bias=self.bias or None, drag=self.drag or None,
                           lag=self.lag, initial=self.initial or None,
                           gain=self.gain or None, input_bias=self.input_bias or None,
                           parameters=self.parameters or None,
                           disturbance=disturbance or None,
                           measurement_bias=self.measurement_bias or None,
                           rate_limit=self.rate_limit or None,
                           dead_time=self.dead_time)
        except ParameterError as err:
            raise ParameterError(f"truth.{err}") from None
