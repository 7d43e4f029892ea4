"""Benchmark of the multistep predictive SD law (P1) (docs/predictive.md), measured in one run.

1. Cost per step against H: the compiled law (one loop; batched: per loop), the one-step SD
   law (29)-(32) compiled, (P1) solved per step by ``scipy.optimize.least_squares`` with a
   numerical Jacobian (the obvious implementation), and the NMPC peer (IPOPT, if CasADi is
   installed).
2. The laws under the limit pairs at T = 30 ms, against the bound (both objectives, started
   from the saturated SD law's inputs, the predictive law's with H = 10 and 5, and the NMPC
   peer's): error, bound, ratio.
3. Monte Carlo: 10 000 initial errors in a 10 m disk, |u| <= (400, 60), V >= 0.5 m/s.
4. The error against H (1-10) and T (10-60 ms).
5. The NMPC peer: error and time per step beside the law's.

Run: ``python benchmarks/bench_predictive.py [--quick]`` (``--quick``: no bound, 1 000
Monte Carlo draws). The machine may be shared and noisy: times are medians of repeats.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing import median_time

from sdtrack.engine import c_predictive as pk
from sdtrack.experiments import predictive as ex
from sdtrack.experiments.bound import BoundNotConverged, optimal_bound
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.nmpc import casadi_available
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

T, T_END = 0.03, 3.99
N = 133
LIM = (400.0, 60.0)


def scipy_step_cost(horizon: int, steps: int = 6) -> float:
    """Seconds per step of (P1) solved by least_squares (numerical Jacobian) from the
    shifted plan, on the paper's scenario."""
    from scipy.optimize import least_squares

    ref = Sinusoid.paper()
    m = 4
    zq = ref.derivatives(np.arange((N + horizon) * m + 1) * (T / m))[:, 0, :]
    zref = zq[:, 0] + 1j * zq[:, 1]
    dz = ref.derivatives(np.arange(N + horizon + 1) * T)[:, 1, :]
    zvel = dz[:, 0] + 1j * dz[:, 1]
    x = ref.initial_state((10.0, 2.0))
    u = np.zeros(2 * horizon)
    rows = 2 * m * horizon + 2
    r, scratch = np.empty(rows), np.empty((1, 1))
    lo = np.tile(-np.asarray(LIM), horizon)
    times = []
    for k in range(steps):
        def fun(v, k=k, x=x):
            pk.residuals(x, v, zref, zvel, k * m, T, m, horizon, 0.3, r, scratch, False)
            return r.copy()

        t0 = time.perf_counter()
        sol = least_squares(fun, np.clip(u, lo, -lo), bounds=(lo, -lo), jac="2-point")
        times.append(time.perf_counter() - t0)
        u = np.concatenate([sol.x[2:], sol.x[-2:]])
        x = pk.zoh_state(x, sol.x[0], sol.x[1], T)
    return float(np.median(times[1:]))


def cost_section(rep: int) -> dict:
    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    print("== 1. cost per step, paper scenario, |u| <= (400, 60), V >= 0.5, T = 30 ms ==")
    sd = EstimatorPredictor()
    simulate(sd, ref, x0, T, T_END)
    sd_step = median_time(lambda: simulate(sd, ref, x0, T, T_END), rep * 3) / N
    print(f"SD (29)-(32) compiled, one loop           {sd_step * 1e6:8.2f} us/step "
          "(incl. the call's fixed cost)")
    out = {}
    xb = np.broadcast_to(x0, (256, 4))
    for h in (1, 2, 3, 5, 8, 10):
        law = PredictiveSD(h, limits=LIM, v_min=0.5)
        simulate(law, ref, x0, T, T_END)
        one = median_time(lambda law=law: simulate(law, ref, x0, T, T_END), rep * 3) / N
        batch = median_time(lambda law=law: simulate(law, ref, xb, T, T_END), rep) / N / 256
        out[h] = one
        print(f"predictive H = {h:2d}: one loop {one * 1e6:8.2f} us/step, batch of 256 "
              f"{batch * 1e6:8.2f} us/step per loop ({one / sd_step:6.1f}x the SD law)")
    for h in (5, 10):
        s = scipy_step_cost(h)
        print(f"(P1) by scipy least_squares, H = {h:2d}:   {s * 1e3:8.2f} ms/step "
              f"({s / out[h]:8.0f}x the compiled law)")
    return out


