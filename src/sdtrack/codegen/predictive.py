"""The predictive law (P1) as C for a board: ``sdtrack codegen`` and SIL for ``PredictiveSD``.

The deliverable ``sdtrack_law.c`` is the simulation's own solver text,
``engine/c/predictive_solver.c`` (the twin of :mod:`sdtrack.engine.predictive_kernel`, the
numba kernel's bits), with the law's constants written in and one state machine around it:
``sdtrack_start`` at ``k = 0`` (the SD law's input (30)-(32) as the initial plan, then
``first_iterations`` Gauss-Newton steps) and ``sdtrack_step`` at ``k >= 1`` (the estimate
(29) from the last sample and the last input sent, the plan shifted by one period, then
``iterations`` steps). Every work array lives in ``sdtrack_state``, sized by the horizon at
generation: no heap, no recursion, no global mutable state. The reference preview is a
per-step input: the positions at ``t_k + j T / M``, ``j = 0 ... H M``, and the velocities at
``t_k ... t_{k+H}``.

SIL (:func:`run_predictive_sil`) compiles it with the strict flags and runs it through
ctypes in closed loop with the simulation's plant step; in float64 it gives the
simulation's inputs to 1e-12 relative (measured: bit for bit).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack import __version__
from sdtrack.errors import ParameterError


@dataclass(frozen=True)
class PredictiveCLaw:
    """Generated C for the predictive law: ``sdtrack_law.h``, ``sdtrack_law.c`` and a
    README (the fields :class:`~sdtrack.codegen.law.CLaw` has that a caller reads)."""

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

    def write(self, folder: Path) -> list[Path]:
        """Write the three files into ``folder`` (which must exist); returns their paths."""
        out = []
        for name, text in (("sdtrack_law.h", self.header), ("sdtrack_law.c", self.source),
                           ("README.md", self.readme)):
            path = Path(folder) / name
            path.write_text(text, encoding="utf-8")
            out.append(path)
        return out


def _c(value: float) -> str:
    """A double literal (``HUGE_VAL`` for an infinite bound)."""
    if math.isinf(value):
        return "HUGE_VAL" if value > 0 else "(-HUGE_VAL)"
    return repr(float(value))


def work_sizes(horizon: int, points: int) -> tuple[int, int]:
    """``(doubles, int64s)`` of the solver's work arrays for ``H``, ``M``, written as numbers
    into the header; the source checks them against the solver's ``SD_WORK_DOUBLES`` and
    ``SD_QP_INTS`` at compile time."""
    n, h = 2 * horizon, horizon
    rows = 2 * points * horizon + 2
    qp = n * n + 3 * n + h + h * n + h * h
    return rows + rows * n + 6 * n + n * n + h + qp, 2 * n + 2 * h


def generate_predictive(law: Any, period: float, *, float32: bool = False, title: str = "",
                        input_limits: Any = None) -> PredictiveCLaw:
    """The C of ``law`` (a :class:`~sdtrack.controllers.predictive.PredictiveSD` with scalar
    gains) at ``period``; ``input_limits`` the actuator saturation after the plan (as
    :func:`sdtrack.simulate.simulate`'s; default the law's own limits, which the plan keeps,
    so that the clip is a guard).

    Raises
    ------
    ParameterError
        For ``float32`` (the solver is written in double; on a Cortex-M4 the double runs in
        software), per-loop gains, or a bad period or limits.
    """
    from sdtrack.engine import zoh_series as zs
    from sdtrack.engine.c_build import packaged_source
    from sdtrack.validation import positive_finite

    if float32:
        raise ParameterError("--float32 (float32=True): the predictive law's solver is "
                             "written in double only; generate it in double (a Cortex-M4 "
                             "runs double in software)")
    if law.batch_shape:
        raise ParameterError(f"the generated predictive law has one k1 and one k2; got gains "
                             f"of shape {law.batch_shape}")
    period = positive_finite("period", period)
    sat = np.broadcast_to(np.asarray(law.limits if input_limits is None else input_limits,
                                     dtype=float), (2,))
    if sat.shape != (2,) or np.any(~(sat > 0)):
        raise ParameterError(f"input_limits must be 2 numbers > 0 (inf for none), got shape "
                             f"{np.shape(input_limits)}")
    lim1, lim2, v_min, phi21, phi22 = (float(v) for v in law.plan_rows(period, ())[0])
    h, m = law.horizon, law.points
    doubles, ints = work_sizes(h, m)
    coef = ", ".join(repr(float(c)) for c in (*zs.SINC, *zs.G, *zs.H))
    what = (f"the multistep predictive SD law (P1), H = {h}, M = {m}, on the unicycle (25), "
            f"T = {period:g} s" + (f" ({title})" if title else ""))
    header = f"""/* sdtrack_law.h: generated by sdtrack {__version__}. Do not edit.
 * {what}.
 * C99, double, no heap, no recursion, no global mutable state. */
