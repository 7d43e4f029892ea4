"""Benchmark: the SD law under timing faults, as written and with the board's timestamps.

The paper's scenario at T = 30 ms (N = 133 periods, initial error (10, 2) m). Each row: a
timing condition; each loop of a batch its own draw (docs/timing.md). Figures are medians
(and the largest) over the loops of the steady-state error (max after 2 s) on the nominal
grid and at the actual sample instants; ratios against perfect timing (0.0670429 m) and
against the law as written. Then the issue's targets (<= 1.1x at +-10 % jitter, <= 1.5x at
+-20 %) for several seeds; at +-10 % the loops of every seed pooled, beside a non-causal
yardstick told the next sample instant (benchmarks/timing_oracle.py); and the cost of the
timed loop.

Run: ``python benchmarks/bench_timing.py [--quick]``.
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import median_time
from timing_oracle import max_sample_errors

from sdtrack.laws import EstimatorPredictor
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate
from sdtrack.run.timing import Timing, TimingTrace

T, N = 0.03, 133
REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
TARGETS = ((0.1, 1.1), (0.2, 1.5))


def errors(law, timing, loops):
    """(grid, sample-instant) steady-state errors of ``loops`` loops."""
    res = simulate(law, REF, np.broadcast_to(X0, (loops, 4)), T, N * T, timing=timing)
    grid = res.metrics()["max_error_after_2s_m"]
    return grid, (res.max_sample_error() if res.sample_times is not None else grid)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 loops and 3 seeds")
    args = ap.parse_args()
    loops, seeds = (100, 3) if args.quick else (400, 5)
    plain, ts = EstimatorPredictor(), EstimatorPredictor(timestamps=True)
    perfect = float(errors(plain, None, 1)[0][0])
    print(f"== SD law, T = 30 ms, {loops} loops per condition (own draws, seed 0); "
          f"perfect timing {perfect:.7f} m ==")
    print(f"{'timing':<34} {'law':<16} {'median grid':>11} {'(max)':>8} {'x perf':>7} "
          f"{'median s_k':>10} {'x perf':>7} {'x written':>9}")
    conditions = [("perfect", None)]
    conditions += [(f"jitter +-{f:.0%} of T (+-{1e3 * f * T:g} ms)", Timing(jitter=f * T))
                   for f in (0.1, 0.2, 1 / 3)]
    for name, timing in conditions:
        base = None
        for label, law in (("as written", plain), ("timestamps", ts)):
            grid, at = errors(law, timing, loops if timing is not None else 1)
            med = float(np.median(grid))
            base = med if base is None else base
            print(f"{name:<34} {label:<16} {med:11.4f} {float(np.max(grid)):8.3f} "
                  f"{med / perfect:7.2f} {float(np.median(at)):10.4f} "
                  f"{float(np.median(at)) / perfect:7.2f} {med / base:9.2f}")
    lost = Timing(sample_loss=0.2)
    for label, law in (("as written, stale", plain),
                       ("as written, predict", EstimatorPredictor(lost_samples="predict")),
                       ("timestamps", ts)):
        grid, at = errors(law, lost, loops)
        med = float(np.median(grid))
        print(f"{'20 % of samples lost':<34} {label:<16} {med:11.4f} "
              f"{float(np.max(grid)):8.3g} {med / perfect:7.2f} {float(np.median(at)):10.4f} "
              f"{float(np.median(at)) / perfect:7.2f}")

    print(f"\n== issue targets: median ratio to perfect timing, {loops} loops per seed ==")
    for f, target in TARGETS:
        for label, law in (("as written", plain), ("timestamps", ts)):
            g, s = zip(*(tuple(float(np.median(e)) / perfect
                               for e in errors(law, Timing(jitter=f * T, seed=seed), loops))
                         for seed in range(seeds)), strict=True)
            verdict = "" if law is plain else (
                f"  target <= {target}x: grid {sum(r <= target for r in g)}/{seeds} seeds, "
                f"samples {sum(r <= target for r in s)}/{seeds}")
            print(f"+-{f:.0%}  {label:<11} grid {' '.join(f'{r:.3f}' for r in g)}   "
                  f"samples {' '.join(f'{r:.3f}' for r in s)}{verdict}")

    print("\n== +-10 % jitter: every seed's loops pooled, and the non-causal yardstick "
          "(benchmarks/timing_oracle.py) on the same draws ==")
    pooled, oracle, worst = [], [], 0.0
    for seed in range(seeds):
        res = simulate(ts, REF, np.broadcast_to(X0, (loops, 4)), T, N * T,
                       timing=Timing(jitter=0.1 * T, seed=seed))
        lib = res.max_sample_error()
        plain_np = max_sample_errors(REF, X0, T, res.sample_times, oracle=False)
        worst = max(worst, float(np.max(np.abs(plain_np - lib) / lib)))
        pooled.append(lib / perfect)
        oracle.append(max_sample_errors(REF, X0, T, res.sample_times, oracle=True) / perfect)
    pooled, oracle = np.concatenate(pooled), np.concatenate(oracle)
    rng = np.random.default_rng(0)
    boot = [np.median(rng.choice(pooled, pooled.size)) for _ in range(200)]
    print(f"timestamps law, {pooled.size} loops: median {np.median(pooled):.3f}x perfect "
          f"(95 % bootstrap interval {np.percentile(boot, 2.5):.3f}-"
          f"{np.percentile(boot, 97.5):.3f}); the plain numpy law agrees draw by draw to "
          f"{worst:.1e} relative")
    fives = np.median(pooled[:pooled.size // 5 * 5].reshape(-1, 5), axis=1)
    print(f"medians of 5 loops (the issue's sample size), {fives.size} groups: 5th-95th "
          f"percentile {np.percentile(fives, 5):.2f}x-{np.percentile(fives, 95):.2f}x, "
          f"{np.mean(fives <= 1.03):.0%} at or below 1.03x")
    print(f"oracle (told s_k+1, plans for it), same draws: median {np.median(oracle):.3f}x "
          f"perfect")
    nominal = np.arange(N + 1)[None] * T
    wide = simulate(ts, REF, np.broadcast_to(X0, (loops, 4)), T, N * T,
                    timing=Timing(jitter=0.2 * T)).sample_times
    for lead in (0.0, 1.5e-3, 3e-3):  # a causal variant: plan for an instant before the next
        alone = float(max_sample_errors(REF, X0, T, nominal, oracle=False, lead=lead)[0])
        cols = []
        for name, times in (("+-10 %", res.sample_times), ("+-20 %", wide)):
            e = max_sample_errors(REF, X0, T, times, oracle=False, lead=lead)
            cols.append(f"{name} median {np.median(e):.4f} m, 95th percentile "
                        f"{np.percentile(e, 95):.3f} m")
        print(f"planning {1e3 * lead:g} ms early: perfect timing {alone:.4f} m; "
              + "; ".join(cols))

    n = 2_000 if args.quick else 10_000
    x0 = REF.initial_state(np.random.default_rng(0).uniform(-10, 10, (n, 2)))
    exact = Timing(trace=TimingTrace(np.arange(N + 1) * T))
    jit = Timing(jitter=0.1 * T, latency=0.2 * T, sample_loss=0.05)
    print(f"\n== cost: {n} loops, one core, metrics only ==")
    for label, law, timing in (("nominal loop", plain, None),
                               ("timed loop, no fault", plain, exact),
                               ("timed loop, jitter+latency+loss", plain, jit),
                               ("timestamps, jitter+latency+loss", ts, jit)):
        simulate(law, REF, x0[:2], T, N * T, keep="metrics",
                 timing=None if timing is None or timing.trace is None else Timing(
                     trace=TimingTrace(np.arange(N + 1) * T)))  # compile
        sec = median_time(lambda law=law, timing=timing: simulate(
            law, REF, x0, T, N * T, timing=timing, keep="metrics"), 3)
        print(f"{label:<34} {sec:7.3f} s  {n * N / sec / 1e6:6.2f} M loop-steps/s")


if __name__ == "__main__":
    main()
