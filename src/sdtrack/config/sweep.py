"""Sweep files: grid axes and random axes over the closed loop's parameters.

Example (``examples/sweep_period_wordlength.toml``)::

    name = "period_wordlength"
    seed = 2026
    t_end = 4.0            # each period T runs N = round(t_end / T) periods
    chunk_size = 5000

    [base]                 # every case starts from these
    controller = "sd"
    arithmetic = "fixed"

    [grid]                 # full factorial
    period = [0.01, 0.02, 0.03]
    word_length = [10, 12, 16]

    [random]               # `samples` draws per grid point
    samples = 1000
    initial_error = { distribution = "disk", radius = 10.0 }

The ``[base]`` table is a case (:class:`sdtrack.config.case.Case`, the schema of scenario
files, without their horizon and output options), with the short names of :data:`ALIASES`,
``controller = "sd_ts"`` and ``input_limit`` read as the paths they mean. Grid axes are
paths into it (:func:`apply_axis`): :data:`GRID_AXES` (``period``, ``word_length``,
``arithmetic``, ``noise_std``, ``initial_error``, ``plant``, ``margin``, the law kind
``controller`` and the short names) and ``<table>.<field>`` into :data:`TABLES`
(``controller.integral``, ``limits.u1``, ``plant_parameters.tau``, ``reference.amplitude``,
``timing.jitter_fraction``, the fields of :class:`sdtrack.config.timing.TimingConfig`). The
timing draws of case ``c`` come from
``numpy.random.default_rng([timing.seed, sdtrack.run.timing.STREAM, seed, c])``.
Random axes: ``initial_error`` (``disk`` of a radius, ``uniform``
box, ``normal``), ``k1``, ``k2``, ``noise_std`` (``uniform`` or ``normal``, scalar).
Truth axes, grid or random (:data:`TRUTH_KINDS`): ``truth.lag`` (every input),
``truth.dead_time`` and ``truth.<kind>.<name>`` (``truth.bias.x4``, ``truth.lag.u1``,
``truth.gain.u2``, ``truth.parameters.tau``, ...) set that parameter of the base case's
``[base.truth]`` table (:class:`sdtrack.config.truth.TruthConfig`; the model itself when it
has none); a random one draws it per loop (a time constant, rate, gain error or plant
parameter from a ``uniform`` range, the ends built as truths before work; a bias also
``normal``), recorded as ``<axis>_value``. Every truth of a sweep integrates with the RK4
step chosen for its fastest time constant (:meth:`SweepSpec.fastest_time_constant`).
Every axis reaches the simulation: an axis is a grid or a random one, not both, and a grid
axis only some cases use (``word_length``: fixed point; ``delay``: ``cthold``;
``estimator``: ``sd``, ``sd_ts``, ``sd_steer``; ``horizon``: ``predictive``) needs a case
that does. The axes a case's law is built from (:func:`is_law_axis`) act together: every
distinct combination of their values is built as the case the sweep runs and checked before
it starts, and the first that cannot run (``controller = 'sd_steer'`` with
``arithmetic = 'fixed'``) is refused with the values that make it so.
The samples of grid point ``g`` are drawn in blocks of :data:`DRAW_BLOCK`: block ``b`` from
``numpy.random.default_rng([seed, g, b])``. A case's numbers do not depend on how the sweep
is chunked or scheduled, and a chunk draws only the blocks it needs, so its cost does not
grow with the sweep's size. Nothing is expanded up front: grid points and chunks are
computed from their index.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from sdtrack.config.case import (
    FIXED_POINT_OPTIONS,
    LARGEST,
    LAW_OPTIONS,
    Case,
    LimitsConfig,
    error_lines,
)
from sdtrack.config.scenario import _format_validation
from sdtrack.config.timing import TimingConfig
from sdtrack.config.truth import TruthConfig
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.validation import integer_input, name_field

PositiveFinite = Annotated[float, Field(strict=True, gt=0, le=LARGEST, allow_inf_nan=False)]
Finite = Annotated[float, Field(strict=True, ge=-LARGEST, le=LARGEST, allow_inf_nan=False)]

ALIASES = {"k1": "controller.k1", "k2": "controller.k2", "estimator": "controller.estimator",
           "delay": "controller.delay", "horizon": "controller.horizon",
           "qp_passes": "controller.qp_passes", "v_min": "limits.v_min"}
"""The short names of axes (and of ``[base]`` keys) and the paths into the case they set."""
CASE_AXES = ("period", "word_length", "arithmetic", "noise_std", "initial_error", "plant",
             "margin")
"""The case's own fields a grid axis may set."""
TABLES = ("controller", "limits", "plant_parameters", "reference", "timing", "truth")
"""The case's tables a grid axis ``<table>.<field>`` may reach into."""
GRID_AXES = ("controller", "input_limit", *ALIASES, *CASE_AXES)
"""The grid axes by name (beside the paths ``<table>.<field>`` into :data:`TABLES`):
``controller`` is the law kind (``sd_ts``: the SD law with timestamps), ``input_limit`` the
pair ``(u1, u2)`` of ``[limits]``."""
RANDOM_AXES = ("initial_error", "k1", "k2", "noise_std")
TRUTH_KINDS = ("bias", "drag", "lag", "gain", "input_bias", "parameters", "measurement_bias",
               "rate_limit", "dead_time")
"""The truth's parameters a sweep axis may reach (:class:`sdtrack.config.truth.TruthConfig`):
``truth.<kind>.<name>`` (a state's ``bias``, ``drag`` or ``measurement_bias``, an input's
``lag``, ``gain``, ``input_bias`` or ``rate_limit``, a plant field of ``parameters``),
``truth.lag`` (every input) and ``truth.dead_time``."""
TRUTH_SCALARS = ("lag", "dead_time")
"""The truth's kinds an axis may set as one value (``truth.lag``: every input)."""
TRUTH_POSITIVE = ("drag", "lag", "rate_limit", "dead_time")
"""The truth's kinds whose values must be > 0 (time constants, rates, a delay)."""
DRAW_BLOCK = 1024
"""Samples per random-number block (see the module docstring)."""
DRAW_SCHEME = f"blocks-{DRAW_BLOCK}"
"""Part of a store's fingerprint: a store drawn another way cannot be resumed."""
LAW_AXES = ("controller", "arithmetic", "estimator", "v_min", "qp_passes", "horizon", "delay",
            "input_limit", "plant")
