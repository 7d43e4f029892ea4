"""Benchmark: 10^6 paper closed loops (SD, RK4, T = 30 ms, random initial errors in a disk of
10 m), in-process and on a 2-worker local Dask cluster, same run.

Reports wall time, trajectory-steps per second and the scaling ratio (in-process time over
Dask time; 2 would be perfect on this 2-core machine). The Dask figure includes starting the
cluster and compiling the kernel in each worker, as a user would pay it.

Run: ``python benchmarks/bench_sweep.py [--cases N] [--chunk N] [--engine E]``.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from sdtrack.experiments.sweep import parse_sweep, run_sweep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1_000_000)
    ap.add_argument("--chunk", type=int, default=10_000)
    ap.add_argument("--engine", default="auto", choices=("auto", "numpy", "c", "c-vector"),
                    help="the sweep's engine (default auto)")
    args = ap.parse_args()
    spec = parse_sweep({
        "name": "bench", "seed": 1, "t_end": 4.0, "chunk_size": args.chunk,
        "engine": args.engine,
        "base": {"controller": "sd", "period": 0.03},
        "random": {"samples": args.cases,
                   "initial_error": {"distribution": "disk", "radius": 10.0}},
    })
    steps = args.cases * round(4.0 / 0.03)
    # warm the in-process kernel so that the in-process figure is the steady cost
    warm = parse_sweep({**spec.model_dump(), "random": {"samples": 10}})
    tmp = Path(tempfile.mkdtemp())
    try:
        run_sweep(warm, tmp / "warm")
        print(f"== {args.cases} closed loops, SD RK4, T = 30 ms, {round(4.0 / 0.03)} periods, "
              f"engine {args.engine}, "
              f"chunks of {args.chunk} ==")
        t0 = time.perf_counter()
        run_sweep(spec, tmp / "inproc")
        t_in = time.perf_counter() - t0
        print(f"in-process          {t_in:8.1f} s   {steps / t_in:10.3g} trajectory-steps/s")
        stamps: list[tuple[float, int]] = []
        t0 = time.perf_counter()
        run_sweep(spec, tmp / "dask", workers=2,
                  progress=lambda done, total: stamps.append((time.perf_counter(), done)))
        t_dask = time.perf_counter() - t0
        print(f"Dask, 2 workers     {t_dask:8.1f} s   {steps / t_dask:10.3g} trajectory-steps/s")
        print(f"scaling ratio       {t_in / t_dask:8.2f}   (in-process time / Dask time)")
        done = [(t, d) for t, d in stamps if d > 0]
        if len(done) > 2:
            (ta, da), (tb, db) = done[0], done[-1]
            rate = (db - da) * args.chunk * round(4.0 / 0.03) / (tb - ta)
            print(f"  of which start-up (cluster, compile, first chunk) {ta - t0:.1f} s; "
                  f"after it {rate:.3g} trajectory-steps/s, "
                  f"{rate / (steps / t_in):.2f}x in-process")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
