"""Plants: the flat, input-affine systems sdtrack simulates and controls."""

from sdtrack.systems.base import FlatSystem
from sdtrack.systems.unicycle import Unicycle

__all__ = ["FlatSystem", "Unicycle"]