#ifndef SDTRACK_LAW_H
#define SDTRACK_LAW_H

#include <stddef.h>
#include <stdint.h>

#define SDTRACK_PERIOD {_c(period)}
#define SDTRACK_NX 4
#define SDTRACK_NU 2
#define SDTRACK_H {h}
#define SDTRACK_M {m}
#define SDTRACK_PREVIEW (SDTRACK_H * SDTRACK_M + 1)
#define SDTRACK_WORK_DOUBLES {doubles}
#define SDTRACK_WORK_INTS {ints}

#ifndef SDTRACK_CPLX
#define SDTRACK_CPLX
typedef struct {{
    double re, im;
}} sdtrack_cplx;
#endif

/* The law's state: the last sample it read, the last input it sent, its plan (inside the
 * work arrays) and its solver's work arrays. */
typedef struct {{
    double y_prev[SDTRACK_NX];
    double out[SDTRACK_NU];
    int64_t capped; /* subproblems stopped at the QP's pass limit so far */
    double work[SDTRACK_WORK_DOUBLES];
    int64_t iwork[SDTRACK_WORK_INTS];
    sdtrack_cplx dp[2 * SDTRACK_H];
}} sdtrack_state;

/* k = 0: y the first sample (x, y, V, theta); ref0 = z_d(0), z_d'(0), z_d'(T) (x, y each);
 * zref[2 j], zref[2 j + 1]: z_d(t_k + j T / M), j = 0 ... H M; zvel[2 i], zvel[2 i + 1]:
 * z_d'(t_k + i T), i = 0 ... H. Writes U_0 (u1 = V', u2 = theta') into u. */
void sdtrack_start(sdtrack_state *s, const double y[SDTRACK_NX], const double ref0[6],
                   const double zref[2 * SDTRACK_PREVIEW], const double zvel[2 * (SDTRACK_H + 1)],
                   double u[SDTRACK_NU]);

/* k >= 1: the sample y_k and the preview from t_k; writes U_k. */
void sdtrack_step(sdtrack_state *s, const double y[SDTRACK_NX],
                  const double zref[2 * SDTRACK_PREVIEW], const double zvel[2 * (SDTRACK_H + 1)],
                  double u[SDTRACK_NU]);

/* sizeof(sdtrack_state), for callers through a foreign-function interface. */
size_t sdtrack_state_size(void);

#ifdef SDTRACK_PLANT_STEP
/* Built with -DSDTRACK_PLANT_STEP: the plant's exact ZOH step over tau (a PIL run's). */
void sdtrack_plant_step(const double x[SDTRACK_NX], const double u[SDTRACK_NU], double tau,
                        double out[SDTRACK_NX]);
#endif

#endif
"""
    solver = packaged_source("predictive_solver.c")
    source = f"""/* sdtrack_law.c: generated by sdtrack {__version__}. Do not edit.
 * {what}.
 * C99, double, no heap, no recursion, no global mutable state. */
