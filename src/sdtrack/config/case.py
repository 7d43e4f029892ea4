"""The case: one closed loop, the one schema scenarios and sweeps are made of.

A case is a plant (and its parameters), a reference, a law (one options model per law
kind, discriminated by ``kind``), the sample period, the initial state, actuator limits,
measurement noise, timing faults, a truth, and the arithmetic. Each range lives here once.
A scenario file (:mod:`sdtrack.config.scenario`) is a case plus a horizon and output
options; a sweep file's ``[base]`` (:mod:`sdtrack.config.sweep`) is a case, and its axes
are paths into it (``controller.k1``, ``timing.jitter_fraction``, ``plant_parameters.tau``,
``truth.lag``).

The ``[controller]`` table of a case, by ``kind`` (default ``"sd"``):

``sd``
    :class:`SDOptions`: the estimator-predictor (29)-(32), or the general method's SD law
    of Section III on plants other than the unicycle.
``cthold``
    :class:`CTHoldOptions`: the CT+Hold emulation of (27) with a delay line.
``ct``
    :class:`CTOptions`: the continuous-time law (27) (no sampling).
``predictive``
    :class:`PredictiveOptions`: the multistep predictive SD law within ``[limits]``.
``sd_steer``
    :class:`SteerOptions`: the SD law with constraint-aware steering within ``[limits]``.

A field the kind does not use is refused (``controller.delay`` with ``kind = "sd"``), so
no option is silently ignored. What a law supports (timing faults, fixed point, limits, a
truth) is the law registry's (:mod:`sdtrack.laws.registry`), checked here once.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from sdtrack.config.timing import TimingConfig
from sdtrack.config.truth import TruthConfig
from sdtrack.errors import ParameterError
from sdtrack.laws.contract import MAX_GAIN
from sdtrack.laws.predictive import MAX_QP_PASSES
from sdtrack.model.estimators import ESTIMATOR_NAMES, EXACT_IN_FLOAT64_ONLY
from sdtrack.validation import bool_input, integer_input

LARGEST = 1e9
"""The largest magnitude a case's number may have (a position of a million km, a rate
of 1e9 rad/s): beyond it, the squares and cubes the laws form can overflow to inf."""
Finite = Annotated[float, Field(strict=True, ge=-LARGEST, le=LARGEST, allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(strict=True, gt=0, le=LARGEST, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(strict=True, ge=0, le=LARGEST, allow_inf_nan=False)]
Gain = Annotated[float, Field(strict=True, gt=0, le=MAX_GAIN, allow_inf_nan=False)]
Count = Annotated[int, BeforeValidator(integer_input)]
Pair = tuple[Finite, Finite]


class Model(BaseModel):
    """A table of a case file: unknown keys refused, values frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# ---- the reference ----------------------------------------------------------------------


class SinusoidConfig(Model):
    type: Literal["sinusoid"]
    amplitude: Pair = (50.0, 0.0)
    frequency: Pair = (2.0, 0.0)
    phase: Pair = (0.0, 0.0)
    velocity: Pair = (0.0, 1.0)
    offset: Pair = (0.0, 0.0)


class CircleConfig(Model):
    type: Literal["circle"]
    radius: PositiveFinite = 20.0
    angular_rate: Finite = 0.5
    center: Pair = (0.0, 0.0)
    phase: Finite = 0.0


class FigureEightConfig(Model):
    type: Literal["figure_eight"]
    size: PositiveFinite = 20.0
    angular_rate: Finite = 0.4
    center: Pair = (0.0, 0.0)
    phase: Finite = 0.0


class SplineConfig(Model):
    type: Literal["spline"]
    times: list[Finite] = Field(min_length=3)
    waypoints: list[Pair] = Field(min_length=3)
    start_velocity: Pair | None = None
    end_velocity: Pair | None = None


ReferenceConfig = Annotated[
    SinusoidConfig | CircleConfig | FigureEightConfig | SplineConfig, Field(discriminator="type")
]


