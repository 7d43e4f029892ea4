"""The compiled closed loop shared by every arithmetic: sampler -> law -> hold -> plant.

:func:`closed_loop_kernel` builds one numba kernel that loops over the loops of a batch and,
inside, over the time steps. What differs between arithmetics is passed in:

* ``measure(row, adc, cnt, buf)``: the sample as the law sees it (float: the state itself;
  fixed point: the ADC's raw integers);
* ``law_first`` / ``law_next``: the law at ``k < lag`` and after, with the uniform signature
  ``law(y, u_prev, r_m, r_k, r_k1, c, P, cnt)``;
* ``out_scale``: the real value of one output unit (1 in float, ``2**-frac`` in fixed point).
"""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np
from numba.np.unsafe.ndarray import to_fixed_tuple

jit = numba.njit(cache=False, error_model="numpy")


@jit
def ref_at(r, b, k):
    """``(z_d, z_d', z_d'')`` of reference ``b`` at step ``k`` as nested tuples."""
    return (
        (r[b, k, 0, 0], r[b, k, 0, 1]),
        (r[b, k, 1, 0], r[b, k, 1, 1]),
        (r[b, k, 2, 0], r[b, k, 2, 1]),
    )


def closed_loop_kernel(
    law_first: Callable,
    law_next: Callable,
    measure: Callable,
    step: Callable,
    n: int,
    p: int,
    lag: int,
    n_const: int,
) -> Callable:
    """The kernel ``kernel(states, inputs, ref, consts, p_first, p_next, adc, out_scale,
    counts, period, u0, noise, limits)``; ``states[:, 0]`` holds the initial states, the rest
    is filled. ``noise (B, N+1, n)`` is added to the sampled state (shape ``(0, 0, n)``: none);
    ``limits (B or 1, p)`` saturates the actuator: the plant receives ``clip(U_k, -L, L)``."""

    @jit
    def kernel(states, inputs, ref, consts, p_first, p_next, adc, out_scale, counts, period,
               u0, noise, limits):
        n_loops = states.shape[0]
        n_steps = inputs.shape[1]
        buf = np.zeros(n, dtype=u0.dtype)
        sample = np.zeros(n)
        noisy = noise.shape[0] > 0
        for b in range(n_loops):
            rb = b if ref.shape[0] > 1 else 0
            lb = b if limits.shape[0] > 1 else 0
            c = to_fixed_tuple(consts[b], n_const)
            cnt = counts[b]
            up = to_fixed_tuple(u0, p)
            x = to_fixed_tuple(states[b, 0], n)
            for k in range(n_steps):
                m = max(k - lag, 0)
                if noisy:
                    for j in range(n):
                        sample[j] = states[b, m, j] + noise[b, m, j]
                    y = measure(sample, adc, cnt, buf)
                else:
                    y = measure(states[b, m], adc, cnt, buf)
                if k < lag:
                    u = law_first(y, up, ref_at(ref, rb, m), ref_at(ref, rb, k),
                                  ref_at(ref, rb, k + 1), c, p_first, cnt)
                else:
                    u = law_next(y, up, ref_at(ref, rb, m), ref_at(ref, rb, k),
                                 ref_at(ref, rb, k + 1), c, p_next, cnt)
                for j in range(p):
                    v = u[j] * out_scale[j]
                    inputs[b, k, j] = min(max(v, -limits[lb, j]), limits[lb, j])
                x = step(x, to_fixed_tuple(inputs[b, k], p), period)
                for j in range(n):
                    states[b, k + 1, j] = x[j]
                up = u

    return kernel


def float_kernel(law: Callable, step: Callable, n: int, p: int, lag: int,
                 n_const: int) -> Callable:
    """The float64 kernel of a law with the signature of
    :class:`~sdtrack.controllers.DigitalController` laws."""

    @jit
    def law_first(y, up, rm, rk, rk1, c, params, cnt):
        return law(y, up, True, rm, rk, rk1, c)

    @jit
    def law_next(y, up, rm, rk, rk1, c, params, cnt):
        return law(y, up, False, rm, rk, rk1, c)

    @jit
    def measure(row, adc, cnt, buf):
        return to_fixed_tuple(row, n)

    kernel = closed_loop_kernel(law_first, law_next, measure, step, n, p, lag, n_const)
    no_params = np.zeros(1, dtype=np.int64)
    no_adc = np.zeros((n, 6), dtype=np.int64)
    unit = np.ones(p)
    zeros = np.zeros(p)

    def run(states, inputs, ref, consts, period, noise, limits):
        counts = np.zeros((states.shape[0], 1), dtype=np.int64)
        kernel(states, inputs, ref, consts, no_params, no_params, no_adc, unit, counts, period,
               zeros, noise, limits)

    return run


def sample(states: np.ndarray, m: int, env: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Numpy engines: the sampled state ``y_m`` of every loop, ``(B, n)``, noise added
    (``env = (noise, limits)`` as the kernels take them)."""
    noise = env[0]
    return states[:, m] if noise.shape[0] == 0 else states[:, m] + noise[:, m]


def saturate(u: np.ndarray, env: tuple[np.ndarray, np.ndarray], j: int) -> np.ndarray:
    """Numpy engines: input component ``j`` as the saturated actuator applies it."""
    lim = env[1][:, j]
    return np.minimum(np.maximum(u, -lim), lim)