#include "sdtrack_law.h"

{solver}
/* The state's work arrays are the solver's sizes (a compile error otherwise). */
typedef char sd_work_doubles_fit[SDTRACK_WORK_DOUBLES == SD_WORK_DOUBLES(SDTRACK_H, SDTRACK_M)
                                 ? 1 : -1];
typedef char sd_work_ints_fit[SDTRACK_WORK_INTS == SD_QP_INTS(2 * SDTRACK_H) ? 1 : -1];

static const double SD_COEF[3 * N_SERIES] = {{{coef}}};
static const series SD_SERIES = {{SD_COEF, SD_COEF + N_SERIES, SD_COEF + 2 * N_SERIES}};

#define SD_PERIOD {_c(period)}
#define SD_DAMPING {_c(law.damping)}
#define SD_WEIGHT {_c(law.effort * (period * period / 2) ** 2)}
#define SD_TERMINAL {_c(law.terminal)}
#define SD_LIM1 {_c(lim1)}
#define SD_LIM2 {_c(lim2)}
#define SD_VMIN {_c(v_min)}
#define SD_SAT1 {_c(sat[0])}
#define SD_SAT2 {_c(sat[1])}
#define SD_PHI21 {_c(phi21)}
#define SD_PHI22 {_c(phi22)}
#define SD_ITERATIONS {law.iterations}
#define SD_FIRST_ITERATIONS {law.first_iterations}
#define SD_QP_PASSES {law.qp_passes or 0}
#define SD_MAX_DV {_c(zs.MAX_DV)}
#define SD_MAX_DTH {_c(zs.MAX_DTH)}

/* The work arrays in the state, laid out as engine/c/predictive.c's run_loop lays them. */
static void sd_layout(sdtrack_state *s, work *wk)
{{
    const int64_t n = 2 * SDTRACK_H, rows = 2 * SDTRACK_M * SDTRACK_H + 2;
    wk->r = s->work;
    wk->jac = wk->r + rows;
    wk->trial = wk->jac + rows * n;
    wk->lo = wk->trial + n;
    wk->hi = wk->lo + n;
    wk->g = wk->hi + n;
    wk->du = wk->g + n;
    wk->u = wk->du + n;
    wk->a = wk->u + n;
    wk->slack = wk->a + n * n;
    qp_layout(wk, wk->slack + SDTRACK_H, s->iwork, n);
    wk->dp = s->dp;
}}

static void sd_problem(problem *pb, const double *zref, const double *zvel)
{{
    pb->zref = (const cplx *)(const void *)zref;
    pb->zvel = (const cplx *)(const void *)zvel;
    pb->period = SD_PERIOD;
    pb->terminal = SD_TERMINAL;
    pb->n_pts = SDTRACK_M;
    pb->horizon = SDTRACK_H;
    pb->c = &SD_SERIES;
}}

static void sd_send(sdtrack_state *s, const work *wk, const double y[SDTRACK_NX],
                    double u[SDTRACK_NU])
{{
    int j;
    for (j = 0; j < SDTRACK_NX; j++) s->y_prev[j] = y[j];
    s->out[0] = pmin(pmax(wk->u[0], -SD_SAT1), SD_SAT1);
    s->out[1] = pmin(pmax(wk->u[1], -SD_SAT2), SD_SAT2);
    u[0] = s->out[0];
    u[1] = s->out[1];
}}

