"""The general SD law with externs on the numpy reference engine, against the engine's
earlier numpy-side paths (kept in this file as the baseline), measured in the same run.

The law: the averaging (11) by adaptive quadrature as an extern, in the one sampled-data
loop, on numpy (no C form). Cases: the kinematic car (``examples/car.toml``'s plant,
reference and initial error, at the T = 10 ms of the README's table: the law with externs,
``FlatEstimatorPredictor.with_externs``) and the curvature unicycle
(``examples/curvature_unicycle.toml`` as it is: T = 50 ms, the adaptive law that is its
default), each over 10 s, for one loop and for a batch (random initial position errors
within 1 m added to the example's).

``before``: the reference engine's ``sin`` and ``cos`` through one ctypes call over a numpy
array on every call, a one-element array included (broadcast, contiguous copy, call: what
``engine/c_libm.py`` did), the hold step on arrays of shape ``(1,)`` for one loop, and the
externs' glue broadcasting every input (``ir/externs.call``, ``laws/flat_externs._rows``,
``_period``), all kept in this file. ``after``: one value and small arrays through Python's
math module, the same C library function (``engine/c_libm.py``), the hold step of one loop
on numpy floats (``array_math.one_loop``), no broadcast of inputs that agree. Each case
checks that both give the same bits.

Run: ``python benchmarks/bench_general_law.py [--quick] [--repeats N] [--only TEXT]
[--loops B]`` (``--only``/``--loops``: the cases whose label contains ``TEXT``, of batch
size ``B``). The machine may be shared and noisy: every time is the median of several
repeats, before and after interleaved.
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.config.scenario import digital_run, load_scenario
from sdtrack.engine import array_math, run
from sdtrack.engine.c_build import available, packaged_library
from sdtrack.ir import externs
from sdtrack.ir.program import trace_loop
from sdtrack.laws import flat_externs
from sdtrack.run.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def before_libm() -> dict[str, Callable[..., Any]]:
    """``sin``, ``cos`` and ``atan2`` as ``engine/c_libm.py`` gave them before: one ctypes call
    over arrays for every call."""
    lib = ctypes.CDLL(str(packaged_library("libm.c")))
    i64, dp = ctypes.c_int64, ctypes.c_void_p
    for name, n_in in (("sdtrack_sin", 1), ("sdtrack_cos", 1), ("sdtrack_atan2", 2)):
        getattr(lib, name).argtypes = [i64, *([dp] * n_in), dp]
        getattr(lib, name).restype = None

    def elementwise(fn: Any) -> Any:
        def call(*args: Any) -> Any:
            arrays = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
            flat = [np.ascontiguousarray(a).ravel() for a in arrays]
            out = np.empty(flat[0].size)
            fn(out.size, *(a.ctypes.data for a in flat), out.ctypes.data)
            return out.reshape(arrays[0].shape)[()]

        return call

    return {"sin": elementwise(lib.sdtrack_sin), "cos": elementwise(lib.sdtrack_cos),
            "atan2": elementwise(lib.sdtrack_atan2)}


def before_call(name: str, cnt: np.ndarray | None, slots: tuple[int, ...], *args: Any
                ) -> tuple:
    """``sdtrack.ir.externs.call`` as it was: every input broadcast."""
    ext = externs._REGISTRY[name]
    values = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
    shape = values[0].shape if values else ()
    if ext.vectorized:
        res = tuple(ext.numpy(*values))
    else:
        flat = [v.reshape(-1) for v in values]
        size = flat[0].size if flat else 1
        rows = [tuple(ext.numpy(*(float(f[b]) for f in flat))) for b in range(size)]
        res = tuple(np.array([row[j] for row in rows], dtype=np.float64).reshape(shape)
                    for j in range(ext.n_out + len(ext.counters)))
    outs = tuple(np.broadcast_to(np.asarray(r, dtype=np.float64), shape) if shape
                 else np.asarray(r, dtype=np.float64) for r in res[:ext.n_out])
    if cnt is not None:
        for slot, counts in zip(slots, res[ext.n_out:], strict=True):
            cnt[slot] += np.broadcast_to(np.asarray(counts, dtype=np.int64), cnt[slot].shape)
    return outs


def before_rows(values: tuple, n: int) -> np.ndarray:
    """``sdtrack.laws.flat_externs._rows`` as it was."""
    return np.stack(np.broadcast_arrays(*values[:n]), -1)


def before_period(value: np.ndarray) -> float:
    """``sdtrack.laws.flat_externs._period`` as it was (one period in these runs)."""
    return float(np.unique(np.asarray(value))[0])


@contextmanager
def before(case: dict[str, Any], libm: dict[str, Callable[..., Any]]):
    """The case's loop module, the reference engine's libm and the externs' glue as they
    were."""
    module = run.kernel_module(trace_loop(case["law"], case["plant"], False), "numpy")
    array_math.sin(0.0)  # the current functions, loaded
    saved = (dict(array_math._LIBM), module.hold, externs.call, flat_externs._rows,
             flat_externs._period)
    array_math._LIBM.update(libm)
    module.hold = module.hold_arrays
    externs.call = before_call
    flat_externs._rows, flat_externs._period = before_rows, before_period
    try:
        yield
    finally:
        array_math._LIBM.update(saved[0])
        module.hold, externs.call, flat_externs._rows, flat_externs._period = saved[1:]


def cases(batch_car: int, batch_unicycle: int) -> list[dict[str, Any]]:
    """The runs: the car (T = 10 ms) and the curvature unicycle (its example), one loop and a
    batch."""
    car = digital_run(load_scenario(EXAMPLES / "car.toml"), EXAMPLES)
    uni = digital_run(load_scenario(EXAMPLES / "curvature_unicycle.toml"), EXAMPLES)
    rng = np.random.default_rng(0)
    out = []
    for label, dr, law, period, batch in (
            ("car, T = 10 ms", car, car.controller.with_externs(car.plant), 0.01, batch_car),
            ("curvature unicycle, T = 50 ms", uni, uni.controller.state_machine(uni.plant),
             uni.period, batch_unicycle)):
        x0 = np.asarray(dr.x0, dtype=float)
        for b in (1, batch):
            xb = x0
            if b > 1:
                xb = np.repeat(x0[None], b, 0)
                xb[:, :2] += rng.uniform(-1.0, 1.0, (b, 2))
            out.append(dict(label=label, B=b, law=law, plant=dr.plant, ref=dr.reference,
                            x0=xb, period=period, t_end=dr.t_end))
    return out


def run_case(case: dict[str, Any]) -> np.ndarray:
    return simulate(case["law"], case["ref"], case["x0"], case["period"], case["t_end"],
                    plant=case["plant"], engine="numpy").states


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, smaller batches")
    ap.add_argument("--repeats", type=int, help="runs per median (default 5, quick 3)")
    ap.add_argument("--only", help="the cases whose label contains this text (e.g. 'car')")
    ap.add_argument("--loops", type=int, help="the cases of this batch size only")
    args = ap.parse_args()
    if not available():
        print("no C compiler: the reference engine calls Python's math module (nothing "
              "to compare)")
        sys.exit(0)
    repeats = args.repeats or (3 if args.quick else 5)
    all_cases = [c for c in cases(10 if args.quick else 20, 100 if args.quick else 1000)
                 if (args.only is None or args.only in c["label"])
                 and (args.loops is None or c["B"] == args.loops)]
    libm = before_libm()
    print("general SD law with externs, numpy reference engine, 10 s per run; median of "
          f"{repeats} runs, before and after interleaved")
    print(f"{'case':32s} {'B':>5s} {'before':>10s} {'after':>10s} {'ratio':>7s}  same bits")
    for case in all_cases:
        new = run_case(case)  # warm: kernels traced, compiled and loaded
        with before(case, libm):
            old = run_case(case)
        same = np.array_equal(new.view(np.int64), old.view(np.int64))
        t_old, t_new = [], []
        for _ in range(repeats):
            with before(case, libm):
                t0 = time.perf_counter()
                run_case(case)
                t_old.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            run_case(case)
            t_new.append(time.perf_counter() - t0)
        mo, mn = statistics.median(t_old), statistics.median(t_new)
        print(f"{case['label']:32s} {case['B']:>5d} {mo:>9.3f}s {mn:>9.3f}s "
              f"{mo / mn:>6.2f}x  {same}")


if __name__ == "__main__":
    main()
