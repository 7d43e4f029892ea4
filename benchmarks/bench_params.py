"""Benchmark: what parameters that vary per loop cost (a sweep's gain axes), same run.

1. 25 000 paper closed loops (SD, RK4, T = 30 ms, 133 periods, metrics only, every core):
   gains shared by every loop against a k1 of its own per loop, on ``engine="c-vector"`` and
   ``engine="c"``. Target: per-loop <= 1.3 x shared.
2. The SD law's error transition ``expm([[0, 1], [-k2, -k1]] T)`` for 25 000 gain pairs: its
   closed form (``sdtrack.laws.transition``) against ``scipy.linalg.expm`` on the stacked matrices
   (the obvious alternative, and what the law called before).
3. A gain sweep (random k1 and k2, random initial errors) from the start of ``run_sweep`` to
   its summary, against the kernel alone on the same cases (``simulate(keep="metrics")`` on
   batches of the sweep's chunk size). Target: the sweep >= 0.5 x the kernel's throughput.

Run: ``python benchmarks/bench_params.py [--cases N]`` (default 750 000 sweep cases, 10^8
loop-steps). Medians of repeats; the machine may be shared and noisy.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from timing import median_time

from sdtrack.laws import EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

T, T_END, N = 0.03, 3.99, 133


def per_loop_section(rep: int) -> None:
    n = 25_000
    ref = Sinusoid.paper()
    rng = np.random.default_rng(0)
    x0 = ref.initial_state(rng.uniform(-10, 10, (n, 2)))
    k1 = rng.uniform(10.0, 18.0, n)
    print(f"== 1. {n} loops, metrics only, every core: trajectory-steps/s ==")
    print(f"{'engine':>9} {'shared gains':>13} {'per-loop k1':>12} {'per-loop/shared':>16}")
    shared, own = EstimatorPredictor(14.0, 100.0, "rk4"), EstimatorPredictor(k1, 100.0, "rk4")
    for engine in ("c-vector", "c"):
        def run(law, engine=engine):
            return simulate(law, ref, x0, T, T_END, engine=engine, keep="metrics")

        run(shared)
        run(own)
        ts = median_time(lambda run=run: run(shared), rep)
        to = median_time(lambda run=run: run(own), rep)
        print(f"{engine:>9} {n * N / ts:>13.3g} {n * N / to:>12.3g} {to / ts:>16.2f}")


def transition_section(rep: int) -> None:
    from scipy.linalg import expm

    from sdtrack.laws.transition import error_transition_2x2

    n = 25_000
    rng = np.random.default_rng(1)
    k1, k2 = rng.uniform(10.0, 18.0, n), rng.uniform(80.0, 120.0, n)
    a = np.zeros((n, 2, 2))
    a[:, 0, 1], a[:, 1, 0], a[:, 1, 1] = 1.0, -k2, -k1
    tc = median_time(lambda: error_transition_2x2(k1, k2, T), rep * 3)
    ts = median_time(lambda: expm(a * T), rep)
    print(f"\n== 2. the error transition of {n} gain pairs ==")
    print(f"closed form (sdtrack.laws.transition)   {tc * 1e3:9.2f} ms")
    print(f"scipy.linalg.expm, stacked         {ts * 1e3:9.1f} ms")
    print(f"ratio                              {ts / tc:9.0f} x")


def sweep_section(cases: int, chunk: int) -> None:
    from sdtrack.experiments.sweep import parse_sweep, run_sweep

    spec = parse_sweep({
        "name": "gains", "seed": 2, "t_end": T_END, "chunk_size": chunk, "engine": "c-vector",
        "base": {"controller": "sd", "period": T},
        "random": {"samples": cases,
                   "initial_error": {"distribution": "disk", "radius": 10.0},
                   "k1": {"distribution": "uniform", "low": 10.0, "high": 18.0},
                   "k2": {"distribution": "uniform", "low": 80.0, "high": 120.0}},
    })
    ref = Sinusoid.paper()
    rng = np.random.default_rng(3)
    x0 = ref.initial_state(rng.uniform(-7, 7, (chunk, 2)))
    law = EstimatorPredictor(rng.uniform(10, 18, chunk), rng.uniform(80, 120, chunk), "rk4")
    simulate(law, ref, x0, T, T_END, engine="c-vector", keep="metrics")
    per_chunk = median_time(lambda: simulate(law, ref, x0, T, T_END, engine="c-vector",
                                             keep="metrics"), 3)
    kernel = per_chunk * cases / chunk
    tmp = Path(tempfile.mkdtemp())
    try:
        run_sweep(parse_sweep({**spec.model_dump(), "random": {**spec.random.model_dump(),
                                                                "samples": 10}}), tmp / "warm")
        t0 = time.perf_counter()
        run_sweep(spec, tmp / "sweep")
        wall = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    steps = cases * N
    print(f"\n== 3. a gain sweep of {cases} cases ({steps:.2g} loop-steps), c-vector, chunks of "
          f"{chunk}, in-process ==")
    print(f"kernel alone (simulate per chunk)  {kernel:8.1f} s   {steps / kernel:10.3g} "
          "loop-steps/s")
    print(f"run_sweep, start to summary        {wall:8.1f} s   {steps / wall:10.3g} loop-steps/s")
    print(f"sweep / kernel throughput          {kernel / wall:8.2f}   (target >= 0.5)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=750_000)
    ap.add_argument("--chunk", type=int, default=25_000)
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    args = ap.parse_args()
    rep = 3 if args.quick else 5
    per_loop_section(rep)
    transition_section(rep)
    sweep_section(args.cases, args.chunk)


if __name__ == "__main__":
    main()