void sdtrack_start(sdtrack_state *s, const double y[SDTRACK_NX], const double ref0[6],
                   const double zref[2 * SDTRACK_PREVIEW], const double zvel[2 * (SDTRACK_H + 1)],
                   double u[SDTRACK_NU])
{{
    problem pb;
    work wk;
    double a0, w0;
    int64_t i;
    sd_problem(&pb, zref, zvel);
    sd_layout(s, &wk);
    sd_input(y, ref0, ref0 + 2, ref0 + 4, SD_PHI21, SD_PHI22, SD_PERIOD, &a0, &w0);
    for (i = 0; i < SDTRACK_H; i++) {{
        wk.u[2 * i] = a0;
        wk.u[2 * i + 1] = w0;
    }}
    s->capped = gauss_newton(&pb, y, wk.u, 0, SD_FIRST_ITERATIONS, SD_DAMPING, SD_WEIGHT,
                             SD_LIM1, SD_LIM2, SD_VMIN, &wk, SD_QP_PASSES, SD_MAX_DV,
                             SD_MAX_DTH);
    sd_send(s, &wk, y, u);
}}

void sdtrack_step(sdtrack_state *s, const double y[SDTRACK_NX],
                  const double zref[2 * SDTRACK_PREVIEW], const double zvel[2 * (SDTRACK_H + 1)],
                  double u[SDTRACK_NU])
{{
    problem pb;
    work wk;
    double xh[SDTRACK_NX];
    int64_t i;
    sd_problem(&pb, zref, zvel);
    sd_layout(s, &wk);
    zoh_state(&SD_SERIES, s->y_prev, s->out[0], s->out[1], SD_PERIOD, xh); /* (29) */
    for (i = 0; i < 2 * SDTRACK_H - 2; i++) wk.u[i] = wk.u[i + 2]; /* the plan, shifted */
    s->capped += gauss_newton(&pb, xh, wk.u, 0, SD_ITERATIONS, SD_DAMPING, SD_WEIGHT, SD_LIM1,
                              SD_LIM2, SD_VMIN, &wk, SD_QP_PASSES, SD_MAX_DV, SD_MAX_DTH);
    sd_send(s, &wk, y, u);
}}

size_t sdtrack_state_size(void)
{{
    return sizeof(sdtrack_state);
}}

#ifdef SDTRACK_PLANT_STEP
/* The unicycle's exact ZOH step (25), the solver's own, for a processor-in-the-loop run
 * that closes the loop on the target (sdtrack pil). */
void sdtrack_plant_step(const double x[SDTRACK_NX], const double u[SDTRACK_NU], double tau,
                        double out[SDTRACK_NX])
{{
    zoh_state(&SD_SERIES, x, u[0], u[1], tau, out);
}}
#endif
"""
    readme = _readme(what, h, m, period, doubles, ints)
    return PredictiveCLaw(header=header, source=source, readme=readme, horizon=h, points=m)


def _readme(what: str, h: int, m: int, period: float, doubles: int, ints: int) -> str:
    size = 8 * (4 + 2 + 1 + doubles + ints + 4 * h)
    return f"""# Generated law: {what}

`sdtrack_law.h` and `sdtrack_law.c` hold the law's solver, the text the simulation's C loop
compiles (`engine/c/predictive_solver.c`), with its constants written in. C99, double, no
heap, no recursion, no global mutable state, no VLAs. `sdtrack_state` holds every work
array: {size} bytes at H = {h}, M = {m}.

## Use

