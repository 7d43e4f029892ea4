"""The general law's averaging (11): agreement with the unicycle's closed form (32) and cost,
the adaptive Gauss-Kronrod rule against the old fixed 48-node Gauss-Legendre rule, measured
in the same run.

1. 1e5 random estimate/target pairs (``tests/averaging_cases.py``: half generic, half built
   so that the steering speed dips to 1e-4 ... 1 of its end speed): the largest relative
   error per component of ``U`` against (32), overall and by depth of the dip, and the time.
2. Closed loop: the paper scenario (T = 30 ms) with the general law on the unicycle, and the
   issue's case (initial error (40, -30)): the steady-state error and the time per run;
   and ``max_error_after_2s_m`` of the general law on the curvature unicycle and the car
   (``sdtrack.experiments.plant_convergence``), old rule against new.

Run: ``python benchmarks/bench_averaging.py [--quick]``. The machine may be shared and noisy:
every time is the median of several repeats.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from averaging_cases import closed_form_32, random_steering_cases
from timing import median_time

from sdtrack.experiments.plant_convergence import plant_scenario
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.flat import FlatEstimatorPredictor, steering_average
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

T = 0.03
RULES = {"fixed 48-node Gauss-Legendre": 48, "adaptive G10-K21, rtol 1e-12": None}


def agreement(cases: int, chunk: int = 10_000) -> None:
    print(f"1. {cases} random steering cases, relative error of U against (32)")
    for label, nodes in RULES.items():
        worst, by_dip, seconds, unconverged = np.zeros(2), {}, 0.0, 0
        for seed in range(cases // chunk):
            start, end, dip = random_steering_cases(np.random.default_rng(seed), chunk, T)
            t0 = time.perf_counter()
            u, _, res = steering_average(Unicycle(), start, end, T, nodes=nodes)
            seconds += time.perf_counter() - t0
            unconverged += int(np.sum(~res.converged))
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.abs(u - closed_form_32(start, end, T)) / np.abs(
                    closed_form_32(start, end, T))
            worst = np.maximum(worst, rel.max(0))
            for lo, hi in ((0, 1e-3), (1e-3, 1e-2), (1e-2, 0.1), (0.1, np.inf)):
                s = (dip >= lo) & (dip < hi)
                if np.any(s):
                    by_dip[lo, hi] = np.maximum(by_dip.get((lo, hi), 0.0), rel[s].max())
        print(f"  {label}: max relative error U1 {worst[0]:.2e}, U2 {worst[1]:.2e}; "
              f"{seconds:.2f} s ({1e6 * seconds / cases:.1f} us per case); "
              f"not converged: {unconverged}")
        for (lo, hi), v in by_dip.items():
            print(f"    min speed / end speed in [{lo:g}, {hi:g}): max relative error {v:.2e}")


def closed_loop(repeats: int) -> None:
    ref = Sinusoid.paper()
    print("2. closed loop, T = 30 ms, general law on the unicycle")
    for offset in ((10.0, 2.0), (40.0, -30.0)):
        x0 = ref.initial_state(offset)
        closed = simulate(EstimatorPredictor(), ref, x0, T, 3.99)
        print(f"  initial error {offset}: (32) max error after 2 s "
              f"{closed.metrics()['max_error_after_2s_m']:.6g} m")
        for label, nodes in RULES.items():
            def run(nodes=nodes, x0=x0):
                return simulate(FlatEstimatorPredictor(nodes=nodes), ref, x0, T, 3.99,
                                plant=Unicycle())
            res = run()
            seconds = median_time(run, repeats)
            dx = np.max(np.abs(res.states - closed.states))
            print(f"    {label}: max error after 2 s {res.metrics()['max_error_after_2s_m']:.6g}"
                  f" m, max |x - x(32)| {dx:.1e}, {1e3 * seconds:.0f} ms per run")
    for name in ("curvature_unicycle", "car"):
        sc = plant_scenario(name)
        for label, nodes in RULES.items():
            errs = []
            t0 = time.perf_counter()
            for t in sc.periods:
                res = simulate(FlatEstimatorPredictor(gains=sc.gains, nodes=nodes),
                               sc.reference, sc.x0(), t, round(sc.t_end / t) * t,
                               plant=sc.plant)
                errs.append(float(res.metrics(sc.steady_state_from)["max_error_after_2s_m"]))
            seconds = time.perf_counter() - t0
            print(f"  {name} {label}: max error after 2 s at T = {list(sc.periods)}: "
                  f"{', '.join(f'{e:.6g}' for e in errs)} ({seconds:.1f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1e4 cases, fewer repeats")
    args = ap.parse_args()
    agreement(10_000 if args.quick else 100_000)
    closed_loop(1 if args.quick else 3)


if __name__ == "__main__":
    main()
