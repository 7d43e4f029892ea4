"""Controllers: the CT law (27), CT+Hold emulation, the SD estimator-predictor (29)-(32)."""

from sdtrack.controllers.base import DigitalController
from sdtrack.controllers.estimator_predictor import EstimatorPredictor, error_transition
from sdtrack.controllers.linearizing import ContinuousLaw, CTHold, linearizing_law

__all__ = [
    "CTHold",
    "ContinuousLaw",
    "DigitalController",
    "EstimatorPredictor",
    "error_transition",
    "linearizing_law",
]
