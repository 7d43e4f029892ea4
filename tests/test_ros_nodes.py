"""The ROS 2 nodes over real DDS (loopback only, each test its own ROS_DOMAIN_ID).

They need the extra 'ros' (in the test extra): skipped without it (pip install
"sdtrack[ros]"), except in CI, where they must run.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI") != "true":
    pytest.importorskip("rclpy", reason='the ROS 2 extra is not installed: pip install '
                        '"sdtrack[ros]"')
    pytest.importorskip("nav_msgs.msg", reason='the ROS 2 extra is not installed: pip '
                        'install "sdtrack[ros]"')

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from sdtrack.config.scenario import digital_run, load_scenario, parse_scenario
from sdtrack.deploy.ros import NO_LOG_FILES
from sdtrack.deploy.ros.controller import QOS, ControllerNode
from sdtrack.deploy.ros.demo import run_demo
from sdtrack.deploy.ros.messages import to_stamp, write_odometry
from sdtrack.errors import ParameterError
from sdtrack.run.simulate import reference_grid, simulate
from sdtrack.run.stepper import LawStepper, StepInput

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper.toml"
T = 0.03

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # loopback only


_DOMAINS = itertools.count(1 + os.getpid() % 180)


def _domain(request) -> int:
    """A DDS domain of this test's own: the next of the process (a test never shares one
    with a test before it, whose participants discovery may still list), from an offset of
    the process (another run at the same time uses others)."""
    return next(_DOMAINS)


def _paper(**changes):
    sc = load_scenario(PAPER)
    data = sc.model_dump(exclude_none=True)
    for key, value in changes.items():
        section, _, field = key.rpartition(".")
        (data.setdefault(section, {}) if section else data)[field] = value
    return parse_scenario(data, "test scenario")


# -- equivalence over DDS ----------------------------------------------------------------

def _over_dds(sc, request):
    """``(run, res, dx, du)``: scenario ``sc`` through both nodes over DDS, its simulate()
    run, and their largest state and input differences."""
    run = run_demo(sc, PAPER.parent, domain_id=_domain(request), timeout=120)
    res = digital_run(sc, PAPER.parent).simulate()
    return (run, res, np.abs(run.result.states - res.states).max(),
            np.abs(run.result.inputs - res.inputs).max())


def _compare(run, res, tol):
    dx = np.abs(run.result.states - res.states).max()
    du = np.abs(run.result.inputs - res.inputs).max()
    assert dx <= tol and du <= tol * 1e3, (dx, du)
    return dx, du


def test_paper_sd_over_dds_equals_simulate(request):
    """The paper scenario (SD, RK4, T = 30 ms) through both nodes in sim time gives
    simulate()'s states and inputs. Tolerance: the heading crosses the wire as a quaternion
    (sin, cos of theta/2, read back by atan2): within 1e-15 rad of the state (measured 8.9e-16
    over |theta| <= 30), which the stable loop carries through to its states at the 1e-13 m
    level; the states of the run are tens of metres. 1e-12 m (and 1e-9 in the inputs, up to
    ~400 m/s^2, whose 1e-12 relative is 4e-10) bounds it."""
    sc = _paper()
    run = run_demo(sc, PAPER.parent, domain_id=_domain(request), timeout=120)
    res = digital_run(sc, PAPER.parent).simulate()
    assert run.controller_log.counters["steps"] == 133
    assert run.controller_log.counters["lost"] == 0
    dx = np.abs(run.result.states - res.states).max()
    du = np.abs(run.result.inputs - res.inputs).max()
    assert dx <= 1e-12, dx
    assert du <= 1e-9, du
    m_ros = run.result.metrics()["max_error_after_2s_m"]
    m_lib = res.metrics()["max_error_after_2s_m"]
    assert abs(float(m_ros) - float(m_lib)) <= 1e-12
    assert 0.06 < float(m_ros) < 0.075  # the paper's 0.067 m


def test_timestamp_law_with_loss_and_jitter_over_dds(request):
    """The timestamp-aware SD law with 10 % of the odometry lost and +-10 % stamp jitter:
    the node's inputs are the library's for the recorded trace (the instants the stamps
    carried, the losses), and so are the states."""
    sc = _paper(**{"controller.timestamps": True,
                   "timing": {"jitter_fraction": 0.1, "sample_loss": 0.1, "seed": 7}})
    run = run_demo(sc, PAPER.parent, domain_id=_domain(request), lost_after=0.05,
                   timeout=120)
    log = run.controller_log
    lost = [r.k for r in log.steps if not r.fresh]
    assert 5 <= len(lost) <= 30 and log.counters["lost"] == len(lost)
    trace = run.timing.trace
    assert np.array_equal(np.flatnonzero(trace.sample_lost), lost)
    offsets = trace.sample_times - np.arange(134) * T
    assert 0.8 * 0.1 * T < np.abs(offsets).max() <= 0.1 * T * (1 + 1e-9)
    d = digital_run(sc, PAPER.parent)
    res = simulate(d.controller, d.reference, d.x0, d.period, d.t_end, plant=d.plant,
                   timing=run.timing)
    du = np.abs(run.result.inputs - res.inputs).max()
    dx = np.abs(run.result.states - res.states).max()
    assert du <= 1e-9, du
    assert dx <= 1e-12, dx


def test_predictive_law_over_dds_equals_simulate(request):
    """The predictive law (H = 10, under |u| <= (400, 60), V >= 0.5) through both nodes, its
    own C stepped by the node: simulate()'s states within 1e-11 m and inputs within 1e-9
    (measured 4.3e-13 m and 2.3e-11: the heading's quaternion round trip, 1e-15 rad, moves
    the Gauss-Newton iterates by a few ulps of inputs in the hundreds)."""
    run, _, dx, du = _over_dds(load_scenario(ROOT / "examples" / "predictive.toml"), request)
    assert dx <= 1e-11 and du <= 1e-9, (dx, du)
    assert run.controller_log.counters["steps"] == 133


def test_truth_over_dds_equals_simulate(request):
    """A scenario's [truth] (tests/scenarios/truth_lag.toml: 10 ms first-order actuators and a
    heading-rate bias the law's model does not have): the robot integrates the truth by its
    own hold, publishes the model's states measured from it, and gives simulate()'s states
    (the truth's six) within 1e-10 (measured 2.2e-12: the truth's RK4 substeps carry the
    heading's quaternion round trip a little further than the exact ZOH step does)."""
    run, res, dx, du = _over_dds(load_scenario(ROOT / "tests" / "scenarios" / "truth_lag.toml"),
                                 request)
    assert run.result.states.shape == res.states.shape == (267, 6)
    assert dx <= 1e-10 and du <= 1e-9, (dx, du)


# -- a controller alone, driven by a probe node --------------------------------------------

class Probe(Node):
    """Publishes /clock, odometry and paths; records the controller's commands."""

    def __init__(self, context):
        super().__init__("probe", context=context)
        self.clock = self.create_publisher(Clock, "/clock", QOS)
        self.odom = self.create_publisher(Odometry, "odom", QOS)
        self.path = self.create_publisher(PathMsg, "reference_path", 1)
        self.accel: list = []
        self.cmd: list = []
        self.diagnostics: list = []
        self.create_subscription(AccelStamped, "cmd_accel", self.accel.append, QOS)
        self.create_subscription(TwistStamped, "cmd_vel", self.cmd.append, QOS)
        self.diag = self.create_subscription(DiagnosticArray, "/diagnostics",
                                             self.diagnostics.append, 10)
        self.paths: dict[str, list] = {"reference": [], "actual": []}
        for name, got in self.paths.items():
            self.create_subscription(PathMsg, f"sdtrack/{name}_path", got.append, 1)

    def tick(self, t):
        self.clock.publish(Clock(clock=to_stamp(t)))

    def send(self, t, x, stamp=None, mutate=None):
        msg = Odometry()
        write_odometry(msg, t if stamp is None else stamp, x)
        if mutate is not None:
            mutate(msg)
        self.odom.publish(msg)


class Graph:
    """Nodes, each in a context of its own (its own DDS participant), spun in threads."""

    def __init__(self, domain):
        self.domain = domain
        self.items: list = []
        self.stop = threading.Event()

    def context(self, args=()):
        ctx = rclpy.Context()
        rclpy.init(context=ctx, args=["test", *NO_LOG_FILES, *args], domain_id=self.domain)
        return ctx

    def spin(self, node, ctx):
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        errors: list = []

        def run():
            while not self.stop.is_set():
                try:
                    ex.spin_once(timeout_sec=0.02)
                except Exception as err:  # a callback that raised: the test fails on it
                    errors.append(err)
                    return

        th = threading.Thread(target=run, daemon=True)
        th.start()
        self.items.append((ctx, node, ex, th, errors))
        return errors

    def close(self):
        self.stop.set()
        for ctx, node, ex, th, _ in self.items:
            th.join(5)
            ex.shutdown(timeout_sec=1)
            node.destroy_node()
            rclpy.shutdown(context=ctx)


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return False


@pytest.fixture
def graph(request):
    g = Graph(_domain(request))
    yield g
    g.close()


def _controller(graph, sc=None, overrides=(), args=()):
    ctx = graph.context(args)
    node = ControllerNode(sc or _paper(), PAPER.parent, context=ctx, parameter_overrides=[
        Parameter("use_sim_time", Parameter.Type.BOOL, True),
        Parameter("lost_after", Parameter.Type.DOUBLE, 0.05), *overrides])
    errors = graph.spin(node, ctx)
    return node, errors


def _probe(graph):
    ctx = graph.context()
    probe = Probe(ctx)
    graph.spin(probe, ctx)
    return probe


def test_wire_faults_are_counted_never_a_crash(graph):
    sc = _paper()
    ctrl, errors = _controller(graph, sc, overrides=[
        Parameter("stale_age", Parameter.Type.DOUBLE, 0.3)])
    probe = _probe(graph)
    assert _wait(lambda: probe.odom.get_subscription_count() > 0
                 and probe.clock.get_subscription_count() > 0
                 and ctrl.accel_pub.get_subscription_count() > 0
                 and ctrl.cmd_pub.get_subscription_count() > 0)
    d = digital_run(sc, PAPER.parent)
    x = np.asarray(d.x0, float)
    grid = reference_grid([d.reference], np.arange(134) * T)[0]
    c = ctrl.log.counters

    def step_to(t):
        probe.tick(t)
        assert _wait(lambda: abs(ctrl._now() - t) < 1e-9)

    # k = 0: a good sample, answered
    step_to(0.0)
    probe.send(0.0, x)
    assert _wait(lambda: len(probe.accel) == 1)
    # k = 1: NaN position -> rejected, the lost-sample rule (the law reads y_0 again)
    step_to(T)
    probe.send(T, x, mutate=lambda m: setattr(m.pose.pose.position, "x", math.nan))
    assert _wait(lambda: len(probe.accel) == 2)
    assert c["nonfinite"] == 1 and c["lost"] == 1
    oracle = LawStepper(d.controller, d.plant, T)
    oracle.step(StepInput(x, grid[0], grid[1]))
    u1 = oracle.step(StepInput(x, grid[1], grid[2]))
    got = probe.accel[1].accel
    assert (got.linear.x, got.angular.z) == (u1[0], u1[1])
    # k = 2: a zero quaternion -> rejected, lost-sample rule
    step_to(2 * T)

    def zero_q(m):
        o = m.pose.pose.orientation
        o.x = o.y = o.z = o.w = 0.0

    probe.send(2 * T, x, mutate=zero_q)
    assert _wait(lambda: len(probe.accel) == 3)
    assert c["zero_quaternion"] == 1 and c["lost"] == 2
    # k = 3: a stamp that goes backwards -> rejected; the step runs lost after lost_after
    step_to(3 * T)
    probe.send(3 * T, x, stamp=0.5 * T)
    assert _wait(lambda: len(probe.accel) == 4)
    assert c["stamp_backwards"] == 1 and c["lost"] == 3
    # k = 4: a stamp from the future -> rejected
    step_to(4 * T)
    probe.send(4 * T, x, stamp=4 * T + 10.0)
    assert _wait(lambda: len(probe.accel) == 5)
    assert c["stamp_future"] == 1 and c["lost"] == 4
    # infinite speed -> rejected too
    step_to(5 * T)
    probe.send(5 * T, x, mutate=lambda m: setattr(m.twist.twist.linear, "x", math.inf))
    assert _wait(lambda: len(probe.accel) == 6)
    assert c["nonfinite"] == 2
    # odometry stops while the clock goes on: stale (older than stale_age) -> a zero command
    n = len(probe.cmd)
    step_to(20 * T)
    assert _wait(lambda: c["stale"] >= 1 and len(probe.cmd) > n)
    zero = probe.cmd[-1].twist
    assert (zero.linear.x, zero.angular.z) == (0.0, 0.0)
    # a sample that arrives stale (stamp 0.4 s behind the clock): a zero command
    step_to(40 * T)
    stale_before = c["stale"]
    probe.send(40 * T - 0.4, x)
    assert _wait(lambda: c["stale"] > stale_before)
    assert probe.cmd[-1].twist.linear.x == 0.0
    for m in probe.accel:
        assert math.isfinite(m.accel.linear.x) and math.isfinite(m.accel.angular.z)
    assert not errors
    assert c["samples_received"] == 7
    # the counters reach /diagnostics (published about once a second, and here at once)
    assert _wait(lambda: ctrl.diag_pub.get_subscription_count() > 0)
    ctrl.publish_diagnostics()
    assert _wait(lambda: any(len(a.status) for a in probe.diagnostics))
    values = {kv.key: kv.value for kv in probe.diagnostics[-1].status[0].values}
    assert values["nonfinite"] == "2" and values["zero_quaternion"] == "1"
    assert values["stamp_backwards"] == "1" and values["stamp_future"] == "1"
    assert int(values["stale"]) >= 2 and values["law"] == "sd"
    assert probe.diagnostics[-1].status[0].level == DiagnosticStatus.WARN


def test_a_sample_sent_again_gets_the_same_command(graph):
    """A robot that did not get its command sends the sample again: the node answers the
    copy with the same command (the law is not stepped twice)."""
    ctrl, errors = _controller(graph)
    probe = _probe(graph)
    assert _wait(lambda: probe.odom.get_subscription_count() > 0
                 and ctrl.accel_pub.get_subscription_count() > 0)
    x = np.asarray(digital_run(_paper(), PAPER.parent).x0, float)
    probe.tick(0.0)
    probe.send(0.0, x)
    assert _wait(lambda: len(probe.accel) == 1)
    probe.send(0.0, x)
    assert _wait(lambda: len(probe.accel) == 2)
    a, b = probe.accel
    assert (a.accel.linear.x, a.accel.angular.z, a.header.stamp) == \
        (b.accel.linear.x, b.accel.angular.z, b.header.stamp)
    assert ctrl.log.counters["duplicates"] == 1 and ctrl.log.counters["steps"] == 1
    assert not errors


def test_a_stale_first_sample_then_a_bad_one(graph):
    """The first odometry stale, the next one NaN: zero commands, the law never stepped on
    nothing, then a good sample runs the law."""
    ctrl, errors = _controller(graph)
    probe = _probe(graph)
    assert _wait(lambda: probe.odom.get_subscription_count() > 0
                 and ctrl.cmd_pub.get_subscription_count() > 0)
    x = np.asarray(digital_run(_paper(), PAPER.parent).x0, float)
    probe.tick(1.0)
    assert _wait(lambda: abs(ctrl._now() - 1.0) < 1e-9)
    probe.send(1.0, x, stamp=0.5)  # 0.5 s old: stale
    assert _wait(lambda: len(probe.cmd) == 1)
    probe.send(1.0, x, stamp=0.5 + 10 * T,
               mutate=lambda m: setattr(m.pose.pose.position, "y", math.nan))
    assert _wait(lambda: ctrl.log.counters["nonfinite"] == 1)
    probe.send(1.0, x, stamp=0.5 + 16 * T)  # 0.02 s old: fresh, step 16
    assert _wait(lambda: ctrl.log.counters["steps"] == 1)
    assert all((m.twist.linear.x, m.twist.angular.z) == (0.0, 0.0) for m in probe.cmd[:-1])
    assert not errors


def test_zero_command_at_the_reference_end(graph):
    """A run of 3 periods: the law answers steps 0 to 2, and from step 3 on (the reference's
    end) the node publishes a zero command and says so once."""
    sc = _paper(t_end=0.09, steady_state_from=0.0)
    ctrl, errors = _controller(graph, sc)
    probe = _probe(graph)
    assert _wait(lambda: probe.odom.get_subscription_count() > 0
                 and ctrl.accel_pub.get_subscription_count() > 0)
    x = np.asarray(digital_run(sc, PAPER.parent).x0, float)
    for k in range(5):
        probe.tick(k * T)
        assert _wait(lambda k=k: abs(ctrl._now() - k * T) < 1e-9)
        probe.send(k * T, x)
        assert _wait(lambda k=k: len(probe.accel) == k + 1)
    u = [(m.accel.linear.x, m.accel.angular.z) for m in probe.accel]
    assert all(abs(a) > 0 for a, _ in u[:3])
    assert u[3:] == [(0.0, 0.0), (0.0, 0.0)]
    assert ctrl.log.counters["reference_end"] == 1 and ctrl.log.counters["steps"] == 3
    # the reference and the sampled positions as nav_msgs/Path, for RViz
    assert _wait(lambda: ctrl.actual_pub.get_subscription_count() > 0)
    ctrl.publish_paths()
    assert _wait(lambda: probe.paths["actual"] and probe.paths["reference"])
    assert len(probe.paths["actual"][-1].poses) == 3
    assert probe.paths["actual"][-1].poses[0].pose.position.x == x[0]
    assert len(probe.paths["reference"][-1].poses) >= 1
    assert not errors


def test_wrong_message_type_is_a_log_line(graph):
    ctrl, errors = _controller(graph)
    ctx = graph.context()
    other = Node("wrong_publisher", context=ctx)
    pub = other.create_publisher(String, "odom", 10)
    graph.spin(other, ctx)
    assert _wait(lambda: any(i.topic_type == "std_msgs/msg/String"
                             for i in ctrl.get_publishers_info_by_topic("/odom")))
    pub.publish(String(data="not odometry"))
    ctrl.check_publishers()
    ctrl.check_publishers()  # said once per publisher
    assert ctrl.log.counters["wrong_type_publishers"] == 1
    line = [m for m in ctrl.log.messages if "std_msgs/msg/String" in m]
    assert line and "publishes std_msgs/msg/String on /odom, which carries " \
        "nav_msgs/msg/Odometry" in line[0]
    assert ctrl.log.counters["samples_received"] == 0
    assert not errors


def _path(stamps, points):
    msg = PathMsg()
    for t, (x, y) in zip(stamps, points, strict=True):
        p = PoseStamped()
        p.header.stamp = to_stamp(t)
        p.pose.position.x, p.pose.position.y = float(x), float(y)
        p.pose.orientation.w = 1.0
        msg.poses.append(p)
    return msg


def test_bad_paths_are_rejected_with_the_reason(graph):
    ctrl, errors = _controller(graph)
    probe = _probe(graph)
    assert _wait(lambda: probe.path.get_subscription_count() > 0)
    c = ctrl.log.counters
    cases = [
        (_path([0.0, 1.0], [(0, 0), (1, 0)]), "at least 3 poses"),
        (_path([0.0, 2.0, 1.0, 3.0], [(0, 0), (1, 0), (2, 0), (3, 0)]), "stamps must increase"),
        (_path([0.0, 1.0, 2.0, 3.0], [(0, 0), (1, 0), (1, 0), (2, 0)]), "singular"),
    ]
    for i, (msg, why) in enumerate(cases):
        probe.path.publish(msg)
        assert _wait(lambda i=i: c["path_rejected"] == i + 1), why
        assert why in ctrl.log.messages[-1]
    good = _path(np.linspace(0, 4, 9), [(t, 0.5 * t * t) for t in np.linspace(0, 4, 9)])
    probe.path.publish(good)  # before any odometry: checked, kept for the time origin
    assert _wait(lambda: ctrl._pending_path is not None)
    assert ctrl._grid is not None  # still the scenario's reference
    probe.tick(0.0)
    assert _wait(lambda: probe.odom.get_subscription_count() > 0)
    probe.send(0.0, (0.0, 0.0, 1.0, 0.0))
    assert _wait(lambda: ctrl._grid is None)
    assert c["path_rejected"] == 3 and abs(ctrl._end - 4.0) < 1e-12
    assert not errors


def test_parameters_validated_by_the_library(graph):
    ctrl, errors = _controller(graph)
    bad = ctrl.set_parameters([Parameter("controller.k1", Parameter.Type.DOUBLE, -1.0)])[0]
    assert not bad.successful and "controller.k1" in bad.reason
    assert "greater than 0" in bad.reason
    assert ctrl.get_parameter("controller.k1").value == 14.0
    bad = ctrl.set_parameters([Parameter("limits.u1", Parameter.Type.DOUBLE, 0.0)])[0]
    assert not bad.successful and "limits.u1" in bad.reason
    bad = ctrl.set_parameters([Parameter("stale_age", Parameter.Type.DOUBLE, -0.1)])[0]
    assert not bad.successful and "stale_age" in bad.reason
    bad = ctrl.set_parameters([Parameter("controller.k2", Parameter.Type.STRING, "fast")])[0]
    assert not bad.successful and "controller.k2: Input should be a valid number" in bad.reason
    ro = ctrl.set_parameters([Parameter("period", Parameter.Type.DOUBLE, 0.02)])[0]
    assert not ro.successful
    ok = ctrl.set_parameters([Parameter("controller.k1", Parameter.Type.DOUBLE, 12.0)])[0]
    assert ok.successful and ctrl.stepper.law.k1 == 12.0
    ok = ctrl.set_parameters([Parameter("limits.u2", Parameter.Type.DOUBLE, 60.0)])[0]
    assert ok.successful and list(ctrl.stepper._limits) == [math.inf, 60.0]
    assert not errors


def test_parameter_file_and_bad_initial_value(graph, tmp_path):
    good = tmp_path / "params.yaml"
    good.write_text("sdtrack_controller:\n  ros__parameters:\n    controller:\n"
                    "      k1: 20\n    stale_age: 0.2\n")  # an integer where a float is due
    ctrl, _ = _controller(graph, args=["--ros-args", "--params-file", str(good)])
    assert ctrl.get_parameter("controller.k1").value == 20.0
    assert ctrl.stepper.law.k1 == 20.0 and ctrl.stale_age == 0.2
    bad = tmp_path / "bad.yaml"
    bad.write_text("sdtrack_controller:\n  ros__parameters:\n    controller:\n      k2: -5.0\n")
    ctx = graph.context(["--ros-args", "--params-file", str(bad)])
    with pytest.raises(ParameterError, match=r"controller\.k2"):
        ControllerNode(_paper(), PAPER.parent, context=ctx)
    rclpy.shutdown(context=ctx)


def test_scenarios_the_node_refuses():
    from sdtrack.errors import ConfigError

    with pytest.raises(ConfigError, match="float64"):
        ControllerNode(parse_scenario({**_paper().model_dump(exclude_none=True),
                                       "arithmetic": "fixed", "word_length": 16}, "t"),
                       PAPER.parent)
    with pytest.raises(ConfigError, match="the plant 'car' is not it"):
        ControllerNode(load_scenario(ROOT / "examples" / "car.toml"), PAPER.parent)
    with pytest.raises(ConfigError, match=r"timing\.drift_ppm"):
        ControllerNode(_paper(timing={"drift_ppm": 50.0}), PAPER.parent)


def test_demo_writes_what_simulate_writes(request, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from sdtrack.cli.main import app

    monkeypatch.setenv("ROS_DOMAIN_ID", str(_domain(request)))
    out_ros, out_sim = tmp_path / "ros", tmp_path / "sim"
    r = CliRunner().invoke(app, ["ros", "demo", str(PAPER), "--out", str(out_ros)])
    assert r.exit_code == 0, r.output
    r2 = CliRunner().invoke(app, ["simulate", str(PAPER), "--out", str(out_sim)])
    assert r2.exit_code == 0, r2.output
    assert sorted(p.name for p in out_ros.iterdir()) == sorted(p.name for p in out_sim.iterdir())
    a = np.genfromtxt(out_ros / "paper_sd_T30ms.csv", delimiter=",", names=True)
    b = np.genfromtxt(out_sim / "paper_sd_T30ms.csv", delimiter=",", names=True)
    for col in ("x1", "x2", "x3", "x4"):
        assert np.abs(a[col] - b[col]).max() <= 1e-9


@pytest.mark.parametrize("timestamps", [False, True], ids=["sd", "sd_ts"])
def test_wall_time_replays_as_a_timing_trace(request, timestamps):
    """8 s of the paper scenario on the machine's clock, T = 30 ms: simulate() replaying the
    recorded instants (the samples, the writes of the commands, the samples the controller
    ran without, the commands that came after the next sample) as a timing trace gives the
    robot's states to 1e-9 m. The timestamp-aware law, told each command's delay from the
    stamps, tracks within 25 % of perfect timing's max error for t >= 4 s when the machine
    keeps the period (no sample late by half a period, no command after the next sample,
    each command's delay within 1 ms of the last one's, which is what the law is told, at
    the 99th percentile); the paper's law is not told and pays for the delay
    (printed, not asserted: it depends on the machine's load). Late commands are counted,
    not asserted."""
    sc = _paper(t_end=7.98, **{"controller.timestamps": timestamps})
    run = run_demo(sc, PAPER.parent, domain_id=_domain(request), wall_time=True, timeout=120)
    d = digital_run(sc, PAPER.parent)
    trace = run.timing.trace
    replay = simulate(d.controller, d.reference, d.x0, d.period, d.t_end, plant=d.plant,
                      timing=run.timing)
    # A step the controller ran without its sample (it came after half a period: the machine
    # was busy) has the node's own release instant, where the model's board releases at the
    # sample instant; a command written after the next sample is dropped by the robot, where
    # the model's board would have overrun. The timestamp-aware law reads those instants:
    # its inputs from there on are the node's, not the replay's, and its states are compared
    # up to the first such step (counted, not asserted beyond). The paper's law reads none,
    # but on a loaded machine its replay was seen to part from the robot after such a step
    # too (a known limit of the trace: docs/ros2.md), so both compare up to the first one.
    lost = [r.k for r in run.controller_log.steps if not r.fresh]
    odd = lost + [int(k) for k in np.flatnonzero(trace.actuator_lost)]
    upto = min(odd) + 1 if odd else len(replay.times)
    dx = np.abs(run.result.states[:upto] - replay.states[:upto]).max()
    perfect = simulate(d.controller, d.reference, d.x0, d.period, d.t_end, plant=d.plant)
    m_wall = float(run.result.metrics(4.0)["max_error_after_2s_m"])
    m_perfect = float(perfect.metrics(4.0)["max_error_after_2s_m"])
    print(f"wall time, {d.controller.name}: {run.late_commands} commands after the next "
          f"sample, {run.controller_log.counters['lost']} samples lost, command delay median "
          f"{1e3 * np.median(trace.computation_times[:-1]):.2f} ms, max error t >= 4 s "
          f"{m_wall:.4f} m against {m_perfect:.4f} m (perfect timing), replay {dx:.2g} m "
          f"over {upto} grid instants")
    assert dx <= 1e-9, dx
    delays = trace.computation_times[:-1]
    change = np.percentile(np.abs(np.diff(delays)), 99)
    print(f"  delay from one step to the next: p99 {1e3 * change:.2f} ms")
    if timestamps and not odd and change < 1e-3:
        # a machine that kept the period: every sample on time, every command in time, and
        # each command's delay within 1 ms of the last (the law is told the last one)
        assert m_wall <= 1.25 * m_perfect, (m_wall, m_perfect)