"""The grid axes a case's law is built from and checked with (with every ``controller.*``,
``limits.*`` and ``plant_parameters.*`` path: the case's rules across fields, the law's
constructor, the law registry's features): they act together, and every distinct
combination of their grid values is checked before the sweep starts."""
MAX_JOINT_LAW_POINTS = 10_000
"""Distinct combinations of the :data:`LAW_AXES` values a sweep may have."""
MAX_JOINT_REFERENCE_POINTS = 10_000
"""Combinations of the grid values that act together (``reference.*``; ``period`` with
``timing.*``) a sweep may have: each is validated before it starts."""
LAW_KINDS = ("sd", "sd_ts", "cthold", "predictive", "sd_steer")
"""The law kinds of a sweep's ``controller`` (``sd_ts``: the SD law with timestamps)."""
SWEEP_DEFAULTS = {"period": 0.03, "initial_error": (10.0, 2.0)}
"""A sweep's base case where it gives none (the paper's; fixed point: a 16-bit table)."""


def is_law_axis(axis: str) -> bool:
    """Whether ``axis`` is one a case's law is built from (:data:`LAW_AXES`)."""
    return axis in LAW_AXES or axis.startswith(("controller.", "limits.", "plant_parameters."))


def check_axis(axis: str) -> None:
    """Refuse an unknown grid axis, naming the allowed ones."""
    table, _, field = axis.partition(".")
    if axis in GRID_AXES or (field and table in ("reference", "plant_parameters")):
        return
    models = {"controller": [f for m in LAW_OPTIONS.values() for f in m.model_fields
                             if f != "kind"],
              "limits": list(LimitsConfig.model_fields),
              "timing": list(TimingConfig.model_fields)}
    if field and table in models:
        if field not in models[table]:
            raise ValueError(f"unknown grid axis {axis!r}; {table} axes: "
                             f"{sorted({f'{table}.{f}' for f in models[table]})}")
        return
    if table == "truth":
        truth_axis(axis)
        return
    raise ValueError(f"unknown grid axis {axis!r}; allowed: {list(GRID_AXES)} and the paths "
                     f"<table>.<field> into {list(TABLES)} (truth.lag, truth.dead_time, "
                     f"truth.<kind>.<name> for the kinds {list(TRUTH_KINDS)})")


def apply_axis(case: dict[str, Any], axis: str, value: Any, inputs: tuple[str, ...],
               options: dict[str, Any] | None = None) -> dict[str, Any]:
    """The case table ``case`` (:meth:`Case.model_dump`) with ``axis`` at ``value`` (a copy).

    A law option the case's law kind does not have is left out (the grid's other kinds use
    it); ``controller`` changes the kind and keeps the options the new kind has, from the
    case's own and then from ``options`` (:attr:`SweepSpec.law_options`). ``inputs`` are the
    plant's input names (for ``truth.lag.<input>``).
    """
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in case.items()}
    axis = ALIASES.get(axis, axis)
    table, _, field = axis.partition(".")
    if axis == "controller":
        kind = "sd" if value in ("sd", "sd_ts") else value
        old = out["controller"]
        model = LAW_OPTIONS.get(kind)
        fields = model.model_fields if model is not None else {}
        new = {k: v for k, v in {**(options or {}), **old}.items()
               if k in fields and k != "kind"}
        new["kind"] = value if model is None else kind
        if kind == "sd":
            new["timestamps"] = value == "sd_ts"
        out["controller"] = new
    elif axis == "input_limit":
        v_min = (out.get("limits") or {}).get("v_min")
        out["limits"] = ({"v_min": v_min} if v_min is not None else None) if value is None \
            else {"u1": value[0], "u2": value[1], "v_min": v_min}
    elif table == "controller" and field:
        if field in LAW_OPTIONS.get(out["controller"].get("kind"), Case).model_fields:
            out["controller"][field] = value
    elif table in ("limits", "plant_parameters", "reference", "timing") and field:
        out[table] = {**(out.get(table) or {}), field: value}
    elif table == "truth":
        out["truth"] = apply_truth(out.get("truth") or {}, axis, value, inputs)
    else:
        out[axis] = value
    return out


def _legacy_base(data: Any) -> Any:
    """A ``[base]`` table in the short names (``controller = "sd_ts"``, ``k1``,
    ``input_limit``, ...) as the case it means, with :data:`SWEEP_DEFAULTS`."""
    if not isinstance(data, dict):
        return data
    case: dict[str, Any] = {k: v for k, v in data.items()
                            if k not in ALIASES and k not in ("controller", "input_limit")}
    controller = data.get("controller", {})
    if not isinstance(controller, str | dict):
        case["controller"] = controller  # (refused as the case's controller table)
    elif isinstance(controller, str):
        case["controller"] = {"kind": "sd" if controller in ("sd", "sd_ts") else controller}
        if controller == "sd_ts":
            case["controller"]["timestamps"] = True
    else:
        case["controller"] = dict(controller)
    for short, path in ALIASES.items():
        table, field = path.split(".")
        if short in data and isinstance(case.get(table) or {}, dict):
            if field in (case.get(table) or {}):
                raise ValueError(f"give {short} or {path}, not both")
            case[table] = {**(case.get(table) or {}), field: data[short]}
    if data.get("input_limit") is not None:
        pair = data["input_limit"]
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            raise ValueError(f"input_limit must be a pair [u1, u2] of limits > 0, got {pair!r}")
        if not isinstance(case.get("limits") or {}, dict) or {"u1", "u2"} & set(
                case.get("limits") or {}):
            raise ValueError("give input_limit or limits.u1 and limits.u2, not both")
        case["limits"] = {**(case.get("limits") or {}), "u1": pair[0], "u2": pair[1]}
    for k, v in SWEEP_DEFAULTS.items():
        if not (k == "initial_error" and case.get("initial_state") is not None):
            case.setdefault(k, v)  # (initial_state fixes x(0): no initial error beside it)
    if case.get("word_length") is None and case.get("type_table") is None:
        case["word_length"] = 16
    return case


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def truth_axis(axis: str) -> tuple[str, str | None]:
    """``(kind, name)`` of a truth axis (``truth.lag`` -> ``("lag", None)``,
    ``truth.bias.x4`` -> ``("bias", "x4")``); the name is checked against the plant's
    states and inputs when the case's truth is built.

    Raises
    ------
    ValueError
        Naming the axis and the allowed forms, for an unknown kind.
    """
    parts = axis.split(".")
    if (len(parts) == 2 and parts[1] in TRUTH_SCALARS) or (
            len(parts) == 3 and parts[1] in TRUTH_KINDS and parts[1] != "dead_time"
            and parts[2]):
        return parts[1], parts[2] if len(parts) == 3 else None
    raise ValueError(f"unknown truth axis {axis!r}; allowed: truth.lag, truth.dead_time and "
                     "truth.<kind>.<name> of the kinds "
                     f"{[k for k in TRUTH_KINDS if k != 'dead_time']}")


