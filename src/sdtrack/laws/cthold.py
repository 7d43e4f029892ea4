"""The continuous linearizing law (27) and its emulation CT+Hold.

::

    v  = z_d'' - k1 (z' - z_d') - k2 (z - z_d),     z' = (x3 cos x4, x3 sin x4)
    u1 = v1 cos x4 + v2 sin x4
    u2 = (v2 cos x4 - v1 sin x4) / x3                                      (27)

In closed loop with (25) the position error obeys ``e'' + k1 e' + k2 e = 0`` (28).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sdtrack.laws.contract import DigitalController, gain_array
from sdtrack.validation import nonnegative_int


def linearizing_law(xp: Any) -> Callable[..., tuple]:
    """Eq. (27) as an elementwise function ``kappa(x, r, k1, k2)``, ``r = (z_d, z_d', z_d'')``.

    The heading rate divides by the speed ``x3``: at ``x3 = 0`` it is infinite (the law is
    singular at rest), which the simulator reports as divergence.
    """

    def kappa(x, r, k1, k2):
        c = xp.cast(xp.cos(x[3]), "cos_heading")
        s = xp.cast(xp.sin(x[3]), "sin_heading")
        dz1 = xp.cast(x[2] * c, "flat_velocity.1")
        dz2 = xp.cast(x[2] * s, "flat_velocity.2")
        v1 = xp.cast(r[2][0] - k1 * (dz1 - r[1][0]) - k2 * (x[0] - r[0][0]), "v.1")
        v2 = xp.cast(r[2][1] - k1 * (dz2 - r[1][1]) - k2 * (x[1] - r[0][1]), "v.2")
        u1 = xp.cast(v1 * c + v2 * s, "u1")
        u2 = xp.cast((v2 * c - v1 * s) / x[2], "u2")
        return (u1, u2)

    return xp.function(kappa)


class ContinuousLaw:
    """The CT law (27) applied continuously (no sampling): the ideal reference loop.

    Parameters
    ----------
    k1, k2 : float or array
        Gains (times the 2x2 identity); arrays give a batch of loops.
    gains : sequence of float, optional
        For other plants: ``(c_0, ..., c_{r-1})`` of the error dynamics
        ``z^(r) = -sum c_j z^(j)`` (default for ``r = 2``: ``(k2, k1)``).
    """

    name = "ct"

    def __init__(self, k1: Any = 14.0, k2: Any = 100.0, gains: Any = None) -> None:
        self.k1 = gain_array("k1", k1)
        self.k2 = gain_array("k2", k2)
        self.chain = None if gains is None else tuple(float(g) for g in gains)

    def gains(self) -> tuple[np.ndarray, ...]:
        return (self.k1, self.k2)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return np.broadcast_shapes(self.k1.shape, self.k2.shape)

    def __repr__(self) -> str:
        return f"ContinuousLaw(k1={self.k1}, k2={self.k2})"


MAX_DELAY = 64
"""Longest computation delay (periods) of CT+Hold: its delay line is part of the law's
state, compiled into the kernel."""


class CTHold(DigitalController):
    """CT+Hold emulation: ``U_k = kappa(y_{k-d}, t_{k-d})`` (``U_k = kappa(y_0, t_0)`` for
    ``k < d``), the law (27) on a delayed sample, held by the ZOH (docs/conventions.md).

    The state is the delay line ``(kappa_{k-d+1}, ..., kappa_k)`` of the ``d`` values computed
    but not yet applied: at step ``k`` the law evaluates ``kappa(y_k, t_k)``, appends it and
    outputs the oldest entry.

    Parameters
    ----------
    k1, k2 : float or array
        Gains of (27).
    delay : int, 0 ... 64
        Computation delay ``d`` in periods (paper: 1). ``d = 0`` is the non-causal emulation.
    """

    name = "cthold"
    requires = frozenset({"unicycle_states"})
    param_names = ("k1", "k2")
    equations = {  # noqa: RUF012 - read-only class data
        "k1": "gain k1 (27)",
        "k2": "gain k2 (27)",
        "cos_heading": "cos x4 (27)",
        "sin_heading": "sin x4 (27)",
        "flat_velocity": "z' = x3 (cos x4, sin x4) (27)",
        "v": "v = z_d'' - k1 (z' - z_d') - k2 (z - z_d) (27)",
        "u1": "u1 = v1 cos x4 + v2 sin x4 (27), held d periods",
        "u2": "u2 = (v2 cos x4 - v1 sin x4) / x3 (27), held d periods",
        "xi": "the flat-flag error zeta - zeta_d (28)",
        "flag": "the flat flag zeta(y) of the sample",
    }

    def __init__(self, k1: Any = 14.0, k2: Any = 100.0, delay: int = 1) -> None:
        self.k1 = gain_array("k1", k1)
        self.k2 = gain_array("k2", k2)
        self.delay = nonnegative_int("delay", delay, MAX_DELAY)

    @property
    def structure(self) -> tuple:
        return ("cthold", self.delay)

    def gains(self) -> tuple[np.ndarray, ...]:
        return (self.k1, self.k2)

    def params(self, period: float) -> dict[str, np.ndarray]:
        return {"k1": self.k1, "k2": self.k2}

    def supports(self, plant: Any) -> None:
        """The unicycle (25): (27) is written on its speed ``x3`` and heading ``x4``."""
        from sdtrack.laws.registry import require_plant

        require_plant(self, plant)

    def kappa(self, xp: Any, plant: Any, y: tuple, ref: tuple, p: Any) -> tuple:
        """The continuous law evaluated on a sample: (27)."""
        return linearizing_law(xp)(y, ref, p["k1"], p["k2"])

    def init(self, xp, plant, y, ref_now, ref_next, p):
        u = self.kappa(xp, plant, y, ref_now, p)
        return u, u * self.delay

    def step(self, xp, plant, state, y, ref_now, ref_next, p):
        u = self.kappa(xp, plant, y, ref_now, p)
        line = (*state, *u)
        m = len(u)
        return line[:m], line[m:]

    def __repr__(self) -> str:
        return f"CTHold(k1={self.k1}, k2={self.k2}, delay={self.delay})"
