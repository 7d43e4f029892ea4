"""Both nodes over DDS: the controller and the simulated robot.

:func:`run_demo` starts the two nodes in one process, each in its own ROS 2 context (two
DDS participants that find each other on the loopback, as two processes would) and its own
executor thread, runs the scenario's horizon (in lockstep on ``/clock``, or on the
machine's clock) and returns the run as a :class:`~sdtrack.run.results.SimulationResult`,
the object :func:`~sdtrack.run.simulate.simulate` returns (so that ``sdtrack ros demo``
writes the files ``sdtrack simulate`` writes), with what each node recorded and the run's
timing as a trace for a replay by ``simulate()``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DISCOVERY_TIMEOUT = 20.0
"""Wall seconds the nodes may take to find each other."""
SWITCH_INTERVAL = 2e-4
"""Python's thread switch interval during a run (s; default 5 ms): a node whose message has
arrived waits at most this long for the other node's thread to let it run."""


@dataclass
class DemoRun:
    """A finished demo: the result, what each node recorded, and the wire's timing."""

    result: Any  # SimulationResult
    controller_log: Any  # ControllerLog
    timing: Any  # the wire's Timing (None: perfect)
    sample_states: np.ndarray
    wall_seconds: float
    ignored_commands: int
    late_commands: int


def _spin(executor: Any, errors: list) -> None:
    from rclpy.executors import ExternalShutdownException

    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    except Exception as err:  # a callback that raised: the run reports it
        errors.append(err)


def run_demo(scenario: Any, base_dir: str | Path = ".", *, args: list[str] | None = None,
             timeout: float = 600.0, lost_after: float | None = None,
             domain_id: int | None = None, wall_time: bool = False) -> DemoRun:
    """Run the scenario through both nodes, in sim time (default) or wall time.

    Parameters
    ----------
    scenario : Scenario
        Validated.
    base_dir : path
        The scenario file's folder.
    args : list of str, optional
        ROS arguments for the controller (``["--ros-args", "-p", "controller.k1:=12.0"]``).
    timeout : float
        Wall seconds the whole run may take.
    lost_after : float, optional
        The controller's ``lost_after`` (wall seconds before a step's sample is lost).
    domain_id : int, optional
        The DDS domain (default: ``$ROS_DOMAIN_ID``, else 0).
    wall_time : bool
        Run on the machine's clock: the robot samples on a timer, the commands act when
        they arrive; the returned ``timing`` is the trace of what happened (the sample
        instants, each command's arrival, the samples the controller ran without, the
        commands that came after the next sample), for a replay by ``simulate()``.

    Raises
    ------
    RuntimeError
        The nodes did not find each other, or the run did not finish (naming why).
    """
    import sys

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from sdtrack.deploy.ros.controller import ControllerNode
    from sdtrack.deploy.ros.robot import SimRobotNode
    from sdtrack.run.results import SimulationResult

    overrides = [Parameter("use_sim_time", Parameter.Type.BOOL, not wall_time)]
    if lost_after is not None:
        overrides.append(Parameter("lost_after", Parameter.Type.DOUBLE, float(lost_after)))
    ctx_c, ctx_r = rclpy.Context(), rclpy.Context()
    from sdtrack.deploy.ros import NO_LOG_FILES

    rclpy.init(context=ctx_c, args=["sdtrack", *NO_LOG_FILES, *(args or [])],
               domain_id=domain_id)
    rclpy.init(context=ctx_r, args=["sdtrack", *NO_LOG_FILES], domain_id=domain_id)
    nodes: list = []
    errors: list = []
    threads: list[threading.Thread] = []
    executors: list = []
    start = time.monotonic()
    switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL)  # the two nodes' threads hand over promptly
    try:
        ctrl = ControllerNode(scenario, base_dir, context=ctx_c, parameter_overrides=overrides)
        nodes.append(ctrl)
        robot = SimRobotNode(scenario, base_dir, context=ctx_r, wall_time=wall_time)
        nodes.append(robot)
        for ctx, node in ((ctx_c, ctrl), (ctx_r, robot)):
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            executors.append(ex)
            th = threading.Thread(target=_spin, args=(ex, errors), daemon=True)
            th.start()
            threads.append(th)
        while not robot.done.wait(0.1):
            if errors:
                raise RuntimeError(f"a node stopped on an error: {errors[0]!r}") from errors[0]
            elapsed = time.monotonic() - start
            if not robot.started and elapsed > DISCOVERY_TIMEOUT:
                raise RuntimeError(f"the nodes did not find each other within "
                                   f"{DISCOVERY_TIMEOUT:g} s (DDS discovery on "
                                   "ROS_DOMAIN_ID's domain)")
            if elapsed > timeout:
                raise RuntimeError(f"the run did not finish within {timeout:g} s (at step "
                                   f"{robot.step} of {robot.N})")
        if errors:
            raise RuntimeError(f"a node stopped on an error: {errors[0]!r}") from errors[0]
        if robot.failure is not None:
            c = ctrl.log.counters
            raise RuntimeError(f"{robot.failure} (the controller had received "
                               f"{c['samples_received']} samples and run {c['steps']} steps)")
        wall = time.monotonic() - start
        s = robot.setup
        times = np.arange(robot.N + 1) * robot.T
        grid = s.reference_grid()
        result = SimulationResult(
            times=times, states=robot.states.copy(), inputs=robot.inputs.copy(),
            reference=grid[:, :3, :].copy(), controller=s.controller.name, period=robot.T,
            arithmetic="float64", plant=s.vehicle, label=s.name,
            events=[f"through ROS 2 ({'wall' if wall_time else 'sim'} time): "
                    f"{ctrl.log.counters['steps']} steps, {ctrl.log.counters['lost']} on "
                    f"the lost-sample rule, {robot.late_commands} commands after the next "
                    "sample"],
            references=[s.reference], overflow_counts={}, counters={})
        if robot.timed:
            result.sample_times = robot.sample_times.copy()
            result.sample_states = robot.sample_states.copy()
        timing = robot.timing
        if wall_time:
            timing = robot.wall_trace([r.k for r in ctrl.log.steps if not r.fresh])
        return DemoRun(result, ctrl.log, timing, robot.sample_states.copy(), wall,
                       robot.ignored_commands, robot.late_commands)
    finally:
        sys.setswitchinterval(switch)
        for ex in executors:
            ex.shutdown(timeout_sec=5)
        for th in threads:
            th.join(timeout=5)
        for node in nodes:
            node.destroy_node()
        for ctx in (ctx_c, ctx_r):
            if ctx.ok():
                rclpy.shutdown(context=ctx)
