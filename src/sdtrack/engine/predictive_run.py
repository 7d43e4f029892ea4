"""Running the multistep predictive law (P1): its per-run inputs and the choice of kernel.

:class:`~sdtrack.laws.predictive.PredictiveSD` holds the law's parameters and its
per-step inputs (the reference preview, the per-loop constants); this module feeds them to
its compiled loop, the C file ``engine/c/predictive.c`` (:mod:`sdtrack.engine.c_predictive`).
The law's solver has no numpy form: without a C compiler it is refused with
:data:`NEEDS_C`.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from sdtrack.engine import c_build
from sdtrack.ir.columns import COLUMNS

NEEDS_C = ("the predictive law's solver runs compiled C only, and no C compiler works here: "
           "install one (gcc or clang), or the ziglang wheel (pip install \"sdtrack[zig]\") "
           "for zig cc")


def run_predictive(law: Any, states: np.ndarray, inputs: np.ndarray, refs: list,
                   period: float, noise: np.ndarray | None, saturation: np.ndarray,
                   engine: str = "auto", batch: tuple[int, ...] | None = None,
                   table: np.ndarray | None = None,
                   sample_states: np.ndarray | None = None, truth: Any = None,
                   model: Any = None) -> np.ndarray:
    """Fill ``states (B, N+1, 4)`` (``states[:, 0]`` given) and ``inputs (B, N, 2)`` with
    ``law``'s closed loops: on the C loop (``engine`` ``"c"``, or ``"auto"`` where a C
    compiler works; else a :class:`~sdtrack.errors.ParameterError` saying what to
    install). Returns, per loop, how many
    subproblems stopped at the pass limit ``qp_passes``.

    ``table`` (B or 1, N+1, len(:data:`sdtrack.run.timing.COLUMNS`)): the loops' timing tables
    (None: perfect timing); the loop then follows it
    (the timed loop of ``engine/c/loop.c``), ``states`` stay on the nominal
    grid, ``inputs[:, k]`` is the input applied at the end of step ``k`` and
    ``sample_states`` (shaped like ``states``) receives the states at the sample instants.

    ``truth`` (a :class:`~sdtrack.model.truth.Truth` checked against the law's ``model``):
    the loop integrates it (``states`` are its states) and the law samples the model's
    states of it, predicting with its own model (:func:`truth_loop`).
    """
    n_steps = inputs.shape[1]
    zref = law.reference_positions(refs, n_steps, period)
    tv = np.arange(n_steps + law.horizon + 1) * period
    dz = np.stack([r.derivatives(tv)[:, 1, :] for r in refs])
    zvel = np.ascontiguousarray(dz[..., 0] + 1j * dz[..., 1])
    ref0 = np.stack([r.derivatives(np.array([0.0, period])) for r in refs])
    ref0 = np.ascontiguousarray(np.stack([ref0[:, 0, 0], ref0[:, 0, 1], ref0[:, 1, 1]], 1))
    plan = law.plan_rows(period, (states.shape[0],) if batch is None else batch)
    noisy = noise is not None
    w = noise if noisy else np.zeros((1, 1, 4))
    capped = np.zeros(states.shape[0], dtype=np.int64)
    args = (states, inputs, zref, zvel, ref0, w, noisy, period, law.points, law.horizon,
            law.iterations, law.first_iterations, law.damping,
            law.effort * (period * period / 2) ** 2, law.terminal, plan,
            np.ascontiguousarray(saturation, dtype=float), law.qp_passes or 0, capped,
            *_timed_args(table, sample_states, law.lost_samples == "predict"))
    parallel = states.shape[0] >= c_build.PARALLEL_FROM
    from sdtrack.engine import c_predictive
    from sdtrack.engine.compiler import ToolchainError
    from sdtrack.errors import ParameterError

    if engine == "auto":
        problem = c_required()
        if problem:
            raise ParameterError(problem)
    try:
        kernel, hold_params = (None, None) if truth is None else truth_loop(truth, model)
        c_predictive.run(*args, threads=(os.cpu_count() or 1) if parallel else 1,
                         kernel=kernel, hold_params=hold_params)
    except ToolchainError as exc:
        raise ParameterError(f"{NEEDS_C} ({exc})") from None
    return capped


def truth_loop(truth: Any, model: Any) -> tuple[Any, np.ndarray]:
    """The predictive loop on ``truth`` (compiled once per truth structure) and the values of
    its hold's parameters: the truth's traced hold step is the loop's plant, the law's
    samples the model's states of it (:func:`sdtrack.engine.c_predictive.truth_parts`)."""
    from sdtrack.engine import c_predictive

    hold, sizes, hold_params = c_predictive.truth_parts(truth, model)
    return c_predictive.truth_kernel(c_predictive.truth_kernel_source(hold, sizes)), hold_params


def c_required() -> str | None:
    """Why the predictive law cannot run here under ``engine="auto"`` (None: it can): no
    working C compiler, or ``$SDTRACK_ENGINE`` asking for the numpy reference engine, which
    has no form of the law's solver (checked, like every value of the variable, first)."""
    choice = c_build.auto_engine()
    if os.environ.get(c_build.ENGINE_VAR, "") == "numpy":
        return (f"${c_build.ENGINE_VAR}=numpy asks for the numpy reference engine, and the "
                "predictive law's solver has no numpy form: unset it, or set it to 'c'")
    return None if choice == "c" else NEEDS_C


def _timed_args(table: np.ndarray | None, sample_states: np.ndarray | None,
                predict_lost: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """``(tm, xs, timed)`` of the kernels: placeholders and 0 for perfect timing; 2 when the
    law predicts over a lost sample, else 1."""
    if table is None:
        return np.zeros((1, 1, len(COLUMNS))), np.zeros((1, 1, 4)), 0
    if sample_states is None:
        raise ValueError("a timed run needs sample_states, shaped like the states")
    return np.ascontiguousarray(table, dtype=float), sample_states, 2 if predict_lost else 1
