"""The simulated robot: a scenario's plant, integrated exactly between commands.

The vehicle (the scenario's ``[truth]`` where it has one, else its plant) moves by its own
hold step (:func:`sdtrack.engine.run.reference_hold`: the exact ZOH step of the unicycle,
the step the loop runs), the model's states measured from it as the loop samples them, the
applied input held from one actuation to the next; the states on the nominal grid
``t_k = k T`` come from a hold from the segment that holds each instant, as in the loop.
It reads the raw inputs on ``cmd_accel`` (exact) and publishes ``nav_msgs/Odometry``; a
command answers the step whose sample interval ``[s_k, s_{k+1})`` holds its stamp.

Sim time (default): the node owns the clock and runs in lockstep with the controller. At
step ``k`` it sets ``/clock`` to the sample instant ``s_k``, publishes the odometry (unless
lost) and waits for the command of step ``k``, then holds the plant to ``s_{k+1}``. The
scenario's ``[timing]`` faults are drawn as :func:`~sdtrack.run.simulate.simulate` draws
them (:meth:`sdtrack.run.timing.Timing.table`) and applied to the messages and stamps: jitter
moves the sample instant and its stamp, a lost sample is not published, the latency delays
each command's actuation (a delay on the way to the plant: the controller, whose step takes
no sim time, is not told it), a lost actuator message is not applied. The sample instants
are whole nanoseconds, as the stamps carry them, so that the run is ``simulate()`` under
the recorded trace (:attr:`SimRobotNode.timing`).

Wall time: the node samples on a timer of period ``T`` with the machine's clock and applies
each command at its stamp (the instant it was written); a command that comes after the next
sample is lost. :meth:`SimRobotNode.wall_trace` gives the run as a timing trace.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from geometry_msgs.msg import AccelStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from sdtrack.deploy.ros.controller import QOS
from sdtrack.deploy.ros.messages import from_ns, on_wire, stamp_ns, to_stamp, write_odometry
from sdtrack.ir.columns import COLUMNS

_C = {name: j for j, name in enumerate(COLUMNS)}
RESEND_AFTER = 0.5
"""Sim time: wall seconds after which a sample still unanswered is sent again (the same
message: a controller that matched after it was sent receives it)."""
LATEST_SAMPLE = 0.45
"""Wall time: a sample is taken at most this many periods after its nominal instant (the
library's timing model needs each within half a period); a sampler tick that comes later
(the machine busy) samples at this bound, counted in ``late_samples``."""


def wire_timing(setup: Any) -> tuple[Any, np.ndarray]:
    """The scenario's timing as the wire carries it: ``(timing, table (N+1, columns))``.

    The sample instants of the scenario's draws (:meth:`~sdtrack.run.timing.Timing.table`,
    loop 0), rounded to the nanosecond of their stamps, with its losses and latency, as a
    :class:`~sdtrack.run.timing.Timing` with a trace (None: perfect timing), and the table
    the loop follows under it.
    """
    from sdtrack.run.timing import Timing, TimingTrace, perfect_table, timing_table

    T, N = setup.period, setup.n_steps
    timing = setup.timing
    if timing is None or timing.perfect:
        return None, perfect_table(T, N)[0]
    timing.check(T, N, 1)
    drawn = timing.table(T, N, 1)[0]
    k = np.arange(N + 1)
    instants = np.array([on_wire(v) for v in k * T + drawn[:, _C["offset"]]])
    instants[0] = 0.0
    # lost actuator messages: a step that ran whose output did not reach the plant
    lost_a = (drawn[:, _C["apply"]] < 0.5) & (drawn[:, _C["run"]] > 0.5)
    lost_a[-1] = False
    trace = TimingTrace(sample_times=instants, sample_lost=drawn[:, _C["fresh"]] < 0.5,
                        actuator_lost=lost_a)
    wire = Timing(latency=timing.latency, trace=trace, seed=timing.seed)
    wire.check(T, N, 1)
    return wire, timing_table(wire, T, N, 1)[0]


class SimRobotNode(Node):
    """A scenario's plant as a ROS 2 robot (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Validated; its plant, initial state, period, horizon and ``[timing]``.
    base_dir : path
        The scenario file's folder.
    context : rclpy.Context, optional
    node_name : str
    wall_time : bool
        False (default): sim time, the node publishes ``/clock`` and runs in lockstep with
        the controller, with the scenario's ``[timing]`` faults. True: wall time, the node
        samples on a timer of period ``T`` and applies each command when it arrives (the
        timing is the machine's own; the scenario's ``[timing]`` is refused).
    command_timeout : float
        Sim time: wall seconds to wait for a command before the run is stopped as failed.

    Attributes
    ----------
    states : array (N+1, n)
        The plant on the nominal grid ``t_k = k T`` (as ``simulate()``'s ``states``).
    inputs : array (N, p)
        The input applied at the end of each step (as ``simulate()``'s ``inputs``).
    sample_times, sample_states : arrays (N+1,) and (N+1, n)
        The sample instants (from the first, s) and the plant there.
    computation_times : array (N,)
        Wall time: from each sample to the arrival of its command (0 where none arrived in
        the period).
    actuator_lost : array of bool (N+1,)
        Wall time: the commands that did not arrive before the next sample.
    done : threading.Event
        Set at the end of the run (or on a failure, :attr:`failure` then says why).
    """

    def __init__(self, scenario: Any, base_dir: Any = ".", *, context: Any = None,
                 node_name: str = "sdtrack_sim_robot", wall_time: bool = False,
                 command_timeout: float = 10.0) -> None:
        from sdtrack.deploy.ros.scenario import NodeScenario
        from sdtrack.engine.run import reference_hold
        from sdtrack.errors import ConfigError

        self.setup = s = NodeScenario(scenario, base_dir)
        if wall_time and s.timing is not None:
            raise ConfigError(f"scenario {s.name!r}: in wall time the timing is the "
                              "machine's own; remove [timing] (or run in sim time)")
        super().__init__(node_name, context=context)
        self.wall_time = bool(wall_time)
        self.T, self.N = s.period, s.n_steps
        self.vehicle = s.vehicle  # the scenario's truth, else its plant
        self.hold = reference_hold(self.vehicle)
        self._measured = list(s.measured())
        self._offset = s.measurement_offset()  # y = M x + b (a truth's measurement bias)
        if self.wall_time:
            self.timing, self.table = None, None
        else:
            self.timing, self.table = wire_timing(s)
        self.timed = self.wall_time or self.timing is not None
        n, p = self.vehicle.n_states, s.plant.n_inputs
        self.states = np.full((self.N + 1, n), np.nan)
        self.inputs = np.full((self.N, p), np.nan)
        self.sample_states = np.full((self.N + 1, n), np.nan)
        self.sample_times = (np.full(self.N + 1, np.nan) if self.wall_time else
                             np.arange(self.N + 1) * self.T + self.table[:, _C["offset"]])
        self._offsets = (np.zeros(self.N + 1) if self.wall_time
                         else self.table[:, _C["offset"]].copy())  # s_k - k T
        self.computation_times = np.zeros(self.N + 1)
        self.actuator_lost = np.zeros(self.N + 1, dtype=bool)
        self.late_commands = 0
        self.late_samples = 0
        self.resent = 0
        self._resent_k = 0
        self.ignored_commands = 0
        self._x = tuple(float(v) for v in s.vehicle_state())
        self.states[0] = self._x
        self._a = None  # the applied input
        self._grid_next = 1
        self._k = 0
        self._ns0 = 0  # wall time: the first sample's clock (ns)
        self._ns_now = 0  # wall time: the clock of the sample being taken (ns)
        self._received: dict[int, tuple[float, tuple[float, float]]] = {}
        self._owed = 0  # wall time: commands of past steps not come by their next sample
        self.command_timeout = float(command_timeout)
        self._waiting_since = time.monotonic()
        self.done = threading.Event()
        self.failure: str | None = None
        self._started = False
        self._ready_since: float | None = None
        self.settle = 0.5 if self.wall_time else 0.0
        self.hold(self._x, (0.0, 0.0), self.T)  # warm: the first step costs what others do
        self.clock_pub = (None if self.wall_time
                          else self.create_publisher(Clock, "/clock", QOS))
        self.odom_pub = self.create_publisher(Odometry, "odom", QOS)
        self.accel_sub = self.create_subscription(AccelStamped, "cmd_accel", self._on_command,
                                                  QOS)
        from rclpy.clock import Clock as RClock
        from rclpy.clock import ClockType

        steady = RClock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(0.05, self._on_watch, clock=steady)
        self._sampler = None

    @property
    def started(self) -> bool:
        """True once the run has begun (the nodes found each other)."""
        return self._started

    @property
    def step(self) -> int:
        """The step the robot is in."""
        return self._k

    def ready(self) -> bool:
        """True once a controller listens to the odometry and commands this robot."""
        return (self.odom_pub.get_subscription_count() > 0
                and self.accel_sub.get_publisher_count() > 0
                and (self.clock_pub is None or self.clock_pub.get_subscription_count() > 0))

    def _on_watch(self) -> None:
        if self.done.is_set():
            return
        if not self._started:
            if not self.ready():
                self._ready_since = None
                return
            if self._ready_since is None:  # let the discovery settle before the first sample
                self._ready_since = time.monotonic()
            if time.monotonic() - self._ready_since >= self.settle:
                self._started = True
                if self.wall_time:
                    from rclpy.clock import Clock as RClock
                    from rclpy.clock import ClockType

                    self._ns0 = self.get_clock().now().nanoseconds
                    self._publish_sample()
                    self._sampler = self.create_timer(
                        self.T, self._on_sample, clock=RClock(clock_type=ClockType.STEADY_TIME))
                else:
                    self._publish_sample()
            return
        waited = time.monotonic() - self._waiting_since
        if not self.wall_time and waited > RESEND_AFTER * (self._resent_k + 1) \
                and waited <= self.command_timeout:
            # a controller that matched after the sample was sent (discovery is not over
            # when both ends see each other): the same sample again, the same stamp
            self._resent_k += 1
            self.resent += 1
            self._send(self._k)
            return
        if not self.wall_time and waited > self.command_timeout:
            self.failure = (f"no command for step {self._k} within {self.command_timeout:g} s "
                            "of wall time")
            self.get_logger().error(self.failure)
            self.done.set()

    # -- sim time: lockstep on /clock ---------------------------------------------------

    def _publish_sample(self) -> None:
        self._resent_k = 0
        self._send(self._k)
        self._waiting_since = time.monotonic()

    def _send(self, k: int) -> None:
        """Publish the sample of step ``k`` (and in sim time the clock at its instant)."""
        if self.wall_time:
            if k == 0:
                self._ns_now = self._ns0
            stamp = from_ns(self._ns_now)  # the instant of the sample, exactly
            self.sample_times[k] = (self._ns_now - self._ns0) / 1e9
        else:
            stamp = float(self.sample_times[k])
            self.clock_pub.publish(Clock(clock=to_stamp(stamp)))
        self.sample_states[k] = self._x
        if self.wall_time or self.table[k, _C["fresh"]] > 0.5 or k == 0:
            msg = Odometry()
            write_odometry(msg, stamp, self.sample_states[k, self._measured] + self._offset)
            self.odom_pub.publish(msg)

    def _on_command(self, msg: AccelStamped) -> None:
        """A command answers the step whose sample interval holds its stamp (the instant it
        was written): ``s_k <= stamp < s_{k+1}``. In wall time the commands come in the order
        of their steps (one per step, reliable delivery): one still owed by a past step
        (not there at the next sample) is that step's, come late, and is dropped."""
        if self.done.is_set() or not self._started:
            return
        ns = stamp_ns(msg.header.stamp)
        u = (float(msg.accel.linear.x), float(msg.accel.angular.z))
        k = self._k
        if self.wall_time:
            if self._owed > 0:  # a past step's command, after its period: not applied
                self._owed -= 1
                self.ignored_commands += 1
                return
            if ns < self._ns_now or k in self._received:
                self.ignored_commands += 1
                return
            self._received[k] = ((ns - self._ns_now) / 1e9, u)
            return
        lo = round(float(self.sample_times[k]) * 1e9)
        hi = round(float(self.sample_times[k + 1]) * 1e9)
        if not lo <= ns < hi:
            self.ignored_commands += 1
            return
        self._advance(u, self._sim_row(k))
        self._next()

    def _next(self) -> None:
        self._k += 1
        if self._k == self.N:
            if not self.wall_time:
                self.sample_states[self.N] = self._x
                self.clock_pub.publish(Clock(clock=to_stamp(float(self.sample_times[self.N]))))
            self._finish_grid()
            self.done.set()
            return
        self._publish_sample()

    # -- wall time: a sampler on a timer ------------------------------------------------

    def _on_sample(self) -> None:
        """The instant ``s_{k+1}``: hold step ``k`` to it, then sample (wall time)."""
        if self.done.is_set():
            return
        k = self._k
        ns = self.get_clock().now().nanoseconds
        latest = self._ns0 + round(((k + 1) + LATEST_SAMPLE) * self.T * 1e9)
        if ns > latest:  # the simulation ran late: the sensor sampled on time
            self.late_samples += 1
            ns = latest
        self._ns_now = ns
        s_next = (ns - self._ns0) / 1e9
        got = self._received.pop(k, None)
        if got is None:
            self._owed += 1  # its command, when it comes, is late
        elif got[0] >= s_next - self.sample_times[k]:
            got = None  # written at or after the next sample: too late
        if got is None:
            self.late_commands += 1
            self.actuator_lost[k] = True
            u = self._a if self._a is not None else (0.0, 0.0)
            c = 0.0
        else:
            c, u = got
        self.computation_times[k] = c
        # the table's row, by the scheduler's own formulas (sdtrack.run.timing)
        off_k = self.sample_times[k] - k * self.T
        off_next = s_next - (k + 1) * self.T
        if k == 0:
            off_k = 0.0
        self._offsets[k + 1] = off_next
        row = {"offset": off_k, "offset_next": off_next, "d1": c,
               "d2": self.T + (off_next - off_k) - c, "apply": got is not None}
        self.sample_times[k + 1] = s_next
        self._advance(u, row)
        if self._k + 1 == self.N:
            self.sample_states[self.N] = self._x
        self._next()
        if self.done.is_set() and self._sampler is not None:
            self._sampler.cancel()

    # -- the plant ------------------------------------------------------------------------

    def _sim_row(self, k: int) -> dict[str, Any]:
        row = self.table[k]
        return {"offset": row[_C["offset"]], "offset_next": self.table[k + 1, _C["offset"]],
                "d1": row[_C["d1"]], "d2": row[_C["d2"]], "apply": row[_C["apply"]] > 0.5}

    def _advance(self, u: tuple[float, float], row: dict[str, Any]) -> None:
        """Hold the plant from ``s_k`` to ``s_{k+1}``: the applied input for ``d1``, then
        the command ``u`` of step ``k`` (if it reaches the plant) for ``d2``; the states at
        the grid instants in between by an exact hold from their segment (as the loop)."""
        k, T, h = self._k, self.T, self.hold
        if not self.timed:
            self._x = h(self._x, u, T)
            self.states[k + 1] = self._x
            self.inputs[k] = u
            return
        a = u if self._a is None else self._a  # U_0 is applied from s_0
        xa, aa = self._x, a
        d1 = float(row["d1"])
        x = h(xa, aa, d1)
        xb = x
        if row["apply"]:
            a = u
        x = h(x, a, float(row["d2"]))
        while (self._grid_next <= self.N
               and (self._grid_next - k - 1) * T - row["offset_next"] < 0.0):
            tau = (self._grid_next - k) * T - row["offset"]
            self.states[self._grid_next] = (h(xb, a, float(tau - d1)) if tau >= d1
                                            else h(xa, aa, float(tau)))
            self._grid_next += 1
        self._x, self._a = x, a
        self.inputs[k] = a

    def _finish_grid(self) -> None:
        """The grid instants after the last sample: held from it, one to the next."""
        if not self.timed:
            return
        xf, tf = self._x, 0.0
        e_n = self._offsets[self.N]
        for g in range(self._grid_next, self.N + 1):
            tau = (g - self.N) * self.T - e_n
            xf = self.hold(xf, self._a, float(tau - tf))
            tf = tau
            self.states[g] = xf

    def wall_trace(self, sample_lost: Any) -> Any:
        """Wall time: the run as a :class:`~sdtrack.run.timing.Timing` trace (the sample
        instants, the computation times to each command's arrival, the commands lost),
        with ``sample_lost`` the steps the controller ran on its lost-sample rule."""
        from sdtrack.run.timing import Timing, TimingTrace

        lost = np.zeros(self.N + 1, dtype=bool)
        lost[np.asarray(sample_lost, dtype=int)] = True
        trace = TimingTrace(sample_times=self.sample_times.copy(),
                            computation_times=self.computation_times.copy(),
                            sample_lost=lost, actuator_lost=self.actuator_lost.copy())
        return Timing(trace=trace)