def apply_truth(truth: dict[str, Any], axis: str, value: Any,
                inputs: tuple[str, ...]) -> dict[str, Any]:
    """The ``[truth]`` table ``truth`` (as :meth:`TruthConfig.model_dump` gives it) with
    the truth axis ``axis`` at ``value`` (a copy; ``truth.lag.<input>`` over a lag given
    for every input keeps the others' lag; ``inputs``: the plant's input names)."""
    kind, name = truth_axis(axis)
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in truth.items()}
    if name is None:
        out[kind] = value
    elif kind == "lag":
        lag = out.get("lag")
        lag = ({} if lag is None else dict(lag) if isinstance(lag, dict)
               else dict.fromkeys(inputs, lag))
        lag[name] = value
        out["lag"] = lag
    else:
        out[kind] = {**(out.get(kind) or {}), name: value}
    return out


def _flatten_truth(table: Any, leaf: Any) -> Any:
    """``{"truth": {"lag": {"u1": v}}}`` (dotted keys written unquoted in TOML) as
    ``{"truth.lag.u1": v}``; ``leaf(v)`` says whether ``v`` is an axis's value."""
    if not isinstance(table, dict) or not isinstance(table.get("truth"), dict):
        return table
    out = {k: v for k, v in table.items() if k != "truth"}

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, dict) and not leaf(node):
            for k, v in node.items():
                walk(f"{prefix}.{k}", v)
        else:
            out[prefix] = node

    walk("truth", table["truth"])
    return out


class Distribution(_Model):
    distribution: Literal["uniform", "normal", "disk"]
    low: Finite | tuple[Finite, Finite] | None = None
    high: Finite | tuple[Finite, Finite] | None = None
    mean: Finite | tuple[Finite, Finite] | None = None
    std: Annotated[float, Field(strict=True, ge=0, le=LARGEST, allow_inf_nan=False)] | None = None
    radius: PositiveFinite | None = None

    def model_post_init(self, __context: Any) -> None:
        need = {"uniform": ("low", "high"), "normal": ("mean", "std"), "disk": ("radius",)}
        missing = [k for k in need[self.distribution] if getattr(self, k) is None]
        if missing:
            raise ValueError(f"distribution {self.distribution!r} needs {missing}")
        if self.distribution == "uniform" and np.any(np.asarray(self.low) > np.asarray(self.high)):
            raise ValueError("uniform: low must be <= high")

    def draw(self, rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
        """``n`` draws of dimension ``dim`` (1: scalar axis)."""
        if self.distribution == "disk":
            if dim != 2:
                raise ConfigError("distribution 'disk' is for the 2-D initial_error only")
            r = self.radius * np.sqrt(rng.uniform(0, 1, n))
            a = rng.uniform(-math.pi, math.pi, n)
            return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
        if self.distribution == "uniform":
            out = rng.uniform(np.broadcast_to(self.low, (dim,)), np.broadcast_to(self.high, (dim,)),
                              (n, dim))
        else:
            out = rng.normal(np.broadcast_to(self.mean, (dim,)), self.std, (n, dim))
        return out


class RandomAxes(_Model):
    samples: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=10**8)] = 1
    initial_error: Distribution | None = None
    k1: Distribution | None = None
    k2: Distribution | None = None
    noise_std: Distribution | None = None
    truth: dict[str, Distribution] = Field(default_factory=dict)
    """Truth axes (:func:`truth_axis`: ``"truth.lag"``, ``"truth.bias.x4"``, ...), each
    drawn per loop."""

    @model_validator(mode="before")
    @classmethod
    def _collect_truth(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("truth"), dict) and all(
                str(k).startswith("truth.") for k in data["truth"]):
            return data  # already by axis (a dumped spec)
        data = _flatten_truth(data, lambda v: "distribution" in v)
        if isinstance(data, dict):
            axes = {k: data[k] for k in list(data) if k.startswith("truth.")}
            if axes:
                data = {k: v for k, v in data.items() if k not in axes}
                data["truth"] = axes
        return data

    def model_post_init(self, __context: Any) -> None:
        for axis, d in self.truth.items():
            kind, _ = truth_axis(axis)
            if d.distribution == "disk":
                raise ValueError(f"{axis}: 'disk' is for initial_error only")
            if any(np.ndim(getattr(d, b)) != 0 for b in ("low", "high", "mean")
                   if getattr(d, b) is not None):
                raise ValueError(f"{axis}: low, high and mean must be numbers (a scalar axis)")
            if kind in TRUTH_POSITIVE and d.distribution != "uniform":
                raise ValueError(f"{axis}: a time constant must be > 0 s, and a "
                                 f"{d.distribution!r} distribution can draw values <= 0; use "
                                 "distribution = 'uniform' with low > 0")
            if kind in ("gain", "parameters") and d.distribution != "uniform":
                raise ValueError(f"{axis}: its values are bounded (a gain error > -1, a plant "
                                 f"parameter in its range), and a {d.distribution!r} "
                                 "distribution can draw any value; use distribution = "
                                 "'uniform' within the range")
            if kind in TRUTH_POSITIVE and not d.low > 0:
                raise ValueError(f"{axis}: a time constant must be > 0 s; uniform needs "
                                 f"low > 0, got low = {d.low}")
        if self.initial_error is not None and self.initial_error.distribution != "disk" and any(
            np.ndim(getattr(self.initial_error, k)) not in (0, 1)
            for k in ("low", "high", "mean") if getattr(self.initial_error, k) is not None
        ):
            raise ValueError("initial_error bounds must be numbers or pairs")
        for k in ("k1", "k2", "noise_std"):
            d = getattr(self, k)
            if d is None:
                continue
            if d.distribution == "disk":
                raise ValueError(f"{k}: 'disk' is for initial_error only")
            if any(np.ndim(getattr(d, b)) != 0 for b in ("low", "high", "mean")
                   if getattr(d, b) is not None):
                raise ValueError(f"{k}: low, high and mean must be numbers (a scalar axis)")
        for k in ("k1", "k2"):
            d = getattr(self, k)
            if d is None:
                continue
            if d.distribution != "uniform":
                raise ValueError(f"{k}: a gain must be > 0, and a {d.distribution!r} "
                                 "distribution can draw values <= 0; use distribution = "
                                 "'uniform' with low > 0")
            if not d.low > 0:
                raise ValueError(f"{k}: a gain must be > 0; uniform needs low > 0, got low = "
                                 f"{d.low}")


