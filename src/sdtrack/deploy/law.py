"""``sdtrack_law.h`` and ``sdtrack_law.c`` for one law, plant, period and arithmetic.

The C is written from the program the simulation runs (:func:`sdtrack.ir.program.trace_loop`
of the engine's law), by :mod:`sdtrack.ir.emit_c`. The API (``docs/codegen.md``)::

    #define SDTRACK_NX, SDTRACK_NU, SDTRACK_NZ, SDTRACK_NDER
    typedef struct { ... } sdtrack_state;      /* U_{k-1}, y_{k-1}, delay line, counters */
    void sdtrack_init(sdtrack_state *s);
    void sdtrack_step_f64(sdtrack_state *s, const double y[SDTRACK_NX],
                          const double ref[2][SDTRACK_NDER][SDTRACK_NZ], double u[SDTRACK_NU]);

and, in fixed point, the integer-only ``sdtrack_step`` on raw values (``sdtrack_raw``), which
``sdtrack_step_f64`` calls after quantizing ``y`` as the simulation's ADC does and ``ref`` as
:func:`~sdtrack.fixed.fixed.quantize_inputs` does (same rounding, same saturation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack import __version__
from sdtrack.engine import codegen
from sdtrack.errors import ParameterError
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.fixed.fixedtypes import (
    NumericType,
    float_to_raw,
    overflow_code,
    rounding_code,
)
from sdtrack.fixed.intops import (
    ANGLE_FRAC,
    ATAN_TABLE,
    CORDIC_GAIN_INV,
    HALF_PI_A,
    PI_A,
    TRIG_FRAC,
    TWO_PI_A,
)
from sdtrack.ir.emit_c import (
    OVERFLOW_C,
    ROUNDING_C,
    Context,
    c_double,
    emit_body,
    extern_sources,
    identifier,
    storage_type,
    wrap_angle_source,
)
from sdtrack.ir.program import REFERENCE_DERIVATIVES, LoopProgram, trace_loop
from sdtrack.ir.trace import Program, TraceError
from sdtrack.laws.contract import DigitalController, GeneralLaw

ADC_LIMIT = 4.0e18  # the ADC's clip before the int64 conversion (intops.adc)
REFERENCE_LIMIT = 2.0**62  # float_to_raw's clip
N_FLAT = 2  # flat outputs of the shipped plants and reference (z in R^2)


@dataclass(frozen=True)
class CLaw:
    """Generated C for one law: the header, the source and a README, with what they hold.

    Attributes
    ----------
    header, source, readme : str
        ``sdtrack_law.h``, ``sdtrack_law.c``, ``README.md``.
    fixed : bool
        Integer-only fixed point (True) or floating point.
    real : str
        ``double`` or ``float`` (floating point).
    n_states, n_inputs, n_der : int
        ``SDTRACK_NX``, ``SDTRACK_NU``, ``SDTRACK_NDER``.
    signals : tuple of str
        The overflow counters' signals, in ``sdtrack_state.overflows`` order (fixed point).
    input_types : tuple of NumericType or None
        The raw format of each output ``u_j`` (fixed point).
    measurement_types : tuple
        The raw format of each sample ``y_j`` (fixed point).
    reference_types : dict
        ``(j, m) -> NumericType`` of ``ref[.][j][m]`` (fixed point; absent: ignored).
    """

    header: str
    source: str
    readme: str
    fixed: bool
    real: str
    n_states: int
    n_inputs: int
    n_der: int
    signals: tuple[str, ...] = ()
    input_types: tuple[NumericType, ...] = ()
    measurement_types: tuple[NumericType, ...] = ()
    reference_types: dict = field(default_factory=dict)
    law_name: str = ""
    adc: tuple[str, ...] = ()
    """Fixed point: the C statements ``yr[j] = ADC(y[j])`` (for drivers of the raw step)."""
    timing_leaves: tuple[str, ...] = ()
    """The timestamps a timestamp-aware law reads (``sdtrack_set_timestamps``)."""

    def write(self, folder: Path) -> list[Path]:
        """Write the three files into ``folder`` (which must exist); returns their paths."""
        return write_law(folder, self.header, self.source, self.readme)


def write_law(folder: Path, header: str, source: str, readme: str) -> list[Path]:
    """``sdtrack_law.h``, ``sdtrack_law.c`` and ``README.md`` into ``folder`` (which must
    exist), for every generated law; returns their paths."""
    out = []
    for name, text in (("sdtrack_law.h", header), ("sdtrack_law.c", source),
                       ("README.md", readme)):
        path = Path(folder) / name
        path.write_text(text, encoding="utf-8")
        out.append(path)
    return out


def _runtime(name: str) -> str:
    return resources.files("sdtrack.deploy").joinpath("c", name).read_text(encoding="utf-8")


def engine_law(controller: Any, plant: Any) -> DigitalController:
    """The traced law the simulation runs for ``controller`` on ``plant``, or a clear error
    when there is none (a general law on a plant whose maps are numpy-only)."""
    from sdtrack.laws.registry import traced_refusal

    controller.supports(plant)
    traced = getattr(controller, "traced", None)
    law = traced(plant) if traced is not None else controller
    why = traced_refusal(controller, plant) if law is None else None
    if why is not None:
        raise TraceError(f"{type(controller).__name__} on the plant "
                         f"{getattr(plant, 'name', plant)!r} is not a traced law, so no C can "
                         f"be generated for it: {why}")
    if law is None or isinstance(law, GeneralLaw) or not isinstance(law, DigitalController):
        raise TraceError(
            f"{type(controller).__name__} on the plant {getattr(plant, 'name', plant)!r} is "
            "not a traced law (it runs as its own kernel or on numpy arrays), so no C can be "
            "generated for it; the tracer "
            "covers the paper's laws on the unicycle and the general laws on plants with "
            "x_a' = u and flatness maps written against xp (e.g. the car), and with a "
            "diagonal g1 given a fixed rule, nodes = N (the curvature unicycle)")
    return law


def _scalar_params(law: DigitalController, period: float, lp: LoopProgram) -> dict[str, float]:
    values: dict[str, float] = {}
    for name, value in law.params(period).items():
        arr = np.asarray(value, dtype=float)
        if arr.size != 1:
            raise ParameterError(
                f"code generation needs one set of gains: parameter {name!r} has shape "
                f"{arr.shape}; give scalar gains")
        values[name] = float(arr.reshape(()))
    values.update(dict(lp.plant_params))
    return values


def _state_signals(lp: LoopProgram) -> list[str]:
    ins = lp.init.instructions
    return [ins[o].signal or f"state.{j}"
            for j, o in enumerate(lp.init.outputs[lp.n_inputs:])]


def _reference_slots(programs: tuple[Program, ...]) -> set[tuple[int, int]]:
    """``(j, m)`` of every reference sample the programs read."""
    out = set()
    for prog in programs:
        for i in prog.reachable():
            inst = prog.instructions[i]
            if inst.op == "leaf" and inst.source and inst.source[0] in ("rk", "rk1"):
                out.add((inst.source[1], inst.source[2]))
    return out


def _adc_signals(prog: Program) -> set[str]:
    return {prog.instructions[i].signal for i in prog.reachable()
            if prog.instructions[i].op == "adc"}


def cordic_source(n: int) -> list[str]:
    """The CORDIC constants for ``n`` iterations and the CORDIC primitives (C lines)."""
    table = ", ".join(str(int(v)) for v in ATAN_TABLE[:n])
    return [
        f"#define SD_ANGLE_FRAC {ANGLE_FRAC}",
        f"#define SD_TRIG_FRAC {TRIG_FRAC}",
        f"#define SD_CORDIC_N {n}",
        f"#define SD_PI_A ((int64_t){PI_A})",
        f"#define SD_HALF_PI_A ((int64_t){HALF_PI_A})",
        f"#define SD_TWO_PI_A ((int64_t){TWO_PI_A})",
        f"#define SD_CORDIC_GAIN_INV ((int64_t){int(CORDIC_GAIN_INV[n])})",
        "/* round(atan(2^-i) 2^SD_ANGLE_FRAC) */",
        f"static const int32_t SD_ATAN[SD_CORDIC_N] = {{{table}}};",
        "",
        _runtime("cordic_runtime.c"),
    ]


def runtime_source(name: str) -> str:
    """A packaged C runtime file (``fixed_runtime.c``, ``cordic_runtime.c``,
    ``quantize_runtime.c``)."""
    return _runtime(name)


def _pow2(e: int) -> str:
    return f"0x1p{e}"


def generate(controller: Any, plant: Any, period: float, arithmetic: FixedPoint | None = None,
             *, float32: bool = False, title: str = "", reference: Any = None,
             runtime_parameters: bool = False) -> CLaw:
    """The C of ``controller`` on ``plant`` at ``period`` in ``arithmetic``.

    Parameters
    ----------
    controller : DigitalController
        A law the tracer covers (the simulation's engine law for ``plant``).
    plant : FlatSystem
    period : float
        The sample period ``T`` (s): the gains' ``e^{A_d T}`` and ``1/T`` are constants of
        the generated code.
    arithmetic : FixedPoint, optional
        Integer-only fixed point with this type table; None: floating point.
    float32 : bool
        Floating point in ``float`` instead of ``double`` (not with ``arithmetic``).
    title : str
        A line for the files' comments (e.g. the scenario's name).
    reference : Sinusoid or Circle, optional
        Also generate this reference in the law's arithmetic (``sdtrack_reference``,
        ``sdtrack_step_at``; :mod:`sdtrack.deploy.reference`).
    runtime_parameters : bool
        Read the law's and the plant's parameters from ``sdtrack_state.par`` (raw in fixed
        point, in the order of the traced program's ``param_names``) instead of writing them
        as literals: the form the C engine (:mod:`sdtrack.engine.c_kernel`) runs batches
        of loops with different gains in.

    Raises
    ------
    TraceError
        If the law is not traced, or the type table leaves a signal without a type.
    ParameterError
        If the gains are not scalar.
    """
    from sdtrack.laws.registry import require

    require(controller, "codegen")
    fixed = arithmetic is not None
    if fixed:
        require(controller, "fixed")
    from sdtrack.laws.predictive import PredictiveSD

    if isinstance(controller, PredictiveSD):  # its solver's C text and its traced estimate
        from sdtrack.deploy.predictive import generate_predictive

        controller.supports(plant)  # the unicycle (25): the solver predicts with its ZOH
        if reference is not None:
            raise ParameterError("--with-reference (reference=...): the predictive law "
                                 "takes its reference preview from the caller at each step; "
                                 "generate it without the reference")
        if runtime_parameters:
            raise ParameterError("runtime_parameters=True: the predictive law's constants are "
                                 "written into its C; give runtime_parameters=False")
        return generate_predictive(controller, period, float32=float32, title=title)
    if fixed and float32:
        raise ParameterError("float32 applies to floating-point laws, not to fixed point")
    law = engine_law(controller, plant)
    lp = trace_loop(law, plant, fixed=fixed)
    if lp.n_preview:
        raise ParameterError(f"{type(controller).__name__} previews its reference "
                             "(preview_width): the generated step's API carries z_d and its "
                             "derivatives at t_k and t_(k+1) only")
    values = {} if runtime_parameters else _scalar_params(law, period, lp)
    n, p = lp.n_states, lp.n_inputs
    refs = _reference_slots((lp.init, lp.step))
    n_der = max((j for j, _ in refs), default=0) + 1
    states = _state_signals(lp)
    names = Context(read=str, parameter=str, table=None, equation=str)
    fields = [names.unique(identifier(sig)) for sig in states]
    real = "float" if float32 else "double"
    table = None
    if fixed:
        table = arithmetic.table
        try:
            table.check_signals(lp.signals)
        except Exception as err:
            raise TraceError(str(err)) from None
    if reference is not None:
        from sdtrack.deploy.reference import sinusoid_parameters

        sinusoid_parameters(reference)  # refuses a reference with no board implementation
    gen = _Generator(law, plant, lp, values, table, arithmetic, real, states, fields, refs,
                     n_der, period, title, reference, runtime_parameters)
    header, source = gen.header(), gen.source()
    meas = tuple(table[f"measurement.{s}"] for s in plant.state_names) if fixed else ()
    inputs = tuple(table[s] for s in gen.input_signals) if fixed else ()
    rtypes = ({(j, m): table[f"reference.{REFERENCE_DERIVATIVES[j]}.{m + 1}"]
               for j, m in refs} if fixed else {})
    claw = CLaw(header, source, "", fixed, real, n, p, n_der, tuple(lp.signals), inputs, meas,
                rtypes, type(controller).__name__,
                tuple(gen.adc_lines()) if fixed else (), tuple(lp.timing_leaves))
    from sdtrack.deploy.readme import readme_text

    return CLaw(**{**claw.__dict__, "readme": readme_text(claw, plant, period, title, gen)})


class _Generator:
    def __init__(self, law, plant, lp, values, table, fx, real, states, fields, refs, n_der,
                 period, title, reference=None, runtime_parameters=False) -> None:
        self.law, self.plant, self.lp = law, plant, lp
        self.reference = reference
        self.runtime = runtime_parameters
        self.values, self.table, self.fx, self.real = values, table, fx, real
        self.states, self.fields, self.refs, self.n_der = states, fields, refs, n_der
        self.period, self.title = period, title
        self.fixed = table is not None
        self.notes: list[str] = []
        self.saturated: set[int] = set()  # counter slots of parameters that do not fit
        from sdtrack.ir.columns import COLUMNS

        self.timing_columns = [COLUMNS.index(name) for name in lp.timing_leaves]
        ins = lp.init.instructions
        self.input_signals = tuple(ins[o].signal for o in lp.init.outputs[:lp.n_inputs])
        if self.fixed:
            self.lay_init, self.lay_step = codegen.layouts(lp, table, fx.cordic_iterations)
        else:
            self.lay_init = self.lay_step = None

    # -- pieces
    def state_type(self, sig: str) -> str:
        return storage_type(self.table[sig]) if self.fixed else self.real

    def raw_type(self) -> str:
        wide = any(t.word_length > 31 and not t.signed for t in self.table.types.values())
        return "int64_t" if wide else "int32_t"

    def parameter(self, name: str) -> str:
        if self.runtime:
            ctype = storage_type(self.table[name]) if self.fixed else self.real
            return f"({ctype})s->par[{self.lp.param_index[name]}]"
        v = self.values[name]
        if not self.fixed:
            return c_double(v, self.real == "float")
        raw, flag = float_to_raw(v, self.table[name])
        if bool(np.asarray(flag)):
            self.notes.append(f"parameter {name} = {v!r} does not fit "
                              f"{self.table[name].describe()}: saturated as in the simulation, "
                              "and counted once by sdtrack_init")
            self.saturated.add(self.lp.signal_index[name])
        return str(int(raw))

    def read(self, source: tuple) -> str:
        kind, *idx = source
        if kind == "y":
            return f"y[{idx[0]}]"
        if kind in ("rk", "rk1"):
            return f"ref[{0 if kind == 'rk' else 1}][{idx[0]}][{idx[1]}]"
        if kind == "s":
            return f"s->{self.fields[idx[0]]}"
        if kind == "ti":  # a timestamp, set by sdtrack_set_timestamps before the step
            return f"s->ti[{self.timing_columns.index(idx[0])}]"
        raise TraceError(f"the C emitter cannot read the input {source!r}")

    def context(self) -> Context:
        return Context(read=self.read, parameter=self.parameter,
                       table=self.table,
                       equation=lambda sig: self.law.signal_equation(sig, self.plant),
                       real=self.real)

    def function(self, prog: Program, name: str, layout: Any) -> list[str]:
        el = "sdtrack_raw" if self.fixed else self.real
        lines = [f"static void {name}(sdtrack_state *s, const {el} y[SDTRACK_NX],",
                 f"        const {el} ref[2][SDTRACK_NDER][SDTRACK_NZ], {el} u[SDTRACK_NU])",
                 "{",
                 "    (void)y;",
                 "    (void)ref;",
                 "    (void)s;"]
        body, outs = emit_body(prog, self.context(), layout)
        lines += body
        p = self.lp.n_inputs
        lines.append("    /* U_k, held on [t_k, t_{k+1}) */")
        for j in range(p):
            lines.append(f"    u[{j}] = ({el}){outs[j]};")
        lines.append("    /* the state for the next period */")
        for j, f in enumerate(self.fields):
            lines.append(f"    s->{f} = ({self.state_type(self.states[j])}){outs[p + j]};")
        lines.append("}")
        return lines

    def header(self) -> str:
        lp, plant = self.lp, self.plant
        kind = (f"fixed point, {self.fx.name}, integer-only" if self.fixed
                else f"floating point ({self.real})")
        lines = [
            "/* sdtrack_law.h: generated by sdtrack " + __version__ + ". Do not edit.",
            f" * Law: {self.law_description()} on the plant {plant.name}, "
            f"T = {self.period:g} s, {kind}.",
        ]
        if self.title:
            lines.append(f" * Scenario: {self.title}.")
        lines += [
            " * At every sampling instant t_k = k T call sdtrack_step_f64 (or, in fixed point,",
            " * sdtrack_step on raw values) with the sample y_k and the reference samples at",
            " * t_k and t_{k+1}; apply the returned U_k until t_{k+1}. See README.md.",
            " */",
            "#ifndef SDTRACK_LAW_H",
            "#define SDTRACK_LAW_H",
            "",
            "#include <stdint.h>",
            "",
            f"#define SDTRACK_NX {lp.n_states}   /* plant state dimension: "
            f"{', '.join(plant.state_names)} */",
            f"#define SDTRACK_NU {lp.n_inputs}   /* inputs: {', '.join(plant.input_names)} */",
            f"#define SDTRACK_NZ {N_FLAT}   /* flat outputs */",
            f"#define SDTRACK_NDER {self.n_der} /* derivatives of z_d per instant, z_d included */",
            f"#define SDTRACK_PERIOD {c_double(self.period)} /* s */",
            f"#define SDTRACK_FIXED_POINT {int(self.fixed)}",
        ]
        if lp.timing_leaves:
            lines.append(f"#define SDTRACK_NTI {len(lp.timing_leaves)} /* timestamps: "
                         f"{', '.join(lp.timing_leaves)} (docs/timing.md) */")
        if self.fixed:
            lines += [f"#define SDTRACK_NSIGNALS {len(lp.signals)}",
                      "",
                      "/* A raw fixed-point value: see README.md for each signal's format. */",
                      f"typedef {self.raw_type()} sdtrack_raw;"]
        lines += ["", "/* Everything the law remembers between two sampling instants. */",
                  "typedef struct {",
                  "    int32_t started; /* 0 until the first sample (k = 0) is taken */"]
        for sig, f in zip(self.states, self.fields, strict=True):
            t = f", {self.table[sig].describe()}" if self.fixed else ""
            lines.append(f"    {self.state_type(sig)} {f}; /* {sig}{t} */")
        if self.fixed:
            lines.append("    uint32_t overflows[SDTRACK_NSIGNALS]; /* saturations/wraps per "
                         "signal, as the simulation counts them */")
        if self.runtime:
            el = "sdtrack_raw" if self.fixed else self.real
            lines.append(f"    {el} par[{max(len(lp.param_names), 1)}]; /* the parameters "
                         f"{', '.join(lp.param_names)}, set before the first step */")
        if lp.timing_leaves:
            el = "sdtrack_raw" if self.fixed else self.real
            lines.append(f"    {el} ti[SDTRACK_NTI]; /* the board's timestamps of this step: "
                         f"{', '.join(lp.timing_leaves)} */")
        lines += ["} sdtrack_state;", "",
                  "/* Start (or restart) the law: the next call is the sample k = 0. */",
                  "void sdtrack_init(sdtrack_state *s);", ""]
        if self.fixed:
            lines += [
                "/* Sampling instant k on raw values (integer-only): y[j] in the type of",
                " * measurement.<x_j>, ref[i][j][m] in the type of reference.<j-th derivative>.",
                " * <m+1> at t_{k+i}; writes U_k raw in the types of the inputs. */",
                "void sdtrack_step(sdtrack_state *s, const sdtrack_raw y[SDTRACK_NX],",
                "                  const sdtrack_raw ref[2][SDTRACK_NDER][SDTRACK_NZ],",
                "                  sdtrack_raw u[SDTRACK_NU]);",
                "",
                "#ifndef SDTRACK_NO_NAMES /* -DSDTRACK_NO_NAMES saves their flash */",
                "/* The signal of each overflow counter. */",
                "extern const char *const sdtrack_signal_names[SDTRACK_NSIGNALS];",
                "#endif",
                "",
                "#ifndef SDTRACK_NO_F64",
            ]
        if self.fixed:
            lines += [
                "/* The first half of sdtrack_step_f64: y and ref into the raw yr and rr of",
                "   sdtrack_step, as the simulation's ADC and reference quantizer do. */",
                "void sdtrack_quantize(sdtrack_state *s, const double y[SDTRACK_NX],",
                "                      const double ref[2][SDTRACK_NDER][SDTRACK_NZ],",
                "                      sdtrack_raw yr[SDTRACK_NX],",
                "                      sdtrack_raw rr[2][SDTRACK_NDER][SDTRACK_NZ]);",
                "",
            ]
        lines += [
            "/* Sampling instant k: y = the sample y_k (as the board's ADC delivers it);",
            "   ref[0] = (z_d, z_d', ...) at t_k and ref[1] at t_{k+1}, each ref[i][j][m] = j-th",
            "   derivative of flat output m. Writes U_k, to be held on [t_k, t_{k+1}). */",
            "void sdtrack_step_f64(sdtrack_state *s, const double y[SDTRACK_NX],",
            "                      const double ref[2][SDTRACK_NDER][SDTRACK_NZ], "
            "double u[SDTRACK_NU]);",
        ]
        if self.fixed:
            lines.append("#endif")
        if lp.timing_leaves:
            lines += [
                "",
                "/* A timestamp-aware law: before each step, the board's measurements of this",
                f"   step ({', '.join(lp.timing_leaves)}; seconds, fresh = 1 or 0 for a lost",
                "   sample, see docs/timing.md). */",
                "void sdtrack_set_timestamps(sdtrack_state *s, const double ti[SDTRACK_NTI]);",
            ]
            if self.fixed:
                lines += ["/* ... or raw, in the types of timing.<name> (no SDTRACK_NO_F64 "
                          "needed). */",
                          "void sdtrack_set_timestamps_raw(sdtrack_state *s, const sdtrack_raw "
                          "ti[SDTRACK_NTI]);"]
        if self.reference is not None:
            el = "sdtrack_raw" if self.fixed else "double"
            y_el = "sdtrack_raw" if self.fixed else "double"
            lines += [
                "",
                "/* The shipped reference in the law's arithmetic: z_d^(j)(t_k), t_k = k T,",
                "   ref[j][m] = j-th derivative of flat output m (see README.md). */",
                f"void sdtrack_reference(uint32_t k, {el} ref[SDTRACK_NDER][SDTRACK_NZ]);",
                "",
                "/* Sampling instant k on the law's own reference (the paper's experiment",
                "   stand-alone): sdtrack_reference at k and k + 1, then the step. */",
                f"void sdtrack_step_at(sdtrack_state *s, uint32_t k, const {y_el} "
                f"y[SDTRACK_NX], {el} u[SDTRACK_NU]);",
            ]
        lines += ["", "#endif /* SDTRACK_LAW_H */", ""]
        return "\n".join(lines)

    def law_description(self) -> str:
        if type(self.law).__repr__ is not object.__repr__:
            try:
                return repr(self.law)
            except AttributeError:  # a traced law that inherits a repr of fields it lacks
                pass
        return type(self.law).__name__

    def source(self) -> str:
        lp = self.lp
        lines = ["/* sdtrack_law.c: generated by sdtrack " + __version__ + ". Do not edit.",
                 f" * {self.law_description()} on {self.plant.name}, T = {self.period:g} s.",
                 " * C99, no heap, no recursion, no global mutable state.", " */",
                 '#include "sdtrack_law.h"', ""]
        if self.fixed:
            # The runtime holds every primitive; a law uses some. gcc does not warn of an
            # unused static inline function, clang (-Wunused-function) does, and -Werror
            # builds of the deliverable must pass with either.
            lines += ["#if defined(__clang__)", "#pragma clang diagnostic push",
                      '#pragma clang diagnostic ignored "-Wunused-function"', "#endif",
                      _runtime("fixed_runtime.c"), *self.cordic_lines(),
                      "#if defined(__clang__)", "#pragma clang diagnostic pop", "#endif", ""]
        else:
            lines += self.float_runtime()
        init = self.function(lp.init, "law_init", self.lay_init)
        step = self.function(lp.step, "law_step", self.lay_step)
        if self.notes:
            lines += ["/* Notes:", *(f" * - {n}" for n in sorted(set(self.notes))), " */", ""]
        lines += ["/* k = 0: the first sample. */", *init, "",
                  "/* k >= 1. */", *step, ""]
        lines += self.init_function()
        if self.fixed:
            lines += self.fixed_api()
        else:
            lines += self.float_api()
        if self.reference is not None:
            lines += ["", *self.reference_api()]
        if lp.timing_leaves:
            lines += ["", *self.timestamps_api()]
        return "\n".join(lines) + "\n"

    def timestamps_api(self) -> list[str]:
        """``sdtrack_set_timestamps``: the step's timing inputs into the state (in fixed point
        through the ADC of their ``timing.<name>`` types, counted as the simulation counts)."""
        lp = self.lp
        lines = ["void sdtrack_set_timestamps(sdtrack_state *s, const double ti[SDTRACK_NTI])",
                 "{"]
        if not self.fixed:
            lines += [f"    s->ti[{j}] = ({self.real})ti[{j}]; /* timing.{name} */"
                      for j, name in enumerate(lp.timing_leaves)]
            return [*lines, "}"]
        raw = ["void sdtrack_set_timestamps_raw(sdtrack_state *s, const sdtrack_raw "
               "ti[SDTRACK_NTI])",
               "{",
               *(f"    s->ti[{j}] = ti[{j}]; /* timing.{name}, "
                 f"{self.table['timing.' + name].describe()} */"
                 for j, name in enumerate(lp.timing_leaves)),
               "}", "", "#ifndef SDTRACK_NO_F64"]
        lines = raw + lines
        index = lp.signal_index
        in_init, in_step = _adc_signals(lp.init), _adc_signals(lp.step)
        lines += ["    uint32_t ignored = 0u;", "    const int first = s->started == 0;"]
        for j, name in enumerate(lp.timing_leaves):
            sig = f"timing.{name}"
            t = self.table[sig]
            slot = f"&s->overflows[{index[sig]}]"
            if (sig in in_init) == (sig in in_step):
                cnt = slot if sig in in_init else "&ignored"
            else:
                cnt = f"first ? {slot} : &ignored" if sig in in_init else \
                    f"first ? &ignored : {slot}"
            lines.append(f"    s->ti[{j}] = (sdtrack_raw)sd_quantize(ti[{j}], "
                         f"{_pow2(t.fraction_length)}, {self.quant(t)}, {c_double(ADC_LIMIT)}, "
                         f"{cnt}); /* {sig}, {t.describe()} */")
        return [*lines, "    (void)first;", "    (void)ignored;", "}", "#endif"]

    def reference_api(self) -> list[str]:
        from sdtrack.deploy import reference as r

        cast = "(const sdtrack_raw (*)[SDTRACK_NDER][SDTRACK_NZ])" if self.fixed else \
            "(const double (*)[SDTRACK_NDER][SDTRACK_NZ])"
        if self.fixed:
            lines = [*r.slot_defines(self.table, self.lp.signal_index, self.refs), "",
                     *r.fixed_reference_lines(self.reference, self.period, self.table,
                                              self.refs, "sdtrack_raw"), "",
                     "void sdtrack_reference(uint32_t k, sdtrack_raw ref[SDTRACK_NDER]"
                     "[SDTRACK_NZ])",
                     "{",
                     "    reference_at(k, ref, 0);",
                     "}",
                     "",
                     "void sdtrack_step_at(sdtrack_state *s, uint32_t k, const sdtrack_raw "
                     "y[SDTRACK_NX], sdtrack_raw u[SDTRACK_NU])",
                     "{",
                     "    sdtrack_raw ref[2][SDTRACK_NDER][SDTRACK_NZ];",
                     "    /* each instant counted once, as the simulation quantizes its grid */",
                     "    reference_at(k, ref[0], s->started == 0 ? s->overflows : 0);",
                     "    reference_at(k + 1u, ref[1], s->overflows);",
                     f"    sdtrack_step(s, y, {cast}ref, u);",
                     "}"]
            return lines
        real = self.real
        conv = [f"    {real} r[SDTRACK_NDER][SDTRACK_NZ];",
                "    int j, m;",
                "    reference_at(k, r);",
                "    for (j = 0; j < SDTRACK_NDER; j++) {",
                "        for (m = 0; m < SDTRACK_NZ; m++) {",
                "            ref[j][m] = (double)r[j][m];",
                "        }",
                "    }"]
        return [*r.float_reference_lines(self.reference, self.period, self.refs, real), "",
                "void sdtrack_reference(uint32_t k, double ref[SDTRACK_NDER][SDTRACK_NZ])",
                "{", *conv, "}", "",
                "void sdtrack_step_at(sdtrack_state *s, uint32_t k, const double y[SDTRACK_NX],"
                " double u[SDTRACK_NU])",
                "{",
                "    double ref[2][SDTRACK_NDER][SDTRACK_NZ];",
                "    sdtrack_reference(k, ref[0]);",
                "    sdtrack_reference(k + 1u, ref[1]);",
                f"    sdtrack_step_f64(s, y, {cast}ref, u);",
                "}"]

    def uses(self, ops: tuple[str, ...]) -> bool:
        return any(prog.instructions[i].op in ops
                   for prog in (self.lp.init, self.lp.step) for i in prog.reachable())

    def cordic_lines(self) -> list[str]:
        if not self.uses(("sincos", "atan2")):
            return []
        return cordic_source(self.fx.cordic_iterations)

    def float_runtime(self) -> list[str]:
        return ["#include <math.h>", "", *wrap_angle_source(self.real), "",
                *extern_sources(self.lp.init, self.lp.step)]

    def init_function(self) -> list[str]:
        lines = ["void sdtrack_init(sdtrack_state *s)", "{", "    s->started = 0;"]
        for f, sig in zip(self.fields, self.states, strict=True):
            lines.append(f"    s->{f} = ({self.state_type(sig)})0;")
        if self.fixed:
            lines += ["    {", "        int i;", "        for (i = 0; i < SDTRACK_NSIGNALS; i++) {",
                      "            s->overflows[i] = 0u;", "        }", "    }"]
            # a parameter that does not fit its type: the simulation counts it once per loop
            lines += [f"    s->overflows[{slot}] = 1u; /* {self.lp.signals[slot]} saturated */"
                      for slot in sorted(self.saturated)]
        lines += ["}", ""]
        return lines

    def fixed_api(self) -> list[str]:
        lp = self.lp
        names = ",\n    ".join(f'"{s}"' for s in lp.signals)
        lines = ["#ifndef SDTRACK_NO_NAMES",
                 f"const char *const sdtrack_signal_names[SDTRACK_NSIGNALS] = {{\n    {names}}};",
                 "#endif",
                 "",
                 "void sdtrack_step(sdtrack_state *s, const sdtrack_raw y[SDTRACK_NX],",
                 "                  const sdtrack_raw ref[2][SDTRACK_NDER][SDTRACK_NZ],",
                 "                  sdtrack_raw u[SDTRACK_NU])",
                 "{",
                 "    if (s->started == 0) {",
                 "        law_init(s, y, ref, u);",
                 "        s->started = 1;",
                 "    } else {",
                 "        law_step(s, y, ref, u);",
                 "    }",
                 "}",
                 "",
                 "#ifndef SDTRACK_NO_F64",
                 _runtime("quantize_runtime.c"),
                 "void sdtrack_quantize(sdtrack_state *s, const double y[SDTRACK_NX],",
                 "                      const double ref[2][SDTRACK_NDER][SDTRACK_NZ],",
                 "                      sdtrack_raw yr[SDTRACK_NX],",
                 "                      sdtrack_raw rr[2][SDTRACK_NDER][SDTRACK_NZ])",
                 "{",
                 "    uint32_t ignored = 0u; /* counts of samples the law does not read */",
                 "    const int first = s->started == 0;",
                 "    int i, j, m;",
                 "    for (i = 0; i < 2; i++) {",
                 "        for (j = 0; j < SDTRACK_NDER; j++) {",
                 "            for (m = 0; m < SDTRACK_NZ; m++) {",
                 "                rr[i][j][m] = 0;",
                 "            }",
                 "        }",
                 "    }",
                 *self.adc_lines()]
        index = lp.signal_index
        raw = "sdtrack_raw"
        lines.append("    /* the reference samples in their types (each instant counted once, "
                     "as the simulation quantizes its grid once) */")
        for j, m in sorted(self.refs):
            sig = f"reference.{REFERENCE_DERIVATIVES[j]}.{m + 1}"
            t = self.table[sig]
            slot = f"&s->overflows[{index[sig]}]"
            for i in (0, 1):
                cnt = slot if i == 1 else f"first ? {slot} : &ignored"
                lines.append(f"    rr[{i}][{j}][{m}] = ({raw})sd_quantize(ref[{i}][{j}][{m}], "
                             f"{_pow2(t.fraction_length)}, {self.quant(t)}, "
                             f"{c_double(REFERENCE_LIMIT)}, {cnt}); /* {sig}, {t.describe()} */")
        lines += ["    (void)ignored;",
                  "}",
                  "",
                  "void sdtrack_step_f64(sdtrack_state *s, const double y[SDTRACK_NX],",
                  "                      const double ref[2][SDTRACK_NDER][SDTRACK_NZ], "
                  "double u[SDTRACK_NU])",
                  "{",
                  "    sdtrack_raw yr[SDTRACK_NX];",
                  "    sdtrack_raw rr[2][SDTRACK_NDER][SDTRACK_NZ];",
                  "    sdtrack_raw ur[SDTRACK_NU];",
                  "    sdtrack_quantize(s, y, ref, yr, rr);",
                  "    sdtrack_step(s, yr, (const sdtrack_raw (*)[SDTRACK_NDER][SDTRACK_NZ])rr,",
                  "                 ur);",
                  "    /* U_k: the real value of each raw output */"]
        for j, sig in enumerate(self.input_signals):
            t = self.table[sig]
            lines.append(f"    u[{j}] = (double)ur[{j}] * {_pow2(-t.fraction_length)}; "
                         f"/* {sig}, {t.describe()} */")
        lines += ["}", "#endif /* SDTRACK_NO_F64 */"]
        return lines

    def adc_lines(self) -> list[str]:
        """``yr[j]`` = the ADC of ``y[j]`` (``s``, ``first`` and ``ignored`` in scope), each
        overflow counted where the simulation counts it: in a program that reads it."""
        lp, index = self.lp, self.lp.signal_index
        in_init, in_step = _adc_signals(lp.init), _adc_signals(lp.step)
        lines = ["    /* the ADC: each sample in its measurement type */"]
        for j, name in enumerate(self.plant.state_names):
            sig = f"measurement.{name}"
            t = self.table[sig]
            if (sig in in_init) == (sig in in_step):
                cnt = f"&s->overflows[{index[sig]}]" if sig in in_init else "&ignored"
            else:
                slot = f"&s->overflows[{index[sig]}]"
                cnt = f"first ? {slot} : &ignored" if sig in in_init else \
                    f"first ? &ignored : {slot}"
            lines.append(f"    yr[{j}] = (sdtrack_raw)sd_quantize(y[{j}], "
                         f"{_pow2(t.fraction_length)}, {self.quant(t)}, {c_double(ADC_LIMIT)}, "
                         f"{cnt}); /* {sig}, {t.describe()} */")
        return lines

    @staticmethod
    def quant(t: NumericType) -> str:
        return (f"{ROUNDING_C[rounding_code(t.rounding)]}, {t.word_length}, {int(t.signed)}, "
                f"{OVERFLOW_C[overflow_code(t.overflow)]}")

    def float_api(self) -> list[str]:
        lines = ["void sdtrack_step_f64(sdtrack_state *s, const double y[SDTRACK_NX],",
                 "                      const double ref[2][SDTRACK_NDER][SDTRACK_NZ], "
                 "double u[SDTRACK_NU])",
                 "{"]
        if self.real == "double":
            lines += ["    if (s->started == 0) {",
                      "        law_init(s, y, ref, u);",
                      "        s->started = 1;",
                      "    } else {",
                      "        law_step(s, y, ref, u);",
                      "    }",
                      "}"]
            return lines
        lines += ["    float yf[SDTRACK_NX];",
                  "    float rf[2][SDTRACK_NDER][SDTRACK_NZ];",
                  "    float uf[SDTRACK_NU];",
                  "    int i, j, m;",
                  "    for (j = 0; j < SDTRACK_NX; j++) {",
                  "        yf[j] = (float)y[j];",
                  "    }",
                  "    for (i = 0; i < 2; i++) {",
                  "        for (j = 0; j < SDTRACK_NDER; j++) {",
                  "            for (m = 0; m < SDTRACK_NZ; m++) {",
                  "                rf[i][j][m] = (float)ref[i][j][m];",
                  "            }",
                  "        }",
                  "    }",
                  "    if (s->started == 0) {",
                  "        law_init(s, yf, (const float (*)[SDTRACK_NDER][SDTRACK_NZ])rf, uf);",
                  "        s->started = 1;",
                  "    } else {",
                  "        law_step(s, yf, (const float (*)[SDTRACK_NDER][SDTRACK_NZ])rf, uf);",
                  "    }",
                  "    for (j = 0; j < SDTRACK_NU; j++) {",
                  "        u[j] = (double)uf[j];",
                  "    }",
                  "}"]
        return lines
