"""Scenario files: one closed-loop simulation described in TOML, validated at the boundary.

A scenario is a case (:class:`sdtrack.config.case.Case`: the schema sweeps share) run over
a horizon ``t_end``, with its name, the start of its steady-state window and the seed of
its measurement noise (``noise_std``).

Example (``examples/paper.toml``)::

    name = "paper"
    plant = "unicycle"
    period = 0.03          # s
    t_end = 3.99           # s, a multiple of period
    initial_error = [10.0, 2.0]

    [controller]           # the options of its kind only (sdtrack.config.case)
    kind = "sd"            # "sd" | "cthold" (delay) | "ct" | "predictive" (horizon, points,
                           # iterations, qp_passes)
                           # | "sd_steer" (constraint-aware steering within [limits])
    estimator = "rk4"      # sd, sd_steer: rk1..rk5 | exact | ideal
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
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, Field, ValidationError, model_validator

from sdtrack.config.case import (
    FIXED_POINT_OPTIONS,
    Case,
    PositiveFinite,
    build_reference,
    check_built,
)
from sdtrack.errors import ConfigError, SdtrackError
from sdtrack.validation import integer_input, name_field


class Scenario(Case):
    """A validated scenario: a case (:class:`~sdtrack.config.case.Case`: plant, reference,
    law, period, initial state, limits, noise, timing, truth, arithmetic) run over a horizon,
    with its name and the start of its steady-state window."""

    name: Annotated[str, AfterValidator(name_field)] = "scenario"
    t_end: PositiveFinite = Field(description="horizon (s), a multiple of period")
    steady_state_from: Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)] = 2.0
    seed: Annotated[int, BeforeValidator(integer_input), Field(ge=0, lt=2**63)] = Field(
        0, description="the measurement noise's draws (a sweep's case 0 of this seed draws "
        "the same)")

    @model_validator(mode="after")
    def _over_the_horizon(self) -> Scenario:
        from sdtrack.validation import horizon_steps

        unused = None if self.timing is None else self.timing.unused_option()
        if unused:
            raise ValueError(unused)
        if self.arithmetic != "fixed":
            given = [k for k in FIXED_POINT_OPTIONS
                     if getattr(self, k) != Case.model_fields[k].default]
            if given:
                raise ValueError(f"{', '.join(given)}: fixed-point options; word_length and "
                                 "type_table need arithmetic = 'fixed'")
        elif self.type_table is not None and self.margin != Case.model_fields["margin"].default:
            raise ValueError("margin is the autoscaled table's head-room (word_length); a "
                             "type_table fixes every type: give one of them")
        try:
            n = horizon_steps(self.t_end, self.period)
        except SdtrackError as err:
            raise ValueError(str(err)) from None
        if self.steady_state_from >= self.t_end:
            raise ValueError(f"steady_state_from = {self.steady_state_from} s must lie before "
                             f"t_end = {self.t_end} s (the steady-state window needs samples)")
        if self.timing is not None:
            self.timing.check(self.period, n)
        return self


def _format_validation(err: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid scenario"]
    from sdtrack.config.case import error_entries

    for loc, msg, got in error_entries(err):
        loc = loc or "(top level)"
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
    from sdtrack.validation import check_run_size, horizon_steps

    try:
        plant, ref = check_built(sc, base_dir, sc.t_end)
        check_run_size(1, horizon_steps(sc.t_end, sc.period), plant.n_states, plant.n_inputs,
                       what=f"t_end = {sc.t_end:g} s at period = {sc.period:g} s",
                       way_out="a shorter t_end or a longer period")
        table = None
        if sc.arithmetic == "fixed" and sc.type_table is not None:
            table = load_type_table(Path(base_dir) / sc.type_table)
        scenario_timing(sc, base_dir)
    except SdtrackError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    return plant, ref, table


def scenario_timing(sc: Scenario, base_dir: str | Path = "."):
    """The scenario's :class:`~sdtrack.run.timing.Timing` (its trace read from ``base_dir`` and
    checked against the horizon), or None."""
    from sdtrack.validation import horizon_steps

    timing = sc.build_timing(base_dir)
    if timing is not None:
        timing.check(sc.period, horizon_steps(sc.t_end, sc.period), 1)
    return timing


@dataclass(frozen=True)
class DigitalRun:
    """A digital scenario ready to run: what :func:`sdtrack.run.simulate.simulate` is given.

    ``arithmetic`` is the :class:`~sdtrack.fixed.fixed.FixedPoint` of a fixed-point scenario
    (its table autoscaled or read), else None; ``warnings`` are the type table's range
    warnings; ``timing`` the scenario's timing model (None: perfect timing); ``input_limits``
    the actuator saturation of its ``[limits]`` (None: none); ``truth`` the vehicle of its
    ``[truth]`` (None: the plant itself); ``noise`` its measurement noise (None: none).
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
    noise: Any = None

    def simulate(self):
        """The scenario's :class:`~sdtrack.run.results.SimulationResult`."""
        from sdtrack.run.simulate import simulate

        res = simulate(self.controller, self.reference, self.x0, self.period, self.t_end,
                       plant=self.plant, arithmetic=self.arithmetic, label=self.name,
                       timing=self.timing, input_limits=self.input_limits,
                       truth=self.truth,
                       measurement_noise=None if self.noise is None else self.noise[0])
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
    from sdtrack.validation import horizon_steps

    if sc.controller.kind == "ct":
        raise ConfigError(f"scenario {sc.name!r}: the continuous law ct has no digital "
                          "implementation; use kind = 'sd' or 'cthold'")
    plant, ref, table = check_scenario(sc, base_dir)
    try:
        x0 = sc.initial_states(plant, ref)
        ctrl = sc.build_law(plant)
        timing = scenario_timing(sc, base_dir)
        truth = sc.build_truth(plant)
        noise = sc.measurement_noise(plant, horizon_steps(sc.t_end, sc.period), sc.seed, [0])
        arithmetic = None
        warnings: list[str] = []
        if sc.arithmetic == "fixed":
            ranges = sc.signal_ranges(plant, ref, ctrl, sc.t_end, sc.seed, timing, truth)
            if table is None:
                table = autoscale(ranges, sc.word_length, sc.margin)
            else:
                warnings = range_warnings(table, ranges)
            arithmetic = FixedPoint(table, sc.cordic_iterations, sc.on_overflow)
    except SdtrackError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    return DigitalRun(sc.name, ctrl, plant, ref, x0, sc.period, sc.t_end, arithmetic,
                      tuple(warnings), timing, sc.input_limits(), truth, noise)


def run_scenario(sc: Scenario, base_dir: str | Path = "."):
    """Simulate a scenario; returns a :class:`~sdtrack.run.results.SimulationResult`.

    A ``type_table`` path and a ``file.py`` plant are resolved relative to ``base_dir`` (the
    scenario file's folder). With a type table, the result's events warn about every signal
    whose type cannot hold the range of a float64 run.
    """
    from sdtrack.run.simulate import simulate_continuous

    if sc.controller.kind != "ct":
        run = digital_run(sc, base_dir)
        try:
            return run.simulate()
        except SdtrackError as err:
            raise ConfigError(f"scenario {sc.name!r}: {err}") from None
    plant, ref, _ = check_scenario(sc, base_dir)
    try:
        return simulate_continuous(ref, sc.initial_states(plant, ref), sc.t_end, plant=plant,
                                   law=sc.build_law(plant), output_period=sc.period,
                                   label=sc.name)
    except SdtrackError as err:
        raise ConfigError(f"scenario {sc.name!r}: {err}") from None


__all__ = ["DigitalRun", "Scenario", "build_reference", "check_scenario", "digital_run",
           "load_scenario", "parse_scenario", "run_scenario", "scenario_timing"]
