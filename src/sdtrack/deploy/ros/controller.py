"""The controller node: a scenario's law on ``nav_msgs/Odometry`` in, commands out.

Each step ``k`` runs the law of :func:`sdtrack.run.simulate.simulate` through
:class:`sdtrack.run.stepper.LawStepper` (the loop's own ``law_init``/``law_step`` and
saturation; for the predictive law with its reference preview, row ``k``). The
sample is the odometry of step ``k`` (``round((stamp - t0) / T) = k``, ``t0`` the first
sample's stamp); the reference rows are ``z_d`` at ``t_k = k T`` and ``t_{k+1}``; the
timestamp-aware law's timing row is measured from the stamps
(:func:`sdtrack.run.stepper.timing_row`). A step whose sample does not come (lost, or
rejected) runs the loop's lost-sample rule: the law reads the last sample again and is told
(``fresh = 0``).

Published at each step (stamp: the instant the command is written, never before its
sample):

``cmd_vel`` (``geometry_msgs/TwistStamped``)
    ``linear.x = v_k + U1 T``, the speed the held acceleration brings the robot to at the
    end of the period (``v_k`` the sample's speed), ``angular.z = U2`` (the heading rate,
    held);
``cmd_accel`` (``geometry_msgs/AccelStamped``, parameter ``publish_accel``)
    the raw inputs: ``linear.x = U1`` (m/s^2), ``angular.z = U2`` (rad/s), for a plant whose
    inputs are these (the simulated robot reads them: exact);

and ``/diagnostics``, ``sdtrack/reference_path`` and ``sdtrack/actual_path``
(``nav_msgs/Path``, for RViz) about once a second.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from sdtrack.deploy.ros.messages import from_ns, read_odometry, stamp_ns, to_stamp, yaw_quaternion
from sdtrack.errors import SdtrackError
from sdtrack.run.stepper import StepInput, timing_row

QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
"""Commands and odometry: reliable, deep enough that a burst is not dropped by the queue."""

COUNTERS = ("samples_received", "steps", "lost", "stale", "late", "duplicates", "nonfinite",
            "zero_quaternion", "stamp_backwards", "stamp_future", "path_rejected",
            "wrong_type_publishers", "reference_end")
"""What the diagnostics count (``lost``: steps run on the lost-sample rule; ``stale``:
periods with only odometry older than ``stale_age``, a zero command published; ``late``: a
sample for a step already run; ``duplicates``: a sample with the stamp of the last one,
answered with the same command again)."""

ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
PATH_TYPE = "nav_msgs/msg/Path"


@dataclass
class StepRecord:
    """One step as the node ran it (for the demo, the tests and the latency benchmark)."""

    k: int
    fresh: bool
    y: tuple[float, ...]
    u: tuple[float, ...]
    stamp: float  # the sample's stamp (the last fresh one on a lost step)
    received: float  # perf_counter at the odometry's receipt (nan on a lost step)
    age: float  # the node's clock at the receipt minus the stamp (s; nan on a lost step)
    published: float  # perf_counter when the command was published
    step_time: float  # the law step alone (s)


@dataclass
class ControllerLog:
    """What the node did, step by step, and its counters."""

    steps: list[StepRecord] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))
    messages: list[str] = field(default_factory=list)


class ControllerNode(Node):
    """The sdtrack law of a scenario as a ROS 2 node.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario (:func:`sdtrack.config.scenario.load_scenario`): its law, gains,
        period, limits and reference (unless a ``reference_path`` arrives).
    base_dir : path
        The scenario file's folder (for a plant or trace file it names).
    context : rclpy.Context, optional
    node_name : str
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values (``use_sim_time``, gains, ``stale_age``, ...); the command
        line's ``--ros-args -p`` and ``--params-file`` reach the node through the context.

    Raises
    ------
    ConfigError, ParameterError
        A scenario the node cannot run (fixed point, a plant whose state is not a
        unicycle's), or a bad parameter, before any ROS entity is created.
    """

    def __init__(self, scenario: Any, base_dir: str | FilePath = ".", *, context: Any = None,
                 node_name: str = "sdtrack_controller",
                 parameter_overrides: list | None = None) -> None:
        from sdtrack.deploy.ros.scenario import NodeScenario

        self.setup = s = NodeScenario(scenario, base_dir)  # refusals before any ROS entity
        self.T = s.period
        self.stepper = s.stepper()
        self._warm_up()
        super().__init__(node_name, context=context,
                         parameter_overrides=parameter_overrides or [])
        self.log = ControllerLog()
        try:
            self._declare_parameters()
        except SdtrackError:
            self.destroy_node()  # a bad initial value: no half-made node left behind
            raise
        self._reference = s.reference
        self._grid = s.reference_grid()  # (N+1, 4, 2): simulate()'s own rows
        self._end = s.t_end
        self._ns0 = 0  # the origin: the first sample's stamp (ns)
        self._started = False
        self._k = 0  # the next step to run
        self._last_y: tuple[float, ...] | None = None
        self._last_ns = -1  # the last sample's stamp (ns) that was not refused
        self._last_good = 0.0  # the last accepted sample's stamp (s from the origin)
        self._start = 0.0  # the reference's first instant (s from the origin)
        self._pending_path: Path | None = None
        self._answer: tuple | None = None  # (sample stamp ns, the command messages) last sent
        self._last_run_sigma = 0.0  # board time of the sample of the last step run
        self._sample_ns = 0  # the stamp of the sample being stepped (ns)
        self._last_delay = 0.0
        self._window_since: float | None = None  # wall time the clock entered step k's window
        self._last_stale_step = -1
        self._ended = False
        self._warned: set[str] = set()
        self._actual: deque = deque(maxlen=2000)
        self.cmd_pub = self.create_publisher(TwistStamped, "cmd_vel", QOS)
        self.accel_pub = self.create_publisher(AccelStamped, "cmd_accel", QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.ref_pub = self.create_publisher(Path, "sdtrack/reference_path", 1)
        self.actual_pub = self.create_publisher(Path, "sdtrack/actual_path", 1)
        self.odom_sub = self.create_subscription(Odometry, "odom", self._on_odom, QOS)
        self.path_sub = self.create_subscription(Path, "reference_path", self._on_path, 1)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._watch = self.create_timer(min(self.T / 5, 0.01), self._on_watch, clock=steady)
        self._diag = self.create_timer(1.0, self.publish_diagnostics, clock=steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"sdtrack controller: scenario {s.name!r}, law "
                               f"{s.controller.name}, T = {self.T * 1e3:g} ms")

    def _warm_up(self) -> None:
        """One step on the scenario's initial state, forgotten: the first real step then
        costs what the others do (the loop's module and numpy's paths are loaded)."""
        grid = self.setup.reference_grid()
        for k in range(2):
            self.stepper.step(StepInput(self.setup.x0, grid[k], grid[k + 1],
                                        timing_row(self.T, self.T, True, 0.0)
                                        if self.stepper.timed else None, k))
        read_odometry(Odometry())
        self.stepper.reset()

    # -- parameters -----------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        from rclpy.exceptions import ParameterException

        from sdtrack.errors import ParameterError

        try:
            self._declare()
        except ParameterException as err:  # an override of the wrong type (a read-only one)
            raise ParameterError(f"parameter {err}") from None
        # the values the overrides gave: checked now, with the library's checks
        values = {p: self.get_parameter(p).value for p in self._live_names()}
        result = self._check(values)
        if result is not None:
            raise ParameterError(result)
        self._apply(values)

    def _declare(self) -> None:
        s = self.setup
        ro = ParameterDescriptor(read_only=True, description="the scenario's; read-only (another "
                                 "value is another program: restart the node)")
        self.declare_parameter("period", s.period, ParameterDescriptor(
            read_only=True, description="sample period T (s): the scenario's"))
        c = s.scenario.controller
        self.declare_parameter("controller.kind", c.kind, ro)
        for name, kind in (("estimator", str), ("timestamps", bool), ("delay", int)):
            if name in type(c).model_fields:  # the options of this law kind only
                self.declare_parameter(f"controller.{name}", kind(getattr(c, name)), ro)
        for name in ("k1", "k2"):
            self.declare_parameter(f"controller.{name}", float(getattr(c, name)),
                                   ParameterDescriptor(description=f"gain {name} (> 0)",
                                                       dynamic_typing=True))
        lim = s.scenario.limits
        for name in ("u1", "u2"):
            self.declare_parameter(f"limits.{name}",
                                   float("inf") if lim is None else float(getattr(lim, name)),
                                   ParameterDescriptor(description=f"|{name}| limit (> 0, "
                                                       ".inf: none)", dynamic_typing=True))
        self.declare_parameter("stale_age", 3.0 * s.period, ParameterDescriptor(
            description="odometry older than this (s) stops the robot (zero command)",
            dynamic_typing=True))
        self.declare_parameter("lost_after", 0.1, ParameterDescriptor(
            description="sim time: wall seconds after the clock reaches a step before its "
                        "sample is taken as lost (wall time: half a period after the step)",
            dynamic_typing=True))
        self.declare_parameter("publish_accel", True, ParameterDescriptor(
            description="also publish the raw inputs on cmd_accel"))
        self.declare_parameter("future_tolerance", s.period, ParameterDescriptor(
            description="a stamp more than this (s) ahead of the node's clock is rejected",
            dynamic_typing=True))

    @staticmethod
    def _live_names() -> tuple[str, ...]:
        return ("controller.k1", "controller.k2", "limits.u1", "limits.u2", "stale_age",
                "lost_after", "future_tolerance", "publish_accel")

    def _check(self, values: dict[str, Any]) -> str | None:
        """None if ``values`` (parameter name -> value) is valid, else the library's message."""
        from sdtrack.validation import positive_finite

        try:
            self.setup.with_updates(values)  # the scenario's checks and the law's
            for name in ("stale_age", "lost_after", "future_tolerance"):
                positive_finite(name, values[name])
        except (SdtrackError, ValueError) as err:
            return str(err)
        return None

    def _apply(self, values: dict[str, Any]) -> None:
        law, limits = self.setup.with_updates(values)
        self.stepper.set_law(law)
        self.stepper.set_limits(limits)
        self.stale_age = float(values["stale_age"])
        self.lost_after = float(values["lost_after"])
        self.future_tolerance = float(values["future_tolerance"])
        self.publish_accel = bool(values["publish_accel"])

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        values = {p: self.get_parameter(p).value for p in self._live_names()}
        for p in params:
            if p.name in values:
                values[p.name] = p.value
        reason = self._check(values)
        if reason is not None:
            self.get_logger().warning(f"parameter update rejected: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        self._apply(values)
        return SetParametersResult(successful=True)

    # -- samples --------------------------------------------------------------------------

    def _count(self, name: str, why: str | None = None) -> None:
        self.log.counters[name] += 1
        if why is not None:
            self.log.messages.append(why)
            if name not in self._warned:  # said once per kind, counted always
                self._warned.add(name)
                self.get_logger().warning(why + " (counted in /diagnostics from now on)")

    def _rel(self, ns: int) -> float:
        """A time (whole ns) in seconds from the node's origin (the first sample's stamp):
        exact to the float64 of its nanoseconds, however far the clock is from its epoch."""
        return (ns - self._ns0) / 1e9

    def _now(self) -> float:
        """The node's clock, in seconds from its origin."""
        return self._rel(self.get_clock().now().nanoseconds)

    def _on_odom(self, msg: Odometry) -> None:
        received = time.perf_counter()
        self.log.counters["samples_received"] += 1
        sample = read_odometry(msg)
        ns = stamp_ns(msg.header.stamp)
        clock_ns = self.get_clock().now().nanoseconds
        if ns == self._last_ns and self._started:
            self.log.counters["duplicates"] += 1  # the same sample again: the same answer
            if self._answer is not None and self._answer[0] == ns:
                self._publish_again()
            return
        if ns <= self._last_ns:
            self._count("stamp_backwards", f"odometry stamp {ns / 1e9:.9f} s is not after "
                        f"the last one ({self._last_ns / 1e9:.9f} s): rejected")
            return
        if clock_ns > 0 and ns > clock_ns + round(self.future_tolerance * 1e9):
            self._count("stamp_future", f"odometry stamp {ns / 1e9:.9f} s is "
                        f"{(ns - clock_ns) / 1e9:.3g} s ahead of the node's clock "
                        f"({clock_ns / 1e9:.9f} s): rejected")
            return
        if not self._started:
            if sample.state is None:
                self._count(sample.reason, f"odometry rejected ({sample.reason}) before the "
                            "first sample: waiting for a valid one")
                return
            self._ns0, self._started = ns, True
            if self._pending_path is not None:
                self._on_path(self._pending_path)
        stamp = self._rel(ns)
        now = self._rel(clock_ns)
        k = self._step_of(stamp)
        if k < self._k:
            self._count("late", f"odometry of step {k} arrived after the step ran")
            return
        self._last_ns = ns
        if sample.state is None:  # a bad sample: the step runs on the lost-sample rule
            self._count(sample.reason, f"odometry with a {sample.reason.replace('_', ' ')} "
                        "field: rejected, the law runs its lost-sample rule")
            self._catch_up(k + 1)
            return
        if clock_ns > 0 and now - stamp > self.stale_age:
            self._count("stale", f"odometry {now - stamp:.3g} s old (stale_age = "
                        f"{self.stale_age:g} s): zero command")
            self._publish_zero(k)
            return
        self._last_good = stamp
        self._catch_up(k)
        self._sample_ns = ns
        self._run(k, sample.state, stamp, True, received, now - stamp)

    def _step_of(self, t: float) -> int:
        return round(t / self.T)

    def _catch_up(self, k: int) -> None:
        """Run the steps before ``k`` that had no sample, on the lost-sample rule (before
        any sample was accepted, nothing to hold: one zero command for them all)."""
        if self._last_y is None and self._k < k:
            self.log.counters["lost"] += k - self._k
            self._publish_zero(k - 1)
            self._k = k
            return
        while self._k < k and not self._ended:
            self._run(self._k, None, self._k * self.T, False, math.nan)

    def _on_watch(self) -> None:
        """Steps whose sample did not come, and stale odometry."""
        if not self._started or self._ended:
            return
        now = self._now()
        k = self._k
        if now < (k - 0.5) * self.T:
            self._window_since = None
            return
        wall = time.monotonic()
        if self._window_since is None:
            self._window_since = wall
        due = (wall - self._window_since > self.lost_after
               if self.get_clock().ros_time_is_active else now > (k + 0.5) * self.T)
        if not due:
            return
        if now - self._last_good > self.stale_age:
            if self._last_stale_step != k:
                self._count("stale", f"no odometry for {now - self._last_good:.3g} s "
                            f"(stale_age = {self.stale_age:g} s): zero command")
                self._last_stale_step = k
                self._publish_zero(k)
            return
        self._run(k, None, k * self.T, False, math.nan)

    # -- the step -------------------------------------------------------------------------

    def _reference_rows(self, k: int) -> tuple[np.ndarray, np.ndarray] | None:
        if self._grid is not None:
            if k + 1 >= self._grid.shape[0]:
                return None
            return self._grid[k], self._grid[k + 1]
        t = np.arange(k, k + 2) * self.T
        if t[1] > self._end * (1 + 1e-12) or t[0] < self._start:
            return None
        r = self._reference.derivatives(t)
        return r[0], r[1]

    def _run(self, k: int, state: tuple | None, stamp: float, fresh: bool,
             received: float, age: float = math.nan) -> None:
        """Step ``k`` on ``state`` (None: the lost-sample rule), sampled at ``stamp`` (s from
        the origin); publish its command."""
        rows = self._reference_rows(k)
        if rows is None:
            if not self._ended:
                self._ended = True
                self._count("reference_end", f"the reference ends at t = {self._end:g} s: "
                            "stopping (zero command)")
            self._publish_zero(k)
            self._k = k + 1
            return
        if fresh:
            self._last_y = tuple(state)
        else:
            self.log.counters["lost"] += 1
            if self._last_y is None:  # no sample accepted yet to hold: stay still
                self._publish_zero(k)
                self._k = k + 1
                return
        sigma_ns = self._sample_ns if fresh else self.get_clock().now().nanoseconds
        sigma = self._rel(sigma_ns)
        ti = None
        if self.stepper.timed:
            interval = self.T if k == 0 else sigma - self._last_run_sigma
            ti = timing_row(interval, (k + 1) * self.T - sigma, fresh,
                            self._last_delay if k > 0 else 0.0)
        t_start = time.perf_counter()
        u = self.stepper.step(StepInput(np.asarray(self._last_y), rows[0], rows[1], ti, k))
        t_law = time.perf_counter() - t_start
        write_ns = self._publish(k, u, sigma_ns)
        published = time.perf_counter()
        self._last_delay = (write_ns - sigma_ns) / 1e9
        self._last_run_sigma = sigma
        self._k = k + 1
        self._window_since = None
        self.log.counters["steps"] += 1
        self.log.steps.append(StepRecord(k, fresh, tuple(self._last_y), tuple(u), stamp,
                                         received, age, published, t_law))
        self._actual.append((stamp, self._last_y))

    def _write_stamp(self, k: int, sample_ns: int | None) -> int:
        """The stamp of step ``k``'s command (ns): the instant it is written, the node's
        clock, never before the sample it answers (None: before the step's nominal instant).
        In sim time, where a step takes no time, it is the sample's instant."""
        floor = self._ns0 + round(k * self.T * 1e9) if sample_ns is None else sample_ns
        return max(self.get_clock().now().nanoseconds, floor)

    def _publish(self, k: int, u: np.ndarray, sample_ns: int) -> int:
        """Publish step ``k``'s input ``u``; returns the stamp (ns)."""
        ns = self._write_stamp(k, sample_ns)
        stamp = from_ns(ns)
        cmd = TwistStamped()
        cmd.header.stamp = stamp
        cmd.header.frame_id = "base_link"
        cmd.twist.linear.x = float(self._last_y[2] + u[0] * self.T)
        cmd.twist.angular.z = float(u[1])
        if self.publish_accel:
            acc = AccelStamped()
            acc.header.stamp = stamp
            acc.header.frame_id = "base_link"
            acc.accel.linear.x = float(u[0])
            acc.accel.angular.z = float(u[1])
            self.accel_pub.publish(acc)
        else:
            acc = None
        self.cmd_pub.publish(cmd)
        self._answer = (sample_ns, cmd, acc)
        return ns

    def _publish_again(self) -> None:
        """The last command again, for a copy of the sample it answered (a robot that did
        not get it sends the sample again)."""
        if self._answer is not None:
            _, cmd, acc = self._answer
            if acc is not None:
                self.accel_pub.publish(acc)
            self.cmd_pub.publish(cmd)

    def _publish_zero(self, k: int) -> None:
        cmd = TwistStamped()
        cmd.header.stamp = from_ns(self._write_stamp(k, None))
        cmd.header.frame_id = "base_link"
        self.cmd_pub.publish(cmd)
        if self.publish_accel:
            acc = AccelStamped()
            acc.header.stamp = cmd.header.stamp
            acc.header.frame_id = "base_link"
            self.accel_pub.publish(acc)

    # -- the reference from a Path --------------------------------------------------------

    def _on_path(self, msg: Path) -> None:
        from sdtrack.deploy.ros.scenario import path_reference

        if self.setup.predictive:
            self._count("path_rejected", "reference_path rejected: the predictive law "
                        "previews the scenario's reference over its horizon (its preview is "
                        "laid out for the run); use a one-step law for a path")
            return

        if not self._started:  # checked now, in the origin of the first sample later
            origin = stamp_ns(msg.poses[0].header.stamp) if msg.poses else 0
            try:
                path_reference([(stamp_ns(p.header.stamp) - origin) / 1e9 for p in msg.poses],
                               [(p.pose.position.x, p.pose.position.y) for p in msg.poses],
                               self.T)
            except SdtrackError as err:
                self._count("path_rejected", f"reference_path rejected: {err}")
                return
            self._pending_path = msg
            self.get_logger().info("reference_path kept until the first odometry")
            return
        try:
            ref, end = path_reference([self._rel(stamp_ns(p.header.stamp))
                                       for p in msg.poses],
                                      [(p.pose.position.x, p.pose.position.y)
                                       for p in msg.poses], self.T)
        except SdtrackError as err:
            self._count("path_rejected", f"reference_path rejected: {err}")
            return
        self._reference, self._grid, self._end = ref, None, end
        self._start = ref.domain[0]
        self._ended = False
        self.get_logger().info(f"reference from reference_path: {len(msg.poses)} poses, "
                               f"to t = {end:g} s")
        self.publish_paths()

    # -- diagnostics ----------------------------------------------------------------------

    def check_publishers(self) -> None:
        """Count (and say once) each publisher of another message type on our topics."""
        for topic, want in (("odom", ODOMETRY_TYPE), ("reference_path", PATH_TYPE)):
            name = self.resolve_topic_name(topic)
            for info in self.get_publishers_info_by_topic(name):
                if info.topic_type == want:
                    continue
                key = f"{name}:{bytes(info.endpoint_gid).hex()}"
                if key in self._warned:
                    continue
                self._warned.add(key)
                self.log.counters["wrong_type_publishers"] += 1
                who = (f"node {info.node_namespace.rstrip('/')}/{info.node_name}"
                       if "UNKNOWN" not in info.node_name else "a publisher")
                why = (f"{who} publishes {info.topic_type} on {name}, which carries {want}: "
                       "its messages are not received")
                self.log.messages.append(why)
                self.get_logger().error(why)

    def publish_diagnostics(self) -> None:
        """``/diagnostics``: the counters, the law's step time, the law's status; the paths."""
        self.check_publishers()
        c = self.log.counters
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = DiagnosticStatus()
        st.name = f"{self.get_name()}: sdtrack law"
        st.hardware_id = self.setup.name
        bad = sum(c[n] for n in ("stale", "nonfinite", "zero_quaternion", "stamp_backwards",
                                 "stamp_future", "path_rejected", "wrong_type_publishers"))
        st.level = DiagnosticStatus.WARN if bad or c["lost"] else DiagnosticStatus.OK
        st.message = ("reference ended, stopped" if self._ended
                      else f"{c['steps']} steps, {c['lost']} lost, {bad} rejected or stale")
        times = [r.step_time for r in self.log.steps[-200:]]
        values = {**{k: str(v) for k, v in c.items()},
                  "law": self.setup.controller.name,
                  "solver_status": (f"qp_capped {self.stepper.counters['qp_capped']} "
                                    "(subproblems "
                                    "stopped at the pass limit: feasible, not optimal)"
                                    if self.setup.predictive
                                    else "none (a one-step law: no solver)"),
                  "step_time_median_us": f"{1e6 * float(np.median(times)):.1f}" if times else "",
                  "step_time_max_us": f"{1e6 * max(times):.1f}" if times else ""}
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr.status.append(st)
        self.diag_pub.publish(arr)
        self.publish_paths()

    def publish_paths(self) -> None:
        """The reference (on the period grid) and the sampled positions, as ``nav_msgs/Path``."""
        origin = self._ns0 / 1e9
        ref = Path()
        ref.header.frame_id = "odom"
        ref.header.stamp = self.get_clock().now().to_msg()
        if self._grid is not None:
            pts = [(5 * k * self.T, g[0]) for k, g in enumerate(self._grid[::5])]
        else:
            t = np.arange(0.0, self._end, 5 * self.T)
            pts = list(zip(t, self._reference.derivatives(t)[:, 0], strict=True))
        ref.poses = [_pose(origin + t, z[0], z[1], 0.0) for t, z in pts]
        self.ref_pub.publish(ref)
        act = Path()
        act.header = ref.header
        act.poses = [_pose(t, y[0], y[1], y[3]) for t, y in self._actual]
        self.actual_pub.publish(act)


def _pose(t: float, x: float, y: float, theta: float) -> PoseStamped:
    p = PoseStamped()
    p.header.stamp = to_stamp(max(t, 0.0))
    p.header.frame_id = "odom"
    p.pose.position.x = float(x)
    p.pose.position.y = float(y)
    qx, qy, qz, qw = yaw_quaternion(theta)
    o = p.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    return p