class SweepSpec(_Model):
    """A validated sweep: base case, grid axes, random axes, horizon and chunking."""

    name: Annotated[str, AfterValidator(name_field)] = "sweep"
    seed: Annotated[int, BeforeValidator(integer_input), Field(ge=0, lt=2**63)] = 0
    t_end: PositiveFinite = 4.0
    steady_state_from: Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)] = 2.0
    failure_threshold: PositiveFinite = 1.0
    chunk_size: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=10**6)] = 10_000
    engine: Literal["auto", "numpy", "c", "c-vector"] = "auto"
    """The engine every chunk runs on (:func:`sdtrack.run.simulate.simulate`): ``auto`` gives
    every engine's bits; ``c-vector`` more throughput (1.2-1.3x here, README), within 1e-12
    relative."""
    base: Annotated[Case, BeforeValidator(_legacy_base)] = Case.model_validate(
        _legacy_base({}))
    """The case every one starts from (:class:`sdtrack.config.case.Case`; the short names
    of :data:`ALIASES`, ``controller = "sd_ts"`` and ``input_limit`` are read as the paths
    they mean; defaults :data:`SWEEP_DEFAULTS`)."""
    law_options: dict[str, Any] = Field(default_factory=dict)
    """The options ``[base]`` gives for the law kinds of a ``controller`` grid axis other
    than its own (a predictive case's ``horizon`` beside a base SD law): each case's law
    takes those of its kind."""
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    random: RandomAxes = RandomAxes()

    @model_validator(mode="before")
    @classmethod
    def _other_kinds(cls, data: Any) -> Any:
        """Set aside the ``[base]`` law options of the grid's other kinds
        (:attr:`law_options`)."""
        if not isinstance(data, dict) or not isinstance(data.get("base", {}), dict):
            return data
        grid = data.get("grid") if isinstance(data.get("grid"), dict) else {}
        kinds = grid.get("controller")
        base = _legacy_base(data.get("base", {}))
        if not isinstance(base["controller"], dict):
            return {**data, "base": base}  # (refused as the case's controller table)
        own = LAW_OPTIONS.get(base["controller"].get("kind", "sd"))
        if not isinstance(kinds, list) or own is None:
            return {**data, "base": base}
        others = [LAW_OPTIONS["sd" if k == "sd_ts" else k] for k in kinds
                  if isinstance(k, str) and ("sd" if k == "sd_ts" else k) in LAW_OPTIONS]
        aside = {k: v for k, v in base["controller"].items()
                 if k not in own.model_fields and any(k in m.model_fields for m in others)}
        base["controller"] = {k: v for k, v in base["controller"].items() if k not in aside}
        return {**data, "base": base,
                "law_options": {**(data.get("law_options") or {}), **aside}}

    @field_validator("grid", mode="before")
    @classmethod
    def _dotted(cls, g: Any) -> Any:
        """``reference.amplitude = [...]`` written unquoted in ``[grid]`` is a nested TOML
        table ``{reference = {amplitude = [...]}}``: read it as the axis it means."""
        for table in TABLES:
            if table != "truth" and isinstance(g, dict) and isinstance(g.get(table), dict):
                g = dict(g)
                for k, v in g.pop(table).items():
                    g[f"{table}.{k}"] = v
        return _flatten_truth(g, lambda v: False)

    @field_validator("grid")
    @classmethod
    def _grid(cls, g: dict[str, list[Any]]) -> dict[str, list[Any]]:
        paths: dict[str, str] = {}
        for axis, values in g.items():
            check_axis(axis)
            if axis == "controller" and isinstance(values, list):
                bad = [v for v in values if v not in LAW_KINDS]
                if bad:
                    raise ValueError(f"controller: Input should be "
                                     f"{', '.join(map(repr, LAW_KINDS[:-1]))} or "
                                     f"{LAW_KINDS[-1]!r}, got {bad[0]!r}")
            path = ALIASES.get(axis, axis)
            if path in paths:
                raise ValueError(f"grid axes {paths[path]!r} and {axis!r} both set {path}; "
                                 "keep one")
            paths[path] = axis
            if not isinstance(values, list) or not values:
                raise ValueError(f"grid axis {axis!r} needs a non-empty list of values")
            listed = {isinstance(v, list | tuple) for v in values if v is not None}
            if len(listed) > 1:  # (the store holds one type per column)
                raise ValueError(f"grid axis {axis!r} mixes numbers and lists; give every "
                                 "value in one form (noise_std: each a number, every state's, "
                                 "or each a list, one per state)")
        return g

    def model_post_init(self, __context: Any) -> None:
        # an axis must reach the simulation: a random axis replaces the grid's values of the
        # same name, and a law's or the fixed point's own axis does nothing without them
        paths = {ALIASES.get(a, a) for a in self.grid}  # k1 and controller.k1 are one axis
        both = [a for a in RANDOM_AXES if ALIASES.get(a, a) in paths and getattr(self.random, a)]
        both += [a for a in self.random.truth if a in self.grid]
        if both:
            raise ValueError(f"{both} are both grid and random axes: the random draws would "
                             "replace the grid's values; keep one of each")
        kinds_axis = self.grid.get("controller", ())
        if ("sd" in kinds_axis and "sd_ts" not in kinds_axis
                and self.base.controller.kind == "sd" and self.base.controller.timestamps):
            raise ValueError("base controller.timestamps = true with 'sd' on the controller "
                             "axis: the axis names the SD law without timestamps 'sd' and "
                             "with them 'sd_ts', so its 'sd' cases would drop the timestamps; "
                             "write 'sd_ts' on the axis for the law with timestamps")
        self._check_timing_combinations()
        traces = [self.base.timing.trace] if self.base.timing is not None else []
        traces += list(self.grid.get("timing.trace", ()))
        for trace in (t for t in traces if isinstance(t, str)):  # readable before any work
            from sdtrack.run.timing import read_trace

            read_trace(trace)
        if self.base.initial_state is not None and ("initial_error" in self.grid
                                                    or self.random.initial_error is not None):
            raise ValueError("an initial_error axis with base initial_state: initial_state "
                             "fixes x(0), so the axis would not reach the runs; drop one")
        kinds = {"sd" if k == "sd_ts" else k for k in self.law_names()}
        others = [LAW_OPTIONS[k] for k in kinds - {self.base.controller.kind}
                  if k in LAW_OPTIONS]
        stray = [k for k in self.law_options if not any(k in m.model_fields for m in others)]
        if stray:
            raise ValueError(f"law_options {stray}: the options [base] gives for the grid's "
                             "other law kinds, and no kind of the grid's controller axis has "
                             "them; give law options in [base] (or its controller table)")
        if "fixed" not in self.grid.get("arithmetic", [self.base.arithmetic]):
            for axis in ("word_length", "margin"):
                if axis in self.grid:
                    raise ValueError(f"grid axis {axis!r} is used by arithmetic = 'fixed' "
                                     "only, and no case of this sweep has it: every case "
                                     "would be the same")
            given = [k for k in FIXED_POINT_OPTIONS if getattr(self.base, k) not in (
                (None, 16) if k == "word_length" else (Case.model_fields[k].default,))]
            if given:
                raise ValueError(f"base {', '.join(given)}: fixed-point options, and no case "
                                 "of this sweep has arithmetic = 'fixed': they would be "
                                 "ignored")
        for axis in self.grid:
            table, _, field = ALIASES.get(axis, axis).partition(".")
            if table == "controller" and field:
                users = [k for k, m in LAW_OPTIONS.items() if field in m.model_fields]
                if not kinds & set(users):
                    raise ValueError(f"grid axis {axis!r} is used by controller "
                                     f"{' or '.join(map(repr, users))} only, and no case of "
                                     "this sweep has it: every case would be the same")
        if self.base.type_table is not None:
            raise ValueError("base.type_table: a sweep autoscales each grid point's type table "
                             "from its nominal run; give word_length instead")
        # every grid value must give a valid case. The axes the law is built from act
        # together (LAW_AXES): every distinct combination of theirs is built as the case
        # the sweep runs and checked, below. The others are independent of them and of one
        # another, so they are checked value by value, never by expanding the grid; the
        # reference's parameters, and the timing's limits with the period, act together:
        # their combinations are checked jointly.
        # (the base case's law is built here only when no law axis replaces its values)
        build = not any(is_law_axis(a) for a in self.grid)
        plants = [{"plant": p} for p in _distinct(self.grid.get("plant", []))] or [{}]
        for axis, values in self.grid.items():
            if not is_law_axis(axis):
                for v in values:
                    for plant in plants:  # its names and sizes are the plant's
                        self._check_point({axis: v, **plant}, law=build)
        self._check_point({}, law=build)
        law = self._check_law_combinations()
        # axes that act together are checked on every combination: the reference's
        # parameters (with the largest v_min, which must stay below the reference's speed,
        # on a law that keeps it), and the timing's limits, which depend on the period
        joint = {"reference": [a for a in self.grid if a.startswith("reference.")],
                 "timing": [a for a in self.grid if a == "period" or a.startswith("timing.")]}
        for what, axes in joint.items():
            if len(axes) < (1 if what == "reference" else 2):
                continue
            n = math.prod(len(self.grid[a]) for a in axes)
            if n > MAX_JOINT_REFERENCE_POINTS:
                raise ValueError(
                    f"the {what} axes {axes} combine into {n:,} cases, each checked before "
                    f"the sweep starts; at most {MAX_JOINT_REFERENCE_POINTS:,}: use fewer "
                    "values")
            fixed = law if what == "reference" else {}
            for i in range(n):
                self._check_point({**_unravel({a: self.grid[a] for a in axes}, i), **fixed},
                                  law=False)
        # the longest horizon must fit the shortest run
        if "predictive" in kinds:
            h = self.longest_horizon()
            p = max(self.grid.get("period", [self.base.period]))
            n = max(round(self.t_end / p), 1)
            if h > n:
                raise ValueError(f"horizon H = {h} is longer than the run's {n} periods at "
                                 f"period = {p:g} s (t_end = {self.t_end:g} s); choose H in "
                                 f"[1, {n}]")
        self._check_truth_axes()
        if self.steady_state_from >= self.t_end:
            raise ValueError(f"steady_state_from = {self.steady_state_from} s must lie before "
                             f"t_end = {self.t_end} s")
        for p in self.periods():  # a case runs a whole number of periods
            horizon = max(round(self.t_end / p), 1) * p
            if self.steady_state_from > horizon * (1 + 1e-9):
                raise ValueError(f"steady_state_from = {self.steady_state_from} s lies after "
                                 f"the horizon of the cases at period = {p:g} s: t_end = "
                                 f"{self.t_end:g} s runs {horizon:g} s, a whole number of "
                                 "periods; choose a smaller steady_state_from")

    def _check_truth_axes(self) -> None:
        """The truth axes act on one truth each: ``truth.lag`` (every input) and a
        ``truth.lag.<input>`` axis would replace each other's values; the fastest time
        constant any case draws must be integrable at the longest period."""
        axes = [*(a for a in self.grid if a.startswith("truth.")), *self.random.truth]
        if "truth.lag" in axes and any(a.startswith("truth.lag.") for a in axes):
            raise ValueError("truth.lag (every input) and truth.lag.<input> axes would "
                             "replace each other's values; keep one kind")
        from sdtrack.errors import SdtrackError

        for axis, d in self.random.truth.items():  # the ends of its range build a truth
            for end in ((d.low, d.high) if d.distribution == "uniform" else (d.mean,)):
                try:
                    self._check_truth({}, {axis: end})
                except SdtrackError as err:
                    raise ValueError(f"random axis {axis} at {end:g}: {err}") from None
        taus = self._time_constants()
        if taus:
            from sdtrack.model.truth import MAX_SUBSTEPS, RK4_STEPS_PER_TAU

            fastest, where = min(taus)
            period = max(self.periods())
            if RK4_STEPS_PER_TAU * period / fastest > MAX_SUBSTEPS:
                raise ValueError(
                    f"{where}: a time constant of {fastest:g} s is too fast for the sample "
                    f"period {period:g} s: at most {MAX_SUBSTEPS} RK4 steps per period, a "
                    f"time constant >= {RK4_STEPS_PER_TAU * period / MAX_SUBSTEPS:.3g} s")

    def _check_truth(self, point: dict[str, Any], draws: dict[str, float] | None = None
                     ) -> None:
        """Build the truth of a case at every period of the sweep and check it against the
        run's horizon (a dead time shorter than it, its delay line's length)."""
        from sdtrack.model.truth import as_truth

        truth = self.case_truth(point, draws)
        fastest = self.fastest_time_constant()
        if truth is None or (fastest is not None and not fastest > 0):
            return  # (a time constant <= 0 is refused by _check_truth_axes, naming it)
        plant = case_plant(self.case_base(point))
        for period in ([point["period"]] if "period" in point else self.periods()):
            n = max(round(self.t_end / period), 1)
            as_truth(plant, truth, period).check_horizon(n * period)

    def fastest_time_constant(self) -> float | None:
        """The smallest lag or drag time constant (s) any case of the sweep may have: the
        base truth's, the grid's and the random axes' lower bounds (None: no lag or drag).
        Every truth of the sweep integrates with the RK4 step chosen for it
        (:func:`sdtrack.model.truth.rk4_substeps`), so its cases share one kernel."""
        taus = self._time_constants()
        return min(taus)[0] if taus else None

    def _time_constants(self) -> list[tuple[float, str]]:
        """Every lag and drag time constant a case may have (the random axes' lower
        bounds), each with where it is given."""
        taus: list[tuple[float, str]] = []
        truth = self.base.truth
        if truth is not None:
            lag = truth.lag
            given = {**{f"drag.{k}": v for k, v in truth.drag.items()},
                     **({} if lag is None else {"lag": lag} if not isinstance(lag, dict)
                        else {f"lag.{k}": v for k, v in lag.items()})}
            taus += [(float(v), f"base.truth.{k}") for k, v in given.items()]
        for axis, values in self.grid.items():
            if axis.startswith("truth.") and truth_axis(axis)[0] in ("drag", "lag"):
                taus += [(float(v), f"grid axis {axis}") for v in values]
        for axis, d in self.random.truth.items():
            if truth_axis(axis)[0] in ("drag", "lag"):
                taus.append((float(d.low), f"random axis {axis} (low)"))
        return taus

    def case_truth(self, point: dict[str, Any], draws: dict[str, float] | None = None
                   ) -> Any:
        """The truth (:class:`~sdtrack.model.truth.Perturbed` on the case's plant) of a case:
        the base truth with the grid point's and the random draws' truth values (None: the
        case has none), its RK4 step chosen for :meth:`fastest_time_constant`."""
        from dataclasses import replace

        base = self.case_base(point)
        if base.truth is None:
            return None
        plant = case_plant(base)
        table = base.truth.model_dump()
        for axis, v in (draws or {}).items():
            table = apply_truth(table, axis, float(v), tuple(plant.input_names))
        truth = TruthConfig.model_validate(table).build(plant)
        return replace(truth, fastest=self.fastest_time_constant())

    # ---- expansion -----------------------------------------------------------------------

    @property
    def axes(self) -> tuple[str, ...]:
        return tuple(self.grid)

    def _check_point(self, point: dict[str, Any], *, law: bool = True) -> None:
        """Refuse the case of ``point`` (grid values over the base case), naming it."""
        reason = self._refusal(point, law=law)
        if reason is not None:
            raise ValueError(f"grid point {point or '(base)'}: {reason}")

    def _refusal(self, point: dict[str, Any], *, law: bool = True, reference: bool = True,
                 timing: bool = True) -> str | None:
        """Why the case of ``point`` cannot run (None: it can).

        The case is built as :func:`~sdtrack.experiments.sweep.execute.run_chunk` builds it
        (:meth:`case_base`; with ``law``, its law too, by
        :func:`~sdtrack.experiments.sweep.execute.check_case`); ``reference`` and ``timing``
        also check its reference over the run and its timing against its period.
        """
        from sdtrack.config.scenario import build_reference
        from sdtrack.errors import SdtrackError
        from sdtrack.experiments.sweep.execute import check_case

        try:
            base = self.case_base(point)
        except ValidationError as err:
            return "; ".join((f"{loc}: " if loc else "") + msg for loc, msg in error_lines(err))
        if base.truth is not None:
            try:
                self._check_truth(point)
            except SdtrackError as err:
                return str(err)
        if law:
            try:
                check_case(base, self.engine, self.random)
            except SdtrackError as err:
                return str(err)
        if reference:
            try:
                ref = build_reference(base.reference)
                base.initial_states(case_plant(base), ref)
                if ref.domain[0] > 0:
                    raise ParameterError(f"the reference starts at t = {ref.domain[0]:g} s, "
                                         "after t = 0")
                if ref.domain[1] < self.t_end:
                    raise ParameterError(f"the reference ends at t = {ref.domain[1]:g} s, "
                                         f"before t_end = {self.t_end:g} s")
                v_min = None if base.limits is None else base.limits.v_min
                if v_min is not None:
                    from sdtrack.laws.predictive import check_speed_bound

                    check_speed_bound(ref, v_min, self.t_end)
            except (SdtrackError, TypeError) as err:
                return f"reference: {err}"
        if timing and base.timing is not None:
            try:
                base.timing.check(base.period, max(round(self.t_end / base.period), 1))
            except SdtrackError as err:
                return str(err)
        return None

    def _check_timing_combinations(self) -> None:
        """Refuse a timing option that acts in no case
        (:meth:`~sdtrack.config.timing.TimingConfig.inert_options`): the base's table with
        each combination of the grid's ``timing.*`` values (an overrun policy axis over a
        base without overruns gives identical rows; beside an ``overrun_probability`` axis
        that holds 0 as well as overruns, it acts in the cases with them)."""
        axes = [a for a in self.grid if a.startswith("timing.")]
        if self.base.timing is None and not axes:
            return
        values = {a: _distinct(self.grid[a]) for a in axes}
        n = math.prod(len(v) for v in values.values())
        if n > MAX_JOINT_LAW_POINTS:
            return  # (each value is still checked against its range)
        acts: set[str] = set()  # options that act in some case where they are set
        inert: dict[str, str] = {}
        times: dict[str | None, bool | None] = {}  # each trace file read once
        for i in range(n):
            combo = _unravel(values, i)
            table = (self.base.timing.model_dump(exclude_defaults=True)
                     if self.base.timing is not None else {})
            table.update({a.partition(".")[2]: v for a, v in combo.items()})
            try:
                cfg = TimingConfig.model_validate(table)
            except ValidationError:
                continue  # (refused with the case's own message)
            if cfg.trace not in times:
                times[cfg.trace] = _trace_times(cfg.trace)
            here = cfg.inert_options(times[cfg.trace])
            for k in cfg.model_dump(exclude_defaults=True):
                if k in here:
                    inert.setdefault(k, here[k])
                else:
                    acts.add(k)
        for option, why in inert.items():
            if option not in acts:
                raise ValueError(f"timing.{option} acts in no case of this sweep: {why}")

    def _check_law_combinations(self) -> dict[str, Any]:
        """Refuse the first combination of the grid's :data:`LAW_AXES` values whose case
        cannot run; return the combination (values of the law axes in the grid) the
        reference's combinations are checked with: a law that keeps ``v_min``, with the
        largest ``v_min`` of the grid.

        Every distinct combination is checked once (not every grid point): the other axes
        do not change whether a law can be built and run. A ``timing.*`` axis takes its
        first value (whether the case has a timing is what matters to its law); the
        reference is checked here only when no ``reference.*`` axis replaces the base's.
        """
        axes = [*(a for a in LAW_AXES if a in self.grid),
                *(a for a in self.grid if is_law_axis(a) and a not in LAW_AXES)]
        if not axes:
            return {}
        values = {a: _distinct(self.grid[a]) for a in axes}
        n = math.prod(len(v) for v in values.values())
        if n > MAX_JOINT_LAW_POINTS:
            raise ValueError(f"the law axes {axes} combine into {n:,} distinct cases, each "
                             "checked before the sweep starts; at most "
                             f"{MAX_JOINT_LAW_POINTS:,}: use fewer values")
        timing = {a: v[0] for a, v in self.grid.items() if a.startswith("timing.")}
        check_reference = not any(a.startswith("reference.") for a in self.grid)

        def refusal(combo: dict[str, Any]) -> str | None:
            return self._refusal({**combo, **timing}, reference=check_reference,
                                 timing=False)

        best: dict[str, Any] = {}
        best_floor = -math.inf
        for i in range(n):
            combo = _unravel(values, i)
            reason = refusal(combo)
            if reason is not None:
                culprits = _culprits(combo, values, refusal)
                named = " with ".join(f"{a} = {v!r}" for a, v in culprits.items())
                raise ValueError(f"grid: {named}: {reason}")
            case = self.case_base(combo)
            floor = None if case.limits is None else case.limits.v_min
            keeps = case.controller.kind in ("predictive", "sd_steer")
            if keeps and floor is not None and floor > best_floor:
                best, best_floor = combo, floor
        return best or _unravel(values, 0)

    def grid_point(self, index: int) -> dict[str, Any]:
        """Grid point ``index`` (full factorial, the last axis varying fastest)."""
        if not 0 <= index < self.n_points:
            raise IndexError(f"grid point {index} out of range [0, {self.n_points})")
        return _unravel(self.grid, index)

    def grid_points(self) -> Sequence[dict[str, Any]]:
        """Every grid point, as a lazy sequence."""
        return _Lazy(self.n_points, self.grid_point)

    def case_base(self, point: dict[str, Any]) -> Case:
        """The base case with a grid point's values (:func:`apply_axis`)."""
        data = self.base.model_dump()
        if data["truth"] is None and (self.random.truth
                                      or any(a.startswith("truth.") for a in self.grid)):
            data["truth"] = {}  # the truth the axes perturb: the model itself
        inputs: tuple[str, ...] = ()
        if any(a.startswith("truth.lag.") for a in point):
            plant = self.base if "plant" not in point else self.base.model_copy(
                update={"plant": point["plant"]})
            inputs = tuple(case_plant(plant).input_names)
        # the law kind first: an option of the kind a point switches to reaches its law
        for axis in sorted(point, key=lambda a: a != "controller"):
            data = apply_axis(data, axis, point[axis], inputs, self.law_options)
        return Case.model_validate(data)

    def longest_horizon(self) -> int:
        """The longest horizon H a predictive case of the sweep has."""
        own = getattr(self.base.controller, "horizon", self.law_options.get("horizon", 10))
        return max(self.grid.get("horizon", self.grid.get("controller.horizon", [own])))

    def law_names(self) -> set[str]:
        """The law kinds (``sd_ts``: the SD law with timestamps) the sweep's cases have."""
        return set(self.grid.get("controller", [self.base.controller.law_name]))

    @property
    def n_points(self) -> int:
        return math.prod(len(v) for v in self.grid.values())

    @property
    def n_cases(self) -> int:
        return self.n_points * self.random.samples

    @property
    def chunks_per_point(self) -> int:
        return -(-self.random.samples // self.chunk_size)

    @property
    def n_chunks(self) -> int:
        return self.n_points * self.chunks_per_point

    def chunk(self, index: int) -> tuple[int, int, int]:
        """``(grid point, first sample, end sample)`` of chunk ``index``."""
        if not 0 <= index < self.n_chunks:
            raise IndexError(f"chunk {index} out of range [0, {self.n_chunks})")
        g, j = divmod(index, self.chunks_per_point)
        lo = j * self.chunk_size
        return g, lo, min(lo + self.chunk_size, self.random.samples)

    def chunks(self) -> Sequence[tuple[int, int, int]]:
        """``(grid point, first sample, end sample)`` of every chunk, in order (lazy)."""
        return _Lazy(self.n_chunks, self.chunk)

    def periods(self) -> list[float]:
        """The sample periods the sweep runs (the grid's, or the base case's)."""
        return [float(p) for p in self.grid.get("period", [self.base.period])]

    def draws(self, point: int, lo: int = 0, hi: int | None = None) -> dict[str, np.ndarray]:
        """The random axes' values of samples ``lo ... hi - 1`` of a grid point.

        Only the blocks of :data:`DRAW_BLOCK` samples that hold them are drawn.
        """
        hi = self.random.samples if hi is None else hi
        if not 0 <= lo <= hi <= self.random.samples:
            raise IndexError(f"samples [{lo}, {hi}) out of range [0, {self.random.samples}]")
        parts: dict[str, list[np.ndarray]] = {}
        first = lo // DRAW_BLOCK
        for b in range(first, -(-hi // DRAW_BLOCK)):
            rng = np.random.default_rng([self.seed, point, b])
            for axis, dim in (("initial_error", 2), ("k1", 1), ("k2", 1), ("noise_std", 1)):
                d = getattr(self.random, axis)
                if d is not None:
                    v = d.draw(rng, DRAW_BLOCK, dim)
                    parts.setdefault(axis, []).append(v if dim > 1 else v[:, 0])
            for axis in sorted(self.random.truth):  # after the others: their draws keep
                v = self.random.truth[axis].draw(rng, DRAW_BLOCK, 1)
                parts.setdefault(axis, []).append(v[:, 0])
        start = lo - first * DRAW_BLOCK
        out = {k: np.concatenate(v)[start:start + hi - lo] for k, v in parts.items()}
        if "noise_std" in out:
            out["noise_std"] = np.abs(out["noise_std"])
        return out

    def fingerprint(self) -> str:
        """SHA-256 of the canonical JSON of the spec and the draw scheme (what a store was
        made from)."""
        text = json.dumps({"spec": self.model_dump(mode="json"), "draws": DRAW_SCHEME},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


@lru_cache(maxsize=16)
def _plant(name: str, parameters: str) -> Any:
    from sdtrack.model.plantfile import load_plant

    return load_plant(name, ".", json.loads(parameters))


def case_plant(case: Case) -> Any:
    """The plant of a case (its ``noise_std`` and ``initial_state`` checked against it),
    built once per process for each plant and parameters."""
    plant = _plant(case.plant, json.dumps(case.plant_parameters, sort_keys=True))
    case.check_plant(plant)
    return plant


class _Lazy(Sequence):
    """A read-only sequence of ``n`` items computed by ``item(i)``."""

    def __init__(self, n: int, item: Any) -> None:
        self._n, self._item = n, item

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self._item(j) for j in range(*i.indices(self._n))]
        if i < 0:
            i += self._n
        return self._item(i)


_BASE = object()
"""An axis left at the base case's value (:func:`_culprits`)."""


def _distinct(values: list[Any]) -> list[Any]:
    """``values`` without repeats (first occurrence kept), compared as JSON."""
    seen: dict[str, Any] = {}
    for v in values:
        seen.setdefault(json.dumps(v, sort_keys=True, default=repr), v)
    return list(seen.values())


def _culprits(combo: dict[str, Any], values: dict[str, list[Any]],
              refusal: Any) -> dict[str, Any]:
    """The values of ``combo`` that make it invalid: the smallest part of it (found axis by
    axis) that fails with every combination of the other axes' values, each of them also
    at the base case's value (an axis whose one grid value is the culprit is named).

    Parameters
    ----------
    combo : dict
        A combination of the law axes that ``refusal`` refuses.
    values : dict
        Every axis's distinct values.
    refusal : callable
        ``refusal(combination)``: why its case cannot run, or None.

    Returns
    -------
    dict
        The axes kept, with their values in ``combo``, in ``combo``'s order.
    """
    kept = dict(combo)
    for axis in list(combo):
        trial = {a: v for a, v in kept.items() if a != axis}
        free = {a: [*values[a], _BASE] for a in values if a not in trial}
        if all(refusal({**trial, **{a: v for a, v in _unravel(free, i).items()
                                    if v is not _BASE}}) is not None
               for i in range(math.prod(len(v) for v in free.values()))):
            kept = trial
    return kept or dict(combo)


def _unravel(grid: dict[str, list[Any]], index: int) -> dict[str, Any]:
    """Point ``index`` of the full factorial of ``grid`` (the last axis varying fastest)."""
    point = {}
    for axis in reversed(list(grid)):
        index, j = divmod(index, len(grid[axis]))
        point[axis] = grid[axis][j]
    return dict(reversed(list(point.items())))


def parse_sweep(data: dict, source: str = "sweep") -> SweepSpec:
    """Validate a sweep dictionary; raise :class:`ConfigError` naming each bad field."""
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation(err, source).replace("invalid scenario",
                                                                  "invalid sweep")) from None


def _trace_times(trace: str | None) -> bool | None:
    """Whether the timing trace file ``trace`` gives computation times (None: no trace, or
    one that cannot be read, refused on its own)."""
    from sdtrack.errors import SdtrackError
    from sdtrack.run.timing import read_trace

    if trace is None:
        return None
    try:
        return read_trace(trace).computation_times is not None
    except SdtrackError:
        return None


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep TOML file (a timing trace is found relative to it)."""
    from sdtrack.validation import read_toml

    data = read_toml(path, "sweep file")
    if not data:
        raise ConfigError(f"{path}: the sweep file is empty; give its [base] case, [grid] "
                          "axes or [random] axes (docs/sweeps.md)")
    base = data.get("base")
    timing = base.get("timing") if isinstance(base, dict) else None
    if isinstance(timing, dict) and isinstance(timing.get("trace"), str):
        timing["trace"] = str((Path(path).parent / timing["trace"]).resolve())
    grid = data.get("grid")
    if isinstance(grid, dict):  # a timing.trace axis, quoted or as a nested table
        nested = grid.get("timing") if isinstance(grid.get("timing"), dict) else {}
        for table, key in ((grid, "timing.trace"), (nested, "trace")):
            if isinstance(table.get(key), list):
                table[key] = [str((Path(path).parent / v).resolve()) if isinstance(v, str)
                              else v for v in table[key]]
    plant = base.get("plant") if isinstance(base, dict) else None
    if isinstance(plant, str) and ".py:" in plant:  # a plant file, relative to the sweep's
        file, _, cls = plant.rpartition(":")
        base["plant"] = f"{(Path(path).parent / file).resolve()}:{cls}"
    return parse_sweep(data, str(path))
