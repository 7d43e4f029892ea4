"""The predictive law (P1) as C for a board: ``sdtrack codegen`` and SIL for ``PredictiveSD``.

The deliverable ``sdtrack_law.c`` is the simulation's own text of the law's step: the
solver ``engine/c/predictive_solver.c`` and its one period ``px_solve`` of
``engine/c/predictive_extern.c`` (which the simulation's loop calls as an extern), with the
law's constants written in, and the estimate (29) by the plant's traced hold step written as
C (:func:`estimate_source`, the operations of the simulation's estimate). Around them one
state machine: ``sdtrack_start`` at ``k = 0`` (the SD law's input (30)-(32) as the initial
plan, then ``first_iterations`` Gauss-Newton steps) and ``sdtrack_step`` at ``k >= 1`` (the
estimate from the last sample and the last input sent, the plan shifted by one period, then
``iterations`` steps). Every work array lives in ``sdtrack_state``, sized by the horizon at
generation: no heap, no recursion, no global mutable state. The reference preview is a
per-step input: the positions at ``t_k + j T / M``, ``j = 0 ... H M``, and the velocities at
``t_k ... t_{k+H}``.

SIL (:func:`sdtrack.deploy.sil.run_sil`) compiles it with the strict flags and links it as the law
of the one loop (``engine/c/loop.c``) with the simulation's plant step (its traced hold); in
float64 it gives the simulation's inputs to 1e-12 relative (measured: bit for bit), under
timing faults too.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack import __version__
from sdtrack.errors import ParameterError


@dataclass(frozen=True)
class PredictiveCLaw:
    """Generated C for the predictive law: ``sdtrack_law.h``, ``sdtrack_law.c`` and a
    README (the fields :class:`~sdtrack.deploy.law.CLaw` has that a caller reads)."""

    header: str
    source: str
    readme: str
    horizon: int
    points: int
    fixed: bool = False
    real: str = "double"
    n_states: int = 4
    n_inputs: int = 2
    law_name: str = "the multistep predictive SD law (P1)"

    @property
    def float32_tolerance(self) -> float:
        """The relative mismatch a ``--float32`` SIL run passes at
        (:data:`FLOAT32_TOLERANCE`)."""
        return FLOAT32_TOLERANCE

    def write(self, folder: Path) -> list[Path]:
        """Write the three files into ``folder`` (which must exist); returns their paths."""
        from sdtrack.deploy.law import write_law

        return write_law(folder, self.header, self.source, self.readme)


def _c(value: float, single: bool = False) -> str:
    """A literal of the law's real type: the shortest decimal of the double ``value``, or of
    its float rounding with an ``f`` suffix (``single``, so that the float build has no
    double constant); ``HUGE_VAL``/``HUGE_VALF`` for an infinite bound."""
    if math.isinf(value):
        huge = "HUGE_VALF" if single else "HUGE_VAL"
        return huge if value > 0 else f"(-{huge})"
    if single:
        return repr(float(np.float32(value))) + "f"
    return repr(float(value))


FLOAT32_FLAGS = ("-Wdouble-promotion",)
"""Added to the strict flags for a float32 build: a float promoted to double (a literal
without ``f``, a double function) does not compile."""


def work_sizes(horizon: int, points: int) -> tuple[int, int]:
    """``(reals, int64s)`` of the solver's work arrays for ``H``, ``M`` (reals: doubles, or
    floats in a float32 build), written as numbers into the header; the source checks them
    against the solver's ``SD_WORK_DOUBLES`` and ``SD_QP_INTS`` at compile time."""
    n, h = 2 * horizon, horizon
    rows = 2 * points * horizon + 2
    qp = n * n + 3 * n + h + h * n + h * h
    return rows + rows * n + 6 * n + n * n + h + qp, 2 * n + 2 * h