class LimitsConfig(Model):
    """Actuator limits ``|u_1| <= u1``, ``|u_2| <= u2`` (every digital law is saturated; the
    predictive and steering laws plan within them) and their ``V >= v_min``."""

    u1: Annotated[float, Field(strict=True, gt=0)] = float("inf")
    u2: Annotated[float, Field(strict=True, gt=0)] = float("inf")
    v_min: Finite | None = None


# ---- the law: one options model per kind ------------------------------------------------

ObserverGain = Annotated[float, Field(strict=True, gt=0, le=1, allow_inf_nan=False)]


class _Gains(Model):
    k1: Gain = 14.0
    k2: Gain = 100.0
    gains: list[Gain] | None = Field(
        None, min_length=1, description="(c_0 ... c_{r-1}) of the error dynamics, for plants "
        "other than the unicycle (default: (k2, k1) for r = 2)")

    def chain(self, plant: Any, k1: Any = None, k2: Any = None) -> Any:
        """The general method's gains on ``plant`` (None: its default).

        Raises
        ------
        ParameterError
            For ``k1`` or ``k2`` that would not reach the law: given beside ``gains``, or on
            a plant whose flat order is not 2.
        """
        given = [k for k, v in (("k1", k1), ("k2", k2)) if v is not None
                 or getattr(self, k) != type(self).model_fields[k].default]
        if given and self.gains is not None:
            raise ParameterError(f"controller.{' and '.join(given)} with controller.gains: the "
                                 "gains (c_0 ... c_{r-1}) replace k1 and k2; give one of them")
        if self.gains is not None:
            return self.gains
        if plant.flat_order != 2:
            if given:
                raise ParameterError(
                    f"controller.{' and '.join(given)}: k1 and k2 are the gains of a plant of "
                    f"flat order 2, and {plant.name!r} has r = {plant.flat_order}: give "
                    f"controller.gains ({plant.flat_order} values c_0 ... "
                    f"c_{plant.flat_order - 1})")
            return None
        return [self.k2 if k2 is None else k2, self.k1 if k1 is None else k1]

    def pair(self, k1: Any = None, k2: Any = None) -> tuple[Any, Any]:
        """``(k1, k2)`` of the unicycle's laws (27)-(32): the table's, the loops' own
        ``k1``, ``k2``, or ``gains = [c_0, c_1] = [k2, k1]``.

        Raises
        ------
        ParameterError
            For gains not of length 2, or given beside ``k1`` or ``k2``.
        """
        if self.gains is None:
            return (self.k1 if k1 is None else k1, self.k2 if k2 is None else k2)
        if len(self.gains) != 2:
            raise ParameterError(f"controller.gains: the unicycle's laws have flat order 2, "
                                 f"so gains = [c_0, c_1] = [k2, k1]; got {len(self.gains)} "
                                 "values")
        self.chain(_Order2(), k1, k2)  # refuses k1 or k2 beside the gains
        return self.gains[1], self.gains[0]


class _Order2:
    flat_order = 2
    name = "the unicycle"


class _Estimated(Model):
    estimator: str = "rk4"

    @field_validator("estimator")
    @classmethod
    def _known_estimator(cls, v: str) -> str:
        if v.lower() not in ESTIMATOR_NAMES:
            raise ValueError(f"must be one of {list(ESTIMATOR_NAMES)}, got {v!r}")
        return v.lower()


LostSamples = Literal["stale", "predict"] | None


