"""Plants: the flat, input-affine systems sdtrack simulates and controls."""

from sdtrack.errors import ParameterError
from sdtrack.systems.base import FlatPlant, FlatSystem
from sdtrack.systems.car import KinematicCar
from sdtrack.systems.curvature import CurvatureUnicycle
from sdtrack.systems.unicycle import Unicycle

PLANTS = {"unicycle": Unicycle, "curvature_unicycle": CurvatureUnicycle, "car": KinematicCar}


def get_plant(name: str) -> FlatPlant:
    """A plant by name: ``unicycle``, ``curvature_unicycle`` or ``car``."""
    try:
        return PLANTS[name]()
    except KeyError:
        raise ParameterError(f"plant must be one of {sorted(PLANTS)}, got {name!r}") from None


__all__ = ["PLANTS", "CurvatureUnicycle", "FlatPlant", "FlatSystem", "KinematicCar", "Unicycle",
           "get_plant"]
