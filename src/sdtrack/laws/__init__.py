"""Controllers: the CT law (27), CT+Hold emulation, the SD estimator-predictor (29)-(32)."""

from sdtrack.laws.contract import DigitalController
from sdtrack.laws.cthold import ContinuousLaw, CTHold, linearizing_law
from sdtrack.laws.sd import EstimatorPredictor, error_transition

__all__ = [
    "CTHold",
    "ContinuousLaw",
    "DigitalController",
    "EstimatorPredictor",
    "error_transition",
    "linearizing_law",
]