class SDOptions(_Gains, _Estimated):
    """``kind = "sd"``: the SD estimator-predictor (29)-(32) on the unicycle, the general
    method's SD law (Steps 1-3 of Section III) on other plants."""

    kind: Literal["sd"] = "sd"
    nodes: Annotated[int, Field(ge=2, le=200, strict=True)] | None = Field(
        None, description="the general law: a fixed Gauss-Legendre rule with this many nodes "
        "for the averaging (11) instead of the adaptive one; on the curvature unicycle the "
        "law is then compiled and available in fixed point")
    timestamps: Annotated[bool, BeforeValidator(bool_input)] = Field(
        False, description="use the board's timestamps")
    lost_samples: LostSamples = Field(
        None, description="on a lost sample read the stale one, or predict from the "
        "estimate (default: predict with timestamps, else stale)")
    observer: Literal["constant", "ramp"] | None = Field(
        None, description="the causal input-disturbance observer (sdtrack.laws.observer), "
        "on plants whose disturbance it can measure (the capability input_disturbance)")
    observer_gain: ObserverGain | list[ObserverGain] = Field(
        1.0, description="the observer's gain in (0, 1], one or one per input")
    integral: Annotated[float, Field(strict=True, lt=0, ge=-LARGEST,
                                     allow_inf_nan=False)] | None = Field(
        None, description="integral action on the flat error: the extra closed-loop pole "
        "(1/s, < 0; sdtrack.laws.integral); the law is told [limits] for its anti-windup")
    anti_windup: Annotated[bool, BeforeValidator(bool_input)] = Field(
        True, description="with integral and [limits]: integrate only the share of the input "
        "that is applied (I5)")

    @field_validator("nodes", mode="before")
    @classmethod
    def _nodes_range(cls, v: Any) -> Any:
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)
                              or not 2 <= v <= 200):
            raise ValueError(f"must be an integer in [2, 200] (Gauss-Legendre nodes), got {v!r}")
        return v

    @property
    def law_name(self) -> str:
        return "sd_ts" if self.timestamps else "sd"

    def build(self, plant: Any, limits: LimitsConfig | None, k1: Any = None,
              k2: Any = None) -> Any:
        from sdtrack.laws import EstimatorPredictor
        from sdtrack.laws.flat import FlatEstimatorPredictor
        from sdtrack.model.plants.capabilities import capabilities

        told = None if self.integral is None or limits is None else (limits.u1, limits.u2)
        integral = {"integral": self.integral, "input_limits": told,
                    "anti_windup": self.anti_windup}
        if "unicycle_states" in capabilities(plant):
            k1, k2 = self.pair(k1, k2)
            if self.nodes is not None:
                raise ParameterError(
                    f"controller.nodes applies to the general SD law on plants other than "
                    f"the unicycle ({plant.name!r} here: its law (32) is exact)")
            return EstimatorPredictor(k1, k2, self.estimator, self.timestamps,
                                      self.lost_samples, self.observer, self.observer_gain,
                                      **integral)
        return FlatEstimatorPredictor(gains=self.chain(plant, k1, k2), estimator=self.estimator,
                                      nodes=self.nodes, timestamps=self.timestamps,
                                      lost_samples=self.lost_samples, observer=self.observer,
                                      observer_gain=self.observer_gain, **integral)


class CTHoldOptions(_Gains):
    """``kind = "cthold"``: the continuous law (27) sampled and held, ``delay`` periods
    late."""

    kind: Literal["cthold"]
    delay: Annotated[int, BeforeValidator(integer_input), Field(ge=0, le=64)] = 1

    law_name: ClassVar[str] = "cthold"

    def build(self, plant: Any, limits: LimitsConfig | None, k1: Any = None,
              k2: Any = None) -> Any:
        from sdtrack.laws import CTHold
        from sdtrack.laws.flat import FlatCTHold
        from sdtrack.model.plants.capabilities import capabilities

        if "unicycle_states" in capabilities(plant):
            return CTHold(*self.pair(k1, k2), self.delay)
        return FlatCTHold(gains=self.chain(plant, k1, k2), delay=self.delay)


class CTOptions(_Gains):
    """``kind = "ct"``: the continuous-time law (27), simulated without sampling."""

    kind: Literal["ct"]

    law_name: ClassVar[str] = "ct"

    def build(self, plant: Any, limits: LimitsConfig | None, k1: Any = None,
              k2: Any = None) -> Any:
        from sdtrack.laws import ContinuousLaw
        from sdtrack.model.plants.capabilities import capabilities

        if "unicycle_states" in capabilities(plant):
            return ContinuousLaw(*self.pair(k1, k2))
        return ContinuousLaw(gains=self.chain(plant, k1, k2))


