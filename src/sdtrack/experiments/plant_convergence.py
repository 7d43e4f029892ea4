"""Measured theory for any plant: the estimators' one-step order and the closed loop's order.

For a plant's default scenario (:func:`plant_scenario`):

* **one-step (local) error** of ``R_q``, ``q = 1 ... 5``: ``||R_q(x, u, h) - x(h)||`` over
  states and inputs taken along the CT closed loop, against the exact hold step (closed form
  or DOP853 at tolerance 1e-13), for a decreasing sequence of ``h``; the fitted log-log slope
  is ``q + 1`` for a generic plant (higher where the plant makes the RK step a quadrature,
  as for the unicycle);
* **closed-loop steady-state error** of the SD law (RK4) and of CT+Hold against ``T``: the
  slope is 2 for SD (Proposition 1) and about 1 for CT+Hold (its one-period delay).

The scenarios start on the reference (zero initial error), so the steady-state error is the
sampled-data error alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sdtrack.experiments.tables import write_csv, write_markdown
from sdtrack.laws import ContinuousLaw
from sdtrack.laws.flat import (
    FlatCTHold,
    FlatEstimatorPredictor,
    chain_gains,
    flat_linearizing_input,
    gains_from_poles,
)
from sdtrack.model.estimators import TABLEAUS, get_estimator
from sdtrack.model.plantfile import load_plant
from sdtrack.model.plants import FlatPlant
from sdtrack.model.references import FigureEight, Reference, Sinusoid
from sdtrack.run.metrics import fit_loglog_slope
from sdtrack.run.plots import save_figure
from sdtrack.run.simulate import simulate, simulate_continuous


@dataclass
class PlantScenario:
    plant: FlatPlant
    reference: Reference
    gains: tuple[float, ...]
    t_end: float
    steady_state_from: float
    periods: tuple[float, ...]
    steps: tuple[float, ...]  # one-step sizes h for the estimator orders

    def x0(self) -> np.ndarray:
        d = self.reference.derivatives(0.0)
        return self.plant.beta(d[: self.plant.flat_order][None])[0]


def plant_scenario(name: str) -> PlantScenario:
    """The default scenario of a plant (``unicycle``, ``curvature_unicycle``, ``car``; any
    other plant, e.g. ``file.py:Class``, gets the figure eight at ~8 m/s and poles at -3)."""
    plant = load_plant(name)
    name = name if name in ("unicycle", "curvature_unicycle", "car") else "other"
    if name == "unicycle":
        return PlantScenario(plant, Sinusoid(amplitude=(10.0, 0.0), frequency=(0.5, 0.0),
                                             velocity=(0.0, 3.0)),
                             (100.0, 14.0), 6.0, 3.0, (0.005, 0.01, 0.02, 0.04),
                             (0.2, 0.1, 0.05, 0.025))
    if name == "curvature_unicycle":
        return PlantScenario(plant, FigureEight(size=20.0, angular_rate=0.4),
                             gains_from_poles([-3.0, -3.0]), 8.0, 4.0,
                             (0.0125, 0.025, 0.05, 0.1), (0.2, 0.1, 0.05, 0.025))
    if name == "car":
        return PlantScenario(plant, FigureEight(size=20.0, angular_rate=0.3),
                             gains_from_poles([-3.0, -3.0, -3.0]), 6.0, 3.0,
                             (0.025, 0.05, 0.1, 0.2), (0.2, 0.1, 0.05, 0.025))
    return PlantScenario(plant, FigureEight(size=20.0, angular_rate=0.4),
                         gains_from_poles([-3.0] * plant.flat_order), 6.0, 3.0,
                         (0.0125, 0.025, 0.05, 0.1), (0.2, 0.1, 0.05, 0.025))


def estimator_orders(sc: PlantScenario, samples: int = 8) -> dict[str, float]:
    """Fitted slope of the one-step error of ``rk1`` ... ``rk5`` against ``h``."""
    from sdtrack.ir import FLOAT64

    plant = sc.plant
    ct = simulate_continuous(sc.reference, sc.x0(), sc.t_end, plant=plant,
                             law=ContinuousLaw(gains=sc.gains), output_period=0.05)
    idx = np.linspace(0, len(ct.times) - 2, samples).astype(int)
    x = ct.states[idx]
    ref = sc.reference.derivatives(ct.times[idx])[:, : plant.flat_order + 1]
    u = flat_linearizing_input(plant, chain_gains(sc.gains, plant.flat_order), x, ref)
    xt, ut = tuple(x.T), tuple(u.T)
    hs = np.asarray(sc.steps)
    exact = [plant.dop853_step(x, u, h) for h in hs]  # tolerance-controlled reference
    out = {}
    for key in TABLEAUS:
        step = get_estimator(key).build(FLOAT64, plant)
        errs = [np.max(np.linalg.norm(np.stack(np.broadcast_arrays(*step(xt, ut, h)), -1)
                                      - ex, axis=-1)) for h, ex in zip(hs, exact, strict=True)]
        out[key] = fit_loglog_slope(hs, np.asarray(errs))
    return out


DIVERGED_ERROR_M = 1e6


def closed_loop_errors(sc: PlantScenario, controller: str,
                       progress: Callable[[str], None] | None = None) -> np.ndarray:
    errs = []
    for t in sc.periods:
        if progress:
            progress(f"{sc.plant.name} {controller} T = {1e3 * t:g} ms")
        ctrl = (FlatEstimatorPredictor(gains=sc.gains) if controller == "sd"
                else FlatCTHold(gains=sc.gains))
        res = simulate(ctrl, sc.reference, sc.x0(), t, round(sc.t_end / t) * t, plant=sc.plant)
        err = float(res.metrics(sc.steady_state_from)["max_error_after_2s_m"])
        # A loop that ends farther than DIVERGED_ERROR_M from the reference has lost it
        # (left out of the slope fit, like a non-finite one).
        errs.append(err if err < DIVERGED_ERROR_M else np.inf)
    return np.asarray(errs)


def plant_convergence(name: str, out: Path,
                      progress: Callable[[str], None] | None = None) -> dict:
    """Run both measurements for a plant; write ``convergence_<plant>.csv``/``.md``/``.png``."""
    sc = plant_scenario(name)
    orders = estimator_orders(sc)
    sd = closed_loop_errors(sc, "sd", progress)
    ch = closed_loop_errors(sc, "cthold", progress)
    periods = np.asarray(sc.periods)
    slopes = {"sd": fit_loglog_slope(periods, sd), "cthold": fit_loglog_slope(periods, ch)}
    rows = [{"quantity": "one-step error", "method": k, "q": TABLEAUS[k].order,
             "expected": f">= {TABLEAUS[k].order + 1}", "slope": v} for k, v in orders.items()]
    rows += [{"quantity": "closed-loop steady-state error", "method": "SD (rk4)", "q": 4,
              "expected": "2 (Proposition 1)", "slope": slopes["sd"]},
             {"quantity": "closed-loop steady-state error", "method": "CT+Hold (delay 1)",
              "q": "", "expected": "about 1", "slope": slopes["cthold"]}]
    cols = ("quantity", "method", "q", "expected", "slope")
    out = Path(out)
    name = sc.plant.name
    write_csv(rows, out / f"convergence_{name}.csv", cols)
    write_markdown(rows, out / f"convergence_{name}.md",
                   f"Measured orders for the plant {name}", cols,
                   notes=f"Periods {list(sc.periods)} s; steady state from "
                         f"{sc.steady_state_from} s; one-step sizes {list(sc.steps)} s.")
    fig, ax = plt.subplots(figsize=(6.5, 5), layout="constrained")
    ax.loglog(periods * 1e3, sd, "o-", label=f"SD (rk4), slope {slopes['sd']:.2f}")
    ax.loglog(periods * 1e3, ch, "s-", color="C3",
              label=f"CT+Hold, slope {slopes['cthold']:.2f}")
    ax.set_xlabel("sample period T [ms]")
    ax.set_ylabel("steady-state error [m]")
    ax.set_title(f"{name}: steady-state error against T")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    save_figure(fig, out / f"convergence_{name}")
    return {"orders": orders, "slopes": slopes, "sd": sd, "cthold": ch, "rows": rows}
