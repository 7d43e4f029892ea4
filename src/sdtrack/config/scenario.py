"""Scenario files: one closed-loop simulation described in TOML, validated at the boundary.

Example (``examples/paper.toml``)::

    name = "paper"
    plant = "unicycle"
    period = 0.03          # s
    t_end = 3.99           # s, a multiple of period
    initial_error = [10.0, 2.0]

    [controller]
    kind = "sd"            # "sd" | "cthold" | "ct" | "predictive" (horizon, points, iterations,
                           # qp_passes)
                           # | "sd_steer" (constraint-aware steering within [limits])
    estimator = "rk4"      # sd only: rk1..rk5 | exact | ideal
    k1 = 14.0
    k2 = 100.0

    [reference]
    type = "sinusoid"
    amplitude = [50.0, 0.0]
    frequency = [2.0, 0.0]
    velocity = [0.0, 1.0]

    [timing]               # optional: the board's timing faults (sdtrack.config.timing)
    jitter_fraction = 0.1

    [truth]                # optional: the vehicle apart from the law's model
    lag = 0.01             # (sdtrack.config.truth)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
)

from sdtrack.config.timing import TimingConfig
from sdtrack.config.truth import TruthConfig
from sdtrack.errors import ConfigError, ParameterError, SdtrackError
from sdtrack.laws.contract import MAX_GAIN
from sdtrack.model.estimators import ESTIMATOR_NAMES, EXACT_IN_FLOAT64_ONLY
from sdtrack.validation import bool_input, integer_input, name_field

LARGEST = 1e9
"""The largest magnitude a scenario's number may have (a position of a million km, a rate
of 1e9 rad/s): beyond it, the squares and cubes the laws form can overflow to inf."""
Finite = Annotated[float, Field(strict=True, ge=-LARGEST, le=LARGEST, allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(strict=True, gt=0, le=LARGEST, allow_inf_nan=False)]
Gain = Annotated[float, Field(strict=True, gt=0, le=MAX_GAIN, allow_inf_nan=False)]
Pair = tuple[Finite, Finite]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SinusoidConfig(_Model):
    type: Literal["sinusoid"]
    amplitude: Pair = (50.0, 0.0)
    frequency: Pair = (2.0, 0.0)
    phase: Pair = (0.0, 0.0)
    velocity: Pair = (0.0, 1.0)
    offset: Pair = (0.0, 0.0)


class CircleConfig(_Model):
    type: Literal["circle"]
    radius: PositiveFinite = 20.0
    angular_rate: Finite = 0.5
    center: Pair = (0.0, 0.0)
    phase: Finite = 0.0


class FigureEightConfig(_Model):
    type: Literal["figure_eight"]
    size: PositiveFinite = 20.0
    angular_rate: Finite = 0.4
    center: Pair = (0.0, 0.0)
    phase: Finite = 0.0


class SplineConfig(_Model):
    type: Literal["spline"]
    times: list[Finite] = Field(min_length=3)
    waypoints: list[Pair] = Field(min_length=3)
    start_velocity: Pair | None = None
    end_velocity: Pair | None = None


ReferenceConfig = Annotated[
    SinusoidConfig | CircleConfig | FigureEightConfig | SplineConfig, Field(discriminator="type")
]


class LimitsConfig(_Model):
    """Actuator limits ``|u_1| <= u1``, ``|u_2| <= u2`` (every digital law is saturated; the
    predictive and steering laws plan within them) and their ``V >= v_min``."""

    u1: Annotated[float, Field(strict=True, gt=0)] = float("inf")
    u2: Annotated[float, Field(strict=True, gt=0)] = float("inf")
    v_min: Finite | None = None


class ControllerConfig(_Model):
    kind: Literal["sd", "cthold", "ct", "predictive", "sd_steer"] = "sd"
    horizon: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=64)] = 10
    points: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=16)] = 4
    iterations: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=50)] = 3
    qp_passes: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=10_000)] | None = (
        Field(None, description="predictive: the most active-set passes per subproblem "
              "(default 4 * 2H + 4)"))
    estimator: str = "rk4"
    delay: Annotated[int, BeforeValidator(integer_input), Field(ge=0, le=64)] = 1
    k1: Gain = 14.0
    k2: Gain = 100.0
    gains: list[Gain] | None = Field(
        None, min_length=1, description="(c_0 ... c_{r-1}) of the error dynamics, for plants "
        "other than the unicycle (default: (k2, k1) for r = 2)")
    nodes: Annotated[int, Field(ge=2, le=200, strict=True)] | None = Field(
        None, description="sd, general law: a fixed Gauss-Legendre rule with this many nodes "
        "for the averaging (11) instead of the adaptive one; on the curvature unicycle the "
        "law is then compiled and available in fixed point")
    timestamps: Annotated[bool, BeforeValidator(bool_input)] = Field(
        False, description="sd: use the board's timestamps")
    lost_samples: Literal["stale", "predict"] | None = Field(
        None, description="sd and predictive: on a lost sample read the stale one, or "
        "predict from the estimate (default: predict with timestamps, else stale)")
    observer: Literal["constant", "ramp"] | None = Field(
        None, description="sd on the unicycle: the causal input-disturbance observer "
        "(sdtrack.laws.observer)")
    observer_gain: (Annotated[float, Field(strict=True, gt=0, le=1, allow_inf_nan=False)]
                    | list[Annotated[float, Field(strict=True, gt=0, le=1,
                                                  allow_inf_nan=False)]]) = Field(
        1.0, description="the observer's gain in (0, 1], one or one per input")

    @field_validator("nodes", mode="before")
    @classmethod
    def _nodes_range(cls, v: Any) -> Any:
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)
                              or not 2 <= v <= 200):
            raise ValueError(f"must be an integer in [2, 200] (Gauss-Legendre nodes), got {v!r}")
        return v

    @field_validator("estimator")
    @classmethod
    def _known_estimator(cls, v: str) -> str:
        if v.lower() not in ESTIMATOR_NAMES:
            raise ValueError(f"must be one of {list(ESTIMATOR_NAMES)}, got {v!r}")
        return v.lower()


class Scenario(_Model):
    """A validated scenario: plant, reference, controller, period, horizon, initial error."""

    name: Annotated[str, AfterValidator(name_field)] = "scenario"
    plant: str = Field("unicycle", description="unicycle, curvature_unicycle, car, "
                       "unicycle_lag, or module:Class / file.py:Class")
    plant_parameters: dict[str, Annotated[int, Field(strict=True)] | Finite
                           | list[Finite]] | None = Field(
        None, description="the plant's parameters by name (unicycle_lag: tau, s, one or one "
        "per input; car: wheelbase); actuator_lag (s, > 0): first-order actuators on any "
        "plant's inputs")
    period: PositiveFinite = Field(description="sample period T (s); output grid for ct")
    t_end: PositiveFinite = Field(description="horizon (s), a multiple of period")
    initial_error: Pair = (0.0, 0.0)
    initial_state: tuple[Finite, Finite, Finite, Finite] | None = None
    steady_state_from: Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)] = 2.0
    controller: ControllerConfig = ControllerConfig()
    limits: LimitsConfig | None = None
    reference: ReferenceConfig = SinusoidConfig(type="sinusoid")
    arithmetic: Literal["float64", "fixed"] = "float64"
    word_length: Annotated[int, BeforeValidator(integer_input), Field(ge=2, le=32)] | None = None
    type_table: str | None = Field(None, description="type table TOML, relative to the file")
    margin: Annotated[float, Field(strict=True, ge=1, allow_inf_nan=False)] = 2.0
    cordic_iterations: Annotated[int, BeforeValidator(integer_input),
                                 Field(ge=1, le=40)] | None = None
    on_overflow: Literal["count", "error"] = "count"
    timing: TimingConfig | None = None
    truth: TruthConfig | None = None

    @field_validator("plant")
    @classmethod
    def _known_plant(cls, v: str) -> str:
        from sdtrack.model.plants import PLANTS

        if v not in PLANTS and ":" not in v:
            raise ValueError(f"plant must be one of {sorted(PLANTS)} or 'module:Class' / "
                             f"'file.py:Class', got {v!r}")
        return v

    def model_post_init(self, __context: Any) -> None:
        from sdtrack.laws.registry import refusal

        kind = self.controller.kind
        law = "sd_ts" if kind == "sd" and self.controller.timestamps else kind
        for feature, asked in (("fixed", self.arithmetic == "fixed"),
                               ("limits", self.limits is not None),
                               ("timing", self.timing is not None),
                               ("truth", self.truth is not None)):
            message = refusal(law, feature) if asked else None
            if message is not None:
                raise ValueError(message)
        if self.limits is not None:
            if self.limits.v_min is not None and kind not in ("predictive", "sd_steer"):
                raise ValueError("limits.v_min is kept by kind = 'predictive' or 'sd_steer' "
                                 "only (the other laws saturate their inputs and cannot keep "
                                 "a speed bound)")
        if self.arithmetic == "fixed":
            if self.controller.estimator == "exact" and self.controller.kind == "sd":
                raise ValueError(f"controller.estimator = {EXACT_IN_FLOAT64_ONLY}")
            if (self.word_length is None) == (self.type_table is None):
                raise ValueError("arithmetic = 'fixed' needs exactly one of word_length "
                                 "(autoscaled table) or type_table (a TOML file)")
        elif self.word_length is not None or self.type_table is not None:
            raise ValueError("word_length and type_table need arithmetic = 'fixed'")
        from sdtrack.validation import horizon_steps

        try:
            horizon_steps(self.t_end, self.period)
        except SdtrackError as err:
            raise ValueError(str(err)) from None
        if self.steady_state_from >= self.t_end:
            raise ValueError(f"steady_state_from = {self.steady_state_from} s must lie before "
                             f"t_end = {self.t_end} s (the steady-state window needs samples)")
        c = self.controller
        if c.nodes is not None and (c.kind != "sd" or self.plant == "unicycle"):
            raise ValueError("controller.nodes applies to the sd law of the general method on "
                             "plants other than the unicycle (whose law (32) is exact)")
        if c.kind != "sd" and c.timestamps:
            raise ValueError(f"controller.timestamps applies to the sd law, not to {c.kind!r}")
        if c.observer is not None and self.limits is not None:
            raise ValueError("controller.observer with [limits]: the law is not told the "
                             "limits, so a saturated input reads as a disturbance and winds "
                             "the observer up; remove one of them")
        if c.observer is not None and self.timing is not None:
            raise ValueError("controller.observer with [timing]: the observer assumes the "
                             "law's input was applied for T on a fresh sample; remove one "
                             "of them")
        if c.observer is None and c.observer_gain != 1.0:
            raise ValueError("controller.observer_gain needs controller.observer "
                             "('constant' or 'ramp')")
        if c.observer is not None and (c.kind != "sd" or self.plant != "unicycle"):
            raise ValueError("controller.observer applies to the sd law on the unicycle "
                             f"(plant = 'unicycle'), not to {c.kind!r} on {self.plant!r}")
        if c.kind not in ("sd", "predictive") and c.lost_samples is not None:
            raise ValueError(f"controller.lost_samples applies to the sd and predictive laws, "
                             f"not to {c.kind!r}")
        if self.timing is not None:
            self.timing.check(self.period, horizon_steps(self.t_end, self.period))


def _format_validation(err: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid scenario"]
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
        got = e.get("input")
        msg = e["msg"].removeprefix("Value error, ")
        got_s = "" if isinstance(got, dict) or repr(got) in msg else f" (got {got!r})"
        lines.append(f"  {loc}: {msg}{got_s}")
    return "\n".join(lines)


def parse_scenario(data: dict, source: str = "scenario") -> Scenario:
    """Validate a scenario dictionary; raise :class:`ConfigError` naming each bad field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation(err, source)) from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    Raises
    ------
    ConfigError
        If the file is missing, is not valid TOML, or holds invalid values.
    """
    from sdtrack.validation import read_toml

    return parse_scenario(read_toml(path, "scenario file"), str(path))


def build_reference(cfg: Any):
    """The :class:`~sdtrack.model.references.Reference` a reference table describes."""
    from sdtrack.model import references as r

    kw = cfg.model_dump(exclude={"type"})
    if isinstance(cfg, SplineConfig):
        kw["times"] = tuple(kw["times"])
        kw["waypoints"] = tuple(tuple(p) for p in kw["waypoints"])
    cls = r.REFERENCES[cfg.type]
    return cls(**kw)


def check_scenario(sc: Scenario, base_dir: str | Path = "."):
    """Every check a scenario needs before it runs: load its plant (a relative ``file.py``
    from ``base_dir``), build its reference, refuse a run too large for memory or time, read
    its type table. Returns ``(plant, reference, type table or None)``.

    Raises
    ------
    ConfigError
        Naming the scenario and the cause.
    """
    from sdtrack.fixed.formats import load_type_table
    from sdtrack.model.plantfile import load_plant
    from sdtrack.validation import check_run_size, horizon_steps

    try:
        plant = load_plant(sc.plant, base_dir, sc.plant_parameters)
        ref = build_reference(sc.reference)
        check_run_size(1, horizon_steps(sc.t_end, sc.period), plant.n_states, plant.n_inputs,
                       what=f"t_end = {sc.t_end:g} s at period = {sc.period:g} s",
                       way_out="a shorter t_end or a longer period")
        if sc.limits is not None:
            from sdtrack.laws.predictive import check_speed_bound

            check_speed_bound(ref, sc.limits.v_min, sc.t_end)
        table = None
        if sc.arithmetic == "fixed" and sc.type_table is not None:
            table = load_type_table(Path(base_dir) / sc.type_table)
        scenario_timing(sc, base_dir)
        scenario_truth(sc, plant)
    except SdtrackError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    return plant, ref, table


def scenario_truth(sc: Scenario, plant: Any):
    """The scenario's truth (:mod:`sdtrack.model.truth`) on its ``plant``, checked against
    the period, or None (the loop integrates the plant itself)."""
    if sc.truth is None:
        return None
    from sdtrack.model.truth import as_truth

    truth = sc.truth.build(plant)
    as_truth(plant, truth, sc.period)  # names, inputs and the RK4 step at this period
    return truth


def scenario_timing(sc: Scenario, base_dir: str | Path = "."):
    """The scenario's :class:`~sdtrack.run.timing.Timing` (its trace read from ``base_dir`` and
    checked against the horizon), or None."""
    from sdtrack.validation import horizon_steps

    if sc.timing is None:
        return None
    timing = sc.timing.build(sc.period, base_dir)
    timing.check(sc.period, horizon_steps(sc.t_end, sc.period), 1)
    return timing


def scenario_initial_state(sc: Scenario, plant: Any, ref: Any) -> Any:
    """``x(0)``: the scenario's ``initial_state``, or the reference's state (``beta`` of its
    flag at 0) plus the ``initial_error`` on the position."""
    from sdtrack.model.plants.capabilities import capabilities

    if sc.initial_state is not None:
        return list(sc.initial_state)
    if "unicycle_states" in capabilities(plant):
        return ref.initial_state(sc.initial_error)
    x0 = plant.beta(ref.derivatives(0.0)[: plant.flat_order][None])[0]
    x0[list(plant.position_states)] += np.asarray(sc.initial_error)
    return x0


def scenario_law(sc: Scenario, plant: Any) -> Any:
    """The scenario's digital law: the paper's closed forms on the unicycle, the general
    method of Section III on other plants (traced, so compiled and available in fixed point,
    where the plant allows it)."""
    from sdtrack.laws import CTHold, EstimatorPredictor
    from sdtrack.laws.flat import FlatCTHold, FlatEstimatorPredictor
    from sdtrack.model.plants.capabilities import capabilities

    c = sc.controller
    if c.kind == "predictive":
        from sdtrack.laws.predictive import PredictiveSD

        lim = sc.limits or LimitsConfig()
        return PredictiveSD(c.horizon, points=c.points, iterations=c.iterations,
                            limits=(lim.u1, lim.u2), v_min=lim.v_min, k1=c.k1, k2=c.k2,
                            qp_passes=c.qp_passes, lost_samples=c.lost_samples or "stale")
    if c.kind == "sd_steer":
        from sdtrack.laws.steering import SteeringSD

        lim = sc.limits or LimitsConfig()
        return SteeringSD((lim.u1, lim.u2), lim.v_min, c.k1, c.k2, c.estimator)
    if "unicycle_states" in capabilities(plant):
        if c.nodes is not None:
            raise ParameterError(f"controller.nodes applies to the general SD law on plants "
                                 f"other than the unicycle ({plant.name!r} here: its law (32) "
                                 "is exact)")
        return (EstimatorPredictor(c.k1, c.k2, c.estimator, c.timestamps, c.lost_samples,
                                   c.observer, c.observer_gain)
                if c.kind == "sd" else CTHold(c.k1, c.k2, c.delay))
    gains = c.gains or (None if plant.flat_order != 2 else [c.k2, c.k1])
    return (FlatEstimatorPredictor(gains=gains, estimator=c.estimator, nodes=c.nodes,
                                   timestamps=c.timestamps, lost_samples=c.lost_samples)
            if c.kind == "sd"
            else FlatCTHold(gains=gains, delay=c.delay))


@dataclass(frozen=True)
class DigitalRun:
    """A digital scenario ready to run: what :func:`sdtrack.run.simulate.simulate` is given.

    ``arithmetic`` is the :class:`~sdtrack.fixed.fixed.FixedPoint` of a fixed-point scenario
    (its table autoscaled or read), else None; ``warnings`` are the type table's range
    warnings; ``timing`` the scenario's timing model (None: perfect timing); ``input_limits``
    the actuator saturation of its ``[limits]`` (None: none); ``truth`` the vehicle of its
    ``[truth]`` (None: the plant itself).
    """

    name: str
    controller: Any
    plant: Any
    reference: Any
    x0: Any
    period: float
    t_end: float
    arithmetic: Any
    warnings: tuple[str, ...] = ()
    timing: Any = None
    input_limits: Any = None
    truth: Any = None

    def simulate(self):
        """The scenario's :class:`~sdtrack.run.results.SimulationResult`."""
        from sdtrack.run.simulate import simulate

        res = simulate(self.controller, self.reference, self.x0, self.period, self.t_end,
                       plant=self.plant, arithmetic=self.arithmetic, label=self.name,
                       timing=self.timing, input_limits=self.input_limits,
                       truth=self.truth)
        res.events.extend(self.warnings)
        return res