class PredictiveOptions(_Gains):
    """``kind = "predictive"``: the multistep predictive SD law, planning ``horizon``
    periods within ``[limits]``."""

    kind: Literal["predictive"]
    horizon: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=64)] = 10
    points: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=16)] = 4
    iterations: Annotated[int, BeforeValidator(integer_input), Field(ge=1, le=50)] = 3
    qp_passes: Annotated[int, BeforeValidator(integer_input),
                         Field(ge=1, le=MAX_QP_PASSES)] | None = Field(
        None, description="the most active-set passes per subproblem (default 4 * 2H + 4)")
    lost_samples: LostSamples = Field(
        None, description="on a lost sample read the stale one, or predict (default stale)")

    law_name: ClassVar[str] = "predictive"

    def build(self, plant: Any, limits: LimitsConfig | None, k1: Any = None,
              k2: Any = None) -> Any:
        from sdtrack.laws.predictive import PredictiveSD
        from sdtrack.laws.registry import require_plant

        require_plant(PredictiveSD, plant, label="PredictiveSD")  # before its gains
        lim = limits or LimitsConfig()
        k1, k2 = self.pair(k1, k2)
        return PredictiveSD(self.horizon, points=self.points, iterations=self.iterations,
                            limits=(lim.u1, lim.u2), v_min=lim.v_min, k1=k1, k2=k2,
                            qp_passes=self.qp_passes, lost_samples=self.lost_samples or "stale")


class SteerOptions(_Gains, _Estimated):
    """``kind = "sd_steer"``: the SD law with constraint-aware steering within
    ``[limits]``."""

    kind: Literal["sd_steer"]

    law_name: ClassVar[str] = "sd_steer"

    def build(self, plant: Any, limits: LimitsConfig | None, k1: Any = None,
              k2: Any = None) -> Any:
        from sdtrack.laws.steering import SteeringSD
        from sdtrack.model.plants.capabilities import capabilities

        lim = limits or LimitsConfig()
        if "unicycle_states" not in capabilities(plant):  # (refused by the law: its plant)
            return SteeringSD((lim.u1, lim.u2), lim.v_min, self.k1, self.k2, self.estimator)
        return SteeringSD((lim.u1, lim.u2), lim.v_min, *self.pair(k1, k2), self.estimator)


LAW_OPTIONS: dict[str, type[Model]] = {"sd": SDOptions, "cthold": CTHoldOptions, "ct": CTOptions,
               "predictive": PredictiveOptions, "sd_steer": SteerOptions}
"""The options model of each law kind (a case's ``[controller]`` by its ``kind``)."""


_BRANCH = re.compile(r"(constrained-\w+|(list|dict|tuple)\[.*\]|[A-Z]\w*Config|int|float|str|bool)")
"""A location part that names the member of a union pydantic tried (``list[SineConfig]``,
``constrained-float``), not a field or a key."""


def _union_errors(errors: list[dict]) -> list[dict]:
    """The errors of a union field as one: where one member accepts the input's type, its
    errors only (the others' "should be a valid list" are noise); where none does, one error
    listing what the input should be. Locations lose their member names."""
    groups: dict[tuple, list[dict]] = {}
    out: list[dict | tuple] = []
    for e in errors:
        loc = tuple(e["loc"])
        cut = next((i for i, p in enumerate(loc) if isinstance(p, str) and _BRANCH.fullmatch(p)),
                   None)
        if cut is None:
            out.append(e)
            continue
        e = {**e, "loc": tuple(p for p in loc if not (isinstance(p, str)
                                                        and _BRANCH.fullmatch(p)))}
        if loc[:cut] not in groups:
            groups[loc[:cut]] = []
            out.append(loc[:cut])
        groups[loc[:cut]].append(e)
    merged: list[dict] = []
    for item in out:
        if isinstance(item, dict):
            merged.append(item)
            continue
        group = groups[item]
        fits = [e for e in group if not e["type"].endswith("_type")]
        if fits:
            merged += fits
        else:
            wants = dict.fromkeys(e["msg"].removeprefix("Input should be ") for e in group)
            merged.append({**group[0], "loc": item, "msg": "Input should be "
                           + " or ".join(wants)})
    return merged


