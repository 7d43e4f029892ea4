"""The predictive law's solver in C on the host: its extern and its exported pieces.

The law's one product implementation is its C: the solver ``engine/c/predictive_solver.c``
and its one period ``engine/c/predictive_extern.c``, which the law's state machine calls as
an extern in the one loop of ``engine/c/loop.c`` (:mod:`sdtrack.laws.predictive`) and the
deliverable compiles. This module builds that extern (:func:`solve_extern`, the library of
:func:`solver_library` that the law's kernels link) and loads the solver's pieces, exported by
``engine/c/predictive.c``, for the bound, the NMPC peer and the tests. Their oracles: the
KKT conditions and SLSQP for the QP, the event-driven timing oracle, the NMPC peer
(``tests/test_predictive.py``, ``tests/test_timing.py``, ``tests/test_nmpc.py``).
"""

from __future__ import annotations

import ctypes
import functools
import threading
from typing import Any

import numpy as np

from sdtrack.engine.c_build import available, packaged_library
from sdtrack.ir.externs import Extern, config_name, register

FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")
_LIB: dict[str, Any] = {}


def library() -> Any:
    """The compiled library (built once into the kernel cache)."""
    return packaged_library(SOURCES[0], FLAGS, native=True, includes=SOURCES[1:])


SOURCES = ("predictive.c", "predictive_solver.c")
"""The packaged C files of the solver's exported pieces (``engine/c``)."""


def _exports() -> Any:
    """The library with the argument types of its exported solver pieces set."""
    lib = _LIB.get("lib")
    if lib is not None:
        return lib
    lib = ctypes.CDLL(str(library()))
    i64, dp, d = ctypes.c_int64, ctypes.c_void_p, ctypes.c_double
    lib.sdtrack_zoh_state.argtypes = [dp, dp, d, d, d, dp]
    lib.sdtrack_zoh_state.restype = None
    lib.sdtrack_residuals.argtypes = [dp, dp, dp, dp, dp, i64, d, i64, i64, d, dp, dp, i64]
    lib.sdtrack_residuals.restype = d
    lib.sdtrack_sd_input.argtypes = [dp, dp, dp, dp, d, d, d, dp]
    lib.sdtrack_sd_input.restype = None
    lib.sdtrack_qp_step.argtypes = [dp, dp, dp, dp, dp, d, dp, i64, i64]
    lib.sdtrack_qp_step.restype = i64
    lib.sdtrack_gauss_newton.argtypes = [dp, dp, dp, dp, dp, i64, d, i64, i64, i64, d, d, d, d,
                                         d, d, i64, d, d]
    lib.sdtrack_gauss_newton.restype = i64
    _LIB["lib"] = lib
    return lib


@functools.cache
def _coefficients() -> np.ndarray:
    """The series coefficients the solver reads (made once: the bound calls the solver's
    pieces thousands of times)."""
    from sdtrack.engine import zoh_series as zs

    out = np.ascontiguousarray(np.concatenate([zs.SINC, zs.G, zs.H]), dtype=np.float64)
    out.flags.writeable = False
    return out


def _f64(a: Any) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def zoh_state(x: Any, a: float, w: float, tau: float) -> np.ndarray:
    """The exact ZOH step of the unicycle (25) from ``x`` over ``tau`` with the inputs
    ``(a, w)`` held: the estimator (29) with ``R_q`` exact, as the law's solver computes it
    (``zoh_state`` of ``engine/c/predictive_solver.c``)."""
    x = _f64(x)
    if x.shape != (4,):
        raise ValueError(f"zoh_state needs the unicycle's 4 states, got shape {x.shape}")
    out = np.empty(4)
    _exports().sdtrack_zoh_state(_coefficients().ctypes.data, x.ctypes.data, float(a),
                                 float(w), float(tau), out.ctypes.data)
    return out


