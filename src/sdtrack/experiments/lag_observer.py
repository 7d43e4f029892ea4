"""The lag-aware SD law with the input-disturbance observer (issue 21): two questions.

Both on the paper's scenario (``z_d = (50 sin 2t, t)``, initial position error ``(10, 2)`` m)
at ``T = 30 ms``, lag rows as in :mod:`sdtrack.experiments.robustness`: 4 s runs (133
periods), max position error at the samples for ``t >= 2 s``. The law is the lag-aware
general SD law ``FlatEstimatorPredictor(gains_from_poles([-7 +- 7.14j, -60]),
estimator="exact")`` on the model ``with_actuator_lag(Unicycle(), 0.01)``, measuring the
actuator states; with ``observer=...`` it is (O1)-(O6) of :mod:`sdtrack.laws.observer`, the
disturbance at the actuators' output.

1. :func:`combined`: a 10 ms lag *and* a turn-rate bias of 0.5 rad/s together, the truth
   ``perturb(Unicycle(), lag=0.01, bias={"x4": 0.5})`` (``theta' = w + 0.5``): the issue's
   target is lag-aware SD + observer <= 0.15 m.
2. :func:`monte_carlo`: the law's lag wrong by +-30 %: each loop's truth
   ``perturb(Unicycle(), lag=tau)`` with ``tau`` uniform in [7, 13] ms
   (``numpy.random.default_rng(seed)``), the law's model at 10 ms; 1000 loops, one
   :func:`~sdtrack.run.simulate.simulate` call each (the truth's ``tau`` is a runtime
   parameter: one compiled kernel serves them all). The issue's target: 99 % of loops <=
   0.25 m. Rows: the law without the observer, with the constant and the ramp observer at
   several gains, and for comparison the law told each loop's own ``tau`` (its model the
   truth: what identifying the lag exactly would give), and the same population with a
   turn-rate bias uniform in +-0.5 rad/s as well.

Run ``python -m sdtrack.experiments.lag_observer`` (``--loops N``, ``--seed S``) to print
both tables (docs/robustness.md quotes them).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from sdtrack.laws.flat import FlatEstimatorPredictor, gains_from_poles
from sdtrack.model.plants import Unicycle
from sdtrack.model.plants.actuated import with_actuator_lag
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

PERIOD = 0.03
STEPS = 133
WINDOW_FROM = 2.0
INITIAL_ERROR = (10.0, 2.0)
POLES = (-7 + 7.14j, -7 - 7.14j, -60.0)
LAW_TAU = 0.01
TAU_RANGE = (0.007, 0.013)
BIAS_RANGE = (-0.5, 0.5)
LOOPS = 1000
SEED = 2026
TARGET_M = 0.25
"""The issue's target for the Monte Carlo: 99 % of loops at or below it."""
COMBINED_TARGET_M = 0.15
OBSERVERS = ((None, 1.0), ("constant", 0.05), ("constant", 0.1), ("constant", 0.25),
             ("constant", 0.5), ("constant", 1.0), ("ramp", 0.1), ("ramp", 0.25),
             ("ramp", 0.5), ("ramp", 1.0))
"""The Monte Carlo's laws: (observer, gain); None is the law without the observer."""


def law(observer: str | None = None, gain: float = 1.0) -> FlatEstimatorPredictor:
    """The lag-aware SD law, with the observer ``observer`` at ``gain`` (None: without)."""
    return FlatEstimatorPredictor(gains=gains_from_poles(list(POLES)), estimator="exact",
                                  observer=observer, observer_gain=gain)


def initial_state(tau: float = LAW_TAU) -> np.ndarray:
    """The lagged model's state on the reference at ``t = 0``, position off by (10, 2) m."""
    plant = with_actuator_lag(Unicycle(), tau)
    x0 = plant.beta(Sinusoid.paper().derivatives(0.0)[:3][None])[0]
    x0[:2] += INITIAL_ERROR
    return x0


def run(controller: FlatEstimatorPredictor, truth=None, law_tau: float = LAW_TAU) -> float:
    """One loop: the max position error (m) for ``t >= 2 s`` of a 4 s run on ``truth``
    (None: the model itself), the law's model lagged by ``law_tau``; inf if it diverged."""
    plant = with_actuator_lag(Unicycle(), law_tau)
    res = simulate(controller, Sinusoid.paper(), initial_state(law_tau), PERIOD,
                   STEPS * PERIOD, plant=plant, truth=truth, keep="metrics",
                   steady_state_from=WINDOW_FROM)
    err = float(res.values["max_error_after_2s_m"])
    return err if np.isfinite(err) and not bool(np.any(res.diverged)) else float("inf")