def error_lines(err: Any) -> list[tuple[str, str]]:
    """``(location, message)`` of each error of a pydantic ``ValidationError`` in a case's
    names: a law option at ``controller.<option>`` (without the kind's tag), an unknown
    kind at ``controller.kind``, a union field's errors as one field's
    (:func:`_union_errors`)."""
    return [(loc, msg) for loc, msg, _ in error_entries(err)]


def error_entries(err: Any) -> list[tuple[str, str, Any]]:
    """:func:`error_lines` with the input each error is about."""
    out = []
    for e in _union_errors(err.errors()):
        parts = [str(p) for p in e["loc"]]
        msg = e["msg"].removeprefix("Value error, ")
        for i in range(len(parts) - 1):  # the law kind's tag: controller.sd.k1 is controller.k1
            if parts[i] == "controller" and parts[i + 1] in LAW_OPTIONS:
                del parts[i + 1]
                break
        if e["type"] == "union_tag_invalid" and parts and parts[-1] == "controller":
            parts.append("kind")
            kinds = [repr(k) for k in LAW_OPTIONS]
            msg = f"Input should be {', '.join(kinds[:-1])} or {kinds[-1]}"
        out.append((".".join(parts), msg, e.get("input")))
    return out


def _default_kind(v: Any) -> Any:
    if isinstance(v, dict) and "kind" not in v:
        return {**v, "kind": "sd"}
    return v


LawOptions = Annotated[
    SDOptions | CTHoldOptions | CTOptions | PredictiveOptions | SteerOptions,
    BeforeValidator(_default_kind), Field(discriminator="kind")]


# ---- the case ---------------------------------------------------------------------------


def _noise_std(v: Any) -> Any:
    from sdtrack.validation import is_number

    if isinstance(v, np.ndarray) and v.ndim == 1:
        v = v.tolist()
    if is_number(v):
        return (v,)
    if not isinstance(v, list | tuple) or not v:
        raise ValueError(f"must be one number or a list of one per state, got {v!r}")
    return tuple(v)


FIXED_POINT_OPTIONS = ("word_length", "type_table", "cordic_iterations", "margin",
                       "on_overflow")
"""The case's fields only ``arithmetic = "fixed"`` reads."""


