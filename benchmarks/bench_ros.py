"""The controller node's latency: odometry receipt to command publish, beside the law step.

Runs the paper scenario through both ROS 2 nodes (extra ``ros``) on the loopback for each
law the node runs one step at a time, and prints per law the median and p99 of

* the law step alone (:class:`sdtrack.run.stepper.LawStepper`, inside the node),
* receipt to publish in the node (reading the message, the checks, the step, the two
  command messages),
* in wall time, the delay the robot sees: from its sample instant to the write of the
  command (the stamp), which the timestamp-aware law is told.

The laws: the paper's SD law, the timestamp-aware SD law and the predictive law at H = 10
(examples/predictive.toml: its traced step and its solver's C, stepped by the node). Numbers
depend on the machine and its load; docs/ros2.md quotes a run.

    python benchmarks/bench_ros.py            # sim time and wall time, 8 s each
    python benchmarks/bench_ros.py --quick    # sim time only
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from sdtrack.config.scenario import load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def scenario(law: str, t_end: float):
    """The paper's scenario (``sd``, ``sd_ts``) or the predictive one, over ``t_end``."""
    name = "predictive.toml" if law == "predictive" else "paper.toml"
    data = load_scenario(EXAMPLES / name).model_dump(exclude_none=True)
    data["t_end"] = t_end
    if law != "predictive":
        data["controller"]["timestamps"] = law == "sd_ts"
    return parse_scenario(data, f"latency scenario ({law})")


def quantiles(values) -> str:
    v = 1e6 * np.asarray(values, dtype=float)
    return f"{np.median(v):8.0f} {np.percentile(v, 99):8.0f}"


def main() -> None:
    from sdtrack.deploy.ros import require_ros

    require_ros()
    from sdtrack.deploy.ros.demo import run_demo

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="sim time only")
    args = parser.parse_args()
    domain = int(os.environ.get("ROS_DOMAIN_ID", "37"))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print("us (median, p99)          law step      receipt->publish   sample->write")
    for i, wall in enumerate((False,) if args.quick else (False, True)):
        for j, law in enumerate(("sd", "sd_ts", "predictive")):
            run = run_demo(scenario(law, 7.98), EXAMPLES, domain_id=domain + 3 * i + j,
                           wall_time=wall)
            steps = [r for r in run.controller_log.steps if r.fresh]
            name = law + (" (wall)" if wall else " (sim)")
            delay = "" if not wall else quantiles(run.timing.trace.computation_times[:-1])
            print(f"{name:20s} {quantiles([r.step_time for r in steps])}  "
                  f"{quantiles([r.published - r.received for r in steps])}  {delay}")
            if wall:
                print(f"{'':20s} {run.late_commands} commands after the next sample, "
                      f"{run.controller_log.counters['lost']} samples run without")


if __name__ == "__main__":
    main()
