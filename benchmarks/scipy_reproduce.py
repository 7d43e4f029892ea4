"""The obvious alternative to ``sdtrack reproduce``: a plain numpy/scipy script.

It computes the paper's seven runs (CT law by DOP853; SD and CT+Hold at 30 and 5 ms as a
Python loop calling ``scipy.integrate.solve_ivp`` on every hold interval, from
``tests/independent.py``; the two 16-bit runs, which a plain script cannot do bit-true, as
float64 re-runs of the 30 ms laws, so the cost is the same kind) and saves five figures of
the same panels as PNG and PDF. Used by ``bench_startup.py`` as the baseline.

Run: ``python benchmarks/scipy_reproduce.py OUT_DIR``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from independent import ct_control, simulate_cthold, simulate_sd, unicycle

from sdtrack.model.references import Sinusoid


def ct_run(ref, x0, t_end=4.0, dt=0.005):
    def rhs(t, x):
        return unicycle(x, ct_control(x, ref.derivatives(t), 14.0, 100.0))

    ts = np.arange(round(t_end / dt) + 1) * dt
    sol = solve_ivp(rhs, (0.0, ts[-1]), x0, method="DOP853", t_eval=ts, rtol=1e-11, atol=1e-11)
    return ts, sol.y.T


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    ref = Sinusoid.paper()
    x0 = ref.initial_state(np.array([10.0, 2.0]))
    runs = {"ct": ct_run(ref, x0)}
    for name, fn in (("sd", simulate_sd), ("cthold", simulate_cthold)):
        for period in (0.03, 0.005):
            n = round(4.0 / period)
            kw = {"rtol": 1e-9} if name == "sd" else {}
            xs, _ = fn(ref, x0, period, n, **kw)
            runs[f"{name}_{period}"] = (np.arange(n + 1) * period, xs)
    for name, fn in (("sd", simulate_sd), ("cthold", simulate_cthold)):
        n = round(4.0 / 0.03)
        kw = {"rtol": 1e-9} if name == "sd" else {}
        runs[f"{name}_fixed"] = (np.arange(n + 1) * 0.03, fn(ref, x0, 0.03, n, **kw)[0])
    grids = {"figure2": (1, 2), "figure3": (2, 2), "figure4": (2, 2), "figure5": (1, 2),
             "figure6": (2, 2)}
    for fig_name, (rows, cols) in grids.items():
        fig, axes = plt.subplots(rows, cols, figsize=(11, 6), layout="constrained",
                                 squeeze=False)
        for i, ax in enumerate(axes.ravel()):
            for key, (t, xs) in runs.items():
                zd = ref.derivatives(t)[:, 0]
                y = (np.hypot(*(xs[:, :2] - zd).T) if i % 2 else xs[:, 2 + i % 2])
                ax.plot(t, y, label=key, lw=1.0)
            ax.legend(fontsize=8)
            ax.grid(True, alpha=0.3)
        for fmt in ("png", "pdf"):
            fig.savefig(out / f"{fig_name}.{fmt}", dpi=150)
        plt.close(fig)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