class Case(Model):
    """One closed loop (see the module docstring): what every scenario and sweep case is.

    The checks across fields are here, once: what the law registry refuses
    (:func:`sdtrack.laws.registry.refusal`), the fixed point's table, the observer's
    conditions.
    """

    plant: str = Field("unicycle", description="unicycle, curvature_unicycle, car, "
                       "unicycle_lag, or module:Class / file.py:Class")
    plant_parameters: dict[str, Annotated[int, Field(strict=True)] | Finite
                           | list[Finite]] | None = Field(
        None, description="the plant's parameters by name (unicycle_lag: tau, s, one or one "
        "per input; car: wheelbase); actuator_lag (s, > 0): first-order actuators on any "
        "plant's inputs")
    period: PositiveFinite = Field(description="sample period T (s); output grid for ct")
    initial_error: Pair = (0.0, 0.0)
    initial_state: tuple[Finite, ...] | None = Field(
        None, min_length=1, description="x(0), one value per plant state (default: the "
        "reference's state at 0 plus initial_error on the position)")
    controller: LawOptions = SDOptions()
    limits: LimitsConfig | None = None
    reference: ReferenceConfig = SinusoidConfig(type="sinusoid")
    noise_std: Annotated[tuple[NonNegative, ...], BeforeValidator(_noise_std)] = Field(
        (0.0,), description="measurement noise: the standard deviation of y_k - x(t_k), one "
        "value (every state) or one per state")
    arithmetic: Literal["float64", "fixed"] = "float64"
    word_length: Annotated[int, BeforeValidator(integer_input), Field(ge=2, le=32)] | None = None
    type_table: str | None = Field(None, description="type table TOML, relative to the file")
    margin: Annotated[float, Field(strict=True, ge=1, allow_inf_nan=False)] = 2.0
    cordic_iterations: Annotated[int, BeforeValidator(integer_input),
                                 Field(ge=1, le=40)] | None = None
    on_overflow: Literal["count", "error"] = "count"
    timing: TimingConfig | None = None
    truth: TruthConfig | None = None

    @field_validator("plant")
    @classmethod
    def _known_plant(cls, v: str) -> str:
        from sdtrack.model.plants import PLANTS

        if v not in PLANTS and ":" not in v:
            raise ValueError(f"plant must be one of {sorted(PLANTS)} or 'module:Class' / "
                             f"'file.py:Class', got {v!r}")
        return v

    @model_validator(mode="after")
    def _across_fields(self) -> Case:
        from sdtrack.laws.registry import refusal

        c = self.controller
        for feature, asked in (("fixed", self.arithmetic == "fixed"),
                               ("limits", self.limits is not None),
                               ("timing", self.timing is not None),
                               ("truth", self.truth is not None),
                               ("noise", any(s > 0 for s in self.noise_std))):
            message = refusal(c.law_name, feature) if asked else None
            if message is not None:
                raise ValueError(message)
        if self.initial_state is not None and tuple(self.initial_error) != (0.0, 0.0):
            raise ValueError("initial_error with initial_state: initial_state fixes x(0), so "
                             "the initial error would be ignored; give one of them")
        if (self.limits is not None and self.limits.v_min is not None
                and c.kind not in ("predictive", "sd_steer")):
            raise ValueError("limits.v_min is kept by kind = 'predictive' or 'sd_steer' only "
                             "(the other laws saturate their inputs and cannot keep a speed "
                             "bound)")
        if self.arithmetic == "fixed":
            if c.kind == "sd" and c.estimator == "exact":
                raise ValueError(f"controller.estimator = {EXACT_IN_FLOAT64_ONLY}")
            if (self.word_length is None) == (self.type_table is None):
                raise ValueError("arithmetic = 'fixed' needs exactly one of word_length "
                                 "(autoscaled table) or type_table (a TOML file)")
            if self.word_length is not None:
                from sdtrack.fixed.formats import check_margin

                check_margin(self.margin, self.word_length)
        if c.kind == "sd":
            if c.nodes is not None and self.plant == "unicycle":
                raise ValueError("controller.nodes applies to the sd law of the general method "
                                 "on plants other than the unicycle (whose law (32) is exact)")
            if c.observer is not None:
                if self.limits is not None:
                    raise ValueError(
                        "controller.observer with [limits]: the law is not told the limits, "
                        "so a saturated input reads as a disturbance and winds the observer "
                        "up; remove one of them")
                if self.timing is not None:
                    raise ValueError(
                        "controller.observer with [timing]: the observer assumes the law's "
                        "input was applied for T on a fresh sample; remove one of them")
            elif c.observer_gain != 1.0:
                raise ValueError("controller.observer_gain needs controller.observer "
                                 "('constant' or 'ramp')")
            if c.integral is not None and self.limits is not None:
                missing = [f"limits.{k}" for k in ("u1", "u2")
                           if not math.isfinite(getattr(self.limits, k))]
                if missing:
                    raise ValueError(f"controller.integral with [limits] needs every input's "
                                     f"limit (its anti-windup (I5) scales by it): give "
                                     f"{' and '.join(missing)}, a finite number > 0")
            if (c.integral is not None and c.lost_samples != "predict"
                    and self.timing is not None and self.timing.sample_loss > 0):
                raise ValueError("controller.integral with timing.sample_loss > 0 needs "
                                 "controller.lost_samples = 'predict': a stale sample is "
                                 "integrated again and the loop degrades")
            if not c.anti_windup and (c.integral is None or self.limits is None):
                raise ValueError("controller.anti_windup = false needs controller.integral "
                                 "(the integral action's pole) and [limits] (what it would "
                                 "stop the integral winding up against)")
        return self

    # ---- what the case builds ----------------------------------------------------------

    def build_plant(self, base_dir: str | Path = ".") -> Any:
        """The case's plant (a relative ``file.py`` from ``base_dir``), its ``noise_std`` and
        ``initial_state`` checked against its states."""
        from sdtrack.model.plantfile import load_plant

        plant = load_plant(self.plant, base_dir, self.plant_parameters)
        self.check_plant(plant)
        return plant

    def check_plant(self, plant: Any) -> None:
        """Refuse a ``noise_std`` or ``initial_state`` that does not fit ``plant``'s
        states."""
        n = plant.n_states
        if len(self.noise_std) not in (1, n):
            raise ParameterError(f"noise_std must be one number or {n} (one per state of "
                                 f"{plant.name!r}: {list(plant.state_names)}), got "
                                 f"{len(self.noise_std)} values")
        if self.initial_state is not None and len(self.initial_state) != n:
            raise ParameterError(f"initial_state must have {n} values (the states "
                                 f"{list(plant.state_names)} of {plant.name!r}), got "
                                 f"{len(self.initial_state)}")

    def build_reference(self) -> Any:
        """The case's :class:`~sdtrack.model.references.Reference`."""
        return build_reference(self.reference)

    def build_law(self, plant: Any, k1: Any = None, k2: Any = None) -> Any:
        """The case's law on ``plant`` (``k1``, ``k2``: the gains of each loop, arrays over
        a batch, in place of the table's)."""
        return self.controller.build(plant, self.limits, k1, k2)

    def initial_states(self, plant: Any, reference: Any, errors: Any = None) -> np.ndarray:
        """``x(0)`` of each loop: ``initial_state``, or the reference's state at 0 (the unicycle's
        closed form, else ``beta`` of the flag) plus the initial error on the position
        states; ``errors`` (n, 2) gives each loop its own (default: ``initial_error``)."""
        from sdtrack.model.plants.capabilities import capabilities

        one = errors is None
        err = np.atleast_2d(np.asarray(self.initial_error if one else errors, dtype=float))
        if self.initial_state is not None:
            if not one:
                raise ParameterError("initial_state fixes x(0): it cannot be combined with a "
                                     "random initial_error axis")
            x0 = np.asarray(self.initial_state, dtype=float)[None]
        elif "unicycle_states" in capabilities(plant):
            x0 = np.asarray(reference.initial_state(err))
        else:
            flag = reference.derivatives(0.0)[: plant.flat_order][None]
            x0 = np.repeat(plant.beta(flag), len(err), axis=0)
            x0[:, list(plant.position_states)] += err
        return x0[0] if one else x0

    def input_limits(self) -> tuple[float, float] | None:
        """The actuator saturation ``(L_1, L_2)`` of ``[limits]`` (None: none)."""
        return None if self.limits is None else (self.limits.u1, self.limits.u2)

    def build_timing(self, base_dir: str | Path = ".") -> Any:
        """The case's :class:`~sdtrack.run.timing.Timing` (its trace read from
        ``base_dir``), or None."""
        return None if self.timing is None else self.timing.build(self.period, base_dir)

    def build_truth(self, plant: Any) -> Any:
        """The case's truth (:mod:`sdtrack.model.truth`) on ``plant``, checked against the
        period, or None (the loop integrates the plant itself)."""
        if self.truth is None:
            return None
        from sdtrack.model.truth import as_truth

        truth = self.truth.build(plant)
        as_truth(plant, truth, self.period)  # names, inputs and the RK4 step at this period
        return truth

    def signal_ranges(self, plant: Any, reference: Any, law: Any, t_end: float, seed: int,
                      timing: Any = None, truth: Any = None) -> dict[str, tuple[float, float]]:
        """The range of every named signal of ``law`` in the case's float run over
        ``t_end`` (:func:`sdtrack.run.simulate.record_ranges`): on ``truth``, under
        ``timing``, saturated at the case's limits, with the measurement noise loop 0 of
        ``seed`` draws. An autoscaled table is scaled from this run, the one simulated."""
        from sdtrack.run.simulate import record_ranges
        from sdtrack.validation import horizon_steps

        noise = self.measurement_noise(plant, horizon_steps(t_end, self.period), seed, [0])
        return record_ranges(law, reference, self.initial_states(plant, reference),
                             self.period, t_end, plant=plant, timing=timing, truth=truth,
                             input_limits=self.input_limits(),
                             measurement_noise=None if noise is None else noise[0])

    def measurement_noise(self, plant: Any, n_steps: int, seed: int, loops: Any) -> Any:
        """Each loop's measurement noise ``(B, N + 1, n)`` (None: none): loop ``c``'s from
        ``numpy.random.default_rng([seed, NOISE_STREAM, c])``, so a loop's noise does not
        depend on the others of its batch."""
        std = np.broadcast_to(np.asarray(self.noise_std, dtype=float), (plant.n_states,))
        return noise_draws(std, n_steps, seed, loops)