def combined() -> dict[str, float]:
    """Question 1: errors (m) on the 10 ms lag with the 0.5 rad/s turn-rate bias, and on
    the lag alone, without and with each observer at gain 1."""
    both = perturb(Unicycle(), lag=LAW_TAU, bias={"x4": 0.5})
    out = {}
    for name, observer in (("lag-aware SD", None), ("+ constant observer", "constant"),
                           ("+ ramp observer", "ramp")):
        out[f"{name}, lag and bias"] = run(law(observer), both)
        out[f"{name}, lag alone"] = run(law(observer), None)
    return out


def population(loops: int = LOOPS, seed: int = SEED) -> tuple[np.ndarray, np.ndarray]:
    """Each loop's truth lag ``tau`` (s), uniform in :data:`TAU_RANGE`, and a turn-rate bias
    (rad/s) uniform in :data:`BIAS_RANGE` (drawn after the lags, from the same generator)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(*TAU_RANGE, loops), rng.uniform(*BIAS_RANGE, loops)


@dataclass(frozen=True)
class Row:
    """One Monte Carlo row: the law and its loops' errors (m)."""

    label: str
    errors: np.ndarray

    @property
    def p99(self) -> float:
        return float(np.percentile(self.errors, 99))

    @property
    def share(self) -> float:
        """The share of loops at or below :data:`TARGET_M`."""
        return float(np.mean(self.errors <= TARGET_M))


def _label(observer: str | None, gain: float) -> str:
    return "lag-aware SD" if observer is None else f"+ {observer} observer, gain {gain:g}"


def monte_carlo(loops: int = LOOPS, seed: int = SEED,
                observers: tuple = OBSERVERS, bias: bool = False,
                told: tuple | None = (None, 1.0)) -> tuple[Row, ...]:
    """Question 2: every loop of :func:`population` for each (observer, gain) of
    ``observers``; ``bias``: each loop's truth has its turn-rate bias too; ``told``: add the
    row of the law with this (observer, gain) told each loop's own ``tau`` (None: no such
    row)."""
    taus, biases = population(loops, seed)

    def truth(i: int):
        return perturb(Unicycle(), lag=float(taus[i]),
                       bias={"x4": float(biases[i])} if bias else None)

    rows = [Row(_label(o, g), np.array([run(law(o, g), truth(i)) for i in range(loops)]))
            for o, g in observers]
    if told is not None:
        rows.append(Row(f"{_label(*told)}, the law told each loop's tau",
                        np.array([run(law(*told), truth(i) if bias else None,
                                      float(taus[i])) for i in range(loops)])))
    return tuple(rows)


def markdown(rows: tuple[Row, ...]) -> str:
    """The Monte Carlo table: 99th percentile, median, max and the share within 0.25 m."""
    lines = ["| law | 99th percentile | median | max | loops <= 0.25 m |",
             "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.label} | {r.p99:.3f} m | {np.median(r.errors):.3f} m | "
                     f"{np.max(r.errors):.3f} m | {100 * r.share:.1f} % |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--loops", type=int, default=LOOPS)
    parser.add_argument("--seed", type=int, default=SEED)
    args = parser.parse_args(argv)
    print("Lag 10 ms and turn-rate bias 0.5 rad/s (max error for t >= 2 s, m):")
    for name, err in combined().items():
        print(f"  {name}: {err:.4f}")
    print(f"\nLaw's lag 10 ms, truth's uniform in 7-13 ms, {args.loops} loops, seed "
          f"{args.seed}:\n")
    print(markdown(monte_carlo(args.loops, args.seed)))
    print("The same loops with a turn-rate bias uniform in +-0.5 rad/s as well:\n")
    print(markdown(monte_carlo(args.loops, args.seed,
                               ((None, 1.0), ("constant", 0.1), ("constant", 1.0),
                                ("ramp", 0.1)), bias=True, told=("constant", 1.0))))


if __name__ == "__main__":
    main()
