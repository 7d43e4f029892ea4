"""A kinematic car (bicycle model) with acceleration and steering angle as states.

Flat output: the rear-axle point ``z = (x, y)``. State
``x = (x, y, theta, v, a, phi)`` (position, heading, speed, acceleration, steering angle);
input ``u = (j, omega)`` (jerk, steering rate); wheelbase ``L``::

    x' = v cos theta,  y' = v sin theta,  theta' = v tan(phi) / L,
    v' = a,            a' = j,            phi' = omega

``g1 = I`` on ``(a, phi)``. With ``e = (cos theta, sin theta)``, ``n = (-sin theta,
cos theta)`` and the lateral acceleration ``c = v^2 tan(phi) / L``::

    z' = v e,   z'' = a e + c n,   z''' = (j - v theta'^2) e + (a theta' + c') n

so the state needs ``z, z', z''`` and the input ``z'''`` (``r = 3``; the steering
polynomial of the SD law is quintic)::

    v = |z'|,  theta = atan2(z'),  a = z'' . e,  phi = atan(L (z'' . n) / v^2)
    j = z''' . e + v theta'^2,  c' = z''' . n - a theta',
    omega = L (c' v^2 - 2 c v a) / (v^4 + L^2 c^2)

No closed-form hold step: each hold interval is integrated by fixed-step RK4 substeps.
The maps are written once, against ``xp``; the numpy ``f``, ``g1``, ``flat_output``, ``beta``
and ``alpha`` are derived from them (:class:`~sdtrack.model.plants.base.FlatPlant`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.model.plants.base import FlatPlant


@dataclass(frozen=True)
class KinematicCar(FlatPlant):
    """Kinematic bicycle with rear-axle flat output (see the module docstring).

    Parameters
    ----------
    wheelbase : float, > 0 (m)
    """

    name = "car"
    state_names = ("x", "y", "theta", "v", "a", "phi")
    input_names = ("jerk", "steer_rate")
    equations = {  # noqa: RUF012 - read-only class data: the signals of the maps above
        "cos_heading": "cos theta: e = (cos theta, sin theta) in z' = v e",
        "sin_heading": "sin theta: e = (cos theta, sin theta) in z' = v e",
        "cos_steer": "cos phi in c = v^2 tan(phi) / L",
        "sin_steer": "sin phi in c = v^2 tan(phi) / L",
        "lateral_acceleration": "c = v^2 tan(phi) / L, z'' = a e + c n",
        "jerk": "U_k1 = j = z3 . e + v theta'^2 (z3 the third derivative), average (11)",
        "steer_rate": "U_k2 = omega = L (c' v^2 - 2 c v a) / (v^4 + L^2 c^2), average (11)",
    }
    state_labels = ("x [m]", "y [m]", "heading [rad]", "speed [m/s]", "acceleration [m/s^2]",
                    "steering angle [rad]")
    input_labels = ("jerk [m/s^3]", "steering rate [rad/s]")
    flat_order = 3
    actuated = (4, 5)
    angles = (2,)
    speed_index = 3
    heading_index = 2
    identity_input_gain = True  # a' = jerk, phi' = steering rate

    wheelbase: float = 2.5

    def __post_init__(self) -> None:
        try:
            ok = bool(np.isfinite(self.wheelbase) and self.wheelbase > 0)
        except TypeError:
            ok = False
        if not ok:
            raise ParameterError(f"wheelbase must be a finite number > 0 (m), got "
                                 f"{self.wheelbase!r}")
        object.__setattr__(self, "wheelbase", float(self.wheelbase))

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """The kinematics as component tuples on any backend (the wheelbase is a runtime
        parameter)."""
        length = xp.parameter("plant.wheelbase", self.wheelbase)

        def field(x, u):
            th, v, a, phi = x[2], x[3], x[4], x[5]
            ct = xp.cast(xp.cos(th), "model.cos_heading")
            st = xp.cast(xp.sin(th), "model.sin_heading")
            sp = xp.cast(xp.sin(phi), "model.sin_steer")
            cp = xp.cast(xp.cos(phi), "model.cos_steer")
            return (v * ct, v * st, xp.cast(v * sp / (cp * length), "model.yaw_rate"),
                    a, u[0], u[1])

        return xp.function(field)

    def flat_flag(self, xp: Any, x: tuple) -> tuple:
        """``[z, z', z'']``: ``z' = v e``, ``z'' = a e + c n``, ``c = v^2 tan(phi) / L``."""
        length = xp.parameter("plant.wheelbase", self.wheelbase)
        ct = xp.cast(xp.cos(x[2]), "cos_heading")
        st = xp.cast(xp.sin(x[2]), "sin_heading")
        sp = xp.cast(xp.sin(x[5]), "sin_steer")
        cp = xp.cast(xp.cos(x[5]), "cos_steer")
        lateral = xp.cast((x[3] * x[3] * sp) / (cp * length), "lateral_acceleration")
        return ((x[0], x[1]),
                (xp.cast(x[3] * ct, "flag.velocity.1"), xp.cast(x[3] * st, "flag.velocity.2")),
                (xp.cast(x[4] * ct - lateral * st, "flag.acceleration.1"),
                 xp.cast(x[4] * st + lateral * ct, "flag.acceleration.2")))

    def state_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``(z, atan2(z'), |z'|, z'' . e, atan(L (z'' . n) / |z'|^2))`` (see above)."""
        length = xp.parameter("plant.wheelbase", self.wheelbase)
        dz, ddz = flag[1], flag[2]
        v = xp.cast(xp.sqrt(dz[0] * dz[0] + dz[1] * dz[1]), "flag.speed")
        heading = xp.cast(xp.atan2(dz[1], dz[0]), "flag.heading")
        along = xp.cast((ddz[0] * dz[0] + ddz[1] * dz[1]) / v, "flag.acceleration")
        lateral = xp.cast((dz[0] * ddz[1] - dz[1] * ddz[0]) / v, "flag.lateral")
        steer = xp.cast(xp.atan2(length * lateral, v * v), "flag.steer")
        return (flag[0][0], flag[0][1], heading, v, along, steer)

    def input_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """``jerk = z3 . e + v theta'^2`` and ``omega = L (c' v^2 - 2 c v a) /
        (v^4 + L^2 c^2)`` with ``c' = z3 . n - a theta'``, ``z3`` the third derivative."""
        length = xp.parameter("plant.wheelbase", self.wheelbase)
        dz, ddz, d3 = flag[1], flag[2], flag[3]
        v = xp.cast(xp.sqrt(dz[0] * dz[0] + dz[1] * dz[1]), "flag.speed")
        along = xp.cast((ddz[0] * dz[0] + ddz[1] * dz[1]) / v, "flag.acceleration")
        lateral = xp.cast((dz[0] * ddz[1] - dz[1] * ddz[0]) / v, "flag.lateral")
        yaw = xp.cast(lateral / v, "flag.yaw_rate")
        j_along = xp.cast((d3[0] * dz[0] + d3[1] * dz[1]) / v, "flag.jerk_along")
        j_lateral = xp.cast((dz[0] * d3[1] - dz[1] * d3[0]) / v, "flag.jerk_lateral")
        jerk = xp.cast(j_along + v * yaw * yaw, "jerk")
        lateral_rate = xp.cast(j_lateral - along * yaw, "flag.lateral_rate")
        cva = xp.cast(lateral * v * along, "flag.lateral_speed_acceleration")
        v2 = xp.cast(v * v, "flag.speed_squared")
        lc = xp.cast(length * lateral, "flag.lateral_wheelbase")
        omega = xp.cast(length * (lateral_rate * v2 - (cva + cva)) / (v2 * v2 + lc * lc),
                        "steer_rate")
        return (jerk, omega)
