"""What the nodes take from a scenario file, with the refusals of the ROS nodes, once.

Everything here is the library's: the scenario's validation
(:func:`sdtrack.config.scenario.parse_scenario`), its law, plant, reference and initial
state (:func:`sdtrack.config.scenario.digital_run`), the reference grid of
:func:`sdtrack.run.simulate.simulate` and the spline reference for a ``nav_msgs/Path``.
This module imports no ROS package.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.errors import ConfigError, ParameterError

ODOMETRY_STATES = "(x1, x2, x3, x4) = (px, py, v, theta)"
"""The state an Odometry message carries: the unicycle's (DESIGN §1)."""


def odometry_plant(plant: Any) -> bool:
    """True for the unicycle (25) itself: its state is what an Odometry carries (position,
    speed, heading) and its inputs what the commands carry (acceleration, heading rate)."""
    from sdtrack.model.plants.capabilities import capabilities

    return "unicycle_states" in capabilities(plant)


MIN_PATH_SPEED = 1e-3
"""A reference path slower than this (m/s) somewhere is refused: the flatness maps (heading,
heading rate) are singular where the flat velocity is zero."""

UNSUPPORTED_TIMING = {
    "overrun_probability": "an overrun is the controller's own computation: on a robot it "
                           "is the node's, measured, not the simulated robot's to inject",
    "drift_ppm": "a clock drift is the board's clock: the nodes share the ROS clock",
}


class NodeScenario:
    """A scenario as the ROS nodes run it.

    Parameters
    ----------
    scenario : Scenario
        Validated (:func:`sdtrack.config.scenario.load_scenario`).
    base_dir : path
        The scenario file's folder.

    Raises
    ------
    ConfigError
        A scenario the nodes cannot run, naming the scenario and why.
    """

    def __init__(self, scenario: Any, base_dir: str | Path = ".") -> None:
        from sdtrack.config.scenario import digital_run
        from sdtrack.run.stepper import engine_law

        self.scenario = scenario
        self.name = scenario.name
        self.base_dir = Path(base_dir)
        where = f"scenario {scenario.name!r}"
        if scenario.arithmetic != "float64":
            raise ConfigError(f"{where}: the ROS nodes run the law in float64 (the wire "
                              "carries float64); give arithmetic = 'float64' (fixed point "
                              "runs with `sdtrack simulate`, `sil` and `pil`)")
        run = digital_run(scenario, base_dir)
        self.run = run
        plant = run.plant
        if not odometry_plant(plant):
            raise ConfigError(f"{where}: the ROS nodes run the unicycle (25), whose state "
                              f"{ODOMETRY_STATES} an Odometry message carries and whose "
                              f"inputs (acceleration, heading rate) the commands carry; the "
                              f"plant {plant.name!r} is not it")
        if scenario.timing is not None:
            for name, why in UNSUPPORTED_TIMING.items():
                if getattr(scenario.timing, name):
                    raise ConfigError(f"{where}: timing.{name} is not applied by the ROS "
                                      f"nodes: {why}; remove it (`sdtrack simulate` models "
                                      "it)")
        from sdtrack.laws.predictive import PredictiveSD

        self.predictive = isinstance(run.controller, PredictiveSD)
        try:
            engine_law(run.controller, plant)
        except ParameterError as err:
            raise ConfigError(f"{where}: {err}") from None
        self.controller = run.controller
        self.plant = plant
        self.reference = run.reference
        self.x0 = np.asarray(run.x0, dtype=float)
        self.period = float(run.period)
        self.t_end = float(run.t_end)
        self.input_limits = run.input_limits
        from sdtrack.model.truth import as_truth

        # the vehicle apart from the law's model (a Truth ready for the period), as simulate()
        self.truth = as_truth(plant, run.truth, self.period)
        self.timing = run.timing

    def stepper(self) -> Any:
        """The law one step at a time: its program on the engine ``simulate()`` would
        choose (:func:`sdtrack.deploy.ros.compiled.law_stepper`), for the predictive law
        with the reference preview of the run and its checks (the horizon within the run,
        the start and the reference above the speed floor).

        Raises
        ------
        ConfigError
            What the law refuses (naming the scenario).
        """
        from sdtrack.deploy.ros.compiled import law_stepper

        try:
            preview = None
            if self.predictive:
                from sdtrack.engine.c_predictive import c_required
                from sdtrack.laws.predictive import check_speed_bound

                problem = c_required()
                if problem:
                    raise ParameterError(problem)
                law = self.controller
                law.check_run(self.n_steps, self.x0)
                check_speed_bound(self.reference, law.v_min, self.n_steps * self.period)
                preview = law.preview_rows([self.reference], self.n_steps, self.period)[0]
            return law_stepper(self.controller, self.plant, self.period, self.input_limits,
                               preview)
        except ParameterError as err:
            raise ConfigError(f"scenario {self.name!r}: {err}") from None

    @property
    def vehicle(self) -> Any:
        """The plant the robot integrates: the scenario's ``[truth]``, else its plant."""
        return self.plant if self.truth is None else self.truth.plant

    def vehicle_state(self) -> np.ndarray:
        """The vehicle's initial state (a truth's own states from its initial values)."""
        return self.x0 if self.truth is None else self.truth.initial_state(self.plant, self.x0)

    def measured(self) -> tuple[int, ...]:
        """The vehicle's state each of the model's states is measured as (the sample)."""
        n = self.plant.n_states
        return tuple(range(n)) if self.truth is None else self.truth.indices(self.plant)

    def measurement_offset(self) -> np.ndarray:
        """What the sample adds to the measured states: the truth's measurement bias (in the
        model's state order; zeros without one)."""
        b = None if self.truth is None else self.truth.measurement_offset(self.plant)
        return np.zeros(self.plant.n_states) if b is None else b

    @property
    def n_steps(self) -> int:
        from sdtrack.validation import horizon_steps

        return horizon_steps(self.t_end, self.period)

    def reference_grid(self) -> np.ndarray:
        """``[z_d, z_d', z_d'', z_d''']`` on ``t_k = k T``, ``k = 0 ... N``: ``(N+1, 4, 2)``,
        the rows :func:`~sdtrack.run.simulate.simulate` gives its loop."""
        from sdtrack.run.simulate import reference_grid

        times = np.arange(self.n_steps + 1) * self.period
        return reference_grid([self.reference], times)[0]

    def with_updates(self, values: dict[str, Any]) -> tuple[Any, Any]:
        """The law and input limits of the scenario with the node's live parameters
        ``values`` (``controller.k1``, ``controller.k2``, ``limits.u1``, ``limits.u2``),
        validated as a scenario file's fields are.

        Raises
        ------
        ConfigError
            The scenario's message, naming the field and its range.
        """
        from sdtrack.config.scenario import parse_scenario

        data = self.scenario.model_dump(exclude_none=True)
        data.setdefault("controller", {})
        for key in ("k1", "k2"):
            data["controller"][key] = values[f"controller.{key}"]
        u1, u2 = values["limits.u1"], values["limits.u2"]
        if np.isinf(u1) and np.isinf(u2) and self.scenario.limits is None:
            data.pop("limits", None)
        else:
            data["limits"] = {**data.get("limits", {}), "u1": u1, "u2": u2}
        sc = parse_scenario(data, f"parameter update of {self.name!r}")
        try:
            law = sc.build_law(self.plant)
        except (ParameterError, ValueError) as err:
            raise ConfigError(f"parameter update of {self.name!r}: {err}") from None
        return law, sc.input_limits()


