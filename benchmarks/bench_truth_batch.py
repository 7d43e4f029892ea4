"""Benchmark: per-loop truth parameters (issue 21), one batched call against one call per loop.

The paper's scenario at T = 30 ms (N = 133 periods, keep="metrics", C engine), the SD law
(29)-(32) with the RK4 estimator, on ``B = 1000`` loops whose truths lag their inputs by a
time constant of their own, drawn uniformly in [7, 13] ms (the lag-aware hold: its kernel is
the same for every lag):

* **batched**: one ``simulate`` call, ``truth=perturb(Unicycle(), lag=lags)`` with ``lags``
  an array of the 1000 values;
* **per loop**: 1000 calls, loop ``b`` with ``truth=perturb(Unicycle(), lag=lags[b])`` (what
  a sweep did before: one call per distinct truth).

Both are timed in the same run (median of repeats, interleaved), their ratio printed, and
their metrics compared loop by loop (the same bits). Then the shared-parameter loop (one lag
of 10 ms for all 1000 loops, the hold's parameters read with stride 0) against the same
value given as an array of 1000 equal values (stride ``n_hp``): the per-loop reading costs
the shared loop nothing. With ``--baseline SRC`` (a source tree of the commit before the
per-loop parameters, e.g. ``git worktree add /some/dir <commit>`` then ``SRC = /some/dir/src``)
the shared loop, the nominal loop (``truth=None``) and a sweep's chunk of 1000 cases drawing
their own lag (one call per case before, one call now) are also timed on that tree, in fresh
processes interleaved with this tree's: their throughput before and after.

Run: ``python benchmarks/bench_truth_batch.py [--quick] [--baseline SRC]`` (the first run
compiles the kernel).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from timing import median_time

T, N, B = 0.03, 133, 1000
LAG_RANGE = (0.007, 0.013)
SHARED_LAG = 0.010


def _setup():
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid

    ref = Sinusoid.paper()
    x0 = np.broadcast_to(ref.initial_state((10.0, 2.0)), (B, 4))
    return EstimatorPredictor(estimator="rk4"), ref, x0


def _shared_times(repeats: int) -> dict[str, list[float]]:
    """Wall times of the shared-lag loop (B loops, one lag), of the nominal loop
    (``truth=None``) and of a sweep's chunk of B cases that draw their own lag in
    ``LAG_RANGE`` (``run_chunk``), after one warm-up call each; works on the tree before
    per-loop parameters too (it uses only the public API of both)."""
    from sdtrack.model.plants import Unicycle
    from sdtrack.model.truth import perturb
    from sdtrack.run.simulate import simulate

    law, ref, x0 = _setup()
    out: dict[str, list[float]] = {}
    for name, truth in (("shared lag", perturb(Unicycle(), lag=SHARED_LAG)),
                        ("nominal", None)):
        def run(truth=truth):
            return simulate(law, ref, x0, T, N * T, truth=truth, engine="c", keep="metrics")

        out[name] = _times(run, repeats)
    from sdtrack.config.sweep import parse_sweep
    from sdtrack.experiments.sweep.execute import run_chunk

    spec = parse_sweep({  # one chunk of B cases, each its own lag: the sweep's loop
        "name": "lags", "seed": 5, "t_end": N * T, "chunk_size": B, "engine": "c",
        "base": {"controller": "sd", "period": T, "truth": {"lag": SHARED_LAG}},
        "random": {"samples": B, "truth": {"lag": {"distribution": "uniform",
                                                   "low": LAG_RANGE[0],
                                                   "high": LAG_RANGE[1]}}}})
    text = spec.model_dump_json()
    out["sweep chunk"] = _times(lambda: run_chunk(text, 0), repeats)
    return out


def _times(run, repeats: int) -> list[float]:
    """Wall times of ``repeats`` calls of ``run`` after one warm-up call."""
    run()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        out.append(time.perf_counter() - t0)
    return out


def batched_vs_per_loop(repeats: int) -> None:
    from sdtrack.model.plants import Unicycle
    from sdtrack.model.truth import perturb
    from sdtrack.run.simulate import simulate

    law, ref, x0 = _setup()
    lags = np.random.default_rng(21).uniform(*LAG_RANGE, B)

    def batched():
        return simulate(law, ref, x0, T, N * T, truth=perturb(Unicycle(), lag=lags),
                        engine="c", keep="metrics")

    def per_loop():
        return [simulate(law, ref, x0[b], T, N * T, truth=perturb(Unicycle(), lag=float(lag)),
                         engine="c", keep="metrics") for b, lag in enumerate(lags)]

    one, many = batched(), per_loop()  # compiles once (one kernel for every lag), warms
    same = all(one.values[k][b] == many[b].values[k]
               for b in range(B) for k in one.values)
    t_one, t_many = [], []
    for _ in range(repeats):  # interleaved: both see the same load
        t_one.append(median_time(batched, 1))
        t_many.append(median_time(per_loop, 1))
    m_one, m_many = statistics.median(t_one), statistics.median(t_many)
    print(f"== {B} loops, each its own lag in [{1e3 * LAG_RANGE[0]:g}, "
          f"{1e3 * LAG_RANGE[1]:g}] ms; paper scenario, T = 30 ms, N = {N}, keep='metrics', "
          f"engine 'c'; median of {repeats} ==")
    print(f"{'one batched call (lag = array)':<40} {m_one:9.3f} s  "
          f"{B * N / m_one:12.4g} steps/s")
    print(f"{'one call per loop (1000 calls)':<40} {m_many:9.3f} s  "
          f"{B * N / m_many:12.4g} steps/s")
    print(f"ratio per-loop calls / batched call: {m_many / m_one:.1f}x; "
          f"metrics the same bits loop by loop: {same}")


def shared_vs_array(repeats: int) -> None:
    from sdtrack.model.plants import Unicycle
    from sdtrack.model.truth import perturb
    from sdtrack.run.simulate import simulate

    law, ref, x0 = _setup()
    shared = perturb(Unicycle(), lag=SHARED_LAG)
    equal = perturb(Unicycle(), lag=np.full(B, SHARED_LAG))

    def run(truth):
        return simulate(law, ref, x0, T, N * T, truth=truth, engine="c", keep="metrics")

    a, b = run(shared), run(equal)
    same = all(np.array_equal(a.values[k], b.values[k]) for k in a.values)
    t_s, t_a = [], []
    for _ in range(repeats):
        t_s.append(median_time(lambda: run(shared), 1))
        t_a.append(median_time(lambda: run(equal), 1))
    m_s, m_a = statistics.median(t_s), statistics.median(t_a)
    f_s, f_a = min(t_s), min(t_a)
    print(f"\n== shared parameters: {B} loops, one lag of {1e3 * SHARED_LAG:g} ms; "
          f"{repeats} runs each, interleaved: steps/s of the median and of the fastest ==")
    print(f"{'shared (stride 0)':<40} {B * N / m_s:12.4g} {B * N / f_s:12.4g}")
    print(f"{'the same lag as an array (stride n_hp)':<40} {B * N / m_a:12.4g} "
          f"{B * N / f_a:12.4g}")
    print(f"ratio array / shared time: {m_a / m_s:.3f} (median), {f_a / f_s:.3f} (fastest); "
          f"the same bits: {same}")


def _child(src: str, repeats: int) -> dict[str, list[float]]:
    env = {**os.environ, "PYTHONPATH": src}
    out = subprocess.run([sys.executable, __file__, "--shared-times", str(repeats)],
                         env=env, capture_output=True, text=True, check=True,
                         cwd=Path(__file__).parent)
    return json.loads(out.stdout.strip().splitlines()[-1])


def before_after(baseline: str, repeats: int, rounds: int) -> None:
    import sdtrack

    here = str(Path(sdtrack.__file__).resolve().parents[1])
    before: dict[str, list[float]] = {}
    after: dict[str, list[float]] = {}
    for _ in range(rounds):  # fresh processes, interleaved
        for into, src in ((before, baseline), (after, here)):
            for name, times in _child(src, repeats).items():
                into.setdefault(name, []).extend(times)
    print(f"\n== before and after: {B} loops sharing their parameters, and a sweep chunk of "
          f"{B} drawn lags ({rounds} rounds of "
          f"{repeats} in fresh processes, interleaved; steps/s of the median and of the "
          f"fastest run, which other processes on the machine disturb least) ==")
    print(f"{'loop':<12} {'before':>10} {'after':>10} {'ratio':>7}   {'before min':>10} "
          f"{'after min':>10} {'ratio':>7}   (ratio: after / before time)")
    for name in before:
        m_b, m_a = statistics.median(before[name]), statistics.median(after[name])
        f_b, f_a = min(before[name]), min(after[name])
        print(f"{name:<12} {B * N / m_b:10.4g} {B * N / m_a:10.4g} {m_a / m_b:7.3f}   "
              f"{B * N / f_b:10.4g} {B * N / f_a:10.4g} {f_a / f_b:7.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 repeats instead of 7")
    ap.add_argument("--baseline", metavar="SRC",
                    help="a source tree before per-loop parameters: time the shared loop on "
                         "it too")
    ap.add_argument("--shared-times", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.shared_times:
        print(json.dumps(_shared_times(args.shared_times)))
        return
    repeats = 3 if args.quick else 7
    batched_vs_per_loop(repeats)
    shared_vs_array(repeats)
    if args.baseline:
        before_after(args.baseline, 3, 3 if args.quick else 8)


if __name__ == "__main__":
    main()