def residuals(x: Any, u: np.ndarray, zref: np.ndarray, zvel: np.ndarray, k0: int,
              period: float, n_pts: int, horizon: int, terminal: float, r: np.ndarray,
              jac: np.ndarray, want_jac: bool) -> float:
    """The residuals of (P1) from ``x`` under the plan ``u`` into ``r`` (``r[2 q]``,
    ``r[2 q + 1]``: the position error at the ``q``-th of ``n_pts`` points per period, then
    the terminal flat-velocity error ``terminal T (z'(t_H) - z_d'(t_H))``), their exact
    Jacobian into ``jac`` (rows of ``2 horizon``) if ``want_jac``; returns the cost
    ``|r|^2 / 2``. ``zref[k0 + q + 1]``, ``zvel[k0 // n_pts + horizon]``: the reference
    positions and velocity (complex)."""
    x, u = _f64(x), _f64(u)
    if x.shape != (4,) or int(horizon) < 1 or int(n_pts) < 1 or u.shape != (2 * horizon,):
        raise ValueError("residuals needs 4 states, horizon >= 1, n_pts >= 1 and 2 horizon "
                         f"inputs, got {x.shape}, {horizon}, {n_pts}, {u.shape}")
    zr = np.ascontiguousarray(zref, dtype=np.complex128)
    zv = np.ascontiguousarray(zvel, dtype=np.complex128)
    rows = 2 * n_pts * horizon + 2
    if r.shape != (rows,) or r.dtype != np.float64 or not r.flags.c_contiguous:
        raise ValueError(f"residuals needs r as a C-contiguous float64 array of {rows}")
    if want_jac and (jac.shape != (rows, 2 * horizon) or jac.dtype != np.float64
                     or not jac.flags.c_contiguous):
        raise ValueError(f"residuals needs jac as a C-contiguous float64 array "
                         f"({rows}, {2 * horizon})")
    cost = _exports().sdtrack_residuals(
        _coefficients().ctypes.data, x.ctypes.data, u.ctypes.data, zr.ctypes.data,
        zv.ctypes.data, int(k0), float(period), int(n_pts), int(horizon), float(terminal),
        r.ctypes.data, jac.ctypes.data if want_jac else None, int(bool(want_jac)))
    if np.isnan(cost):
        raise MemoryError("the predictive law's residuals could not allocate their work array")
    return float(cost)


def sd_input(x: Any, z: Any, dz: Any, dz1: Any, phi21: float, phi22: float,
             period: float) -> tuple[float, float]:
    """The SD law's input (29)-(31) at the estimate ``x``, as the predictive law starts its
    plan from it: ``z``, ``dz`` the reference and its velocity at ``t_k``, ``dz1`` the
    velocity at ``t_{k+1}``, ``phi21``, ``phi22`` the error transition's second row."""
    out = np.empty(2)
    _exports().sdtrack_sd_input(_f64(x).ctypes.data, _f64(z).ctypes.data,
                                _f64(dz).ctypes.data, _f64(dz1).ctypes.data, float(phi21),
                                float(phi22), float(period), out.ctypes.data)
    return float(out[0]), float(out[1])


def qp_step(a: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, slack: np.ndarray,
            period: float, max_changes: int) -> tuple[np.ndarray, int]:
    """One Gauss-Newton subproblem of the law, ``min d' A d / 2 + g' d`` within the box
    ``lo <= d <= hi`` and the cumulative speed floors ``T sum_{i<=j} d_{2i} + slack_j >= 0``,
    by the solver's active-set method (``qp_step`` of ``engine/c/predictive_solver.c``):
    returns ``d`` and the passes it took, negated when it stopped at the cap ``max_changes``
    (>= 1) rather than at a solution."""
    if int(max_changes) < 1:
        raise ValueError(f"qp_step needs max_changes >= 1, got {max_changes}")
    a, g, lo, hi, slack = (_f64(v) for v in (a, g, lo, hi, slack))
    n = g.size
    if a.shape != (n, n) or lo.shape != (n,) or hi.shape != (n,) or 2 * slack.size != n:
        raise ValueError("qp_step needs A (n, n), g, lo, hi (n,) and slack (n / 2,)")
    d = np.empty(n)
    passes = _exports().sdtrack_qp_step(a.ctypes.data, g.ctypes.data, lo.ctypes.data,
                                        hi.ctypes.data, slack.ctypes.data, float(period),
                                        d.ctypes.data, n, int(max_changes))
    if passes == 0:
        raise MemoryError("qp_step could not allocate its work arrays")
    return d, int(passes)


