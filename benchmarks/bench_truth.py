"""Benchmark: the truth plant in the loop (issue 21), its cost and its accuracy.

Throughput (trajectory-steps/s, median of repeats) of the paper's scenario at T = 30 ms
(N = 133 periods, B = 1000 loops, keep="metrics", C engine), the SD law (29)-(32) as written
on

* the nominal loop (``truth=None``);
* a truth with an exact hold: ``perturb(Unicycle(), bias={"x4": 0.5})`` (the model's exact
  step with a shifted input);
* an RK4 lag truth: ``perturb(Unicycle(), lag=0.02, hold="rk4")`` (48 RK4 steps per time
  constant: 72 per period);
* the semi-analytic lag hold as the truth: ``with_actuator_lag(Unicycle(), 0.02)``
  (lag, speed and heading in closed form, the position by Gauss-Legendre);

and the lag-aware law (poles -7 +- 7.14j, -60, ``exact`` estimator) on
``ActuatedUnicycle`` as its plant and truth. Ratios are against the nominal loop measured in
the same run; then the nominal loop and both lag truths on the numpy engine (a kernel the C
compiler does not finish in its time limit is reported and skipped; the RK4 hold is one loop,
``benchmarks/bench_truth_loop.py`` compares it with its steps unrolled). Then the accuracy
of each hold over one period against DOP853 (rtol = atol = 1e-13) on a hand-written vector
field, from random states and inputs (the issue requires 1e-9 m per period), and that
``truth=None`` traces the nominal loop, with no measurement map.

Run: ``python benchmarks/bench_truth.py [--quick]`` (the first run compiles the kernels).
"""

from __future__ import annotations

import argparse
import hashlib

import numpy as np
from scipy.integrate import solve_ivp
from timing import median_time

from sdtrack.engine.c_lanes import kernel_source
from sdtrack.engine.compiler import ToolchainError
from sdtrack.ir.program import trace_loop
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.flat import FlatEstimatorPredictor, gains_from_poles
from sdtrack.model.plants import Unicycle
from sdtrack.model.plants.actuated import with_actuator_lag
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

T, N, B = 0.03, 133, 1000
REF = Sinusoid.paper()
LAG = 0.020
"""The lag of the throughput rows: 72 RK4 steps per period (one loop in the kernel); the
semi-analytic kernel is the same for every lag (``plant.tau`` is runtime data)."""
ACCURACY_M = 1e-9


def field(bias=(0.0, 0.0), drag_v=None, lag=None):
    """The unicycle (25) with biases, a speed drag and first-order actuators, by hand."""
    def f(_t, x, u):
        a, w = (x[4], x[5]) if lag else (u[0], u[1])
        out = [x[2] * np.cos(x[3]), x[2] * np.sin(x[3]),
               a + bias[0] - (x[2] / drag_v if drag_v else 0.0), w + bias[1]]
        if lag:
            out += [(u[0] - x[4]) / lag, (u[1] - x[5]) / lag]
        return out
    return f


def cases():
    """(name, law, model plant, truth, initial state) of each loop measured."""
    sd = EstimatorPredictor(estimator="rk4")
    x0 = REF.initial_state((10.0, 2.0))
    lagged = with_actuator_lag(Unicycle(), LAG)
    xl = lagged.beta(REF.derivatives(0.0)[:3][None])[0]
    xl[:2] += (10.0, 2.0)
    aware = FlatEstimatorPredictor(gains=gains_from_poles([-7 + 7.14j, -7 - 7.14j, -60.0]),
                                   estimator="exact")
    return [("nominal (truth=None)", sd, Unicycle(), None, x0),
            ("bias truth, exact hold", sd, Unicycle(),
             perturb(Unicycle(), bias={"x4": 0.5}), x0),
            (f"lag {1e3 * LAG:g} ms truth, RK4", sd, Unicycle(),
             perturb(Unicycle(), lag=LAG, hold="rk4"), x0),
            (f"lag {1e3 * LAG:g} ms truth, semi-analytic", sd, Unicycle(), lagged, x0),
            ("lag-aware SD on ActuatedUnicycle", aware, lagged, None, xl)]


