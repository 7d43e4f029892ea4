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

Grid axes: ``period``, ``word_length``, ``arithmetic``, ``controller``, ``estimator``,
``delay``, ``k1``, ``k2``, ``noise_std`` (one value: the same standard deviation on every
state component, or a list of 4), ``input_limit`` (pairs), ``initial_error`` (pairs) and
``reference.<parameter>``. Random axes: ``initial_error`` (``disk`` of a radius, ``uniform``
box, ``normal``), ``k1``, ``k2``, ``noise_std`` (``uniform`` or ``normal``, scalar).
Case ``i`` of grid point ``g`` is drawn from ``numpy.random.default_rng([seed, g])``, so a
case's numbers do not depend on how the sweep is chunked or scheduled.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sdtrack.errors import ConfigError
from sdtrack.estimators import ESTIMATOR_NAMES
from sdtrack.scenario import ReferenceConfig, SinusoidConfig, _format_validation

PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]

GRID_AXES = ("period", "word_length", "arithmetic", "controller", "estimator", "delay", "k1",
             "k2", "noise_std", "input_limit", "initial_error")
RANDOM_AXES = ("initial_error", "k1", "k2", "noise_std")
KERNEL_AXES = ("period", "word_length", "arithmetic", "controller", "estimator", "delay")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BaseCase(_Model):
    """The parameters of one closed loop (every case starts from these)."""

    controller: Literal["sd", "cthold"] = "sd"
    estimator: str = "rk4"
    delay: Annotated[int, Field(ge=0)] = 1
    k1: PositiveFinite = 14.0
    k2: PositiveFinite = 100.0
    period: PositiveFinite = 0.03
    arithmetic: Literal["float64", "fixed"] = "float64"
    word_length: Annotated[int, Field(ge=2, le=32)] = 16
    margin: Annotated[float, Field(ge=1, allow_inf_nan=False)] = 2.0
    initial_error: tuple[Finite, Finite] = (10.0, 2.0)
    noise_std: tuple[Annotated[float, Field(ge=0, allow_inf_nan=False)], ...] = (0.0,) * 4
    input_limit: tuple[PositiveFinite, PositiveFinite] | None = None  # None: no saturation
    reference: ReferenceConfig = SinusoidConfig(type="sinusoid")

    @field_validator("estimator")
    @classmethod
    def _estimator(cls, v: str) -> str:
        if v.lower() not in ESTIMATOR_NAMES:
            raise ValueError(f"must be one of {list(ESTIMATOR_NAMES)}, got {v!r}")
        return v.lower()

    @field_validator("noise_std", mode="before")
    @classmethod
    def _noise(cls, v: Any) -> Any:
        if isinstance(v, int | float):
            return (float(v),) * 4
        if len(v) != 4:
            raise ValueError("must be one number or a list of 4 (one per state component)")
        return v


class Distribution(_Model):
    distribution: Literal["uniform", "normal", "disk"]
    low: Finite | tuple[Finite, Finite] | None = None
    high: Finite | tuple[Finite, Finite] | None = None
    mean: Finite | tuple[Finite, Finite] | None = None
    std: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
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
    samples: Annotated[int, Field(ge=1, le=10**8)] = 1
    initial_error: Distribution | None = None
    k1: Distribution | None = None
    k2: Distribution | None = None
    noise_std: Distribution | None = None

    def model_post_init(self, __context: Any) -> None:
        if self.initial_error is not None and self.initial_error.distribution != "disk" and any(
            np.ndim(getattr(self.initial_error, k)) not in (0, 1)
            for k in ("low", "high", "mean") if getattr(self.initial_error, k) is not None
        ):
            raise ValueError("initial_error bounds must be numbers or pairs")
        for k in ("k1", "k2", "noise_std"):
            d = getattr(self, k)
            if d is not None and d.distribution == "disk":
                raise ValueError(f"{k}: 'disk' is for initial_error only")