def gauss_newton(x: Any, u: np.ndarray, zref: np.ndarray, zvel: np.ndarray, k0: int,
                 period: float, n_pts: int, iterations: int, damping: float, weight: float,
                 terminal: float, lim1: float, lim2: float, v_min: float,
                 qp_passes: int = 0) -> int:
    """``iterations`` of the law's Gauss-Newton steps on the plan ``u`` (``2 H`` inputs,
    float64, C-contiguous; in place, feasible on return) from the estimate ``x`` at the
    reference point ``k0`` (see :func:`residuals`), each subproblem solved by
    :func:`qp_step` within ``|a| <= lim1``, ``|w| <= lim2``, the speed floor ``v_min`` and
    the trust region of :mod:`sdtrack.engine.zoh_series`. Returns how many subproblems
    stopped at the pass limit ``qp_passes`` (0: ``4 * 2H + 4``)."""
    from sdtrack.engine import zoh_series as zs

    if u.dtype != np.float64 or not u.flags.c_contiguous or u.ndim != 1 or u.size % 2:
        raise ValueError("gauss_newton needs the plan u as a C-contiguous float64 array of 2 H")
    zr = np.ascontiguousarray(zref, dtype=np.complex128)
    zv = np.ascontiguousarray(zvel, dtype=np.complex128)
    capped = _exports().sdtrack_gauss_newton(
        _coefficients().ctypes.data, _f64(x).ctypes.data, u.ctypes.data, zr.ctypes.data,
        zv.ctypes.data, int(k0), float(period), int(n_pts), u.size // 2, int(iterations),
        float(damping), float(weight), float(terminal), float(lim1), float(lim2),
        float(v_min), int(qp_passes), float(zs.MAX_DV), float(zs.MAX_DTH))
    if capped < 0:
        raise MemoryError("gauss_newton could not allocate its work arrays")
    return int(capped)


NEEDS_C = ("the predictive law's solver runs compiled C only, and no C compiler works here: "
           "install one (gcc or clang), or the ziglang wheel (pip install \"sdtrack[zig]\") "
           "for zig cc")
"""The one refusal of the predictive law where no C compiler works (every engine runs its
solver's C: the C engine in the kernel, the numpy reference engine through ctypes)."""


def solver_options(law: Any) -> tuple[float, ...]:
    """``px_options`` of ``engine/c/predictive_extern.c`` for ``law``, the first inputs of its
    extern: ``H``, ``M``, the iteration counts, the pass limit (0: ``4 (2 H) + 4``), the
    damping, the terminal weight and the trust region of :mod:`sdtrack.engine.zoh_series`."""
    from sdtrack.engine import zoh_series as zs

    return (float(law.horizon), float(law.points), float(law.iterations),
            float(law.first_iterations), float(law.qp_passes or 0), float(law.damping),
            float(law.terminal), float(zs.MAX_DV), float(zs.MAX_DTH))


def series_define(literal: Any = None) -> str:
    """``#define PX_COEF ...``: the series coefficients of :mod:`sdtrack.engine.zoh_series`
    written by ``literal`` (default the shortest double literal; the deliverable's float
    build gives float literals)."""
    from sdtrack.engine import zoh_series as zs
    from sdtrack.ir.emit_c import c_double

    lit = literal or c_double
    return "#define PX_COEF " + ", ".join(lit(float(c)) for c in (*zs.SINC, *zs.G, *zs.H))


SOLVE_SYMBOL = "sdtrack_predictive_solve"


