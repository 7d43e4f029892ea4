"""Benchmark: bit-true 16-bit fixed point against float64, same run, same law.

A batch of 10 000 paper closed loops (SD with RK4 and CT+Hold, T = 30 ms, N = 133 periods,
random initial errors in [-10, 10] m per axis), one core: the C engine's fixed-point loop
(the generated integer-only law with CORDIC, the ADC, the exact float plant) against its
float64 loop (``engine="c"``, the scalar C library, and ``"c-vector"``, libmvec), and the
fixed-point numpy reference engine (the same loop on arrays: the obvious alternative).
Medians of repeats; the machine may be shared and noisy.

Run: ``python benchmarks/bench_fixed.py [--quick]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import median_time

from sdtrack.engine import c_build
from sdtrack.experiments.paper import paper_controller, paper_horizon, shipped_type_table
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

T = 0.03




def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 000 loops, fewer repeats")
    args = ap.parse_args()
    n = 1_000 if args.quick else 10_000
    rep = 3 if args.quick else 5
    ref = Sinusoid.paper()
    x0 = ref.initial_state(np.random.default_rng(0).uniform(-10, 10, (n, 2)))
    t_end = paper_horizon(T)
    steps = n * round(t_end / T)
    from sdtrack.engine.c_build import available

    if not available():
        print("(skipped: the C engine needs a C compiler)")
        return
    print(f"== {n} loops, T = 30 ms, {round(t_end / T)} periods, one core ==")
    print(f"{'law':>7} {'C float64 [s]':>14} {'C fixed16 [s]':>14} {'fixed/float':>12} "
          f"{'fixed/c-vector':>15} {'fixed steps/s':>14} {'numpy fixed16 [s]':>18} "
          f"{'numpy/C fixed':>14}")
    c_build.PARALLEL_FROM = 10**12
    for name in ("sd", "cthold"):
        ctrl = paper_controller(name)
        fx = FixedPoint(shipped_type_table(name))

        def timed(engine, arith, c=ctrl, r=rep):
            simulate(c, ref, x0[:2], T, t_end, arithmetic=arith, engine=engine)
            return median_time(lambda: simulate(c, ref, x0, T, t_end, arithmetic=arith,
                                                engine=engine), r)

        cf, cv, cx = timed("c", None), timed("c-vector", None), timed("c", fx)
        nx = timed("numpy", fx, r=max(rep // 2, 1))
        print(f"{name:>7} {cf:>14.3f} {cx:>14.3f} {cx / cf:>12.2f} {cx / cv:>15.2f} "
              f"{steps / cx:>14.3g} {nx:>18.3f} {nx / cx:>14.1f}")
    c_build.PARALLEL_FROM = 4096


if __name__ == "__main__":
    main()
