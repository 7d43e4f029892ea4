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

The actuated states obey ``x3' = u1``, ``x4' = x3 u2``: ``g1`` is diagonal
(``diagonal_input_gain``, :meth:`CurvatureUnicycle.input_gain`), so the general SD law's
averaging (11) is ``U = (dx3 / T, dx4 / int x3)`` with only the path length
``int_0^T |p'(nu)| dnu`` of the steering polynomial left to a quadrature
(:class:`sdtrack.laws.flat.QuadratureSD`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.model.plants.base import FlatPlant
from sdtrack.model.plants.unicycle import Unicycle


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
    diagonal_input_gain = True  # x3' = u1, x4' = x3 u2

    # The flat output and beta are the unicycle's (eq. 26); g1 and alpha differ. The numpy
    # maps (f, g1, flat_output, beta, alpha) are derived from the xp maps below
    # (systems.base.FlatPlant).
    _kinematics = Unicycle()

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """``(x3 cos x4, x3 sin x4, u1, x3 u2)`` as component tuples on any backend."""

        def field(x, u):
            c = xp.cast(xp.cos(x[3]), "model.cos_x4")
            s = xp.cast(xp.sin(x[3]), "model.sin_x4")
            return (x[2] * c, x[2] * s, u[0], xp.cast(x[2] * u[1], "model.heading_rate"))

        return xp.function(field)

    def flat_flag(self, xp: Any, x: tuple) -> tuple:
        """``[z, z'] = [(x1, x2), x3 (cos x4, sin x4)]``, as the unicycle's."""
        return self._kinematics.flat_flag(xp, x)

    def state_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``(z, |z'|, atan2(z2', z1'))``, as the unicycle's (eq. 26)."""
        return self._kinematics.state_from_flag(xp, flag)

    def input_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``u1 = z' . z'' / |z'|``, ``u2 = (z1' z2'' - z2' z1'') / |z'|^3`` (the curvature)."""
        dz, ddz = flag[1], flag[2]
        speed = xp.cast(xp.sqrt(dz[0] * dz[0] + dz[1] * dz[1]), "flag.speed")
        u1 = xp.cast((dz[0] * ddz[0] + dz[1] * ddz[1]) / speed, "u1")
        turn = xp.cast((dz[0] * ddz[1] - dz[1] * ddz[0]) / (speed * speed), "flag.heading_rate")
        return (u1, xp.cast(turn / speed, "u2"))

    def input_gain(self, xp: Any, x: tuple) -> tuple:
        """The diagonal of ``g1(x)`` on the actuated states ``(x3, x4)``: ``(1, x3)``."""
        return (1.0, x[2])

    def check_flag(self, flag: np.ndarray, what: str) -> None:
        """The unicycle's singularity (26): ``|z'| > 0``; ``u2`` divides by ``|z'|^3``."""
        self._kinematics.check_flag(flag, what)
