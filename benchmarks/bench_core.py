"""Benchmark of the core simulator (float64), all figures measured in the same run.

1. One paper run (SD law, RK4 estimator, T = 30 ms, N = 133 periods): sdtrack's default
   engine (the C one where a compiler works), sdtrack's numpy engine, and the obvious
   implementation, a Python loop calling ``scipy.integrate.solve_ivp`` on every hold interval
   (``tests/independent.py``).
2. Batches of 10 000 and 100 000 closed loops with random initial errors (uniform in
   [-10, 10] m per axis): trajectory-steps per second of the C engine, ``engine="c"`` (the
   reference loop's bits) and ``engine="c-vector"`` (glibc's vector sin/cos/atan2), on one
   core and on every core, keeping trajectories or only the metrics (``keep="metrics"``, as
   sweeps do), against the numpy reference engine (the same loop on arrays: the obvious
   vectorized alternative).
3. The kinematic car (general SD law of Section III, r = 3) at T = 10 ms over 10 s: the traced
   law compiled, against the same law on numpy arrays run by its loop over time steps.

Run: ``python benchmarks/bench_core.py [--quick]``. The machine may be shared and noisy:
every figure is the median of several repeats.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from independent import simulate_sd
from timing import median_time

from sdtrack.engine import c_build
from sdtrack.experiments.paper import paper_horizon
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

T = 0.03
N = round(4.0 / T)




def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, skip 100 000")
    args = ap.parse_args()
    rep = 3 if args.quick else 7
    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    ctrl = EstimatorPredictor(14.0, 100.0, "rk4")
    t_end = paper_horizon(T)

    t0 = time.perf_counter()
    simulate(ctrl, ref, x0, T, t_end)
    compile_s = time.perf_counter() - t0
    single = median_time(lambda: simulate(ctrl, ref, x0, T, t_end), rep * 5)
    single_np = median_time(lambda: simulate(ctrl, ref, x0, T, t_end, engine="numpy"), rep)
    naive = median_time(lambda: simulate_sd(ref, x0, T, N, rtol=1e-9), max(rep // 2, 2))
    print("== one paper run: SD, RK4, T = 30 ms, 133 periods ==")
    print(f"first call (compile + run, auto)  {compile_s * 1e3:9.1f} ms")
    print(f"sdtrack, engine='auto' (C)        {single * 1e3:9.3f} ms")
    print(f"sdtrack, numpy engine             {single_np * 1e3:9.3f} ms")
    print(f"python loop + solve_ivp (DOP853)  {naive * 1e3:9.1f} ms")
    print(f"speed-up over the solve_ivp loop  {naive / single:9.0f} x")

    sizes = (10_000,) if args.quick else (10_000, 100_000)
    c_engine_runs(ctrl, ref, t_end, rep, sizes)
    car_runs(rep)


def c_engine_runs(ctrl, ref, t_end, rep, sizes) -> None:
    """The C engine's throughput, ``engine="c"`` and ``engine="c-vector"``, on one core and
    on every core, against the numpy reference engine on the same batches."""
    from sdtrack.engine.compiler import ToolchainError

    rng = np.random.default_rng(0)
    try:
        for engine in ("c", "c-vector"):
            simulate(ctrl, ref, ref.initial_state((1.0, 1.0)), T, t_end, engine=engine)
    except ToolchainError as err:
        print(f"\n(C engine skipped: {err})")
        return
    print("\n== batches: SD, RK4, T = 30 ms, random initial errors ==")
    print("trajectory-steps/s; 1: one core, all: every core (threads over slices of the "
          "batch), m: keeping only the metrics")
    print(f"{'loops':>8} {'c 1':>9} {'c all':>9} {'c all m':>9} {'vec 1':>9} {'vec 1 m':>9} "
          f"{'vec all':>9} {'vec all m':>10} {'numpy':>9} {'c 1/numpy':>10} "
          f"{'vec 1/c 1':>10}")
    for n in sizes:
        xb = ref.initial_state(rng.uniform(-10, 10, (n, 2)))
        steps = n * N

        def timed(engine, keep="trajectories", xb=xb, r=rep):
            return median_time(lambda: simulate(ctrl, ref, xb, T, t_end, engine=engine,
                                                keep=keep), r)

        c_build.PARALLEL_FROM = 10**12
        tc, tv, tvm = timed("c"), timed("c-vector"), timed("c-vector", "metrics")
        tn = timed("numpy", r=max(rep // 2, 2))
        c_build.PARALLEL_FROM = 1
        tca, tcam = timed("c"), timed("c", "metrics")
        tva, tvam = timed("c-vector"), timed("c-vector", "metrics")
        print(f"{n:>8} {steps / tc:>9.3g} {steps / tca:>9.3g} {steps / tcam:>9.3g} "
              f"{steps / tv:>9.3g} {steps / tvm:>9.3g} {steps / tva:>9.3g} "
              f"{steps / tvam:>10.3g} {steps / tn:>9.3g} {tn / tc:>10.1f} {tc / tv:>10.2f}")
    c_build.PARALLEL_FROM = 4096


def car_runs(rep: int) -> None:
    from sdtrack.laws.flat import FlatEstimatorPredictor
    from sdtrack.model.plants import KinematicCar
    from sdtrack.model.references import FigureEight

    plant, ref = KinematicCar(), FigureEight(size=20.0, angular_rate=0.3)
    x0 = plant.beta(ref.derivatives(np.zeros(1))[:, :3])[0] + [0.5, -0.5, 0, 0, 0, 0]
    law = FlatEstimatorPredictor(gains=(27.0, 27.0, 9.0))
    period, t_end = 0.01, 10.0
    simulate(law, ref, x0, period, t_end, plant=plant)
    tc = median_time(lambda: simulate(law, ref, x0, period, t_end, plant=plant), rep)
    arrays = law.with_externs(plant)

    def numpy_law():
        simulate(arrays, ref, x0, period, t_end, plant=plant)

    tn = median_time(numpy_law, max(rep // 2, 1))
    print("\n== car, general SD law, T = 10 ms, 1000 periods, one run ==")
    print(f"traced, compiled kernel           {tc * 1e3:9.2f} ms")
    print(f"the law with externs (numpy)      {tn * 1e3:9.1f} ms")
    print(f"ratio                             {tn / tc:9.0f} x")


if __name__ == "__main__":
    main()
