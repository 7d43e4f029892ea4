"""The predictive law on the C engine: ``engine/c/predictive.c``, compiled once.

The law's one product implementation: its solver (``engine/c/predictive_solver.c``, the
deliverable's too) as a state machine in the one loop of ``engine/c/loop.c``, the loop every
traced law runs in too (:func:`run`), and the solver's pieces for the bound, the NMPC peer
and the tests. Its oracles: the KKT conditions and SLSQP for the QP, the event-driven timing
oracle, the NMPC peer (``tests/test_predictive.py``, ``tests/test_timing.py``,
``tests/test_nmpc.py``).
"""

from __future__ import annotations

import ctypes
import functools
from typing import Any

import numpy as np

from sdtrack.engine.c_build import batch_rows, packaged_library, run_sliced
from sdtrack.ir.columns import COLUMNS

if COLUMNS != ("interval", "remaining", "fresh", "offset", "d1", "d2", "run", "pre", "apply",
               "delay", "grid"):  # the TM_* indices of engine/c/loop.h
    raise ImportError("engine/c/loop.h's timing columns differ from sdtrack.run.timing")

FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")
_LIB: dict[str, Any] = {}


def library() -> Any:
    """The compiled library (built once into the kernel cache)."""
    return packaged_library("predictive.c", FLAGS, native=True,
                            includes=("predictive_solver.c", "loop.h", "loop.c",
                                      "loop_export.c"))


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


class RunContext(ctypes.Structure):
    """``run_context`` of ``engine/c/predictive.c``: what the law reads besides its
    per-loop parameters (field for field, in order)."""

    _fields_ = [("zref", ctypes.c_void_p), ("zvel", ctypes.c_void_p),
                ("ref0", ctypes.c_void_p), ("coefficients", ctypes.c_void_p),
                ("n_zref", ctypes.c_int64), ("zlen", ctypes.c_int64),
                ("zvlen", ctypes.c_int64), ("period", ctypes.c_double),
                ("terminal", ctypes.c_double), ("damping", ctypes.c_double),
                ("weight", ctypes.c_double), ("max_dv", ctypes.c_double),
                ("max_dth", ctypes.c_double), ("n_pts", ctypes.c_int64),
                ("horizon", ctypes.c_int64), ("iterations", ctypes.c_int64),
                ("first_iterations", ctypes.c_int64), ("qp_passes", ctypes.c_int64),
                ("predict_lost", ctypes.c_int64)]


def _loop_kernel() -> Any:
    """``sdtrack_kernel`` of the predictive library: the one loop of ``engine/c/loop.c``
    with the law as its state machine."""
    fn = _LIB.get("kernel")
    if fn is None:
        from sdtrack.engine.c_kernel import kernel_function

        fn = _LIB["kernel"] = kernel_function(library())
    return fn


def run(states: np.ndarray, inputs: np.ndarray, zref: np.ndarray, zvel: np.ndarray,
             ref0: np.ndarray, noise: np.ndarray, noisy: bool, period: float, n_pts: int,
             horizon: int, iterations: int, first_iterations: int, damping: float,
             weight: float, terminal: float, plan: np.ndarray, sat: np.ndarray,
             qp_passes: int, capped: np.ndarray, tm: np.ndarray, xs: np.ndarray, timed: int,
             threads: int = 1) -> None:
    """Every loop of the batch through the one loop (``engine/c/loop.c``), the law its state
    machine; a batch cut into ``threads`` slices run at once (the loops are independent).
    ``plan`` (B or 1, 5): each loop's L1, L2, V_min, phi21, phi22; ``sat`` (B or 1, 2) the
    actuator's limits, which the law knows; ``timed``: 0 perfect timing, 1 a timing table
    ``tm``, 2 the same predicting over lost samples. ``capped`` receives, per loop, the
    subproblems stopped at the pass limit."""
    from sdtrack.engine import zoh_series as zs

    fn = _loop_kernel()
    n_loops, n_steps = states.shape[0], inputs.shape[1]
    zref = np.ascontiguousarray(zref, dtype=np.complex128)
    zvel = np.ascontiguousarray(zvel, dtype=np.complex128)
    ref0 = _f64(ref0)
    rows = max(plan.shape[0], sat.shape[0])
    par = _f64(np.concatenate([np.broadcast_to(plan, (rows, 5)),
                               np.broadcast_to(sat, (rows, 2))], axis=1))
    lim = _f64(np.broadcast_to(sat, (rows, 2)))
    coef = _coefficients()

    def context(lo: int, hi: int) -> RunContext:  # loop b of a slice is loop lo + b
        zr, zv, r0 = batch_rows(zref, lo, hi), batch_rows(zvel, lo, hi), batch_rows(ref0, lo, hi)
        return RunContext(zr.ctypes.data, zv.ctypes.data, r0.ctypes.data, coef.ctypes.data,
                          zr.shape[0], zref.shape[1], zvel.shape[1], float(period),
                          float(terminal), float(damping), float(weight), float(zs.MAX_DV),
                          float(zs.MAX_DTH), int(n_pts), int(horizon), int(iterations),
                          int(first_iterations), int(qp_passes), int(timed == 2))
    if not (states.flags.c_contiguous and inputs.flags.c_contiguous
            and states.dtype == inputs.dtype == np.float64):
        raise ValueError("the C predictive loop needs C-contiguous float64 states and inputs")
    if timed and not (xs.flags.c_contiguous and xs.dtype == np.float64
                      and xs.shape == states.shape):
        raise ValueError("the C predictive loop needs C-contiguous float64 sample states "
                         "shaped like the states")
    x0 = _f64(states[:, 0])
    ref = np.zeros((1, n_steps + 1, 8))  # the law reads its preview from ctx, not rows
    ref_pos, acc = np.zeros((1, 1, 2)), np.zeros((n_loops, 1))
    w = _f64(noise) if noisy else np.zeros(1)
    tmc = _f64(tm)
    counts = np.zeros((n_loops, 2), dtype=np.int64)

    def one(lo: int, hi: int) -> None:
        pa, li, tb = batch_rows(par, lo, hi), batch_rows(lim, lo, hi), batch_rows(tmc, lo, hi)
        fn(hi - lo, n_steps, x0[lo:hi].ctypes.data, ref.ctypes.data, 1, ref_pos.ctypes.data,
           pa.ctypes.data, pa.shape[0], coef.ctypes.data, 0, li.ctypes.data, li.shape[0],
           w[lo:hi].ctypes.data if noisy else w.ctypes.data, int(noisy), float(period),
           states[lo:hi].ctypes.data, inputs[lo:hi].ctypes.data, 1, acc[lo:hi].ctypes.data, 0,
           0, tb.ctypes.data, tb.shape[0], int(bool(timed)),
           xs[lo:hi].ctypes.data if timed else None, counts[lo:hi].ctypes.data,
           ctypes.byref(context(lo, hi)))

    run_sliced(one, n_loops, threads)
    failed = int(counts[:, 1].sum())
    if failed:
        raise MemoryError(f"the C predictive loop could not allocate its work arrays for "
                          f"{failed} loops")
    capped += counts[:, 0]
