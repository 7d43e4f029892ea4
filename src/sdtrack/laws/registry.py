"""The law registry: what each law kind supports, as data, and the one refusal of the rest.

Every feature of a run (timing faults, fixed point, actuator limits, measurement noise,
metrics-only runs, sweeps, code generation, SIL, PIL) either works on a law or is refused at
the boundary, before any work, with the one message :func:`refusal` writes from this table.
The boundaries (:func:`sdtrack.run.simulate.simulate`, scenario and sweep files,
``sdtrack codegen``/``sil``/``pil``) call :func:`require`; none of them states a law's
support on its own.

A law kind is the ``name`` of a law object (``EstimatorPredictor.name == "sd"``, ``"sd_ts"``
with timestamps) and the ``kind`` of a scenario's ``[controller]`` table (a sweep's
``controller``). The general-method laws of Section III (:mod:`sdtrack.laws.flat`)
share the kinds ``sd`` and ``cthold``; what they need of a plant to be traced (and so to run
in fixed point or as C) is the plant's business (:meth:`FlatEstimatorPredictor.traced`).

To add a law kind, add a :class:`LawKind` to :data:`LAWS`: the features it cannot run, each
with the reason and what to use instead. ``docs/architecture.md`` holds the table
:func:`feature_table` writes, and a test runs every cell of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sdtrack.errors import ParameterError

FEATURES: dict[str, str] = {
    "timing": "timing faults ([timing], simulate(timing=...))",
    "fixed": "bit-true fixed point (arithmetic = 'fixed')",
    "limits": "actuator limits ([limits], input_limits=...)",
    "noise": "measurement noise",
    "metrics": "metrics-only runs (keep = 'metrics')",
    "sweep": "sweeps (sdtrack sweep)",
    "codegen": "C code generation (sdtrack codegen)",
    "sil": "software in the loop (sdtrack sil)",
    "pil": "processor in the loop (sdtrack pil: the integer-only step in fixed point; the "
           "predictive law's double step)",
    "truth": "a truth plant apart from the law's model ([truth], simulate(truth=...))",
}
"""The features a law either supports or refuses, by key, with what the key means."""


@dataclass(frozen=True)
class LawKind:
    """One law kind: its title and the features it refuses, each with its reason."""

    kind: str
    title: str
    refuses: dict[str, str] = field(default_factory=dict)

    def supports(self, feature: str) -> bool:
        if feature not in FEATURES:
            raise KeyError(f"unknown feature {feature!r}; features: {tuple(FEATURES)}")
        return feature not in self.refuses


_PIL_FIXED = ("PIL runs the integer-only step on the board, and this law runs in float64 "
              "only; use sd, sd_ts or cthold in fixed point (arithmetic = 'fixed')")
_PREDICTIVE_LOOP = ("its Gauss-Newton solver is written in double precision only (no "
                    "fixed-point form); use sd, sd_ts or cthold for")

LAWS: dict[str, LawKind] = {law.kind: law for law in (
    LawKind("sd", "the SD estimator-predictor (29)-(32)"),
    LawKind("sd_ts", "the timestamp-aware SD law"),
    LawKind("cthold", "the CT+Hold emulation of (27)"),
    LawKind("sd_steer", "the SD law with constraint-aware steering",
            {"fixed": "its steering clips against limits in float64 only; use sd or cthold "
                      "for fixed point",
             "pil": _PIL_FIXED}),
    LawKind("predictive", "the multistep predictive SD law",
            {"fixed": f"{_PREDICTIVE_LOOP} fixed point"}),
    LawKind("ct", "the continuous-time law (27)",
            {f: "it is not sampled: it runs in the continuous-time simulation "
                "(simulate_continuous); use sd or cthold"
             for f in FEATURES if f != "metrics"}),
)}
"""Every law kind, by ``kind`` (the law's ``name``)."""


def law_kind(law: Any) -> LawKind:
    """The registry entry of a law object or a kind name."""
    kind = law if isinstance(law, str) else getattr(law, "name", None)
    if kind not in LAWS:
        raise ParameterError(f"unknown law {law!r}; the law kinds are {tuple(LAWS)}")
    return LAWS[kind]


def refusal(law: Any, feature: str) -> str | None:
    """The one message refusing ``feature`` to ``law`` (None: it supports it). A law of
    the user's own (a :class:`~sdtrack.laws.contract.DigitalController` of another
    ``name``) runs in the one loop and has every feature the loop gives a traced law."""
    kind = law if isinstance(law, str) else getattr(law, "name", None)
    if kind not in LAWS:
        if feature not in FEATURES:
            raise KeyError(f"unknown feature {feature!r}; features: {tuple(FEATURES)}")
        return None
    entry = LAWS[kind]
    if entry.supports(feature):
        return None
    return (f"controller {entry.kind!r} ({entry.title}) does not support "
            f"{FEATURES[feature]}: {entry.refuses[feature]}")


def require(law: Any, feature: str) -> None:
    """Raise :class:`~sdtrack.errors.ParameterError` with :func:`refusal` if ``law`` does
    not support ``feature``; the boundaries call this before any work."""
    message = refusal(law, feature)
    if message is not None:
        raise ParameterError(message)


def feature_table() -> str:
    """The law x feature table of ``docs/architecture.md`` (Markdown), from :data:`LAWS`."""
    head = "| law | " + " | ".join(FEATURES) + " |"
    rule = "|---|" + "---|" * len(FEATURES)
    rows = []
    for entry in LAWS.values():
        cells = ["yes" if entry.supports(f) else "no" for f in FEATURES]
        rows.append(f"| `{entry.kind}` | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *rows])


# ---- what a law requires of a plant -------------------------------------------------------


def plant_refusal(law: str, plant: Any, requires: Any) -> str | None:
    """The one message refusing ``plant`` to the law (or law configuration) named ``law``,
    which requires the plant capabilities ``requires``
    (:data:`sdtrack.model.plants.capabilities.CAPABILITIES`); None when the plant has them all.
    The message names the law, the plant, each missing capability and how to provide it."""
    from sdtrack.model.plants.capabilities import CAPABILITIES, capabilities

    have = capabilities(plant)
    missing = [c for c in CAPABILITIES if c in requires and c not in have]
    unknown = sorted(set(requires) - set(CAPABILITIES))
    if unknown:
        raise KeyError(f"unknown plant capabilities {unknown}; capabilities: "
                       f"{tuple(CAPABILITIES)}")
    if not missing:
        return None
    what = "; ".join(f"{c!r}, {CAPABILITIES[c].description} ({CAPABILITIES[c].provide})"
                     for c in missing)
    plural = "capability" if len(missing) == 1 else "capabilities"
    return (f"{law} cannot control the plant {getattr(plant, 'name', plant)!r} "
            f"({type(plant).__name__}): it requires the plant {plural} {what}")


def require_plant(law: Any, plant: Any, requires: Any = None, label: str | None = None) -> None:
    """Raise :class:`~sdtrack.errors.ParameterError` with :func:`plant_refusal` if ``plant``
    lacks a capability ``law`` requires (default: the law's ``requires``); every law's
    ``supports`` calls this before any work."""
    message = plant_refusal(label or type(law).__name__, plant,
                            law.requires if requires is None else requires)
    if message is not None:
        raise ParameterError(message)


def traced_refusal(controller: Any, plant: Any) -> str | None:
    """Why ``controller`` has no state machine the tracer records to the end on ``plant``
    (None: it has one, or it is one): a general-method law
    (:class:`~sdtrack.laws.contract.GeneralLaw`) says which option or plant capability its
    traced form lacks (it then runs with externs)."""
    from sdtrack.laws.contract import GeneralLaw

    if isinstance(controller, GeneralLaw):
        return controller.traced_refusal(plant)
    return None


def requirement_rows() -> list[tuple[str, str, frozenset[str]]]:
    """``(law, kinds, requires)`` for every shipped law configuration: the data of
    :func:`requirements_table`, read from each law class's ``requires``."""
    from sdtrack.laws import CTHold, EstimatorPredictor
    from sdtrack.laws.flat import (
        EndpointSD,
        FlatCTHold,
        FlatEstimatorPredictor,
        LinearizingCTHold,
        QuadratureSD,
    )
    from sdtrack.laws.observer import REQUIRES as OBSERVER_REQUIRES
    from sdtrack.laws.predictive import PredictiveSD
    from sdtrack.laws.steering import SteeringSD

    return [
        ("`EstimatorPredictor`", "sd, sd_ts", EstimatorPredictor.requires),
        ("`SteeringSD`", "sd_steer", SteeringSD.requires),
        ("`PredictiveSD`", "predictive", PredictiveSD.requires),
        ("`CTHold`", "cthold", CTHold.requires),
        ("`FlatEstimatorPredictor` with externs: `AveragingSD`", "sd",
         FlatEstimatorPredictor.requires),
        ("`FlatEstimatorPredictor` traced: `EndpointSD`", "sd, sd_ts", EndpointSD.requires),
        ("`FlatEstimatorPredictor(observer=...)` traced: `EndpointSD`", "sd",
         EndpointSD.requires | OBSERVER_REQUIRES),
        ("`FlatEstimatorPredictor(nodes=N)` traced: `QuadratureSD`", "sd",
         QuadratureSD.requires),
        ("`FlatCTHold` with externs: `ArrayMapsCTHold`", "cthold", FlatCTHold.requires),
        ("`FlatCTHold` traced: `LinearizingCTHold`", "cthold", LinearizingCTHold.requires),
    ]


def requirements_table() -> str:
    """The law x plant-capability table of ``docs/architecture.md`` (Markdown): ``yes``
    where the law requires the capability, from :func:`requirement_rows`."""
    from sdtrack.model.plants.capabilities import CAPABILITIES

    head = "| law | kind | " + " | ".join(f"`{c}`" for c in CAPABILITIES) + " |"
    rule = "|---|---|" + "---|" * len(CAPABILITIES)
    rows = [f"| {law} | {kinds} | " + " | ".join("yes" if c in req else "" for c in
                                                  CAPABILITIES) + " |"
            for law, kinds, req in requirement_rows()]
    return "\n".join([head, rule, *rows])
