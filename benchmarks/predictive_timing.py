"""The predictive law (P1) under timing faults, beside the SD law (docs/predictive.md).

The paper's scenario at T = 30 ms over 8 s (N = 266), initial error (10, 2) m; each loop of a
batch its own draw (seed 0). Each row: a timing condition; each column: a law; figures are
medians over the loops of the steady-state error (max for t >= 2 s, on the nominal grid).
The predictive law plans H = 10 periods ahead for the nominal instants, so what it cannot
see (a late actuation, a stale sample read as new) costs it more than the one-step law.
Then the cost of a timed predictive step against a nominal one (median of repeats).

Run: ``python benchmarks/predictive_timing.py [--quick]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import median_time

from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing

T, N = 0.03, 266
REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
LAWS = {"SD as written": EstimatorPredictor(),
        "SD, predict lost": EstimatorPredictor(lost_samples="predict"),
        "SD, timestamps": EstimatorPredictor(timestamps=True),
        "predictive H=10": PredictiveSD(10),
        "predictive H=10, predict lost": PredictiveSD(10, lost_samples="predict")}
CONDITIONS = [("perfect", None),
              ("jitter +-10 % of T", Timing(jitter=0.1 * T)),
              ("jitter +-20 % of T", Timing(jitter=0.2 * T)),
              ("latency 0.1 T", Timing(latency=0.1 * T)),
              ("latency 0.2 T", Timing(latency=0.2 * T)),
              ("latency 0.33 T", Timing(latency=T / 3)),
              ("10 % of samples lost", Timing(sample_loss=0.1)),
              ("20 % of samples lost", Timing(sample_loss=0.2)),
              ("10 % of actuator messages lost", Timing(actuator_loss=0.1))]


def median_error(law, timing, loops: int) -> float:
    res = simulate(law, REF, np.broadcast_to(X0, (loops, 4)), T, N * T, timing=timing,
                   keep="metrics")
    return float(np.median(res.values["max_error_after_2s_m"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 loops per condition")
    args = ap.parse_args()
    loops = 20 if args.quick else 100
    print(f"Median steady-state error [m], paper scenario, T = 30 ms, 8 s, {loops} loops per "
          "condition (own draws, seed 0)\n")
    print("| timing | " + " | ".join(LAWS) + " |")
    print("|---|" + "---|" * len(LAWS))
    for name, timing in CONDITIONS:
        n = 1 if timing is None else loops
        cells = [f"{median_error(law, timing, n):.3g}" for law in LAWS.values()]
        print(f"| {name} | " + " | ".join(cells) + " |")
    law, faults = PredictiveSD(10), Timing(jitter=0.1 * T, sample_loss=0.1)
    nominal = median_time(lambda: simulate(law, REF, X0, T, N * T), 5)
    timed = median_time(lambda: simulate(law, REF, X0, T, N * T, timing=faults), 5)
    print(f"\npredictive H=10, one loop of {N} steps: nominal {1e6 * nominal / N:.1f} us/step, "
          f"timed {1e6 * timed / N:.1f} us/step ({timed / nominal:.2f}x)")


if __name__ == "__main__":
    main()
