"""The one-loop redesign's speed figures against the tree before it, in the same run.

Absolute times move 2-3 x between machines, so the redesign's targets (issue 20: B = 1
``simulate()`` <= 0.3 ms, ``engine="c-vector"`` >= 1.2e7 trajectory-steps/s per core, the
predictive law <= 35 us per step at H = 10, ``sdtrack reproduce`` <= 10 s on an empty
kernel cache and <= 4 s warm) were set against the figures the tree before it printed on
the machine of that day (0.17 ms, 1.7e7, 31 us, 5.6 s, 2.67 s). This script measures both
trees on this machine, alternately, round after round, each in a fresh process on a kernel
cache of its own:

* ``b1``: one B = 1 ``simulate()`` of the paper's SD law (T = 30 ms, 133 periods), median of
  200 calls;
* ``c``, ``c-vector``: 10 000 loops of that law from random starts on one core,
  trajectory-steps per second (median of 3);
* ``predictive``: the predictive law at H = 10 under the limits ``(400, 60)``, ``V >= 0.5``,
  one loop, microseconds per step (median of 9);
* with ``--reproduce``, ``cold`` and ``warm``: the wall time of ``sdtrack reproduce`` (the
  tree's own console script) on an empty kernel cache and on a warm one (the commands
  differ in what they do: this tree's also runs the robustness study of Figure 8).

and prints each tree's medians over the rounds, their ratio, and the target scaled to this
machine by the baseline's own figures (``target x baseline here / baseline then``).

Run: ``python benchmarks/bench_baseline.py --baseline-python PY [--rounds 3]
[--reproduce]``, where ``PY`` is an interpreter that imports the earlier sdtrack (with its
own dependencies, numba among them), e.g. a virtual environment with ``pip install -e`` of a
worktree of commit d004d0e, the tree on the day issue 20 was filed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

T = 0.03
T_END = 3.99  # 133 periods
N = 133
LOOPS = 10_000

# figure: (target, the earlier tree's own figure on the day the target was set, larger is
# better). Issue 20; the earlier README's figures.
TARGETS = {"b1": (0.3e-3, 0.17e-3, False), "c-vector": (1.2e7, 1.7e7, True),
           "predictive": (35e-6, 31e-6, False), "cold": (10.0, 5.6, False),
           "warm": (4.0, 2.67, False)}
UNITS = {"b1": ("ms", 1e3), "c": ("steps/s", 1.0), "c-vector": ("steps/s", 1.0),
         "predictive": ("us/step", 1e6), "cold": ("s", 1.0), "warm": ("s", 1.0)}
LOWER_IS_BETTER = ("b1", "predictive", "cold", "warm")


def worker() -> None:
    """Measure the figures with the sdtrack this interpreter imports; print them as JSON."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from timing import median_time

    try:  # the layout of the one loop
        from sdtrack.engine import c_build as parallel
        from sdtrack.laws import EstimatorPredictor
        from sdtrack.laws.predictive import PredictiveSD
        from sdtrack.model.references import Sinusoid
        from sdtrack.run.simulate import simulate
    except ImportError:  # the layout before it
        from sdtrack.controllers import EstimatorPredictor
        from sdtrack.controllers.predictive import PredictiveSD
        from sdtrack.references import Sinusoid
        from sdtrack.simulate import simulate

        from sdtrack.engine import run as parallel

    ref = Sinusoid.paper()
    x0 = ref.initial_state(np.array([10.0, 2.0]))
    law = EstimatorPredictor()
    out = {}
    simulate(law, ref, x0, T, T_END)
    out["b1"] = median_time(lambda: simulate(law, ref, x0, T, T_END), 200)
    xb = ref.initial_state(np.random.default_rng(0).uniform(-10, 10, (LOOPS, 2)))
    parallel.PARALLEL_FROM = 10**12  # one core
    for engine in ("c", "c-vector"):
        simulate(law, ref, xb[:2], T, T_END, engine=engine)
        out[engine] = LOOPS * N / median_time(
            lambda e=engine: simulate(law, ref, xb, T, T_END, engine=e), 3)
    pred = PredictiveSD(10, limits=(400.0, 60.0), v_min=0.5)
    simulate(pred, ref, x0, T, T_END)
    out["predictive"] = median_time(lambda: simulate(pred, ref, x0, T, T_END), 9) / N
    print(json.dumps(out))


