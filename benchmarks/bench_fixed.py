"""Benchmark: bit-true 16-bit fixed point against float64, same run, same law.

A batch of 10 000 paper closed loops (SD with RK4 and CT+Hold, T = 30 ms, N = 133 periods,
random initial errors in [-10, 10] m per axis): the compiled fixed-point kernel (ADC, traced
law in integer arithmetic with CORDIC, output type, exact float plant) against the compiled
float64 kernel, plus the fixed-point numpy engine. Medians of repeats; the machine may be
shared and noisy.

Run: ``python benchmarks/bench_fixed.py [--quick]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import median_time

from sdtrack.arith.fixed import FixedPoint
from sdtrack.engine import run
from sdtrack.experiments.paper import paper_controller, paper_horizon, shipped_type_table
from sdtrack.references import Sinusoid
from sdtrack.simulate import simulate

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
    print(f"== {n} loops, T = 30 ms, {round(t_end / T)} periods, one core ==")
    print(f"{'law':>7} {'float64 [s]':>12} {'fixed16 [s]':>12} {'ratio':>6} "
          f"{'fixed steps/s':>14} {'fixed numpy [s]':>16}")
    for name in ("sd", "cthold"):
        ctrl = paper_controller(name)
        fx = FixedPoint(shipped_type_table(name))
        simulate(ctrl, ref, x0[:2], T, t_end, engine="numba")  # compile both kernels first
        simulate(ctrl, ref, x0[:2], T, t_end, arithmetic=fx, engine="numba")
        tf = median_time(lambda c=ctrl: simulate(c, ref, x0, T, t_end, engine="numba"), rep)
        tx = median_time(lambda c=ctrl, f=fx: simulate(c, ref, x0, T, t_end, arithmetic=f,
                                                       engine="numba"), rep)
        tn = median_time(lambda c=ctrl, f=fx: simulate(c, ref, x0, T, t_end, arithmetic=f,
                                                       engine="numpy"), max(rep // 2, 1))
        print(f"{name:>7} {tf:>12.3f} {tx:>12.3f} {tx / tf:>6.2f} {steps / tx:>14.3g} "
              f"{tn:>16.3f}")
    c_engine(ref, x0, t_end, rep)


def c_engine(ref, x0, t_end, rep) -> None:
    """The C engine: fixed point as the generated integer-only law, float64 in lanes
    (``engine="c"``, the scalar C library; ``"c-vector"``, libmvec); against the numba
    kernel."""
    from sdtrack.engine.c_build import available

    if not available():
        print("\n(C engine skipped: no C compiler)")
        return
    print("\n== the C engine: the same batch, one core ==")
    print(f"{'law':>7} {'C float64 [s]':>14} {'C fixed16 [s]':>14} {'fixed/float':>12} "
          f"{'fixed/c-vector':>15} {'numba fixed16 [s]':>18} {'numba/C fixed':>14} "
          f"{'C fixed/numba float':>20}")
    run.PARALLEL_FROM = 10**12
    for name in ("sd", "cthold"):
        ctrl = paper_controller(name)
        fx = FixedPoint(shipped_type_table(name))

        def timed(engine, arith, c=ctrl):
            simulate(c, ref, x0[:2], T, t_end, arithmetic=arith, engine=engine)
            return median_time(lambda: simulate(c, ref, x0, T, t_end, arithmetic=arith,
                                                engine=engine), rep)

        cf, cv, cx = timed("c", None), timed("c-vector", None), timed("c", fx)
        nx, nf = timed("numba", fx), timed("numba", None)
        print(f"{name:>7} {cf:>14.3f} {cx:>14.3f} {cx / cf:>12.2f} {cx / cv:>15.2f} "
              f"{nx:>18.3f} {nx / cx:>14.2f} {cx / nf:>20.2f}")


if __name__ == "__main__":
    main()
