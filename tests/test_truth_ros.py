"""The new truth perturbations through the ROS 2 nodes over real DDS (as
``tests/test_ros_nodes.py``): the robot integrates the truth by its own hold and publishes
the model's states measured from it, with the truth's measurement bias added."""

from __future__ import annotations

import os

import numpy as np
import pytest

if os.environ.get("CI") != "true":
    pytest.importorskip("rclpy", reason='the ROS 2 extra is not installed: pip install '
                        '"sdtrack[ros]"')

from test_ros_nodes import PAPER, _over_dds, _paper

from sdtrack.config.scenario import digital_run


def test_a_biased_delayed_truth_over_dds_equals_simulate(request):
    """The paper scenario on a truth with a gain error, a 20 ms dead time and a measurement
    bias on the heading: the robot's states (the truth's) and the commands agree with
    simulate()'s within 1e-10 (the bound of the lag truth over DDS; the heading's quaternion
    round trip carries the bias like any other heading). Without the bias the loop differs
    by far more (the bias reaches the law)."""
    sc = _paper(**{"truth.gain": {"u1": 0.05}, "truth.dead_time": 0.02,
                   "truth.measurement_bias": {"x4": 0.01}})
    run, res, dx, du = _over_dds(sc, request)
    assert run.result.states.shape == res.states.shape
    assert dx <= 1e-10 and du <= 1e-9, (dx, du)
    unbiased = digital_run(_paper(**{"truth.gain": {"u1": 0.05}, "truth.dead_time": 0.02}),
                           PAPER.parent).simulate()
    assert np.abs(unbiased.states - res.states).max() > 1e-3


def test_the_predictive_law_on_a_truth_over_dds_equals_simulate(request):
    """examples/predictive.toml (H = 10, |u| <= (400, 60), V >= 0.5) over 1.2 s on a vehicle
    with a 0.5 rad/s gyro bias and a 1 s speed drag: the controller node steps the law's own
    C, the robot integrates the truth by its hold (RK4 for the drag), and the run is
    simulate()'s within the predictive law's DDS bound of tests/test_ros_nodes.py (measured
    1.1e-12 m and 6.4e-11). Not a lag truth: there this law's inputs jump between the limits
    and the heading's 1e-15 rad quaternion round trip grows to 5e-7 m in 1.2 s."""
    from test_ros_nodes import ROOT

    from sdtrack.config.scenario import load_scenario, parse_scenario

    data = load_scenario(ROOT / "examples" / "predictive.toml").model_dump(exclude_none=True)
    data.update(t_end=1.2, steady_state_from=0.6,
                truth={"bias": {"x4": 0.5}, "drag": {"x3": 1.0}})
    sc = parse_scenario(data, "test scenario")
    run, res, dx, du = _over_dds(sc, request)
    assert run.result.states.shape == res.states.shape == (41, 4)
    assert dx <= 1e-11 and du <= 1e-9, (dx, du)
    data.pop("truth")
    nominal = digital_run(parse_scenario(data, "test scenario"), PAPER.parent).simulate()
    assert np.abs(nominal.states - res.states).max() > 1e-3  # the truth acts
