"""Plants: the flat, input-affine systems sdtrack simulates and controls."""

from sdtrack.errors import ParameterError
from sdtrack.model.plants.actuated import ActuatedPlant, ActuatedUnicycle, with_actuator_lag
from sdtrack.model.plants.base import FlatPlant, FlatSystem
from sdtrack.model.plants.car import KinematicCar
from sdtrack.model.plants.curvature import CurvatureUnicycle
from sdtrack.model.plants.unicycle import Unicycle

PLANTS = {"unicycle": Unicycle, "curvature_unicycle": CurvatureUnicycle, "car": KinematicCar,
          "unicycle_lag": ActuatedUnicycle}


def get_plant(name: str) -> FlatPlant:
    """A plant by name: ``unicycle``, ``curvature_unicycle``, ``car``, ``unicycle_lag``
    (first-order actuators, 10 ms), or your own class as
    ``package.module:Class`` or ``path/to/file.py:Class`` (constructed without arguments)."""
    if name in PLANTS:
        return PLANTS[name]()
    if ":" not in str(name):
        raise ParameterError(f"plant must be one of {sorted(PLANTS)} or 'module:Class' / "
                             f"'file.py:Class', got {name!r}")
    import importlib
    import importlib.util
    from pathlib import Path

    where, _, cls_name = str(name).rpartition(":")
    try:
        if where.endswith(".py"):
            path = Path(where)
            spec = importlib.util.spec_from_file_location(path.stem, path)
            if spec is None or not path.exists():
                raise FileNotFoundError(where)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
        plant = getattr(module, cls_name)()
    except (ImportError, FileNotFoundError, AttributeError) as err:
        raise ParameterError(f"plant {name!r}: cannot load it ({err})") from None
    if not isinstance(plant, FlatPlant):
        raise ParameterError(f"plant {name!r} must be a FlatPlant subclass")
    return plant


__all__ = ["PLANTS", "ActuatedPlant", "ActuatedUnicycle", "CurvatureUnicycle", "FlatPlant",
           "FlatSystem", "KinematicCar", "Unicycle", "get_plant", "with_actuator_lag"]