def throughput(repeats: int, engine: str, only: tuple[int, ...] | None = None) -> None:
    print(f"== throughput: paper scenario, T = 30 ms, N = {N}, B = {B}, keep='metrics', "
          f"engine {engine!r}; median of {repeats} ==")
    print(f"{'loop':<40} {'steps/s':>12} {'x nominal':>10} {'max err t>=2s':>14}")
    base = None
    for i, (name, law, plant, truth, x0) in enumerate(cases()):
        if only is not None and i not in only:
            continue
        x = np.broadcast_to(x0, (B, x0.size))

        def run(law=law, plant=plant, truth=truth, x=x):
            return simulate(law, REF, x, T, N * T, plant=plant, truth=truth, engine=engine,
                            keep="metrics")
        try:
            err = float(np.max(run().metrics()["max_error_after_2s_m"]))  # compiles, warms
        except ToolchainError as exc:  # the compiler's time limit: say so, measure the rest
            print(f"{name:<40} not compiled: {exc}")
            continue
        rate = B * N / median_time(run, repeats)
        base = rate if base is None else base
        print(f"{name:<40} {rate:12.4g} {rate / base:10.3f} {err:14.4f}")


def accuracy() -> None:
    print(f"\n== one period's hold against DOP853 (rtol = atol = 1e-13): max position error "
          f"over 20 random states and inputs; required <= {ACCURACY_M:g} m ==")
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.normal(0, 5, (20, 2)), rng.uniform(0.5, 20, 20),
                         rng.uniform(-3, 3, 20), rng.normal(0, 30, (20, 2))])
    u = np.column_stack([rng.normal(0, 50, 20), rng.normal(0, 10, 20)])
    holds = [("bias x3 5, x4 0.5: exact", perturb(Unicycle(), bias={"x3": 5.0, "x4": 0.5}),
              field(bias=(5.0, 0.5)), 4),
             ("drag 1 s: RK4", perturb(Unicycle(), drag={"x3": 1.0}), field(drag_v=1.0), 4)]
    for tau in (0.005, 0.01, 0.02):
        holds += [(f"lag {1e3 * tau:g} ms: RK4", perturb(Unicycle(), lag=tau, hold="rk4"),
                   field(lag=tau), 6),
                  (f"lag {1e3 * tau:g} ms: semi-analytic", with_actuator_lag(Unicycle(), tau),
                   field(lag=tau), 6)]
    for name, plant, f, n in holds:
        plant = plant.for_period(T) if hasattr(plant, "for_period") else plant
        got = np.stack(plant.hold_step()(tuple(x[:, :n].T), tuple(u.T), T), axis=-1)
        worst = 0.0
        for i in range(len(x)):
            ref = solve_ivp(f, (0.0, T), x[i, :n], method="DOP853", args=(u[i],),
                            rtol=1e-13, atol=1e-13).y[:, -1]
            worst = max(worst, float(np.max(np.abs(got[i, :2] - ref[:2]))))
        steps = getattr(plant, "hold_substeps", "")
        print(f"{name:<32} {worst:10.2e} m  {'ok' if worst <= ACCURACY_M else 'FAILS'}"
              + (f"  ({steps} RK4 steps)" if "RK4" in name else ""))


def no_cost() -> None:
    """``truth=None`` traces the model's own loop: no measurement map, the law's samples
    ``N_Y = N_X`` and ``MEAS(j) = j``, the indexing of the loop before truths existed (the
    kernel text differs from that loop's only by those two defines)."""
    sd = EstimatorPredictor(estimator="rk4")
    lp = trace_loop(sd, Unicycle(), False, truth=None)
    src = kernel_source(lp)
    nominal = (not lp.measure and f"#define N_Y {lp.n_states}\n" in src
               and "#define MEAS(j) (j)\n" in src and "sample_index" not in src)
    digest = hashlib.sha256(src.encode()).hexdigest()[:16]
    print(f"\n== truth=None: kernel {digest}, no measurement map, N_Y = N_X = {lp.n_states}, "
          f"MEAS(j) = j: {nominal} ==")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 repeats instead of 7")
    args = ap.parse_args()
    repeats = 3 if args.quick else 7
    throughput(repeats, "c")
    print()
    throughput(max(1, repeats // 2), "numpy", only=(0, 2, 3))  # the lag holds on one engine
    accuracy()
    no_cost()


if __name__ == "__main__":
    main()
