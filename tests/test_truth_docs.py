"""docs/robustness.md's table of the paper's law on the composable truth perturbations,
recomputed here and read back (the figures the page quotes are the ones these runs give).

The protocol is the robustness table's (sdtrack.experiments.robustness): the paper scenario,
T = 30 ms, 8 s runs, the max position error at the samples for t >= 4 s; ``unstable``
beyond 10 m, ``diverged`` when the loop's state left the engine's bounds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from doc_tables import doc_rows

from sdtrack.laws import EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

DOC = Path(__file__).resolve().parents[1] / "docs" / "robustness.md"
HEADER = "| the truth's perturbation | SD as written | SD + observer, constant |"

ROWS = {
    "nothing": {},
    "gain error u1 -10 %": dict(gain={"u1": -0.1}),
    "gain error u2 -10 %": dict(gain={"u2": -0.1}),
    "input bias u2 0.5 rad/s": dict(input_bias={"u2": 0.5}),
    "measurement bias x1 0.05 m": dict(measurement_bias={"x1": 0.05}),
    "measurement bias x4 0.01 rad": dict(measurement_bias={"x4": 0.01}),
    "dead time 5 ms": dict(dead_time=0.005),
    "dead time 10 ms": dict(dead_time=0.01),
    "rate limits 1e4 m/s^3, 1e4 rad/s^2": dict(rate_limit={"u1": 1e4, "u2": 1e4}),
    "sine on x4, 0.5 rad/s at 1 Hz": dict(disturbance={"x4": {"sine": {
        "amplitude": 0.5, "frequency": 1.0}}}),
    "gust on x3, rms 2 m/s^2 over 0.1-2 Hz": dict(disturbance={"x3": {"gust": {
        "rms": 2.0, "band": [0.1, 2.0], "seed": 1, "components": 8}}}),
}


def _cell(law, kwargs) -> str:
    ref = Sinusoid.paper()
    res = simulate(law, ref, ref.initial_state((10.0, 2.0)), 0.03, 7.98, engine="numpy",
                   truth=perturb(Unicycle(), **kwargs) if kwargs else None, keep="metrics",
                   steady_state_from=4.0)
    err = float(res.metrics()["max_error_after_2s_m"])
    if bool(np.any(res.diverged)) or not np.isfinite(err):
        return "diverged"
    return "unstable" if err > 10.0 else f"{err:.3f}"


def test_docs_robustness_quotes_the_perturbations_table():
    laws = (EstimatorPredictor(estimator="rk4"),
            EstimatorPredictor(estimator="rk4", observer="constant"))
    got = {label: [_cell(law, kw) for law in laws] for label, kw in ROWS.items()}
    assert doc_rows(DOC.read_text(), HEADER) == got
