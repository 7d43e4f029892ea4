"""Benchmark: how long a user waits, from a new process, against the plain scipy script.

Measured side by side in one run, each as the median of repeats (the machine is shared and
noisy, so read the ratios):

1. ``sdtrack reproduce`` on an empty kernel cache (fresh ``SDTRACK_CACHE_DIR`` and
   ``NUMBA_CACHE_DIR``: every kernel compiled) and warm (kernels loaded from disk);
2. ``benchmarks/scipy_reproduce.py``, the obvious alternative (a Python loop over
   ``solve_ivp``, the same seven runs and five figures as PNG and PDF);
3. ``sdtrack simulate examples/paper.toml``, warm;
4. one B = 1 ``simulate()`` call in a warm process.

Run: ``python benchmarks/bench_startup.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from timing import median_time

ROOT = Path(__file__).resolve().parents[1]
SDTRACK = [sys.executable, "-m", "sdtrack.cli.main"]
TARGETS = {"reproduce, empty cache": 10.0, "reproduce, warm": 3.0,
           "simulate paper.toml, warm": 1.5}


def wall(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, cwd=ROOT)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rep = args.repeats
    tmp = Path(tempfile.mkdtemp(prefix="sdtrack-bench-"))
    warm_env = {**os.environ, "SDTRACK_CACHE_DIR": str(tmp / "warm-kernels")}
    wall([*SDTRACK, "reproduce", "--out", str(tmp / "prime")], warm_env)  # fill the cache

    cold = []
    for i in range(rep):
        env = {**os.environ, "SDTRACK_CACHE_DIR": str(tmp / f"cold{i}-kernels")}
        cold.append(wall([*SDTRACK, "reproduce", "--out", str(tmp / f"cold{i}")], env))
    warm = [wall([*SDTRACK, "reproduce", "--out", str(tmp / f"warm{i}")], warm_env)
            for i in range(rep)]
    scipy = [wall([sys.executable, str(ROOT / "benchmarks" / "scipy_reproduce.py"),
                   str(tmp / f"scipy{i}")], dict(os.environ)) for i in range(rep)]
    sim = [wall([*SDTRACK, "simulate", str(ROOT / "examples" / "paper.toml"), "--out",
                 str(tmp / f"sim{i}")], warm_env) for i in range(rep)]

    os.environ["SDTRACK_CACHE_DIR"] = warm_env["SDTRACK_CACHE_DIR"]
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate

    ref = Sinusoid.paper()
    x0 = ref.initial_state(np.array([10.0, 2.0]))
    law = EstimatorPredictor()
    simulate(law, ref, x0, 0.03, 3.99)
    one = median_time(lambda: simulate(law, ref, x0, 0.03, 3.99), 200)

    rows = [("reproduce, empty cache", statistics.median(cold)),
            ("reproduce, warm", statistics.median(warm)),
            ("scipy script (same runs, same figures)", statistics.median(scipy)),
            ("simulate paper.toml, warm", statistics.median(sim))]
    print(f"== startup (median of {rep}; machine: {os.cpu_count()} cores, shared) ==")
    print(f"{'what':<42} {'wall [s]':>9} {'target':>8}")
    for name, t in rows:
        target = TARGETS.get(name)
        mark = "" if target is None else f"{'<=' if t <= target else '> '} {target:g}"
        print(f"{name:<42} {t:>9.2f} {mark:>8}")
    s = statistics.median(scipy)
    print(f"scipy script / reproduce empty cache  {s / statistics.median(cold):6.1f} x")
    print(f"scipy script / reproduce warm         {s / statistics.median(warm):6.1f} x")
    print(f"B = 1 simulate(), warm process        {one * 1e3:6.3f} ms (target <= 0.3 ms)")


if __name__ == "__main__":
    main()