def state_bytes(horizon: int, points: int, float32: bool = False) -> int:
    """``sizeof(sdtrack_state)`` for ``H``, ``M`` with the C ABI's alignment (an ``int64_t``
    on an 8-byte boundary, as on x86-64 and the ARM EABI): the last sample and input (6
    reals), the plan (``2 H`` reals), the capped count, the reals and int64s of
    :func:`work_sizes`, ``2 H`` complex."""
    reals, ints = work_sizes(horizon, points)
    size = 4 if float32 else 8

    def align(offset: int) -> int:
        return -(-offset // 8) * 8

    end = (align(align((6 + 2 * horizon) * size) + 8 + reals * size) + 8 * ints
           + 4 * horizon * size)
    return align(end)


def generate_predictive(law: Any, period: float, *, float32: bool = False, title: str = "",
                        input_limits: Any = None) -> PredictiveCLaw:
    """The C of ``law`` (a :class:`~sdtrack.laws.predictive.PredictiveSD` with scalar
    gains) at ``period``.

    Parameters
    ----------
    law : PredictiveSD
        One law (scalar gains).
    period : float
        The sample period ``T`` (s), written into the C.
    float32 : bool
        The solver in ``float`` (``SD_FLOAT32``: float literals, ``sinf`` ... ``sqrtf``, no
        double operation; a single-precision FPU such as the Cortex-M4's) instead of
        ``double`` (the simulation's text and bits).
    title : str
        A line for the files' comments.
    input_limits : array-like, optional
        The actuator saturation after the plan (as :func:`sdtrack.run.simulate.simulate`'s;
        default the law's own limits, which the plan keeps, so that the clip is a guard).

    Returns
    -------
    PredictiveCLaw

    Raises
    ------
    ParameterError
        For per-loop gains, or a bad period or limits.
    """
    from sdtrack.engine.c_build import packaged_source
    from sdtrack.validation import positive_finite

    if law.batch_shape:
        raise ParameterError(f"the generated predictive law has one k1 and one k2; got gains "
                             f"of shape {law.batch_shape}")
    period = positive_finite("period", period)
    sat = np.broadcast_to(np.asarray(law.limits if input_limits is None else input_limits,
                                     dtype=float), (2,))
    if sat.shape != (2,) or np.any(~(sat > 0)):
        raise ParameterError(f"input_limits must be 2 numbers > 0 (inf for none), got shape "
                             f"{np.shape(input_limits)}")
    par = law.params(period)
    lim1, lim2, v_min, phi21, phi22, weight = (
        float(par[n]) for n in ("limit.u1", "limit.u2", "v_min", "phi.1.0", "phi.1.1", "weight"))
    h, m = law.horizon, law.points
    doubles, ints = work_sizes(h, m)
    real = "float" if float32 else "double"

    def lit(value: float) -> str:
        return _c(value, float32)

    from sdtrack.engine.c_predictive import series_define, solver_options
    from sdtrack.model.plants import Unicycle

    o = solver_options(law)  # the simulation's extern's first inputs, in this type
    options = (f"static const px_options SD_PX = {{{', '.join(str(int(v)) for v in o[:5])}, "
               f"{', '.join(lit(v) for v in o[5:])}}};")
    solver_type = ("#define SD_FLOAT32 /* the solver in float: float literals, sinf ... sqrtf */\n"
                   if float32 else "")
    what = (f"the multistep predictive SD law (P1), H = {h}, M = {m}, on the unicycle (25), "
            f"T = {period:g} s" + (f" ({title})" if title else ""))
    header = f"""/* sdtrack_law.h: generated by sdtrack {__version__}. Do not edit.
 * {what}.
 * C99, {real}, no heap, no recursion, no global mutable state. */
#ifndef SDTRACK_LAW_H
#define SDTRACK_LAW_H

#include <stddef.h>
#include <stdint.h>

#define SDTRACK_PERIOD {lit(period)}
#define SDTRACK_NX 4
#define SDTRACK_NU 2
#define SDTRACK_H {h}
#define SDTRACK_M {m}
#define SDTRACK_PREVIEW (SDTRACK_H * SDTRACK_M + 1)
#define SDTRACK_WORK_DOUBLES {doubles}
#define SDTRACK_WORK_INTS {ints}

typedef {real} sdtrack_real; /* the law's real type */
#define SDTRACK_REAL_BITS {32 if float32 else 64}

#ifndef SDTRACK_CPLX
#define SDTRACK_CPLX
typedef struct {{
    {real} re, im;
}} sdtrack_cplx;
#endif

/* The law's state: the last sample it read, the last input it sent, its plan and its
 * solver's work arrays. */
typedef struct {{
    {real} y_prev[SDTRACK_NX];
    {real} out[SDTRACK_NU];
    {real} plan[2 * SDTRACK_H];
    int64_t capped; /* subproblems stopped at the QP's pass limit so far */
    {real} work[SDTRACK_WORK_DOUBLES];
    int64_t iwork[SDTRACK_WORK_INTS];
    sdtrack_cplx dp[2 * SDTRACK_H];
}} sdtrack_state;

/* k = 0: y the first sample (x, y, V, theta); zref[2 j], zref[2 j + 1]: z_d(t_k + j T / M),
 * j = 0 ... H M; zvel[2 i], zvel[2 i + 1]: z_d'(t_k + i T), i = 0 ... H. Writes U_0
 * (u1 = V', u2 = theta') into u. */
void sdtrack_start(sdtrack_state *s, const {real} y[SDTRACK_NX],
                   const {real} zref[2 * SDTRACK_PREVIEW], const {real} zvel[2 * (SDTRACK_H + 1)],
                   {real} u[SDTRACK_NU]);

/* k >= 1: the sample y_k and the preview from t_k; writes U_k. */
void sdtrack_step(sdtrack_state *s, const {real} y[SDTRACK_NX],
                  const {real} zref[2 * SDTRACK_PREVIEW], const {real} zvel[2 * (SDTRACK_H + 1)],
                  {real} u[SDTRACK_NU]);

/* sizeof(sdtrack_state), for callers through a foreign-function interface. */
size_t sdtrack_state_size(void);

#ifdef SDTRACK_PLANT_STEP
/* Built with -DSDTRACK_PLANT_STEP: the plant's exact ZOH step over tau (a PIL run's). */
void sdtrack_plant_step(const {real} x[SDTRACK_NX], const {real} u[SDTRACK_NU], {real} tau,
                        {real} out[SDTRACK_NX]);
#endif

#endif
"""
    solver = packaged_source("predictive_extern.c").replace(
        '#include "predictive_solver.c"', packaged_source("predictive_solver.c"))
    source = f"""/* sdtrack_law.c: generated by sdtrack {__version__}. Do not edit.
 * {what}.
 * C99, {real}, no heap, no recursion, no global mutable state. */
#include "sdtrack_law.h"

{solver_type}{series_define(lit)}
{solver}
/* The state's work arrays are the solver's sizes (a compile error otherwise). */
typedef char sd_work_doubles_fit[SDTRACK_WORK_DOUBLES == SD_WORK_DOUBLES(SDTRACK_H, SDTRACK_M)
                                 ? 1 : -1];
typedef char sd_work_ints_fit[SDTRACK_WORK_INTS == SD_QP_INTS(2 * SDTRACK_H) ? 1 : -1];

/* px_solve's options that are not per loop: H, M, the iteration counts, the pass limit,
 * the damping, the terminal weight, the trust region. */
{options}

{chr(10).join(estimate_source(Unicycle(), real))}

/* px_solve's options: the plan's limits and speed floor, Phi_21, Phi_22 of e^(A_d T) (31)
 * (the initial guess), T, the effort weight, the actuator saturation. */
static const sd_real SD_OPTIONS[9] = {{{lit(lim1)}, {lit(lim2)}, {lit(v_min)}, {lit(phi21)},
                                      {lit(phi22)}, {lit(period)}, {lit(weight)},
                                      {lit(sat[0])}, {lit(sat[1])}}};

static void sd_remember(sdtrack_state *s, const sd_real y[SDTRACK_NX], const sd_real u[2],
                        {real} out[SDTRACK_NU])
{{
    int j;
    for (j = 0; j < SDTRACK_NX; j++) s->y_prev[j] = y[j];
    s->out[0] = out[0] = u[0];
    s->out[1] = out[1] = u[1];
}}

void sdtrack_start(sdtrack_state *s, const {real} y[SDTRACK_NX],
                   const {real} zref[2 * SDTRACK_PREVIEW], const {real} zvel[2 * (SDTRACK_H + 1)],
                   {real} u[SDTRACK_NU])
{{
    sd_real un[2];
    s->capped = px_solve(&SD_PX, y, 1, SD_OPTIONS, s->plan, zref, zvel, s->plan, un,
                         s->work, s->iwork, s->dp);
    sd_remember(s, y, un, u);
}}

void sdtrack_step(sdtrack_state *s, const {real} y[SDTRACK_NX],
                  const {real} zref[2 * SDTRACK_PREVIEW], const {real} zvel[2 * (SDTRACK_H + 1)],
                  {real} u[SDTRACK_NU])
{{
    sd_real x_hat[SDTRACK_NX], un[2];
    sd_estimate(s->y_prev, s->out, SD_OPTIONS[5], x_hat); /* (29) */
    s->capped += px_solve(&SD_PX, x_hat, 0, SD_OPTIONS, s->plan, zref, zvel, s->plan, un,
                          s->work, s->iwork, s->dp);
    sd_remember(s, y, un, u);
}}

size_t sdtrack_state_size(void)
{{
    return sizeof(sdtrack_state);
}}

#ifdef SDTRACK_PLANT_STEP
/* The plant's exact ZOH step, the estimator's own, for a processor-in-the-loop run that
 * closes the loop on the target (sdtrack pil). */
void sdtrack_plant_step(const {real} x[SDTRACK_NX], const {real} u[SDTRACK_NU], {real} tau,
                        {real} out[SDTRACK_NX])
{{
    sd_estimate(x, u, tau, out);
}}
#endif
"""
    readme = _readme(what, h, m, period, real, state_bytes(h, m, float32))
    return PredictiveCLaw(header=header, source=source, readme=readme, horizon=h, points=m,
                          real=real)


def _readme(what: str, h: int, m: int, period: float, real: str, size: int) -> str:
    return f"""# Generated law: {what}

`sdtrack_law.h` and `sdtrack_law.c` hold the law's step, the text the simulation's C loop
compiles (`engine/c/predictive_solver.c`, `engine/c/predictive_extern.c`, and the estimate by
the plant's exact ZOH step), with its constants written in. C99, {real}, no
heap, no recursion, no global mutable state, no VLAs. `sdtrack_state` holds every work
array: {size} bytes at H = {h}, M = {m}.

## Use

```c
#include "sdtrack_law.h"

static sdtrack_state law;
static uint32_t k;

void control_timer_isr(void)   /* every SDTRACK_PERIOD = {period:g} s, at t_k */
{{
    {real} y[SDTRACK_NX], zref[2 * SDTRACK_PREVIEW], zvel[2 * (SDTRACK_H + 1)], u[SDTRACK_NU];
    read_sensors(y);           /* y_k = (x, y, V, theta) */
    reference_preview(k, zref, zvel);  /* z_d(t_k + j T / M), j = 0 ... H M; z_d'(t_k + i T) */
    if (k == 0) {{
        sdtrack_start(&law, y, zref, zvel, u);
    }} else {{
        sdtrack_step(&law, y, zref, zvel, u);
    }}
    write_actuators(u);        /* U_k = (V', theta'), held until t_(k+1) */
    k++;
}}
```

The law is causal as the paper's: `U_k` comes from the estimate (29) made from `y_(k-1)` and
`U_(k-1)`; `y_k` is kept for the next step. `law.capped` counts the QP subproblems stopped
at their pass limit (a feasible, not an optimal, step).
"""


def sil_refusal(law: Any, timing: Any) -> None:
    """Refuse what SIL of the generated law cannot follow: a law that predicts over lost
    samples (``lost_samples = "predict"``) under timing faults, since the generated law
    reads every sample it is given."""
    if timing is not None and not timing.perfect and law.lost_samples == "predict":
        raise ParameterError("lost_samples = 'predict' under [timing]: the generated "
                             "predictive law reads every sample it is given, so SIL cannot "
                             "follow the simulation's prediction over a lost one; give "
                             "lost_samples = 'stale' or no [timing] table for sdtrack sil")


FLOAT32_TOLERANCE = 5e-2
"""Largest relative mismatch (inputs, and states, relative to ``max(|value_sim|, 1)``) of a
float32 SIL or PIL run of the predictive law against the double simulation that passes.

Float holds a position of magnitude ``Z`` to ``u Z`` (``u = 2^-24``; the paper's reference
reaches ``Z = 50`` m: ``3e-6`` m), and within one period an input moves the positions the
law fits by at most ``T^2 / 2`` per unit (``4.5e-4`` m per m/s^2 at ``T = 0.03`` s; a turn
rate by ``V T^2 / 2``), so each rounding of a residual ``z - z_d`` can move a planned input
by ``u Z / (T^2 / 2) = 6.6e-3`` (absolute; the measure's scale at ``|u| <= 1``). The
residuals, the Gauss-Newton normal matrix and (on the target) the plant step all round in
float; the closed loop does not add the steps' errors up (it tracks, and a deviation decays
as the law's error dynamics). The pass mark is 7.5 such units. Measured on the paper
scenario at H = 5 and 10, with and without limits: SIL at most ``8.3e-3`` (inputs) and
``1.9e-3`` (states), PIL at most ``1.0e-2`` and ``1.1e-3``; the worst at a small input
(``u1 = -1.7`` m/s^2 off by ``0.017``), where the relative measure is an absolute one. The
other laws' ``--float32`` SIL passes at ``1e-3``
(:data:`sdtrack.cli.codegen.FLOAT32_SIL_TOLERANCE`): their step fits no positions."""


def preview(law: Any, reference: Any, n_steps: int, period: float,
            real: Any = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """The reference preview of a run in the law's real type, as ``sdtrack_start`` and
    ``sdtrack_step`` read it: ``zref`` (x, y pairs of ``z_d(j T / M)``, ``j = 0 ... (N + H)
    M``) and ``zvel`` (pairs of ``z_d'(i T)``, ``i = 0 ... N + H``); step ``k`` reads them
    from pair ``k M`` and ``k`` (the values of the simulation's per-step preview rows,
    :meth:`~sdtrack.laws.predictive.PredictiveSD.preview_rows`)."""
    zref = law.reference_positions([reference], n_steps, period)[0]
    dz = reference.derivatives(np.arange(n_steps + law.horizon + 1) * period)[:, 1, :]
    return (np.ascontiguousarray(np.stack([zref.real, zref.imag], -1).ravel(), dtype=real),
            np.ascontiguousarray(dz.ravel(), dtype=real))


def truth_parts(truth: Any, model: Any) -> tuple[list[str], list[str], np.ndarray]:
    """What SIL's loop of the predictive law needs of the plant it integrates (``truth``, the
    model ``model`` itself or a truth apart from it): its traced hold step as the scalar C
    ``hold(x, u, tau, hp)`` (:func:`truth_hold`; the simulation's hold, the same
    operations), the sizes ``engine/c/loop.c`` reads (:func:`truth_sizes`) and the values of
    the hold's parameters (:func:`sdtrack.engine.run.hold_matrix`: ``(n_hp,)`` shared or
    ``(B, n_hp)`` per loop). A hold the loop cannot write is refused with a
    :class:`~sdtrack.errors.ParameterError` naming the truth."""
    from sdtrack.engine.run import hold_matrix
    from sdtrack.errors import ParameterError
    from sdtrack.ir.program import trace_truth_hold
    from sdtrack.ir.trace import TraceError

    plant = truth.plant
    hold, hold_params = trace_truth_hold(truth)
    try:
        lines = truth_hold(hold, hold_params, plant.n_states)
    except TraceError as exc:
        raise ParameterError(f"truth: SIL's loop cannot integrate it: {exc}") from None
    sizes = truth_sizes(plant.n_states, truth.indices(model), int(plant.speed_index),
                        tuple(int(i) for i in plant.position_states))
    return lines, sizes, hold_matrix(hold_params)


def truth_hold(hold: Any, hold_params: Any, n_states: int) -> list[str]:
    """A truth's traced hold step as the scalar C ``hold(x, u, tau, hp)``
    (:func:`sdtrack.engine.c_fixed.scalar_hold`), with the C of the externs it calls and of
    ``sd_wrap_angle``; refused, in the one message of :data:`TRUTH_NEEDS_C`, where an
    extern has no C form."""
    from sdtrack.engine.c_fixed import scalar_hold
    from sdtrack.errors import ParameterError
    from sdtrack.ir import externs
    from sdtrack.ir.emit_c import extern_sources, wrap_angle_source

    for name in hold.externs():
        ext = externs.get(name)
        if ext.c_symbol is None:
            why = f" ({ext.why_no_c})" if ext.why_no_c else ""
            raise ParameterError(f"{TRUTH_NEEDS_C}: its hold step calls {ext.title}, which "
                                 f"has no C form{why}")
    return [*wrap_angle_source(), *extern_sources(hold),
            *scalar_hold(hold, hold_params, n_states, 2, wraps=True)]


TRUTH_NEEDS_C = ("truth: SIL of the predictive law runs compiled C only, so the truth's hold "
                 "step must have a C form")
"""The start of the one refusal of a truth whose hold step SIL's loop cannot write."""


def truth_sizes(n_states: int, measure: tuple[int, ...], speed: int,
                position: tuple[int, int]) -> list[str]:
    """The sizes ``engine/c/loop.c`` reads for the predictive law on a plant of ``n_states``
    states, the law's four samples reading its states ``measure``."""
    if len(measure) != 4:
        raise ValueError(f"the predictive law samples 4 states, got a measurement of "
                         f"{len(measure)}")
    return [f"#define N_X {int(n_states)}", "#define N_Y 4",
            f"static const int sample_index[N_Y] = {{{', '.join(map(str, measure))}}};",
            "#define MEAS(j) sample_index[j]", f"#define SPEED {int(speed)}",
            f"#define POS_X {int(position[0])}", f"#define POS_Y {int(position[1])}"]


def sil_plant(plant: Any, truth: Any, period: float) -> tuple[list[str], list[str],
                                                              np.ndarray]:
    """SIL's plant for the predictive law: the simulation's, the traced hold step of the
    plant (or of a truth apart from it) as the scalar ``hold``, the one loop's sizes for it
    (:func:`truth_parts`) and its hold's parameters (one loop's row)."""
    from sdtrack.model.truth import as_truth

    hold, sizes, hp = truth_parts(as_truth(plant, plant if truth is None else truth, period),
                                  plant)
    defines = ['#include "loop.h"', "#define N_U 2", "#define N_P 1", "#define REF_T double",
               "#define PAR_T double", *sizes]
    hp = (hp[0] if hp.ndim > 1 else hp) if hp.size else np.zeros(1)
    return hold, defines, np.ascontiguousarray(hp, dtype=float)


def sil_loop(claw, folder, sim, law, plant, reference, period, table, input_limits,
             truth=None) -> Any:
    """SIL (:func:`sdtrack.deploy.sil.run_sil`): the deliverable as the law of the one loop
    (``deploy/c/sil_law.c``), the plant (or the truth) by the simulation's own traced hold
    step in double (:func:`sil_plant`). With ``--float32`` the law reads the sample and the
    preview rounded to float and its inputs drive that double step (a board's float law on a
    real plant; :data:`FLOAT32_TOLERANCE`). Under timing faults a step the board does not
    run leaves the law's state and output as they are, as in the simulation."""
    from sdtrack.deploy.sil import SilContext, SilResult, build_loop, call_loop, sil_kernel_source

    single = claw.real == "float"
    hold, defines, hp = sil_plant(plant, truth, period)
    kernel = sil_kernel_source(hold, defines)
    lib = build_loop(claw, folder, kernel, {}, law_flags=FLOAT32_FLAGS if single else ())
    n = len(sim.inputs)
    zref, zvel = preview(law, reference, n, period, np.float32 if single else np.float64)
    ctx = SilContext(zref=zref.ctypes.data, zvel=zvel.ctypes.data)
    states, inputs, _, _ = call_loop(lib, np.asarray(sim.states[0], dtype=float),
                                     np.zeros((n + 1, 8)), input_limits, 2, period, table,
                                     hp, 0, ctx)
    return SilResult(times=sim.times, inputs_c=inputs, inputs_sim=np.asarray(sim.inputs),
                     states_c=states, states_sim=np.asarray(sim.states),
                     input_names=tuple(sim.plant.input_names), lsb=None, claw=claw)


PIL_TOLERANCE = 1e-9
"""Largest relative mismatch of a double PIL run of the predictive law that passes:
newlib's ``sin``, ``cos`` and ``atan2`` may differ from the host's C library in the last
bit, and the closed loop carries such differences on (it does not amplify them: it
tracks). A float32 run passes within :data:`FLOAT32_TOLERANCE`."""

FPU_FLAGS = ("-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
"""The float32 PIL build: the Cortex-M4's single-precision FPU, hard-float calling
convention (newlib's ``thumb/v7e-m+fp/hard`` libraries)."""


@dataclass
class PredictivePilResult:
    """A PIL run of the predictive law on the emulated Cortex-M4, the loop closed on the
    target through the plant's exact ZOH step: its inputs and states beside the
    simulation's, and the footprint (as :class:`~sdtrack.deploy.pil.PilResult`; floating
    point, so a relative mismatch instead of LSBs). ``real`` is the law's type on the
    target (``double``: in software; ``float``: on the FPU), ``double_routines`` the soft
    double routines (``__aeabi_d*``) linked into the image."""

    inputs_target: np.ndarray
    inputs_sim: np.ndarray
    states_target: np.ndarray
    states_sim: np.ndarray
    input_names: tuple[str, ...]
    flash_bytes: int
    state_bytes: int
    static_ram_bytes: int
    stack_bytes: int
    instructions_per_step: float
    horizon: int
    claw: PredictiveCLaw
    real: str = "double"
    double_routines: tuple[str, ...] = ()

    def mismatch(self) -> dict[str, float]:
        """Per input, and over the states: the largest difference relative to
        ``max(|value_sim|, 1)``."""
        def worst(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            d = np.abs(a - b) / np.maximum(np.abs(b), 1.0)
            return np.where(np.isnan(d), np.inf, d)

        du = worst(self.inputs_target, self.inputs_sim)
        out = {n: float(du[:, j].max()) if du.size else 0.0
               for j, n in enumerate(self.input_names)}
        out["states"] = float(worst(self.states_target, self.states_sim).max())
        return out

    fixed_point = False

    @property
    def tolerance(self) -> float:
        """The relative mismatch that passes: :data:`PIL_TOLERANCE` in double,
        :data:`FLOAT32_TOLERANCE` in float."""
        return FLOAT32_TOLERANCE if self.real == "float" else PIL_TOLERANCE

    @property
    def passed(self) -> bool:
        """Within :attr:`tolerance`; a float image must also hold no soft double routine
        (the law runs on the FPU alone)."""
        within = all(v <= self.tolerance for v in self.mismatch().values())
        return within and (self.real == "double" or not self.double_routines)

    def report(self) -> str:
        lines = [f"{n}: max mismatch {v:.3g} relative over {len(self.inputs_sim)} steps"
                 for n, v in self.mismatch().items()]
        from sdtrack.deploy.pil import footprint_lines

        if self.real == "float":
            notes = dict(flash_note=", the C library's float routines included",
                         step_note="; float32 on the M4's FPU, -mfpu=fpv4-sp-d16")
            lines.append(f"soft double routines in the image: "
                         f"{', '.join(self.double_routines) or 'none'}")
        else:
            notes = dict(flash_note=", the C library's double routines included",
                         step_note="; double precision runs in software on the M4's "
                                   "single-precision FPU")
        lines += footprint_lines(self, state_note=f" (H = {self.horizon})",
                                 stack_note=", the C library's routines not counted", **notes)
        return "\n".join(lines)


def estimate_source(plant: Any, real: str = "double") -> list[str]:
    """The estimator (29) of the deliverable: the plant's traced hold step (the simulation's
    estimate, :meth:`PredictiveSD.step`, and its plant) as the C function
    ``sd_estimate(x, u, tau, out)`` in ``real`` (``double``: the simulation's operations, in
    its order; ``float``: the same in float)."""
    from sdtrack.ir.emit_c import Context, c_double, emit_body
    from sdtrack.ir.program import trace_hold

    hold, hold_params = trace_hold(plant)
    if hold is None:
        raise ParameterError(f"the plant {plant!r} has no traced hold step to estimate with")
    values = dict(hold_params)
    single = real == "float"

    def read(source: tuple) -> str:
        kind, *idx = source
        return "tau" if kind == "tau" else f"{kind}[{idx[0]}]"

    ctx = Context(read=read, parameter=lambda name: c_double(float(values[name]), single),
                  table=None, equation=str, real=real)
    body, outs = emit_body(hold, ctx, None)
    n = plant.n_states
    return ["/* The estimate (29): the plant's exact ZOH step over tau, out = Phi_tau(x, u) (out",
            " * may be x). */",
            f"static void sd_estimate(const {real} x[{n}], const {real} u[{plant.n_inputs}], "
            f"{real} tau, {real} out[{n}])",
            "{", *body, *(f"    const {real} xn{j} = {o};" for j, o in enumerate(outs)),
            *(f"    out[{j}] = xn{j};" for j in range(n)),
            "    (void)u; (void)tau;", "}"]


def run_predictive_pil(law: Any, reference: Any, x0: Any, period: float, t_end: float, *,
                       plant: Any, input_limits: Any = None, timing: Any = None,
                       workdir: str | Path | None = None, title: str = "",
                       timeout: float = 600.0, float32: bool = False,
                       truth: Any = None) -> PredictivePilResult:
    """Run the generated predictive law on QEMU's Cortex-M4 (``mps2-an386``) in closed loop,
    from the simulation's ``x(0)`` and reference preview, the plant integrated on the target
    by the law's own ZOH step, and compare its inputs and states with the simulation's.

    Parameters
    ----------
    law, reference, x0, period, t_end, plant, input_limits, timing
        As for :func:`sdtrack.run.simulate.simulate` (``timing`` must be None).
    workdir : path, optional
        Where the C, the objects and the images are written (default: a temporary folder).
    title : str
        A line for the generated files' comments.
    timeout : float
        Seconds the emulator may run.
    float32 : bool
        The float build (:func:`generate_predictive`) on the M4's FPU (:data:`FPU_FLAGS`,
        the FPU enabled at reset by ``pil_startup_fpu.c``), the preview and the plant in
        float too; else double, in software.

    Returns
    -------
    PredictivePilResult

    Raises
    ------
    ParameterError
        For a timing model (the run is the nominal loop's) or a truth (``truth``: the board
        integrates the law's model).
    ToolchainError
        If the cross toolchain or QEMU is missing.
    """
    from sdtrack.deploy.pil import cross_tools
    from sdtrack.run.simulate import simulate

    if timing is not None:
        raise ParameterError("PIL of the predictive law replays the nominal sample instants; "
                             "give timing=None (remove the [timing] table) for sdtrack pil")
    if truth is not None:
        raise ParameterError("PIL of the predictive law integrates the plant on the board by "
                             "the law's own ZOH step, not a truth apart from it; remove the "
                             "[truth] table for sdtrack pil (sdtrack sil drives the truth with "
                             "the generated C)")
    tools = cross_tools()
    sim = simulate(law, reference, x0, period, t_end, plant=plant, input_limits=input_limits)
    claw = generate_predictive(law, period, title=title, input_limits=input_limits,
                               float32=float32)
    n = len(sim.inputs)
    zref, zvel = preview(law, reference, n, period)

    def rows(name: str, values: np.ndarray) -> str:
        v = np.asarray(values, float).ravel()
        if float32:  # exact hexadecimal floats of the float roundings
            body = ", ".join(float(x).hex() + "f" for x in v.astype(np.float32))
        else:
            body = ", ".join(float(x).hex() for x in v)
        return f"static const {claw.real} {name}[{v.size}] = {{{body}}};\n"

    data = (f"#define PIL_STEPS {n}\n" + rows("pil_x0", np.asarray(sim.states)[0])
            + rows("pil_zref", zref) + rows("pil_zvel", zvel))
    from sdtrack.deploy.sil import folder_for

    with folder_for(workdir, "sdtrack-pil-") as folder:
        return _pil_build_and_run(folder, tools, claw, data, sim, law, timeout)


def double_routines(tools: dict[str, str], elf: Path) -> tuple[str, ...]:
    """The soft double routines (``__aeabi_d*``, the run-time ABI's double arithmetic,
    comparisons and conversions) defined in an ARM image, by the cross ``nm`` beside
    ``gcc``."""
    from sdtrack.deploy.pil import CROSS_GCC
    from sdtrack.engine.compiler import run_tool

    nm = str(Path(tools[CROSS_GCC]).with_name("arm-none-eabi-nm"))
    out = run_tool([nm, str(elf)], "listing the image's symbols").stdout
    return tuple(sorted({ln.split()[-1] for ln in out.splitlines()
                         if ln.split() and ln.split()[-1].startswith("__aeabi_d")}))


def _pil_build_and_run(folder, tools, claw, data, sim, law, timeout) -> PredictivePilResult:
    from sdtrack.deploy.pil import INSTRUCTIONS_PER_TICK, TARGET_FLAGS, build_and_run
    from sdtrack.engine.compiler import ToolchainError

    single = claw.real == "float"
    img = build_and_run(folder, tools, claw, data, "pil_predictive_main.c", timeout,
                        target=(*TARGET_FLAGS, *(FPU_FLAGS if single else ())),
                        startup="pil_startup_fpu.c" if single else "pil_startup.c",
                        law_flags=FLOAT32_FLAGS if single else (),
                        defines=("-DSDTRACK_PLANT_STEP",), libs=("-lm",))
    word = ">f4" if single else ">f8"

    def read(tag: str) -> np.ndarray:
        bits = [m.group(1).split() for m in re.finditer(rf"^{tag} \d+ (.+)$", img.out, re.M)]
        return np.array([[float(np.frombuffer(bytes.fromhex(b), word)[0]) for b in row]
                         for row in bits])

    got, states = read("u"), read("x")
    if got.shape != np.shape(sim.inputs) or states.shape != np.shape(sim.states):
        raise ToolchainError(f"the emulated program printed {len(got)} of {len(sim.inputs)} "
                             f"steps: {img.out.strip().splitlines()[-1:]}")
    return PredictivePilResult(got, np.asarray(sim.inputs), states, np.asarray(sim.states),
                               tuple(sim.plant.input_names), img.flash_bytes,
                               img.value("state"), img.static_ram_bytes, img.stack_bytes,
                               img.value("ticks") * INSTRUCTIONS_PER_TICK / len(got),
                               law.horizon, claw, claw.real,
                               double_routines(tools, folder / "pil.elf"))