```c
#include "sdtrack_law.h"

static sdtrack_state law;
static uint32_t k;

void control_timer_isr(void)   /* every SDTRACK_PERIOD = {period:g} s, at t_k */
{{
    double y[SDTRACK_NX], zref[2 * SDTRACK_PREVIEW], zvel[2 * (SDTRACK_H + 1)], u[SDTRACK_NU];
    read_sensors(y);           /* y_k = (x, y, V, theta) */
    reference_preview(k, zref, zvel);  /* z_d(t_k + j T / M), j = 0 ... H M; z_d'(t_k + i T) */
    if (k == 0) {{
        double ref0[6];        /* z_d(0), z_d'(0), z_d'(T) */
        reference_start(ref0);
        sdtrack_start(&law, y, ref0, zref, zvel, u);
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


def run_predictive_sil(law: Any, reference: Any, x0: Any, period: float, t_end: float, *,
                       plant: Any, input_limits: Any = None, timing: Any = None,
                       workdir: str | Path | None = None, title: str = "") -> Any:
    """The generated C of ``law`` in closed loop with the simulation's plant step, beside
    :func:`sdtrack.simulate.simulate` of the same arguments (a
    :class:`~sdtrack.codegen.sil.SilResult`).

    Raises
    ------
    ParameterError
        For a timing model (the generated law runs on the board's timer; SIL of the
        predictive law replays the nominal instants only) or per-loop gains.
    """
    from sdtrack.simulate import simulate

    if timing is not None:
        raise ParameterError("SIL of the predictive law runs the nominal sample instants; "
                             "give timing=None (remove the [timing] table) for sdtrack sil")
    sim = simulate(law, reference, x0, period, t_end, plant=plant, input_limits=input_limits)
    claw = generate_predictive(law, period, title=title, input_limits=input_limits)
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="sdtrack-sil-") as tmp:
            return _closed_loop(law, claw, Path(tmp), sim, reference, period)
    folder = Path(workdir)
    folder.mkdir(parents=True, exist_ok=True)
    return _closed_loop(law, claw, folder, sim, reference, period)


def _pointer(a: np.ndarray) -> Any:
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def _closed_loop(law, claw, folder, sim, reference, period) -> Any:
    """SIL: the compiled law through ctypes, the plant by the simulation's own ZOH step."""
    from sdtrack.codegen.build import HOST_FLAGS, STRICT_FLAGS, find_cc, run_tool
    from sdtrack.codegen.sil import SilResult
    from sdtrack.engine.predictive_kernel import zoh_state

    claw.write(folder)
    lib = folder / f"libsdtrack_law_{hashlib.sha256(claw.source.encode()).hexdigest()[:16]}.so"
    run_tool([*find_cc(), *STRICT_FLAGS, *HOST_FLAGS, "-fPIC", "-shared", "sdtrack_law.c",
              "-o", lib.name, "-lm"], "compiling the generated C", folder)
    c = ctypes.CDLL(str(lib.resolve()))
    dp = ctypes.POINTER(ctypes.c_double)
    c.sdtrack_state_size.restype = ctypes.c_size_t
    c.sdtrack_start.argtypes = [ctypes.c_void_p, dp, dp, dp, dp, dp]
    c.sdtrack_step.argtypes = [ctypes.c_void_p, dp, dp, dp, dp]
    state = ctypes.create_string_buffer(int(c.sdtrack_state_size()))
    n = len(sim.inputs)
    h, m = law.horizon, law.points
    zref = law.reference_positions([reference], n, period)[0]
    tv = np.arange(n + h + 1) * period
    dz = reference.derivatives(tv)[:, 1, :]
    d0 = reference.derivatives(np.array([0.0, period]))
    ref0 = np.ascontiguousarray([*d0[0, 0], *d0[0, 1], *d0[1, 1]], dtype=float)
    x = np.array(sim.states[0], dtype=float)
    states, inputs = [x.copy()], []
    u = np.zeros(2)
    for k in range(n):
        window = zref[k * m:k * m + h * m + 1]
        zr = np.ascontiguousarray(np.stack([window.real, window.imag], -1).ravel())
        zv = np.ascontiguousarray(dz[k:k + h + 1].ravel())
        y = np.ascontiguousarray(x)
        if k == 0:
            c.sdtrack_start(state, _pointer(y), _pointer(ref0), _pointer(zr), _pointer(zv),
                            _pointer(u))
        else:
            c.sdtrack_step(state, _pointer(y), _pointer(zr), _pointer(zv), _pointer(u))
        inputs.append(u.copy())
        x = zoh_state(x, float(u[0]), float(u[1]), float(period))
        states.append(x.copy())
    return SilResult(times=sim.times, inputs_c=np.array(inputs), inputs_sim=sim.inputs,
                     states_c=np.array(states), states_sim=sim.states,
                     input_names=tuple(sim.plant.input_names), lsb=None, claw=claw)


PIL_TOLERANCE = 1e-9
"""Largest relative mismatch of a PIL run of the predictive law that passes: newlib's
``sin``, ``cos`` and ``atan2`` may differ from the host's C library in the last bit, and
the closed loop carries such differences on (it does not amplify them: it tracks)."""


@dataclass
class PredictivePilResult:
    """A PIL run of the predictive law on the emulated Cortex-M4, the loop closed on the
    target through the plant's exact ZOH step: its inputs and states beside the
    simulation's, and the footprint (as :class:`~sdtrack.codegen.pil.PilResult`; double
    precision, so a relative mismatch instead of LSBs)."""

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
    def passed(self) -> bool:
        return all(v <= PIL_TOLERANCE for v in self.mismatch().values())

    def report(self) -> str:
        lines = [f"{n}: max mismatch {v:.3g} relative over {len(self.inputs_sim)} steps"
                 for n, v in self.mismatch().items()]
        lines += [f"flash: {self.flash_bytes} B (the law's code and constants, the C library's "
                  "double routines included, Cortex-M4 -Os)",
                  f"RAM: {self.state_bytes} B of sdtrack_state (H = {self.horizon}), "
                  f"{self.static_ram_bytes} B static",
                  f"stack: {self.stack_bytes} B (deepest call chain from sdtrack_step, the C "
                  "library's routines not counted)",
                  f"instructions per step: ~{self.instructions_per_step:.0f} (QEMU icount; "
                  "double precision runs in software on the M4's single-precision FPU)"]
        return "\n".join(lines)


def run_predictive_pil(law: Any, reference: Any, x0: Any, period: float, t_end: float, *,
                       plant: Any, input_limits: Any = None, timing: Any = None,
                       workdir: str | Path | None = None, title: str = "",
                       timeout: float = 600.0) -> PredictivePilResult:
    """Replay the simulation's samples and reference preview through the generated
    predictive law on QEMU's Cortex-M4 (``mps2-an386``), double precision, and compare its
    inputs with the simulation's.

    Raises
    ------
    ParameterError
        For a timing model (the replay is the nominal loop's).
    ToolchainError
        If the cross toolchain or QEMU is missing.
    """
    from sdtrack.codegen.pil import cross_tools
    from sdtrack.simulate import simulate

    if timing is not None:
        raise ParameterError("PIL of the predictive law replays the nominal sample instants; "
                             "give timing=None (remove the [timing] table) for sdtrack pil")
    tools = cross_tools()
    sim = simulate(law, reference, x0, period, t_end, plant=plant, input_limits=input_limits)
    claw = generate_predictive(law, period, title=title, input_limits=input_limits)
    n = len(sim.inputs)
    zref = law.reference_positions([reference], n, period)[0]
    dz = reference.derivatives(np.arange(n + law.horizon + 1) * period)[:, 1, :]
    d0 = reference.derivatives(np.array([0.0, period]))

    def rows(name: str, values: np.ndarray, dims: str) -> str:
        body = ", ".join(float(v).hex() for v in np.asarray(values, float).ravel())
        return f"static const double {name}{dims} = {{{body}}};\n"

    data = (f"#define PIL_STEPS {n}\n"
            + rows("pil_x0", np.asarray(sim.states)[0], "[SDTRACK_NX]")
            + rows("pil_ref0", [*d0[0, 0], *d0[0, 1], *d0[1, 1]], "[6]")
            + rows("pil_zref", np.stack([zref.real, zref.imag], -1), f"[{2 * zref.size}]")
            + rows("pil_zvel", dz, f"[{dz.size}]"))
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix="sdtrack-pil-") as tmp:
            return _pil_build_and_run(Path(tmp), tools, claw, data, sim, law, timeout)
    folder = Path(workdir)
    folder.mkdir(parents=True, exist_ok=True)
    return _pil_build_and_run(folder, tools, claw, data, sim, law, timeout)


def _pil_build_and_run(folder, tools, claw, data, sim, law, timeout) -> PredictivePilResult:
    from sdtrack.codegen.build import STRICT_FLAGS, ToolchainError, harness_file, run_tool
    from sdtrack.codegen.pil import (
        CROSS_GCC,
        INSTRUCTIONS_PER_TICK,
        QEMU,
        QEMU_ARGS,
        TARGET_FLAGS,
        _flash,
        _ram,
        _stack_depth,
    )

    claw.write(folder)
    for name in ("pil_predictive_main.c", "pil_startup.c", "pil_cortex_m4.ld"):
        (folder / name).write_text(harness_file(name), encoding="utf-8")
    (folder / "pil_data.h").write_text(data, encoding="utf-8")
    gcc = tools[CROSS_GCC]
    harness = [gcc, *TARGET_FLAGS, "-std=gnu99", "-Wall", "-ffunction-sections", "-c"]
    run_tool([gcc, *TARGET_FLAGS, *STRICT_FLAGS, "-DSDTRACK_PLANT_STEP", "-ffunction-sections",
              "-fstack-usage", "-fcallgraph-info=su", "-c", "sdtrack_law.c", "-o",
              "sdtrack_law.o"], "cross-compiling the generated C", folder)
    run_tool([*harness, "pil_startup.c", "-o", "pil_startup.o"], "cross-compiling the start-up",
             folder)
    run_tool([*harness, "-DSDTRACK_PLANT_STEP", "pil_predictive_main.c", "-o", "pil_main.o"],
             "cross-compiling the PIL program", folder)
    run_tool([*harness, "-DSDTRACK_PLANT_STEP", "-DPIL_NO_LAW", "pil_predictive_main.c", "-o",
              "pil_stub.o"], "cross-compiling the PIL baseline", folder)
    link = [gcc, *TARGET_FLAGS, "--specs=rdimon.specs", "-T", "pil_cortex_m4.ld",
            "-Wl,--gc-sections"]
    run_tool([*link, "pil_startup.o", "pil_main.o", "sdtrack_law.o", "-o", "pil.elf", "-lm"],
             "linking the PIL image", folder)
    run_tool([*link, "pil_startup.o", "pil_stub.o", "-o", "pil_stub.elf", "-lm"],
             "linking the PIL baseline", folder)
    flash = _flash(tools, folder / "pil.elf") - _flash(tools, folder / "pil_stub.elf")
    static = _ram(tools, folder / "sdtrack_law.o")
    stack = _stack_depth((folder / "sdtrack_law.ci").read_text(encoding="utf-8"))
    out = run_tool([tools[QEMU], *QEMU_ARGS, "-kernel", "pil.elf"], "running the emulator",
                   folder, timeout=timeout).stdout
    def read(tag: str) -> np.ndarray:
        bits = [m.group(1).split() for m in re.finditer(rf"^{tag} \d+ (.+)$", out, re.M)]
        return np.array([[np.frombuffer(bytes.fromhex(b), ">f8")[0] for b in row]
                         for row in bits])

    got, states = read("u"), read("x")
    if got.shape != np.shape(sim.inputs) or states.shape != np.shape(sim.states):
        raise ToolchainError(f"the emulated program printed {len(got)} of {len(sim.inputs)} "
                             f"steps: {out.strip().splitlines()[-1:]}")
    ticks = int(re.search(r"^ticks (\d+)", out, re.M).group(1))
    state = int(re.search(r"^state (\d+)", out, re.M).group(1))
    return PredictivePilResult(got, np.asarray(sim.inputs), states, np.asarray(sim.states),
                               tuple(sim.plant.input_names), flash, state, static, stack,
                               ticks * INSTRUCTIONS_PER_TICK / len(got), law.horizon, claw)
