"""Benchmark: a truth's RK4 hold as one loop in the kernel against its steps unrolled.

A truth without a closed-form hold takes ``hold_substeps`` RK4 steps per hold interval
(:func:`sdtrack.model.truth.rk4_substeps`: 48 per fastest time constant). Traced as one
``xp.repeat`` loop (:mod:`sdtrack.ir.trace`), the step is written once and the C kernel loops
over it; unrolled (``trace_hold(..., unrolled=True)``, the kernels before the loop existed)
every step is written out. Per truth, the paper's SD law (29)-(32) at T = 30 ms, both ways:

* the C source size of the float64 kernel (``kernel_source``, bytes);
* its compile time (the C engine's flags, a fresh kernel cache each time: median of
  ``--compiles``);
* the run time per loop-step (B loops, N periods, ``keep="metrics"``, C engine: median of
  ``--repeats`` runs, the two kernels' runs interleaved, divided by B N), and whether both
  kernels give the same bits.

Run: ``python benchmarks/bench_truth_loop.py [--quick] [--compiles K] [--repeats R]``.
An unrolled kernel that the C compiler does not finish within its time limit (300 s) is
reported as such.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import statistics
import tempfile
import time
from collections.abc import Iterator
from dataclasses import replace

import numpy as np

import sdtrack.ir.program as program
from sdtrack.engine.c_kernel import float_library
from sdtrack.engine.c_lanes import kernel_source
from sdtrack.engine.compiler import ToolchainError
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import as_truth, perturb
from sdtrack.run.simulate import simulate

T = 0.03
REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))


def cases(quick: bool) -> list[tuple[str, object]]:
    """(name, truth) of each kernel measured: a drag alone (the model's 16 RK4 steps), then
    drag and lag (48 steps per lag time constant), then a dead time ahead of them (one RK4
    hold per entry of its input line)."""
    out = [("drag 1 s", perturb(Unicycle(), drag={"x3": 1.0}))]
    if not quick:
        out += [("drag 1 s + lag 20 ms", perturb(Unicycle(), lag=0.02, drag={"x3": 1.0})),
                ("drag 1 s + lag 10 ms", perturb(Unicycle(), lag=0.01, drag={"x3": 1.0})),
                ("dead time 20 ms ahead of drag 1 s + lag 20 ms",
                 perturb(Unicycle(), dead_time=0.02, lag=0.02, drag={"x3": 1.0}))]
    return out


@contextlib.contextmanager
def unrolled_holds(on: bool) -> Iterator[None]:
    """Trace every loop's hold unrolled while active (the trace memo cleared around)."""
    original = program.trace_hold
    program._TRACED.clear()
    if on:
        program.trace_hold = functools.partial(original, unrolled=True)
    try:
        yield
    finally:
        program.trace_hold = original
        program._TRACED.clear()


def loop_program(law, truth, unrolled: bool):
    with unrolled_holds(unrolled):
        return program.trace_loop(law, Unicycle(), False, truth=as_truth(Unicycle(), truth, T))


def compile_seconds(lp, count: int, keep: str) -> list[float]:
    """Wall-clock seconds of ``count`` compiles of ``lp``'s kernel, each in a fresh kernel
    cache but the last, which is in ``keep`` (the cache the runs then load it from)."""
    out = []
    for i in range(count):
        with tempfile.TemporaryDirectory() as tmp:
            os.environ["SDTRACK_CACHE_DIR"] = keep if i == count - 1 else tmp
            try:
                t0 = time.perf_counter()
                float_library(replace(lp, modules={}))
                out.append(time.perf_counter() - t0)
            finally:
                os.environ["SDTRACK_CACHE_DIR"] = keep
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the drag truth only")
    ap.add_argument("--compiles", type=int, default=3, help="compiles per kernel (median)")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs per kernel (median)")
    ap.add_argument("--loops", type=int, default=256, help="B, loops per run")
    ap.add_argument("--periods", type=int, default=133, help="N, periods per run")
    args = ap.parse_args()
    keep = tempfile.mkdtemp(prefix="sdtrack-bench-")  # every kernel of this run, compiled here
    os.environ["SDTRACK_CACHE_DIR"] = keep
    law = EstimatorPredictor(estimator="rk4")
    B, N = args.loops, args.periods
    x0 = np.broadcast_to(X0, (B, X0.size))
    print(f"== the SD law at T = 30 ms, B = {B}, N = {N}, keep='metrics', engine 'c'; "
          f"compile: median of {args.compiles}, run: median of {args.repeats} ==")
    for name, truth in cases(args.quick):
        steps = as_truth(Unicycle(), truth, T).plant.hold_substeps
        print(f"\n-- {name}: {steps} RK4 steps per hold interval --")

        def run(truth=truth):
            return simulate(law, REF, x0, T, N * T, truth=truth, engine="c", keep="metrics")

        built, memo, states = {}, {}, {}
        for unrolled in (False, True):
            label = "unrolled" if unrolled else "looped"
            lp = loop_program(law, truth, unrolled)
            size = len(kernel_source(lp).encode())
            try:
                secs = statistics.median(compile_seconds(lp, args.compiles, keep))
            except ToolchainError as exc:
                print(f"{label:<9} source {size:>10,d} B   not compiled: {exc}")
                continue
            print(f"{label:<9} source {size:>10,d} B   compile {secs:8.2f} s", flush=True)
            with unrolled_holds(unrolled):
                run()  # traces, loads the kernel built above, warms
                memo[label] = dict(program._TRACED)  # this variant's traced loops
                states[label] = simulate(law, REF, X0, T, N * T, truth=truth,
                                         engine="c").states
            built[label] = (size, secs)
        # the runs interleaved (looped, unrolled, looped, ...): a load that drifts during
        # the benchmark weighs on both alike
        times: dict[str, list[float]] = {label: [] for label in memo}
        for _ in range(args.repeats):
            for label in memo:
                program._TRACED.clear()
                program._TRACED.update(memo[label])
                t0 = time.perf_counter()
                run()
                times[label].append(time.perf_counter() - t0)
        program._TRACED.clear()
        per_step = {label: statistics.median(t) / (B * N) for label, t in times.items()}
        for label, value in per_step.items():
            print(f"{label:<9} run {1e9 * value:9.1f} ns/loop-step (median of {args.repeats})")
        if len(built) == 2:
            (s0, c0), (s1, c1) = built["looped"], built["unrolled"]
            r0, r1 = per_step["looped"], per_step["unrolled"]
            same = np.array_equal(states["looped"], states["unrolled"])
            print(f"unrolled / looped: source x{s1 / s0:.1f}, compile x{c1 / c0:.1f}, run "
                  f"x{r1 / r0:.2f}; the same bits: {same}")

if __name__ == "__main__":
    main()