def digital_run(sc: Scenario, base_dir: str | Path = ".") -> DigitalRun:
    """The digital law of a scenario with its plant, reference, initial state and arithmetic
    (a fixed-point table is autoscaled from a float64 run, or read and range-checked).

    Raises
    ------
    ConfigError
        For a continuous-law scenario, or naming the scenario and the cause.
    """
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale, range_warnings
    from sdtrack.run.simulate import record_ranges

    if sc.controller.kind == "ct":
        raise ConfigError(f"scenario {sc.name!r}: the continuous law ct has no digital "
                          "implementation; use kind = 'sd' or 'cthold'")
    plant, ref, table = check_scenario(sc, base_dir)
    try:
        x0 = scenario_initial_state(sc, plant, ref)
        ctrl = scenario_law(sc, plant)
        timing = scenario_timing(sc, base_dir)
        truth = scenario_truth(sc, plant)
        arithmetic = None
        warnings: list[str] = []
        if sc.arithmetic == "fixed":
            ranges = record_ranges(ctrl, ref, x0, sc.period, sc.t_end, plant=plant,
                                   timing=timing, truth=truth)
            if table is None:
                table = autoscale(ranges, sc.word_length, sc.margin)
            else:
                warnings = range_warnings(table, ranges)
            arithmetic = FixedPoint(table, sc.cordic_iterations, sc.on_overflow)
    except SdtrackError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    return DigitalRun(sc.name, ctrl, plant, ref, x0, sc.period, sc.t_end, arithmetic,
                      tuple(warnings), timing, scenario_input_limits(sc), truth)


