"""Run by ``tests/test_engine.py`` in a process whose ``$CC`` names no compiler: with the
argument ``auto``, a diverging loop on the numpy reference engine and the predictive law's
refusal; with ``forced`` (and ``$SDTRACK_ENGINE=c``), one run that must fail."""

import sys

import numpy as np

from sdtrack.errors import SdtrackError
from sdtrack.laws import CTHold
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

ref = Sinusoid.paper()
x0 = ref.initial_state((10.0, 2.0))
if sys.argv[1] == "forced":
    simulate(CTHold(), ref, x0, 0.03, 0.3)
    sys.exit(0)
r = simulate(CTHold(delay=3), ref, x0, 0.2, 400.0)  # diverges: sin(inf) is NaN
print("auto", bool(r.diverged), bool(np.isnan(r.states).any() or np.isinf(r.states).any()))
try:
    simulate(PredictiveSD(3), ref, x0, 0.03, 0.3)
except SdtrackError as err:
    print("predictive refused:", err)
