"""A unicycle steered by path curvature: the paper's class with a state-dependent ``g1``.

State ``x = (x1, x2, x3, x4)`` = (px, py, speed v, heading theta); input
``u = (u1, u2)`` = (acceleration, path curvature kappa)::

    x1' = x3 cos x4,   x2' = x3 sin x4,   x3' = u1,   x4' = x3 u2

so ``g1(x) = diag(1, x3)`` on ``(x3, x4)``: invertible while moving, singular at rest, where
the averaging law (11) falls back to the time average (8). This is how a car-like vehicle is
steered (curvature is what the steering wheel sets). Flat output ``z = (x1, x2)``,
``r = 2``::

    x3 = |z'|,  x4 = atan2(z2', z1'),  u1 = z' . z'' / |z'|,  u2 = (z1' z2'' - z2' z1'') / |z'|^3

No closed-form hold step (the heading is quadratic in time, the position a Fresnel
integral): each hold interval is integrated by fixed-step RK4 substeps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdtrack.systems.base import FlatPlant
from sdtrack.systems.unicycle import Unicycle


@dataclass(frozen=True)
class CurvatureUnicycle(FlatPlant):
    """Unicycle with curvature input (see the module docstring)."""

    name = "curvature_unicycle"
    state_names = ("x1", "x2", "x3", "x4")
    input_names = ("u1", "u2")
    state_labels = ("x [m]", "y [m]", "speed V [m/s]", "heading [rad]")
    input_labels = ("u1 = V' [m/s^2]", "u2 = curvature [1/m]")
    flat_order = 2
    actuated = (2, 3)
    angles = (3,)

    # The kinematics, flat output and beta are the unicycle's (eq. 25, 26); only g1 and alpha
    # differ.
    _kinematics = Unicycle()

    def f(self, x):
        return self._kinematics.f(x)

    def vector_field(self, xp):
        """``(x3 cos x4, x3 sin x4, u1, x3 u2)`` as component tuples on any backend."""

        def field(x, u):
            return (x[2] * xp.cos(x[3]), x[2] * xp.sin(x[3]), u[0], x[2] * u[1])

        return xp.function(field)

    def flat_output(self, x):
        return self._kinematics.flat_output(x)

    def beta(self, flag, check=True):
        return self._kinematics.beta(flag, check)

    def g1(self, x):
        x = np.asarray(x, dtype=float)
        g = np.zeros((*x.shape[:-1], 2, 2))
        g[..., 0, 0] = 1.0
        g[..., 1, 1] = x[..., 2]
        return g

    def alpha(self, flag, check=True):
        """The unicycle's ``(u1, heading rate)`` with the heading rate divided by the speed."""
        flag = np.asarray(flag, dtype=float)
        u = self._kinematics.alpha(flag, check)
        v = np.hypot(flag[..., 1, 0], flag[..., 1, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([u[..., 0], u[..., 1] / v], axis=-1)
