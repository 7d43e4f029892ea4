"""The unicycle / rotorcraft-like UAV of the paper (eq. 25) and its flatness maps (eq. 26).

State ``x = (x1, x2, x3, x4)`` = (px, py, speed v, heading theta); input
``u = (u1, u2)`` = (acceleration, heading rate)::

    x1' = x3 cos x4,   x2' = x3 sin x4,   x3' = u1,   x4' = u2            (25)

Flat output ``z = (x1, x2)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.errors import SingularFlatOutputError
from sdtrack.model.plants.base import FlatPlant

# Series of sinc(phi) = sin(phi)/phi and g(phi) = (sin phi - phi cos phi)/phi^2 in phi^2,
# used for |phi| < _SERIES_BELOW where the closed forms lose relative accuracy.
_SINC_SERIES = tuple((-1.0) ** n / math.factorial(2 * n + 1) for n in range(8))
_G_SERIES = tuple((-1.0) ** (n + 1) * 2 * n / math.factorial(2 * n + 1) for n in range(1, 9))
_SERIES_BELOW = 0.5


def _horner(xp: Any, coefficients: tuple[float, ...]) -> Callable[[Any], Any]:
    def poly(s):
        acc = coefficients[-1]
        for c in coefficients[-2::-1]:
            acc = acc * s + c
        return acc

    return xp.function(poly)


@dataclass(frozen=True)
class Unicycle(FlatPlant):
    """The unicycle of eq. (25), with its exact zero-order-hold step.

    In the form of eq. (1): ``f(x) = (x3 cos x4, x3 sin x4, 0, 0)``, ``g1 = I`` acting on
    ``(x3, x4)``; flat output ``z = (x1, x2)`` of order ``r = 2``.

    Parameters
    ----------
    singular_speed : float
        Flat velocities with norm below this (m/s) are treated as singular by the flatness
        maps: the heading ``atan2(z2', z1')`` and ``u2`` are undefined there.
    """

    name = "unicycle"
    state_names = ("x1", "x2", "x3", "x4")
    input_names = ("u1", "u2")
    state_labels = ("x [m]", "y [m]", "speed V [m/s]", "heading [rad]")
    input_labels = ("u1 = V' [m/s^2]", "u2 = heading rate [rad/s]")
    flat_order = 2
    actuated = (2, 3)
    angles = (3,)
    identity_input_gain = True  # x3' = u1, x4' = u2

    singular_speed: float = 1e-9

    # The numpy maps f, g1, flat_output, beta and alpha are derived from the xp maps below
    # (systems.base.FlatPlant).

    # ---- the maps, written once against xp ------------------------------------------------

    def flat_flag(self, xp: Any, x: tuple) -> tuple:
        """``[z, z'] = [(x1, x2), x3 (cos x4, sin x4)]`` (the flat velocity of (29))."""
        c = xp.cast(xp.cos(x[3]), "cos_heading")
        s = xp.cast(xp.sin(x[3]), "sin_heading")
        return ((x[0], x[1]),
                (xp.cast(x[2] * c, "flat_velocity.1"), xp.cast(x[2] * s, "flat_velocity.2")))

    def input_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """Eq. (26): ``u1 = z' . z'' / |z'|``, ``u2 = (z1' z2'' - z2' z1'') / |z'|^2``."""
        dz, ddz = flag[1], flag[2]
        speed = xp.cast(xp.sqrt(dz[0] * dz[0] + dz[1] * dz[1]), "flag.speed")
        u1 = xp.cast((dz[0] * ddz[0] + dz[1] * ddz[1]) / speed, "u1")
        u2 = xp.cast((dz[0] * ddz[1] - dz[1] * ddz[0]) / (speed * speed), "u2")
        return (u1, u2)

    def state_from_flag(self, xp: Any, flag: tuple) -> tuple:
        """Eq. (26): ``(z, |z'|, atan2(z2', z1'))``."""
        dz = flag[1]
        return (flag[0][0], flag[0][1],
                xp.cast(xp.sqrt(dz[0] * dz[0] + dz[1] * dz[1]), "flag.speed"),
                xp.cast(xp.atan2(dz[1], dz[0]), "flag.heading"))

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """Eq. (25): ``(x3 cos x4, x3 sin x4, u1, u2)``."""

        def f(x, u):
            # u is returned as is (no broadcasting): for the unicycle, RK stages 2 and 3 then have
            # identical headings, and the compiler computes their cos/sin once.
            c = xp.cast(xp.cos(x[3]), "model.cos_x4")
            s = xp.cast(xp.sin(x[3]), "model.sin_x4")
            return (x[2] * c, x[2] * s, u[0], u[1])

        return xp.function(f)

    def zoh_step(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple]:
        """Exact solution of (25) with ``u`` held constant for a time ``tau``.

        With ``v(s) = v0 + a s`` and ``theta(s) = theta0 + w s``, write
        ``phi = w tau / 2`` and ``theta_m = theta0 + phi`` (the mid-interval heading). Then
        ``int_0^tau cos(theta(s)) ds = tau sinc(phi) cos(theta_m)`` and
        ``int_0^tau s cos(theta(s)) ds = tau^2/2 [sinc(phi) cos(theta_m) - g(phi) sin(theta_m)]``
        with ``g(phi) = (sin phi - phi cos phi) / phi^2`` (likewise for sin), so::

            x1(tau) = x1 + (v0 tau + a tau^2/2) sinc(phi) cos(theta_m)
                         - a tau^2/2 g(phi) sin(theta_m)
            x2(tau) = x2 + (v0 tau + a tau^2/2) sinc(phi) sin(theta_m)
                         + a tau^2/2 g(phi) cos(theta_m)
            x3(tau) = v0 + a tau,   x4(tau) = theta0 + w tau

        For ``|phi| < 0.5`` ``sinc`` and ``g`` are evaluated by their Taylor series (8 terms,
        truncation < 1e-17 relative), so the step is accurate to rounding for every ``w``,
        ``w = 0`` included. Four transcendental functions per step. The heading is not
        wrapped. Arguments broadcast: ``tau`` may be an array for dense output.
        """
        sinc_series = _horner(xp, _SINC_SERIES)
        g_series = _horner(xp, _G_SERIES)
        below = _SERIES_BELOW

        def step(x, u, tau):
            a = u[0]
            w = u[1]
            phi = 0.5 * w * tau
            small = xp.abs(phi) < below
            phi_s = xp.where(small, 1.0, phi)
            sp = xp.sin(phi_s)
            cp = xp.cos(phi_s)
            s2 = phi * phi
            sinc = xp.where(small, sinc_series(s2), sp / phi_s)
            g = xp.where(small, phi * g_series(s2), (sp - phi_s * cp) / (phi_s * phi_s))
            theta_m = x[3] + phi
            cm = xp.cos(theta_m)
            sm = xp.sin(theta_m)
            half_a_tau2 = 0.5 * a * tau * tau
            travel = (x[2] * tau + half_a_tau2) * sinc
            bend = half_a_tau2 * g
            return (
                x[0] + travel * cm - bend * sm,
                x[1] + travel * sm + bend * cm,
                x[2] + a * tau,
                x[3] + w * tau,
            )

        return xp.function(step)

    # ---- the singularity of (26), and the checked maps of docs/conventions.md -------------

    def _check_speed(self, speed: np.ndarray, what: str) -> None:
        bad = ~(speed > self.singular_speed)
        if np.any(bad):
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise SingularFlatOutputError(
                f"{what}: the flat velocity z' = (z1', z2') has norm {float(speed[idx]):.3g} m/s "
                f"at index {idx}; the unicycle's flatness maps (26) need |z'| > "
                f"{self.singular_speed:g} m/s (heading and heading rate are undefined at rest)"
            )

    def check_flag(self, flag: np.ndarray, what: str) -> None:
        """(26) is singular where the flat velocity ``z'`` (the flag's row 1) vanishes.

        Raises
        ------
        SingularFlatOutputError
            Where ``|z'| <= singular_speed``, naming ``what`` and the index.
        """
        dz = np.asarray(flag, dtype=float)[..., 1, :]
        self._check_speed(np.hypot(dz[..., 0], dz[..., 1]), what)

    def flat_to_state(self, z: np.ndarray, dz: np.ndarray) -> np.ndarray:
        """Eq. (26), ``x = beta(z, z')``: ``x3 = |z'|``, ``x4 = atan2(z2', z1')``, checked.

        The speed is ``np.hypot(z1', z2')``, not :meth:`beta`'s ``sqrt(z1' z1' + z2' z2')``
        (the law's arithmetic, written once in :meth:`state_from_flag`): the two differ in
        the last bit for about one flat velocity in six, and this is the initial state of
        every run from :meth:`sdtrack.model.references.Reference.initial_state`, whose bits the
        published results depend on.

        Raises
        ------
        SingularFlatOutputError
            Where ``|z'|`` is (numerically) zero.
        """
        z = np.asarray(z, dtype=float)
        dz = np.asarray(dz, dtype=float)
        speed = np.hypot(dz[..., 0], dz[..., 1])
        self._check_speed(speed, "flat_to_state")
        heading = np.arctan2(dz[..., 1], dz[..., 0])
        z, speed, heading = np.broadcast_arrays(z, speed[..., None], heading[..., None])
        return np.stack([z[..., 0], z[..., 1], speed[..., 0], heading[..., 0]], axis=-1)

    def flat_to_input(self, dz: np.ndarray, ddz: np.ndarray) -> np.ndarray:
        """Eq. (26), ``u = alpha(z', z'')`` (:meth:`alpha`, checked):
        ``u1 = (z1' z1'' + z2' z2'') / |z'|``, ``u2 = (z1' z2'' - z2' z1'') / |z'|^2``."""
        dz, ddz = np.broadcast_arrays(np.asarray(dz, dtype=float), np.asarray(ddz, dtype=float))
        flag = np.stack([np.zeros_like(dz), dz, ddz], axis=-2)
        self.check_flag(flag, "flat_to_input")
        return self.alpha(flag, check=False)

    def state_to_flat(
        self, x: np.ndarray, u: np.ndarray | None = None
    ) -> tuple[np.ndarray, ...]:
        """The inverse direction: ``z = (x1, x2)``, ``z' = x3 (cos x4, sin x4)``
        (:meth:`flat_output`) and, given ``u``, the derivative of ``z'`` along (25),
        ``z'' = u1 (cos x4, sin x4) + x3 u2 (-sin x4, cos x4)``."""
        x = np.asarray(x, dtype=float)
        flag = self.flat_output(x)
        z, dz = flag[..., 0, :], flag[..., 1, :]
        if u is None:
            return z, dz
        c, s = np.cos(x[..., 3]), np.sin(x[..., 3])
        u = np.asarray(u, dtype=float)
        ddz = np.stack(
            [u[..., 0] * c - x[..., 2] * u[..., 1] * s, u[..., 0] * s + x[..., 2] * u[..., 1] * c],
            axis=-1,
        )
        return z, dz, ddz

    def intersample(self, x: np.ndarray, u: np.ndarray, taus: np.ndarray) -> np.ndarray:
        """Dense output (exact): states at ``tau in taus`` after ``x`` with ``u`` held.

        Parameters
        ----------
        x : array (..., 4)
        u : array (..., 2)
        taus : array (M,), values in ``[0, T]``

        Returns
        -------
        array (..., M, 4)
        """
        from sdtrack.ir import FLOAT64

        x = np.asarray(x, dtype=float)[..., None, :]
        u = np.asarray(u, dtype=float)[..., None, :]
        taus = np.asarray(taus, dtype=float)
        step = self.zoh_step(FLOAT64)
        out = step(tuple(x[..., i] for i in range(4)), (u[..., 0], u[..., 1]), taus)
        return np.stack(np.broadcast_arrays(*out), axis=-1)
