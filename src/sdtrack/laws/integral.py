"""Integral action on the flat error for the SD laws, with anti-windup under input limits.

The SD law's target (31) is the flat error's transition over one period applied to the
estimate's error. With integral action each flat output ``z_m`` carries one more state, the
integral of its error ``sigma_m = int (z_m - z_dm) dt``, and the closed-loop error dynamics
get one more pole ``p_I < 0``: the error polynomial of each flat output becomes

    q(s) = (s - p_I) (s^r + c_{r-1} s^(r-1) + ... + c_0)
         = s^(r+1) + d_r s^r + ... + d_0,                                          (I1)

and the augmented error ``w = (sigma, z - z_d, ..., (z - z_d)^(r-1))`` obeys ``w' = A_I w``
with ``A_I`` the companion matrix of ``q`` (``sigma' = z - z_d``). At step ``k``, from the
estimate's flag error ``xi_k`` (30) and the integral ``sigma_k`` the law keeps, the target
is the augmented error's transition over the period::

    w_k = (sigma_k, xi_k),    Psi = e^{A_I T}                                       (I2)
    zeta^t_i = zeta_d^(i)(t_{k+1}) + sum_j Psi_{i+1, j} w_{k, j}   (i = 1 ... r-1)  (I3)

and the integral accumulates the *measured* flat error, the sample's position against the
reference at ``t_k`` (held over the period)::

    sigma_{k+1} = sigma_k + omega_k T (z(y_k) - z_d(t_k))                          (I4)

``omega_k = 1`` without input limits. ``y_k`` reaches ``sigma_{k+1}``, which acts on ``U_{k+1}``:
the law stays causal under its one-period delay (as ``y_k`` reaches ``x_hat_{k+1}``). With
``sigma = 0`` and ``p_I -> -inf`` (I3) is (31). For the paper's unicycle (``r = 2``,
``s^2 + k1 s + k2``) ``q = s^3 + (k1 - p_I) s^2 + (k2 - p_I k1) s - p_I k2``: with
``p_I = -10`` and the paper's gains, ``(d_0, d_1, d_2) = (1000, 240, 24)``.

(I4) has the fixed point ``z(y_k) = z_d(t_k)``: a disturbance that is constant in the flat
coordinates (an input bias on a straight reference) is removed at the samples. Propagating
the integral with the first row of ``Psi`` instead (the integral along the planned error)
does not: that row decays ``sigma`` as the plan drives it to 0, so it settles where the
decay balances the error (3.3 mm left on a straight line at 5 m/s with a 3 m/s^2 bias,
where the law as written leaves 53 mm: ``tests/test_integral.py``). On a curved reference
a body-frame bias rotates in the flat frame, and the integral reduces it without removing
it.

**Anti-windup.** A law told its input limits ``L_i > 0`` sends the saturated input
``S_k = sat(U_k)`` itself (its estimator (29) then integrates what the actuator applied)
and integrates only the share of the input that reaches the actuator (a conditional
integration that freezes as the saturation deepens)::

    a_i = |U_ki - sat(U_ki)|,    omega_k = prod_i L_i / (L_i + a_i)                 (I5)

``omega_k = 1`` exactly where no input saturates (then (I4) is the plain integral, bit for
bit), and tends to 0 (the integral held) as ``|U|`` exceeds its limit. ``sat`` and ``|.|``
are written with the operations every backend has (``|x| = sqrt(x x)``,
``U - sat(U) = (|U - L| + (U - L) - |U + L| + (U + L)) / 2``), so that the law runs in fixed
point and as generated C; in float64 ``U - sat(U)`` is exactly 0 inside the limits.
``anti_windup=False`` integrates with ``omega_k = 1`` regardless (for comparison).

The state the law adds is ``sigma`` (one per flat output, initially 0), after the SD law's
own state; on a lost sample a law with ``lost_samples="predict"`` integrates its held sample
(the estimate). With ``"stale"`` it would integrate the previous sample again (the loop
degrades, and diverges at 20 % loss on a straight line), so a run with lost samples and a
law that does not predict them is refused (:func:`sdtrack.run.simulate.simulate`), as are
loop limits the law is not told. Every value is a named signal (``integral.*``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from sdtrack.errors import ParameterError
from sdtrack.laws import timestamps as ts

EQUATIONS = {
    "integral.sigma": "sigma_k, the integral of the flat error (I2)",
    "integral.error": "z(y_k) - z_d(t_k), the measured flat error (I4)",
    "integral.zero": "the integral's initial value",
    "integral.excess": "U_k - sat(U_k), the input beyond its limit (I5)",
    "integral.abs": "|.| of (I5), as sqrt(x x)",
    "integral.share": "omega_k, the share of the input the actuator applies (I5)",
    "integral.psi": "a row of e^{A_I T}, the augmented error transition (I2)-(I3)",
    "integral.limit": "L_i, the law's input limit (I5)",
    "integral.half": "1/2 in U - sat(U) (I5)",
}
"""What the integral's signals are, for generated C's comments."""


@dataclass(frozen=True)
class Integral:
    """The extra pole ``p_I`` of (I1), the law's input limits (None: none) and whether it
    holds the integral under saturation (I4)-(I5)."""

    pole: float
    limits: tuple[float, ...] | None
    anti_windup: bool


def check_integral(pole: Any, limits: Any, anti_windup: Any, timestamps: bool,
                   observer: Any) -> Integral | None:
    """The :class:`Integral` a law's arguments ask for, checked (None: no integral).

    Raises
    ------
    ParameterError
        Naming the parameter and its allowed range.
    """
    if not isinstance(anti_windup, bool | np.bool_):
        raise ParameterError(f"anti_windup must be True or False, got {anti_windup!r}")
    lim = check_limits(limits)
    if pole is None:
        if lim is not None or not anti_windup:
            raise ParameterError("input_limits and anti_windup=False apply to the integral "
                                 "action: give integral=<pole < 0> with them")
        return None
    if isinstance(pole, bool | np.bool_) or not isinstance(pole, int | float | np.number):
        raise ParameterError(f"integral must be None or the extra pole, a finite number < 0 "
                             f"(1/s), got {pole!r}")
    p = float(pole)
    if not (math.isfinite(p) and p < 0):
        raise ParameterError(f"integral (the extra pole of the error dynamics) must be a "
                             f"finite number < 0 (1/s), got {pole!r}")
    if timestamps:
        raise ParameterError("integral runs with the law's nominal timing: give "
                             "timestamps=False with it")
    if observer is not None:
        raise ParameterError("integral and observer are two answers to one disturbance: give "
                             "one of them")
    return Integral(p, lim, bool(anti_windup))


def check_limits(limits: Any) -> tuple[float, ...] | None:
    """``input_limits`` as finite numbers > 0, one per input (None: none)."""
    if limits is None:
        return None
    try:
        lim = np.asarray(limits, dtype=float)
    except (TypeError, ValueError):
        lim = None
    if (lim is None or isinstance(limits, str) or lim.ndim != 1 or lim.size < 1
            or not np.all(np.isfinite(lim) & (lim > 0))):
        raise ParameterError(f"input_limits must be None or finite numbers > 0, one per "
                             f"input (L_1, ..., L_m), got {limits!r}")
    return tuple(float(v) for v in lim)


def augmented_chain(chain: Any, pole: float) -> np.ndarray:
    """``(d_0, ..., d_r)`` of ``q(s) = (s - p_I)(s^r + c_{r-1} s^(r-1) + ... + c_0)`` (I1)
    from ``chain = (c_0, ..., c_{r-1})``."""
    c = np.asarray(chain, dtype=float)
    monic = np.concatenate([[1.0], c[::-1]])  # highest power first
    q = np.polymul(monic, [1.0, -pole])
    return q[1:][::-1].copy()


@functools.lru_cache(maxsize=256)
def _psi(chain: tuple[float, ...], pole: float, period: float) -> np.ndarray:
    d = augmented_chain(chain, pole)
    n = len(d)
    a = np.zeros((n, n))
    a[:-1, 1:] = np.eye(n - 1)
    a[-1] = -d
    return expm(a * period)


def transition(chain: Any, pole: float, period: float) -> np.ndarray:
    """``Psi = e^{A_I T}`` (I2), ``(r+1, r+1)``, or ``shape + (r+1, r+1)`` for per-loop
    chains of shape ``shape + (r,)``."""
    c = np.asarray(chain, dtype=float)
    if c.ndim == 1:
        return _psi(tuple(float(v) for v in c), float(pole), float(period)).copy()
    flat = c.reshape(-1, c.shape[-1])
    out = np.stack([_psi(tuple(float(v) for v in row), float(pole), float(period))
                    for row in flat])
    return out.reshape(*c.shape[:-1], c.shape[-1] + 1, c.shape[-1] + 1)


def param_names(it: Integral | None, order: int, n_inputs: int | None) -> tuple[str, ...]:
    """The rows ``2 ... r`` of ``Psi`` (I3) (row 1 would move the target position only, which
    no actuated state depends on), then the limits."""
    if it is None:
        return ()
    rows = range(2, order + 1)
    names = tuple(f"integral.psi.{i}.{j}" for i in rows for j in range(order + 1))
    if it.limits is not None:
        names += tuple(f"integral.limit.{i + 1}" for i in range(n_inputs or len(it.limits)))
    return names


def params(it: Integral | None, chain: Any, order: int, period: float) -> dict[str, Any]:
    """The entries of :func:`param_names` for ``chain`` (``(r,)`` or per loop)."""
    if it is None:
        return {}
    psi = transition(chain, it.pole, period)
    out = {f"integral.psi.{i}.{j}": np.asarray(psi[..., i, j])
           for i in range(2, order + 1) for j in range(order + 1)}
    if it.limits is not None:
        out.update({f"integral.limit.{i + 1}": np.asarray(v) for i, v in enumerate(it.limits)})
    return out


def check_inputs(it: Integral | None, plant: Any) -> None:
    """The law's input limits must be one per input of ``plant``."""
    if it is not None and it.limits is not None and len(it.limits) != plant.n_inputs:
        raise ParameterError(f"input_limits must be {plant.n_inputs} numbers > 0 (one per "
                             f"input of the plant {plant.name!r}), got {it.limits!r}")