NOISE_STREAM = 7919
"""The stream of the measurement noise's draws (:meth:`Case.measurement_noise`)."""


def noise_draws(std: Any, n_steps: int, seed: int, loops: Any) -> Any:
    """Measurement noise ``(B, N + 1, n)`` of standard deviations ``std`` (one row per
    loop, or one for all; None where every one is 0), loop ``c``'s from
    ``numpy.random.default_rng([seed, NOISE_STREAM, c])``."""
    loops = np.atleast_1d(np.asarray(loops, dtype=np.int64))
    std = np.broadcast_to(np.asarray(std, dtype=float), (len(loops), np.shape(std)[-1]))
    if not np.any(std > 0):
        return None
    return np.stack([
        np.random.default_rng([seed, NOISE_STREAM, int(c)]).standard_normal(
            (n_steps + 1, std.shape[1])) for c in loops]) * std[:, None, :]


def build_reference(cfg: Any) -> Any:
    """The :class:`~sdtrack.model.references.Reference` a reference table describes."""
    from sdtrack.model import references as r

    kw = cfg.model_dump(exclude={"type"})
    if isinstance(cfg, SplineConfig):
        kw["times"] = tuple(kw["times"])
        kw["waypoints"] = tuple(tuple(p) for p in kw["waypoints"])
    return r.REFERENCES[cfg.type](**kw)