def solver_library() -> Any:
    """The law's extern in C, ``sdtrack_predictive_solve`` of ``engine/c/predictive_extern.c``
    (``PX_HOST``), compiled once into the kernel cache (with the kernels' flags: the same
    bits, and ``-march=native`` makes it 17 % faster): every kernel of the law links it, and
    the reference engine calls it through ctypes. A missing compiler is the one refusal of
    :data:`NEEDS_C`; a compiler that fails on it says so."""
    from sdtrack.engine.c_build import build, native_target, packaged_source
    from sdtrack.engine.c_lanes import FLAGS as KERNEL_FLAGS
    from sdtrack.engine.cache import cache_dir
    from sdtrack.engine.compiler import ToolchainError
    from sdtrack.errors import ParameterError

    where = ("solver", str(cache_dir()))  # the cache folder may change within a process
    with _SOLVER_LOCK:  # kernels built at once on several threads wait for one build
        lib = _LIB.get(where)
        if lib is None:
            files = {"solve.c": f"#define PX_HOST\n{series_define()}\n"
                                '#include "predictive_extern.c"\n',
                     **{n: packaged_source(n)
                        for n in ("predictive_extern.c", "predictive_solver.c")}}
            try:
                lib = _LIB[where] = build(files, "solve.c",
                                          "".join(files.values()) + native_target(),
                                          KERNEL_FLAGS)
            except ToolchainError as exc:
                why = NEEDS_C if not available() else "the predictive law's solver did not compile"
                raise ParameterError(f"{why} ({exc})") from None
    return lib


_SOLVER_LOCK = threading.Lock()


def solve_extern(law: Any) -> Extern:
    """One period of ``law``'s solver as an extern of the one loop, for its horizon and points
    per period (the sizes of its inputs): ``sdtrack_predictive_solve`` of
    :func:`solver_library`, which the kernels link (the solver is compiled once, not into
    each kernel); its inputs are :func:`solver_options`, then what varies per loop or per
    step (the estimate, ``first``, the limits, the SD start's gains, ``T``, the effort
    weight, the actuator's limits, the plan, the preview). Counts ``qp_capped``. Its
    float64 form for the numpy reference engine and the one-step stepper is the same
    function, called on the whole batch through ctypes: the solver has one
    implementation."""
    h, m = law.horizon, law.points
    n_in = 9 + 14 + 2 * h + law.preview_width
    n_out = 2 * h + 2
    numpy = functools.partial(_solve_rows, n_out)  # a module function: the law pickles
    source = (f"/* one period of the predictive law (P1): engine/c/predictive_extern.c, "
              f"linked */\nvoid {SOLVE_SYMBOL}(const double *in, double *out);\n")
    return register(Extern(config_name("predictive.solve", h, m), n_in, n_out, numpy,
                           vectorized=True, c_symbol=SOLVE_SYMBOL, c_source=source,
                           c_library=solver_library, counters=("qp_capped",),
                           title="one period of the predictive law's solver (P1)"))


def _solve_rows(n_out: int, *args: Any) -> tuple:
    """The extern's float64 form on a batch: every loop's inputs (arrays of one value per
    loop, or shared numbers) as the rows of one call of ``sdtrack_predictive_solve_rows``
    through ctypes; its ``n_out`` outputs and its count, each of the batch's shape."""
    where = ("solve", str(solver_library()))
    fn = _LIB.get(where)
    if fn is None:
        fn = getattr(ctypes.CDLL(where[1]), SOLVE_SYMBOL + "_rows")
        fn.argtypes = [ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64,
                       ctypes.c_void_p]
        fn.restype = None
        _LIB[where] = fn
    values = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in args))
    shape = values[0].shape
    rows = np.ascontiguousarray(np.stack([v.reshape(-1) for v in values], axis=1))
    out = np.empty((rows.shape[0], n_out + 1))
    fn(rows.shape[0], rows.shape[1], rows.ctypes.data, n_out + 1, out.ctypes.data)
    return (*(out[:, j].reshape(shape) for j in range(n_out)),
            out[:, n_out].astype(np.int64).reshape(shape))


def c_required() -> str | None:
    """Why the predictive law cannot run here (None: it can): no working C compiler, which
    its solver needs on every engine (:data:`NEEDS_C`)."""
    return None if available() else NEEDS_C
