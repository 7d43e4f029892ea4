"""``sdtrack ros controller | sim | demo``: the commands of the ROS 2 nodes.

This module imports no ROS package: each command first checks the extra ``ros``
(:func:`sdtrack.deploy.ros.require_ros`) and says what to install when it is missing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

ros_app = typer.Typer(
    name="ros",
    help="The law on a robot: a ROS 2 controller node and a simulated robot (extra 'ros').",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

ScenarioArg = Annotated[Path, typer.Argument(help="Scenario TOML file (see examples/).")]
WallTimeOption = Annotated[bool, typer.Option(
    "--wall-time", help="Run on the machine's clock (default: sim time on /clock).")]
ROS_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True}


def _out_path(text: str | Path) -> Path:
    """``--out`` as ``sdtrack simulate`` reads it (an empty one refused)."""
    from sdtrack.cli.main import _out_path as out_path

    return out_path(text)


def _load(scenario: Path):
    from sdtrack.config.scenario import load_scenario
    from sdtrack.deploy.ros import require_ros

    require_ros()
    return load_scenario(scenario)


def _spin(node_factory, ros_args: list[str], until=None) -> Any:
    """Run one node until Ctrl-C (or until ``until(node)`` is true); returns the node."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from sdtrack.deploy.ros import NO_LOG_FILES

    rclpy.init(args=["sdtrack", *NO_LOG_FILES, *ros_args])
    node = None
    try:
        node = node_factory()
        while rclpy.ok() and (until is None or not until(node)):
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return node


@ros_app.command(context_settings=ROS_ARGS)
def controller(ctx: typer.Context, scenario: ScenarioArg) -> None:
    """Run the scenario's law as a ROS 2 node: odom in; cmd_vel, cmd_accel, /diagnostics out.

    ROS arguments follow: --ros-args -p use_sim_time:=true --params-file params.yaml
    -r odom:=/robot/odom.
    """
    from sdtrack.cli.main import _fail
    from sdtrack.errors import SdtrackError

    try:
        sc = _load(scenario)
        from sdtrack.deploy.ros.controller import ControllerNode

        _spin(lambda: ControllerNode(sc, scenario.parent), list(ctx.args))
    except (SdtrackError, ImportError, OSError) as err:
        _fail(err)


@ros_app.command(context_settings=ROS_ARGS)
def sim(
    ctx: typer.Context,
    scenario: ScenarioArg,
    wall_time: WallTimeOption = False,
) -> None:
    """Run the scenario's plant as a simulated robot: odom and /clock out, cmd_accel in.

    In sim time (default) it waits for a controller, then runs the scenario's horizon in
    lockstep with it and stops; run the controller with -p use_sim_time:=true.
    """
    from sdtrack.cli.main import _fail, _say
    from sdtrack.errors import SdtrackError

    try:
        sc = _load(scenario)
        from sdtrack.deploy.ros.robot import SimRobotNode

        robot = _spin(lambda: SimRobotNode(sc, scenario.parent, wall_time=wall_time,
                                           command_timeout=3600.0),
                      list(ctx.args), until=lambda node: node.done.is_set())
    except (SdtrackError, ImportError, OSError) as err:
        _fail(err)
    if robot is not None and robot.done.is_set():
        if robot.failure is not None:
            _fail(RuntimeError(robot.failure))
        _say(f"ran {robot.N} steps of {sc.name}; {robot.late_commands} commands lost or late")


@ros_app.command(context_settings=ROS_ARGS)
def demo(
    ctx: typer.Context,
    scenario: ScenarioArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (created if "
                                      "missing).", parser=_out_path)] = Path("results"),
    wall_time: WallTimeOption = False,
) -> None:
    """Run both nodes over DDS (sim time, or --wall-time); write what `simulate` writes."""
    from sdtrack.cli.main import _fail, _progress, _say, _show_metrics, _write_scenario
    from sdtrack.errors import SdtrackError
    from sdtrack.validation import check_output_dir

    try:
        sc = _load(scenario)
        check_output_dir(out)
        from sdtrack.deploy.ros.demo import run_demo

        with _progress(3, f"scenario {sc.name} through ROS 2") as step:
            run = run_demo(sc, scenario.parent, args=list(ctx.args), wall_time=wall_time)
            step(f"ran {sc.name} through both nodes")
            row, rel = _write_scenario(sc, run.result, out, step)
    except (SdtrackError, ImportError, OSError, RuntimeError) as err:
        _fail(err)
    _show_metrics([row], f"Scenario {sc.name} (ROS 2, {'wall' if wall_time else 'sim'} time)")
    c = run.controller_log.counters
    _say(f"{c['steps']} steps over DDS in {run.wall_seconds:.1f} s of wall time; "
         f"{c['lost']} on the lost-sample rule, {c['stale']} stale")
    _say(f"Wrote {rel}, {sc.name}.metrics.csv, {sc.name}.metrics.md and {sc.name}.png to {out}")