def check_built(case: Case, base_dir: str | Path, t_end: float) -> tuple[Any, Any]:
    """Build a case's plant and reference and check what needs them (the speed bound of
    ``v_min`` over the run, the truth at the period); returns ``(plant, reference)``.

    Raises
    ------
    SdtrackError
        The cause, naming the parameter.
    """
    plant = case.build_plant(base_dir)
    ref = case.build_reference()
    if case.limits is not None and case.limits.v_min is not None:
        from sdtrack.laws.predictive import check_speed_bound

        check_speed_bound(ref, case.limits.v_min, t_end)
    truth = case.build_truth(plant)
    if truth is not None:
        from sdtrack.model.truth import as_truth

        as_truth(plant, truth, case.period).check_horizon(t_end)  # a dead time < t_end
    return plant, ref


__all__ = [
    "LARGEST",
    "LAW_OPTIONS",
    "NOISE_STREAM",
    "CTHoldOptions",
    "CTOptions",
    "Case",
    "CircleConfig",
    "FigureEightConfig",
    "LimitsConfig",
    "PredictiveOptions",
    "ReferenceConfig",
    "SDOptions",
    "SinusoidConfig",
    "SplineConfig",
    "SteerOptions",
    "build_reference",
    "check_built",
    "noise_draws",
]