def scenario_input_limits(sc: Scenario) -> tuple[float, float] | None:
    """The actuator saturation ``(L_1, L_2)`` of a scenario's ``[limits]`` (None: none)."""
    return None if sc.limits is None else (sc.limits.u1, sc.limits.u2)


def run_scenario(sc: Scenario, base_dir: str | Path = "."):
    """Simulate a scenario; returns a :class:`~sdtrack.run.results.SimulationResult`.

    A ``type_table`` path and a ``file.py`` plant are resolved relative to ``base_dir`` (the
    scenario file's folder). With a type table, the result's events warn about every signal
    whose type cannot hold the range of a float64 run.
    """
    from sdtrack.laws import ContinuousLaw
    from sdtrack.model.plants.capabilities import capabilities
    from sdtrack.run.simulate import simulate_continuous

    if sc.controller.kind != "ct":
        run = digital_run(sc, base_dir)
        try:
            return run.simulate()
        except SdtrackError as err:
            raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    plant, ref, _ = check_scenario(sc, base_dir)
    try:
        x0 = scenario_initial_state(sc, plant, ref)
        c = sc.controller
        gains = c.gains or (None if plant.flat_order != 2 else [c.k2, c.k1])
        law = (ContinuousLaw(c.k1, c.k2) if "unicycle_states" in capabilities(plant)
               else ContinuousLaw(gains=gains))
        return simulate_continuous(ref, x0, sc.t_end, plant=plant, law=law,
                                   output_period=sc.period, label=sc.name)
    except SdtrackError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None