class SweepSpec(_Model):
    """A validated sweep: base case, grid axes, random axes, horizon and chunking."""

    name: str = "sweep"
    seed: Annotated[int, Field(ge=0)] = 0
    t_end: PositiveFinite = 4.0
    steady_state_from: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 2.0
    failure_threshold: PositiveFinite = 1.0
    chunk_size: Annotated[int, Field(ge=1, le=10**6)] = 10_000
    base: BaseCase = BaseCase()
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    random: RandomAxes = RandomAxes()

    @field_validator("grid")
    @classmethod
    def _grid(cls, g: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for axis, values in g.items():
            if axis not in GRID_AXES and not axis.startswith("reference."):
                raise ValueError(f"unknown grid axis {axis!r}; allowed: {list(GRID_AXES)} and "
                                 "reference.<parameter>")
            if not isinstance(values, list) or not values:
                raise ValueError(f"grid axis {axis!r} needs a non-empty list of values")
        return g

    def model_post_init(self, __context: Any) -> None:
        # every grid point must be a valid base case
        for point in self.grid_points():
            try:
                self.case_base(point)
            except ValidationError as err:
                raise ValueError(
                    f"grid point {point}: "
                    + "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
                ) from None
        if self.steady_state_from >= self.t_end:
            raise ValueError(f"steady_state_from = {self.steady_state_from} s must lie before "
                             f"t_end = {self.t_end} s")

    # ---- expansion -----------------------------------------------------------------------

    @property
    def axes(self) -> tuple[str, ...]:
        return tuple(self.grid)

    def grid_points(self) -> list[dict[str, Any]]:
        if not self.grid:
            return [{}]
        return [dict(zip(self.grid, vals, strict=True))
                for vals in itertools.product(*self.grid.values())]

    def case_base(self, point: dict[str, Any]) -> BaseCase:
        """The base case with a grid point's values."""
        data = self.base.model_dump()
        ref = dict(data["reference"])
        for axis, v in point.items():
            if axis.startswith("reference."):
                ref[axis.split(".", 1)[1]] = v
            else:
                data[axis] = v
        data["reference"] = ref
        return BaseCase.model_validate(data)

    @property
    def n_points(self) -> int:
        return len(self.grid_points())

    @property
    def n_cases(self) -> int:
        return self.n_points * self.random.samples

    def chunks(self) -> list[tuple[int, int, int]]:
        """``(grid point, first sample, end sample)`` of every chunk, in order."""
        out = []
        s, c = self.random.samples, self.chunk_size
        for g in range(self.n_points):
            out.extend((g, i, min(i + c, s)) for i in range(0, s, c))
        return out

    def draws(self, point: int) -> dict[str, np.ndarray]:
        """The random axes' values of every sample of a grid point."""
        rng = np.random.default_rng([self.seed, point])
        n = self.random.samples
        out = {}
        for axis, dim in (("initial_error", 2), ("k1", 1), ("k2", 1), ("noise_std", 1)):
            d = getattr(self.random, axis)
            if d is not None:
                v = d.draw(rng, n, dim)
                out[axis] = v if dim > 1 else v[:, 0]
        for k in ("k1", "k2"):
            if k in out and np.any(out[k] <= 0):
                raise ConfigError(f"random axis {k} drew a value <= 0; gains must be > 0")
        if "noise_std" in out:
            out["noise_std"] = np.abs(out["noise_std"])
        return out

    def fingerprint(self) -> str:
        """SHA-256 of the canonical JSON of the spec (what a store was made from)."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def parse_sweep(data: dict, source: str = "sweep") -> SweepSpec:
    """Validate a sweep dictionary; raise :class:`ConfigError` naming each bad field."""
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation(err, source).replace("invalid scenario",
                                                                  "invalid sweep")) from None


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep TOML file."""
    from sdtrack.validation import read_toml

    return parse_sweep(read_toml(path, "sweep file"), str(path))