def zeros(xp: Any, count: int) -> tuple:
    """``sigma_0 = 0`` per flat output."""
    return tuple(xp.cast(xp.constant(0.0, "integral.zero"), f"integral.sigma.{m + 1}")
                 for m in range(count))


def target(xp: Any, sigma: tuple, xi: list, r_k1: tuple, p: Any,
           row_name: str = "target.{i}.{m}") -> list:
    """(I3): the target rows ``zeta^t_i`` for ``i = 1 ... r-1`` (a list of tuples per flat
    output, named ``row_name.format(i=i, m=m + 1)``) from ``xi[j][m]`` (flag error of order
    ``j``, output ``m``) and ``sigma[m]``."""
    r = len(xi)

    def row(i: int, m: int) -> Any:
        acc = r_k1[i][m] + p[f"integral.psi.{i + 1}.0"] * sigma[m]
        for j in range(r):
            acc = acc + p[f"integral.psi.{i + 1}.{j + 1}"] * xi[j][m]
        return acc

    return [tuple(xp.cast(row(i, m), row_name.format(i=i, m=m + 1)) for m in range(len(sigma)))
            for i in range(1, r)]


def _abs(xp: Any, x: Any, name: str) -> Any:
    return xp.cast(xp.sqrt(x * x), name)


def saturate(xp: Any, it: Integral, u: tuple, names: tuple[str, ...], p: Any) -> tuple:
    """``(S_k, omega_k)`` of (I5): the saturated input (named as the law's inputs) and the
    share of the period's error (I4) integrates (None without limits or anti-windup:
    ``omega_k = 1``; without limits ``S_k = U_k``)."""
    if it.limits is None:
        return u, None
    sent, share = [], None
    for i, ui in enumerate(u):
        lim = p[f"integral.limit.{i + 1}"]
        hi, lo = ui - lim, ui + lim
        over = _abs(xp, hi, f"integral.abs.high.{i + 1}") + hi
        under = _abs(xp, lo, f"integral.abs.low.{i + 1}") - lo
        excess = xp.cast((over - under) * xp.constant(0.5, "integral.half"),
                         f"integral.excess.{i + 1}")
        sent.append(xp.cast(ui - excess, names[i]))
        a = _abs(xp, excess, f"integral.abs.excess.{i + 1}")
        w = xp.cast(lim / (lim + a), f"integral.share.{i + 1}")
        share = w if share is None else xp.cast(share * w, "integral.share")
    return tuple(sent), share if it.anti_windup else None