def limits_section(quick: bool) -> None:
    print("\n== 2. the laws under limits at T = 30 ms: max error t >= 2 s [m] ==")
    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    bounds = {}
    if not quick:
        for lim in ex.LIMIT_SETS:
            v_min = None if lim is None else ex.V_MIN
            lim_ = (math.inf, math.inf) if lim is None else lim
            starts = [simulate(EstimatorPredictor(estimator="exact"), ref, x0, T, T_END,
                               input_limits=lim_).inputs,
                      simulate(PredictiveSD(10, limits=lim_, v_min=v_min), ref, x0, T,
                               T_END).inputs,
                      simulate(PredictiveSD(5, limits=lim_, v_min=v_min), ref, x0, T,
                               T_END).inputs]
            if casadi_available():  # the NMPC's plan too: another local optimum's basin
                from sdtrack.experiments.nmpc import simulate_nmpc

                starts.append(simulate_nmpc(PredictiveSD(10, limits=lim_, v_min=v_min), ref,
                                            x0, T, T_END).inputs)
            for objective in ("ls", "max"):
                t0 = time.perf_counter()
                try:
                    b = optimal_bound(ref, x0, T, T_END, limits=lim_, v_min=v_min,
                                      objective=objective, starts=starts, max_nfev=500)
                except BoundNotConverged as err:
                    print(f"bound {objective} {ex.limits_label(lim)}: NOT CONVERGED ({err})")
                    continue
                bounds.setdefault(ex.limits_label(lim), {})[objective] = b.error
                per = ", ".join(f"{s['error']:.4g}{'' if s['converged'] else ' (n.c.)'}"
                                for s in b.starts)
                print(f"bound {objective:3s} {ex.limits_label(lim):28s} {b.error:.5f} m "
                      f"(intersample {b.intersample_error:.5f} m; starts: {per}; "
                      f"{time.perf_counter() - t0:.0f} s; {b.status})")
    rows = ex.limits_table()
    heads = [ex.limits_label(lim) for lim in ex.LIMIT_SETS]
    print("| law | " + " | ".join(heads) + " |")
    print("|---" * (len(heads) + 1) + "|")
    for r in rows:
        cells = []
        for h in heads:
            c = f"{r[h]:.4g}"
            for obj in ("ls", "max"):
                if h in bounds and obj in bounds[h]:
                    c += f" ({obj} {r[h] / bounds[h][obj]:.2f}x)"
            cells.append(c)
        print(f"| {r['law']} | " + " | ".join(cells) + " |")
    if bounds:
        print("| bound ls / max | " + " | ".join(
            " / ".join(f"{bounds.get(h, {}).get(o, math.nan):.4g}" for o in ("ls", "max"))
            for h in heads) + " |")


def monte_carlo_section(n: int) -> None:
    print(f"\n== 3. Monte Carlo: {n} initial errors in a 10 m disk, |u| <= (400, 60), "
          "V >= 0.5 ==")
    ref = Sinusoid.paper()
    rng = np.random.default_rng(2026)
    r = 10 * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(-math.pi, math.pi, n)
    err = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    x0 = np.stack([ref.initial_state(e) for e in err])
    for h in (5, 10):
        t0 = time.perf_counter()
        res = simulate(PredictiveSD(h, limits=LIM, v_min=0.5), ref, x0, T, T_END,
                       input_limits=LIM, keep="metrics")
        dt = time.perf_counter() - t0
        e = res.values["max_error_after_2s_m"]
        p50, p99, worst = np.percentile(e, [50, 99, 100])
        bad = e > 0.05
        print(f"H = {h:2d}: median {p50:.4f} m, 99th percentile {p99:.4f} m, max {worst:.4g} m;"
              f" {int(bad.sum())} of {n} above 5 cm; min speed "
              f"{res.values['min_speed'].min():.4f} m/s, max |u1| "
              f"{res.values['max_abs_u1'].max():.4g}, max |u2| "
              f"{res.values['max_abs_u2'].max():.4g}; {dt:.1f} s")
        if bad.any():
            print("   failing initial errors (x, y) [m]: "
                  + ", ".join(f"({x:.1f}, {y:.1f})" for x, y in err[bad][:8]))


def grid_section() -> None:
    print("\n== 4. error of (P1) against H and T, |u| <= (400, 60), V >= 0.5 ==")
    grid = ex.horizon_period_grid()
    print("| H | " + " | ".join(f"T = {1e3 * t:g} ms" for t in ex.PERIODS) + " |")
    for i, h in enumerate(ex.HORIZONS):
        print(f"| {h} | " + " | ".join(f"{v:.4g}" for v in grid[i]) + " |")
    print("smallest H keeping 2 cm from there on: " + ", ".join(
        f"T = {1e3 * t:g} ms: {h}" for t, h in zip(ex.PERIODS, ex.smallest_tracking_horizon(grid),
                                                    strict=True)))


def nmpc_section(law_cost: dict) -> None:
    print("\n== 5. the NMPC peer (IPOPT via CasADi), same (P1), same causality ==")
    if not casadi_available():
        print("CasADi is not installed (pip install sdtrack[mpc]): skipped")
        return
    from sdtrack.experiments.nmpc import nmpc_error, simulate_nmpc

    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    for lim, v_min in (((math.inf, math.inf), None), (LIM, 0.5), ((200.0, 40.0), 0.5),
                       ((400.0, 30.0), 0.5)):
        for h in (5, 10):
            law = PredictiveSD(h, limits=lim, v_min=v_min)
            run = simulate_nmpc(law, ref, x0, T, T_END)
            peer = nmpc_error(run, ref, T)
            ours = float(simulate(law, ref, x0, T, T_END).metrics()["max_error_after_2s_m"])
            step = float(np.median(run.seconds_per_step))
            print(f"{ex.limits_label(None if v_min is None else lim):28s} H = {h:2d}: NMPC "
                  f"{peer:.5f} m at {step * 1e3:.2f} ms/step ({run.failures} failed solves); "
                  f"law {ours:.5f} m ({ours / peer:.2f}x the NMPC's error) at "
                  f"{law_cost.get(h, math.nan) * 1e6:.1f} us/step "
                  f"({step / law_cost.get(h, math.nan):.0f}x faster)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="no bound, 1 000 Monte Carlo draws")
    args = ap.parse_args()
    cost = cost_section(3 if args.quick else 5)
    limits_section(args.quick)
    monte_carlo_section(1000 if args.quick else 10_000)
    grid_section()
    nmpc_section(cost)


if __name__ == "__main__":
    main()
