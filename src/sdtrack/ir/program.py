"""A closed loop as traced programs: the law's ``init`` and ``step``, the plant's hold.

:func:`trace_loop` calls the law's state machine (``init``, ``step``) and the plant's hold
step once each with a :class:`~sdtrack.ir.trace.Tracer` and keeps what it recorded. The
result depends on the *structure* of the law and the plant (which estimator, which delay,
which plant class), never on parameter values: gains, ``e^{A_d T}`` and plant parameters are
named leaves, filled in at run time. Two programs exist per law, float (plain numbers
allowed) and fixed point (every constant named and typed).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

from sdtrack.errors import ParameterError
from sdtrack.ir.externs import Extern, config_name, register
from sdtrack.ir.externs import get as get_extern
from sdtrack.ir.trace import Node, Program, TraceError, Tracer

REFERENCE_DERIVATIVES = ("z", "dz", "ddz", "dddz")


@dataclass(frozen=True)
class LoopProgram:
    """The traced law (``init`` at ``k = 0``, ``step`` after) and hold step of one loop.

    Attributes
    ----------
    init, step : Program
        Outputs: ``U_k`` (``n_inputs`` values), then the law state (``n_state`` values).
    hold : Program or None
        The plant state after holding ``u`` for ``tau`` (for a plant defined on numpy arrays
        only, one extern call of its numpy hold step). With a truth
        (:mod:`sdtrack.model.truth`) it is the truth's hold, and ``n_states`` its states.
    law_params : tuple of str
        Names of the law's runtime parameters, in the order of the parameter vector.
    plant_params : tuple of (str, float)
        The plant's runtime parameters and their values, after the law's in that vector.
    signals : tuple of str
        Every named signal of the law (overflow counters, type-table entries).
    timing_leaves : tuple of str
        The per-step timing inputs the law reads (a timestamp-aware law), a subset of
        :data:`sdtrack.run.timing.LAW_COLUMNS` in that order; empty for every other law.

    Leaf sources (``Instruction.source`` of the ``input``/``leaf`` instructions, which an
    emitter maps to its arguments): ``("y", j)`` the sampled state ``j`` (through the ADC);
    ``("rk", j, c)``/``("rk1", j, c)`` component ``c`` of ``z_d^(j)`` at ``t_k``/``t_{k+1}``
    (``j >= 4``: the law's reference preview, :attr:`n_preview`);
    ``("p", name)`` a law parameter; ``("h", name)`` a plant parameter; ``("s", j)`` the law
    state entry ``j``; ``("ti", c)`` column ``c`` of the step's timing row (through the ADC:
    signals ``timing.interval``, ``timing.remaining``, ``timing.fresh``, ``timing.delay``, see
    :mod:`sdtrack.run.timing`); in the hold step ``("x", j)``, ``("u", j)``, ``("tau",)``.
    """

    init: Program
    step: Program
    hold: Program | None
    hold_params: tuple[tuple[str, Any], ...]
    """The hold's runtime parameters and their values: a float shared by all loops, or an
    array of one value per loop (a truth's per-loop values, :func:`sdtrack.model.truth.
    perturb`)."""
    n_states: int
    n_inputs: int
    n_state: int
    law_params: tuple[str, ...]
    plant_params: tuple[tuple[str, float], ...]
    signals: tuple[str, ...]
    fixed: bool
    speed_index: int
    timing_leaves: tuple[str, ...] = ()
    position_index: tuple[int, int] = (0, 1)
    """The states that are the position, as the plant declares them (``position_states``):
    what the loop's metrics-only fold compares with the reference."""
    measure: tuple[int, ...] = ()
    """With a truth: the loop state each of the law's samples reads (``y_j = x[measure[j]]``,
    in the model's state order); empty when the loop integrates the model itself."""
    counters: tuple[str, ...] = ()
    """The status counters the program's externs count (:mod:`sdtrack.ir.externs`): rows
    ``len(signals) + j`` of the loop's counter array."""
    externs: tuple[str, ...] = ()
    """Every extern the law and the hold call (:mod:`sdtrack.ir.externs`)."""
    n_preview: int = 0
    """The values of the law's reference preview per step (``preview_width``, even): rows
    ``4 ...`` of the step's reference after the four derivatives of ``z_d`` (pairs, as
    ``("rk", 4 + i // 2, i % 2)``), read by ``p["preview"]``."""
    modules: dict = field(default_factory=dict, compare=False, repr=False)
    """The generated kernel modules of this program by flavour (filled on first use)."""

    @property
    def n_measured(self) -> int:
        """The law's samples per step: the model's states (``n_states`` without a truth)."""
        return len(self.measure) if self.measure else self.n_states

    @property
    def sample_index(self) -> tuple[int, ...]:
        """The loop state each sample reads (the identity without a truth)."""
        return self.measure if self.measure else tuple(range(self.n_states))

    @property
    def param_names(self) -> tuple[str, ...]:
        return self.law_params + tuple(name for name, _ in self.plant_params)

    @property
    def param_index(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.param_names)}

    @property
    def signal_index(self) -> dict[str, int]:
        return {s: i for i, s in enumerate(self.signals)}

    @property
    def counter_index(self) -> dict[str, int]:
        """Status counter -> its row in the loop's counter array (after the signals')."""
        return {c: len(self.signals) + j for j, c in enumerate(self.counters)}



def _references(tr: Tracer, kind: str) -> tuple:
    return tuple(
        tuple(tr.leaf(f"reference.{d}.{c + 1}", (kind, j, c)) for c in range(2))
        for j, d in enumerate(REFERENCE_DERIVATIVES)
    )


def _inputs(tr: Tracer, plant: Any, law_params: tuple[str, ...],
            timing_leaves: tuple[str, ...] = (), n_preview: int = 0) -> tuple:
    from sdtrack.ir.columns import COLUMNS

    y = tuple(tr.sample(f"measurement.{s}", ("y", j)) for j, s in enumerate(plant.state_names))
    p = {name: tr.leaf(name, ("p", name)) for name in law_params}
    for name in timing_leaves:  # per-step inputs, read by p["timing.<name>"]
        p[f"timing.{name}"] = tr.sample(f"timing.{name}", ("ti", COLUMNS.index(name)))
    if n_preview:  # the step's reference preview, rows after z_d''': p["preview"]
        p["preview"] = tuple(tr.leaf(f"reference.preview.{i}", ("rk", 4 + i // 2, i % 2))
                             for i in range(n_preview))
    return y, _references(tr, "rk"), _references(tr, "rk1"), p


def _outputs(tr: Tracer, plant: Any, u: Any, state: Any, fixed: bool, what: str) -> Program:
    u, state = tuple(u), tuple(state)
    if len(u) != plant.n_inputs or not all(isinstance(o, Node) for o in (*u, *state)):
        raise TraceError(f"the law's {what} must return (u, state): {plant.n_inputs} traced "
                         "inputs and a tuple of traced state values")
    ins = tr.program.instructions
    if fixed:
        names = [ins[o.id].signal if ins[o.id].op in ("cast", "leaf") else None for o in u]
        if names != list(plant.input_names):
            raise TraceError(f"the outputs of a fixed-point law must be cast to the input "
                             f"signals {list(plant.input_names)}, got {names}")
        for o in state:
            if ins[o.id].op not in ("cast", "adc", "leaf"):
                raise TraceError("every state value of a fixed-point law must be a named "
                                 "signal (a cast, a measurement or a parameter)")
    tr.program.outputs = tuple(o.id for o in (*u, *state))
    return tr.program


def _state_signal(program: Program, node: int, j: int) -> str:
    return program.instructions[node].signal or f"state.{j}"


def hold_extern(plant: Any) -> Extern:
    """The hold step of a plant defined on numpy arrays only, as an extern: its
    ``hold_step()`` on the batch (no C form)."""
    n, p = plant.n_states, plant.n_inputs
    step = plant.hold_step()

    def numpy(*args):
        return tuple(step(args[:n], args[n:n + p], args[n + p]))

    return register(Extern(config_name("plant.hold", plant), n + p + 1, n, numpy,
                           title=f"the hold step of the plant {getattr(plant, 'name', '?')!r} "
                                 "on numpy arrays",
                           why_no_c="the plant's dynamics are defined on numpy arrays only "
                                    "(write vector_field(xp) or zoh_step(xp) against xp)"))


def trace_hold(plant: Any, unrolled: bool = False
               ) -> tuple[Program | None, tuple[tuple[str, float], ...]]:
    """The plant's hold step ``x(tau) = step(x, u, tau)`` as a float program and its plant
    parameters: traced, or for a plant whose dynamics are defined on numpy arrays only one
    call of its numpy hold step (:func:`hold_extern`). With ``unrolled`` a hold that takes
    the option (a truth's, :meth:`sdtrack.model.truth.Perturbed.hold`) writes its RK4 steps
    out one after another instead of one loop (for comparisons and benchmarks)."""
    tr = Tracer(literals=True)
    try:
        takes = unrolled and "unrolled" in inspect.signature(plant.hold).parameters
        step = plant.hold(tr, unrolled=True) if takes else plant.hold(tr)
    except ParameterError:  # dynamics defined on numpy arrays only
        name = hold_extern(plant).name

        def step(x, u, tau):
            return tr.call(name, *x, *u, tau)
    x = tuple(tr.leaf(None, ("x", j)) for j in range(plant.n_states))
    u = tuple(tr.leaf(None, ("u", j)) for j in range(plant.n_inputs))
    out = step(x, u, tr.leaf(None, ("tau",)))
    tr.program.outputs = tuple(o.id for o in out)
    return tr.program, tuple(sorted(tr.parameters.items()))


_TRACED: dict[tuple, LoopProgram] = {}


def trace_loop(controller: Any, plant: Any, fixed: bool, truth: Any = None) -> LoopProgram:
    """Trace ``controller`` on ``plant`` (its model), the loop integrating ``truth`` (a
    :class:`~sdtrack.model.truth.Truth`) if given, else ``plant``.

    Memoized by the law's class and ``structure`` and by the plant, a frozen dataclass
    compared by value (its class and every field): two plants that differ in a parameter
    are traced apart, and give the same program text when the parameter is a runtime
    leaf, hence the same compiled kernel. A plant that is not a frozen dataclass could change
    after tracing, so it is traced anew at every call (the kernel is still shared).
    """
    skeleton, values = _truth_values(truth)
    if not _frozen(plant) or (truth is not None and not _frozen(getattr(truth.plant, "base",
                                                                         truth.plant))):
        hit = _trace(controller, plant, fixed, skeleton)
    else:
        key = (type(controller), controller.structure, type(plant), plant, fixed, skeleton)
        hit = _TRACED.get(key)
        if hit is None:
            hit = _TRACED[key] = _trace(controller, plant, fixed, skeleton)
    if values:  # the truth's parameters are runtime leaves: the same program, its values
        from dataclasses import replace  # (a float, or an array of one per loop)

        hit = replace(hit, hold_params=tuple((n, values.get(n, v)) for n, v in hit.hold_params))
    return hit


_TRUTH_HOLDS: dict[Any, tuple[Program, tuple[tuple[str, Any], ...]]] = {}


def trace_truth_hold(truth: Any) -> tuple[Program, tuple[tuple[str, Any], ...]]:
    """A truth's hold step (:func:`trace_hold` of its plant) and its runtime parameters with
    this truth's values (a float shared by all loops, or an array of one per loop), for a
    law that is not traced but runs in the one loop on a truth (the predictive law). Traced
    once per truth structure, as :func:`trace_loop` does."""
    skeleton, values = _truth_values(truth)
    keep = _frozen(getattr(skeleton.plant, "base", skeleton.plant))
    try:
        hit = _TRUTH_HOLDS.get(skeleton) if keep else None
    except TypeError:  # a truth that cannot be hashed: traced anew
        hit, keep = None, False
    if hit is None:
        hit = trace_hold(skeleton.plant)
        if keep:  # a truth that could change after tracing is traced anew at every call
            _TRUTH_HOLDS[skeleton] = hit
    hold, params = hit
    return hold, tuple((n, values.get(n, v)) for n, v in params)


def _truth_values(truth: Any) -> tuple[Any, dict[str, float]]:
    """A truth whose runtime parameter values are set aside (its plant's ``skeleton()``,
    :meth:`sdtrack.model.truth.Perturbed.skeleton`), with the values by leaf name: truths
    that differ only in those values trace to one program (a sweep that draws them per loop
    traces once)."""
    from dataclasses import replace

    skeleton = getattr(getattr(truth, "plant", None), "skeleton", None)
    if skeleton is None:
        return truth, {}
    plant, values = skeleton()
    return replace(truth, plant=plant), values


def _frozen(plant: Any) -> bool:
    """A plant compared and hashed by all it holds: a frozen dataclass declared on its own
    class (a subclass that only inherits the decorator may hold undeclared attributes)."""
    cls = type(plant)
    params = cls.__dict__.get("__dataclass_params__")
    if params is None or not params.frozen or "__dataclass_fields__" not in cls.__dict__:
        return False
    if set(vars(plant)) - set(cls.__dataclass_fields__):
        return False
    try:
        hash(plant)
    except TypeError:
        return False
    return True


def _timing_leaves(controller: Any) -> tuple[str, ...]:
    from sdtrack.ir.columns import LAW_COLUMNS

    wanted = tuple(getattr(controller, "timing_inputs", ()))
    unknown = [w for w in wanted if w not in LAW_COLUMNS]
    if unknown:
        raise TraceError(f"unknown timing inputs {unknown}; a law may read {list(LAW_COLUMNS)}")
    return tuple(c for c in LAW_COLUMNS if c in wanted)


def _preview_width(controller: Any) -> int:
    """How many values of reference preview the law reads per step (``preview_width``: the
    columns of :meth:`preview_rows`; 0 for every law that reads ``z_d^(j)`` at ``t_k`` and
    ``t_{k+1}`` only)."""
    width = getattr(controller, "preview_width", 0)
    if isinstance(width, bool) or not isinstance(width, int) or width < 0 or width % 2:
        raise TraceError(f"a law's preview_width must be an even integer >= 0 (pairs), got "
                         f"{width!r}")
    return width


def _trace(controller: Any, plant: Any, fixed: bool, truth: Any = None) -> LoopProgram:
    law_params = tuple(controller.param_names)
    timing_leaves = _timing_leaves(controller)
    n_preview = _preview_width(controller)
    if fixed and n_preview:
        raise TraceError("a law that previews its reference (preview_width) runs in float64: "
                         "fixed point types z_d and its three derivatives only")
    tr = Tracer(literals=not fixed)
    y, rk, rk1, p = _inputs(tr, plant, law_params, timing_leaves, n_preview)
    u, state = controller.init(tr, plant, y, rk, rk1, p)
    init = _outputs(tr, plant, u, state, fixed, "init")
    n_state = len(init.outputs) - plant.n_inputs
    state_signals = [_state_signal(init, o, j)
                     for j, o in enumerate(init.outputs[plant.n_inputs:])]
    parameters = dict(tr.parameters)

    tr = Tracer(literals=not fixed)
    y, rk, rk1, p = _inputs(tr, plant, law_params, timing_leaves, n_preview)
    s = tuple(tr.leaf(sig, ("s", j)) for j, sig in enumerate(state_signals))
    u, state = controller.step(tr, plant, s, y, rk, rk1, p)
    step = _outputs(tr, plant, u, state, fixed, "step")
    got = [_state_signal(step, o, j) for j, o in enumerate(step.outputs[plant.n_inputs:])]
    if got != state_signals:
        raise TraceError(f"the law's step must return a state of the same signals as its init: "
                         f"{state_signals}, got {got}")
    parameters.update(tr.parameters)

    signals = {f"measurement.{s}" for s in plant.state_names}
    for prog in (init, step):
        signals |= prog.signals()
    loop_plant = plant if truth is None else truth.plant
    hold, hold_params = trace_hold(loop_plant)
    measure = () if truth is None else truth.indices(plant)
    counters: list[str] = []
    externs: list[str] = []
    for prog in (init, step, hold):
        for name in prog.externs():
            externs += [name] if name not in externs else []
            counters += [c for c in get_extern(name).counters
                         if c not in counters and prog is not hold]
    return LoopProgram(init, step, hold, hold_params, loop_plant.n_states, plant.n_inputs,
                       n_state, law_params, tuple(sorted(parameters.items())),
                       tuple(sorted(signals)), fixed, int(loop_plant.speed_index),
                       timing_leaves, tuple(int(i) for i in loop_plant.position_states),
                       measure, tuple(counters), tuple(externs), n_preview)