def update(xp: Any, plant: Any, sigma: tuple, m_k: tuple, r_k: tuple, share: Any,
           p: Any) -> tuple:
    """``sigma_{k+1}`` (I4) from the sample ``m_k`` the law keeps (``share`` None:
    ``omega_k = 1``)."""
    out = []
    for m, j in enumerate(plant.position_states):
        err = xp.cast(m_k[j] - r_k[0][m], f"integral.error.{m + 1}")
        step = p["period"] * err if share is None else share * (p["period"] * err)
        out.append(xp.cast(sigma[m] + step, f"integral.sigma.{m + 1}"))
    return tuple(out)


def _control(it: Integral, xp: Any, plant: Any, sigma: tuple, r_k1: tuple, p: Any,
             control: Callable, row_name: str, out: list) -> Callable:
    """``control(x_hat) -> S_k`` of an SD law with the integral: ``control(x_hat, target)``
    is the law's own, ``target(xi)`` its (I3); ``omega_k`` (I5) lands in ``out``."""
    def run(xh: tuple) -> tuple:
        sent, share = saturate(xp, it, control(xh, lambda xi: target(xp, sigma, xi, r_k1, p,
                                                                      row_name)),
                               plant.input_names, p)
        out.append(share)
        return sent
    return run


def law_init(law: Any, xp: Any, plant: Any, y: tuple, ref_now: tuple, ref_next: tuple,
             p: Any, control: Callable, row_name: str = "target.{i}.{m}") -> tuple:
    """``init`` of an SD law with the integral: :func:`sdtrack.laws.timestamps.sd_init` with
    ``sigma_0 = 0``; its state, then ``sigma_1`` (I4)."""
    out: list = []
    sigma = zeros(xp, plant.flat_dim)
    run = _control(law.integral, xp, plant, sigma, ref_next, p, control, row_name, out)
    u, state = ts.sd_init(law, xp, plant, y, run)
    return u, (*state, *update(xp, plant, sigma, state[:plant.n_states], ref_now, out[-1], p))


def law_step(law: Any, xp: Any, plant: Any, state: tuple, y: tuple, ref_now: tuple,
             ref_next: tuple, p: Any, control: Callable,
             row_name: str = "target.{i}.{m}") -> tuple:
    """``step`` of an SD law with the integral: the law's state is its own, then
    ``sigma_k``; :func:`sdtrack.laws.timestamps.sd_step` on the first, then
    ``sigma_{k+1}`` (I4) from the sample the law keeps (``y_k``, or its held sample)."""
    out: list = []
    n_out = plant.flat_dim
    sigma = tuple(state[-n_out:])
    run = _control(law.integral, xp, plant, sigma, ref_next, p, control, row_name, out)
    u, rest = ts.sd_step(law, xp, plant, tuple(state[:-n_out]), y, p, run)
    return u, (*rest, *update(xp, plant, sigma, rest[:plant.n_states], ref_now, out[-1], p))


def structure(it: Integral | None) -> tuple:
    if it is None:
        return ()
    return ("integral", it.limits is not None, it.anti_windup)