def path_reference(times: list[float], points: list[tuple[float, float]],
                   period: float) -> tuple[Any, float]:
    """The spline reference through a path's stamped poses, and its end time.

    Parameters
    ----------
    times : list of float
        Each pose's stamp, relative to the controller's time origin (s).
    points : list of (x, y)
        The poses' positions (m).
    period : float
        The sample period (s): the speed is checked on this grid and at the waypoints.

    Raises
    ------
    ParameterError
        Too few poses, stamps not increasing, a non-finite value (the spline's own checks),
        or a speed below :data:`MIN_PATH_SPEED` somewhere (a singular reference).
    """
    from sdtrack.model.references import Spline

    t = np.asarray(times, dtype=float)
    if t.size < 3:
        raise ParameterError(f"a reference path needs at least 3 poses (a quintic spline "
                             f"through them), got {t.size}")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise ParameterError(f"the path's stamps must increase: pose {i + 1} at "
                             f"{t[i + 1]:.9g} s follows pose {i} at {t[i]:.9g} s")
    ref = Spline(tuple(float(v) for v in t), tuple((float(a), float(b)) for a, b in points))
    grid = np.union1d(np.arange(t[0], t[-1], period / 4), t)
    vel = ref.derivatives(grid)[:, 1]
    speed = np.hypot(vel[:, 0], vel[:, 1])
    j = int(np.argmin(speed))
    if not speed[j] > MIN_PATH_SPEED:
        raise ParameterError(f"the path's speed falls to {speed[j]:.3g} m/s at t = "
                             f"{grid[j]:.4g} s: the flatness maps (heading, heading rate) "
                             f"are singular where the speed is zero (needs > "
                             f"{MIN_PATH_SPEED:g} m/s everywhere)")
    turn = np.einsum("ij,ij->i", vel[1:], vel[:-1])  # < 0: the velocity reversed in between
    if np.any(turn <= 0):
        i = int(np.argmax(turn <= 0))
        raise ParameterError(f"the path's velocity reverses between t = {grid[i]:.4g} s and "
                             f"{grid[i + 1]:.4g} s: its speed passes through zero there, "
                             "where the flatness maps (heading, heading rate) are singular")
    return ref, float(t[-1])