def measure(python: str, cache: Path) -> dict:
    env = {**os.environ, "SDTRACK_CACHE_DIR": str(cache / "kernels"),
           "NUMBA_CACHE_DIR": str(cache / "numba")}
    env.pop("PYTHONPATH", None)
    cache.mkdir(parents=True, exist_ok=True)
    res = subprocess.run([python, str(Path(__file__).resolve()), "--worker"], env=env,
                         capture_output=True, text=True, check=False, cwd=str(cache))
    if res.returncode:
        sys.exit(f"{python}: the worker failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def reproduce(python: str, cache: Path, cold: bool) -> float:
    """The wall time of ``sdtrack reproduce`` with the console script beside ``python``."""
    if cold:
        shutil.rmtree(cache / "kernels", ignore_errors=True)
        shutil.rmtree(cache / "numba", ignore_errors=True)
    env = {**os.environ, "SDTRACK_CACHE_DIR": str(cache / "kernels"),
           "NUMBA_CACHE_DIR": str(cache / "numba")}
    env.pop("PYTHONPATH", None)
    out = cache / "reproduce"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    res = subprocess.run([str(Path(python).parent / "sdtrack"), "reproduce", "--out", str(out)],
                         env=env, capture_output=True, text=True, check=False, cwd=str(cache))
    if res.returncode:
        sys.exit(f"{python}: sdtrack reproduce failed:\n{res.stderr[-2000:]}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-python", required=True,
                    help="an interpreter that imports the tree before the redesign")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reproduce", action="store_true",
                    help="also time sdtrack reproduce, cold and warm")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.rounds < 1:
        sys.exit(f"--rounds must be >= 1, got {args.rounds}")
    trees = {"this tree": sys.executable, "baseline": args.baseline_python}
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for name, py in trees.items():  # warm each tree's kernel cache
            measure(py, Path(tmp) / name.replace(" ", "_"))
            if args.reproduce:
                reproduce(py, Path(tmp) / name.replace(" ", "_"), cold=False)
        for _ in range(args.rounds):
            for name, py in trees.items():
                cache = Path(tmp) / name.replace(" ", "_")
                row = measure(py, cache)
                if args.reproduce:
                    row["warm"] = reproduce(py, cache, cold=False)
                    row["cold"] = reproduce(py, cache, cold=True)
                runs[name].append(row)
    print(f"== this tree against the baseline, medians of {args.rounds} alternating rounds "
          f"({os.cpu_count()} cores, shared) ==")
    print(f"{'figure':<12} {'unit':>8} {'this tree':>11} {'baseline':>11} {'ratio':>7} "
          f"{'target':>9} {'scaled here':>12}  verdict")
    for key, (unit, scale) in UNITS.items():
        if key not in runs["baseline"][0]:
            continue
        new = statistics.median(r[key] for r in runs["this tree"])
        old = statistics.median(r[key] for r in runs["baseline"])
        better = old / new if key in LOWER_IS_BETTER else new / old
        line = (f"{key:<12} {unit:>8} {new * scale:>11.4g} {old * scale:>11.4g} "
                f"{better:>6.2f}x")
        if key in TARGETS:
            target, then, larger = TARGETS[key]
            here = target * old / then
            met = new >= here if larger else new <= here
            line += f" {target * scale:>9.4g} {here * scale:>12.4g}  {'met' if met else 'missed'}"
        print(line)
    print("ratio > 1: this tree is faster; 'scaled here' = target x baseline here / baseline "
          "on the day the target was set")


if __name__ == "__main__":
    if "--worker" in sys.argv:
        worker()
    else:
        main()
