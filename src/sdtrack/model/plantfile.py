"""Loading a plant by name: a shipped one, ``package.module:Class`` or ``file.py:Class``,
with a scenario's ``plant_parameters`` (its dataclass fields, and ``actuator_lag``).

Whatever goes wrong while importing the file, finding the class, constructing it or
evaluating its maps once is reported as a :class:`~sdtrack.errors.ParameterError` naming the
plant and the cause, never as a traceback from the user's code. A relative ``file.py`` is
resolved from ``base_dir`` (a scenario's folder), as a scenario's ``type_table`` is.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.model.plants import PLANTS, FlatPlant, with_actuator_lag
from sdtrack.model.plants.base import check_dimensions

REQUIRED_METHODS = {"f": "vector_field", "g1": "vector_field", "flat_output": "flat_flag",
                    "beta": "state_from_flag", "alpha": "input_from_flag"}
"""What a :class:`FlatPlant` subclass must define: each numpy map, or the ``xp`` map the base
class derives it from (the definition; a plant of the shipped kind writes only those)."""


def _describe(err: BaseException) -> str:
    if isinstance(err, SyntaxError):
        return f"syntax error in {err.filename}, line {err.lineno}: {err.msg}"
    return f"{type(err).__name__}: {err}"


def resolve_plant_name(name: str, base_dir: str | Path | None = None) -> str:
    """``name`` with a relative ``file.py`` part made relative to ``base_dir``."""
    where, sep, cls_name = str(name).rpartition(":")
    if not sep or not where.endswith(".py") or base_dir is None or Path(where).is_absolute():
        return str(name)
    return f"{Path(base_dir) / where}:{cls_name}"


def _import(name: str, where: str) -> Any:
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ParameterError(f"plant {name!r}: cannot load it (no such file {str(path)!r})")
        spec = importlib.util.spec_from_file_location(f"sdtrack_plant_{path.stem}", path)
        if spec is None or spec.loader is None:
            raise ParameterError(f"plant {name!r}: {str(path)!r} is not a Python module")
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
        except (Exception, SystemExit) as err:
            raise ParameterError(f"plant {name!r}: importing {str(path)!r} failed "
                                 f"({_describe(err)})") from None
        return module
    try:
        return importlib.import_module(where)
    except (Exception, SystemExit) as err:
        raise ParameterError(f"plant {name!r}: cannot import module {where!r} "
                             f"({_describe(err)})") from None


def _smoke_test(name: str, plant: FlatPlant) -> None:
    """Evaluate every map once on a reference flag; raise naming the first that fails."""
    from sdtrack.model.references import FigureEight

    try:
        r = int(plant.flat_order)
        n, p = plant.n_states, plant.n_inputs
    except Exception as err:
        raise ParameterError(f"plant {name!r}: flat_order, state_names and input_names must "
                             f"be set ({_describe(err)})") from None
    if r < 1 or n < 1 or p != 2 or len(plant.actuated) != p:
        raise ParameterError(
            f"plant {name!r}: needs flat_order >= 1, state_names, input_names of 2 inputs (the "
            f"flat output is planar) and actuated naming one state per input; got flat_order "
            f"= {r}, {n} states, {p} inputs, actuated = {tuple(plant.actuated)}")
    flag = FigureEight(size=20.0, angular_rate=0.4).derivatives(np.array([0.3]))[0]
    if flag.shape[0] < r + 1:
        raise ParameterError(f"plant {name!r}: flat_order = {r} exceeds what the references "
                             f"provide ({flag.shape[0] - 1})")
    expect = {"beta": (n,), "f": (n,), "g1": (p, p), "flat_output": (r, p), "alpha": (p,)}
    x = None
    for method in ("beta", "f", "g1", "flat_output", "alpha"):
        arg = {"beta": flag[:r], "alpha": flag[: r + 1]}.get(method, x)
        try:
            value = np.asarray(getattr(plant, method)(arg[None]), dtype=float)
        except Exception as err:
            raise ParameterError(f"plant {name!r}: {method}() fails on a test point "
                                 f"({_describe(err)})") from None
        if value.shape != (1, *expect[method]):
            raise ParameterError(f"plant {name!r}: {method}() returned shape {value.shape[1:]} "
                                 f"for one point; expected {expect[method]}")
        if method == "beta":
            x = value[0]


ACTUATOR_LAG = "actuator_lag"
"""The parameter that puts first-order actuators on any plant
(:func:`sdtrack.model.plants.with_actuator_lag`): a time constant > 0 (s), or one per input."""


def plant_parameter_names(cls: type) -> tuple[str, ...]:
    """The numeric parameters a scenario may give a plant class: its dataclass fields that
    are not plants themselves (none for a class that is not a dataclass)."""
    if not dataclasses.is_dataclass(cls):
        return ()
    out = []
    for f in dataclasses.fields(cls):
        default = (f.default_factory() if f.default_factory is not dataclasses.MISSING
                   else f.default)
        if f.init and not isinstance(default, FlatPlant):
            out.append(f.name)
    return tuple(out)


def _named(err: Any, parameters: Mapping[str, Any]) -> str:
    """A plant's refusal of one of its parameters, the parameter named as the scenario names
    it (``tau must ...`` -> ``plant_parameters.tau must ...``)."""
    message = str(err)
    for key in parameters:
        if message.startswith(f"{key} "):
            return f"plant_parameters.{message}"
    return f"plant_parameters: {message}"


def _construct(name: str, cls: type, parameters: Mapping[str, Any]) -> FlatPlant:
    """``cls(**parameters)``, each parameter checked by name first."""
    allowed = plant_parameter_names(cls)
    for key in parameters:
        if key not in allowed:
            have = ", ".join(allowed) if allowed else "none"
            raise ParameterError(f"plant {name!r}: plant_parameters.{key} is not a parameter of "
                                 f"{cls.__name__} (its parameters: {have}; "
                                 f"{ACTUATOR_LAG} puts first-order actuators on any plant)")
    kw = {k: tuple(v) if isinstance(v, list | tuple) else v for k, v in parameters.items()}
    try:
        return cls(**kw)
    except ParameterError as err:
        raise ParameterError(f"plant {name!r}: {_named(err, parameters)}") from None
    except TypeError as err:
        raise ParameterError(f"plant {name!r}: sdtrack constructs {cls.__name__}() without "
                             f"arguments; give its parameters defaults ({err})") from None
    except Exception as err:
        raise ParameterError(f"plant {name!r}: {cls.__name__}() failed "
                             f"({_describe(err)})") from None


def load_plant(name: str, base_dir: str | Path | None = None,
               parameters: Mapping[str, Any] | None = None) -> FlatPlant:
    """The plant ``name`` names, constructed with ``parameters`` and checked once.

    Parameters
    ----------
    name : str
        ``unicycle``, ``curvature_unicycle``, ``car``, ``unicycle_lag``,
        ``package.module:Class`` or ``path/to/file.py:Class``.
    base_dir : path, optional
        Folder a relative ``file.py`` is resolved from (default: the working directory).
    parameters : mapping, optional
        A scenario's ``plant_parameters``: the plant's dataclass fields by name (e.g.
        ``tau`` of ``unicycle_lag``, ``wheelbase`` of ``car``; a list for a tuple field),
        and ``actuator_lag``: the plant with first-order actuators of that time constant
        (s; one, or one per input) on its inputs.

    Raises
    ------
    ParameterError
        If the module cannot be imported (missing, syntax error, error while importing), the
        class is missing, is not a :class:`FlatPlant` subclass, lacks one of
        :data:`REQUIRED_METHODS`, cannot be constructed without arguments, one of its maps
        fails or returns the wrong shape on a test point, or its declared dimensions disagree
        (:func:`sdtrack.model.plants.base.check_dimensions`: ``flat_dim``, ``position_states``);
        or naming the parameter that the plant does not have or refuses (a lag <= 0).
    """
    parameters = dict(parameters or {})
    lag = parameters.pop(ACTUATOR_LAG, None)
    plant = _load(name, base_dir, parameters)
    if lag is None:
        return plant
    try:
        return with_actuator_lag(plant, tuple(lag) if isinstance(lag, list | tuple) else lag)
    except ParameterError as err:
        message = str(err).replace("tau must", f"{ACTUATOR_LAG} must", 1)
        raise ParameterError(f"plant {name!r}: "
                             f"{_named(message, {ACTUATOR_LAG: lag})}") from None


def _load(name: str, base_dir: str | Path | None, parameters: dict[str, Any]) -> FlatPlant:
    if not isinstance(name, str) or not name:
        raise ParameterError(f"plant must be a non-empty string, got {name!r}")
    if name in PLANTS:
        return _construct(name, PLANTS[name], parameters)
    if ":" not in name:
        raise ParameterError(f"plant must be one of {sorted(PLANTS)} or 'module:Class' / "
                             f"'file.py:Class', got {name!r}")
    where, _, cls_name = resolve_plant_name(name, base_dir).rpartition(":")
    if not where or not cls_name.isidentifier():
        raise ParameterError(f"plant {name!r}: expected 'module:Class' or 'file.py:Class'")
    module = _import(name, where)
    cls = getattr(module, cls_name, None)
    if cls is None:
        raise ParameterError(f"plant {name!r}: {where!r} defines no {cls_name!r}")
    if not (isinstance(cls, type) and issubclass(cls, FlatPlant)):
        raise ParameterError(f"plant {name!r}: {cls_name} must be a FlatPlant subclass")
    def gives(method: str) -> bool:
        return getattr(cls, method) is not getattr(FlatPlant, method)

    missing = [m for m, xp in REQUIRED_METHODS.items() if not (gives(m) or gives(xp))]
    if missing:
        need = ", ".join(f"{m} (or {xp}(xp, ...))" for m, xp in REQUIRED_METHODS.items())
        raise ParameterError(f"plant {name!r}: {cls_name} does not define {missing} "
                             f"(a FlatPlant needs {need})")
    plant = _construct(name, cls, parameters)
    _smoke_test(name, plant)
    check_dimensions(plant)
    return plant
