"""Flat-output reference trajectories ``z_d(t)`` with analytic derivatives.

Every reference evaluates, vectorized in ``t``, the flat output and its first three
derivatives: ``ref.derivatives(t)`` has shape ``t.shape + (4, 2)`` and holds
``[z_d, z_d', z_d'', z_d''']``. The paper's reference is ``Sinusoid.paper()``,
``z_d(t) = (50 sin 2t, t)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.validation import describe, finite_array, positive_finite

N_DERIVATIVES = 3


class Reference(ABC):
    """A flat-output trajectory ``z_d(t)`` in the plane."""

    @abstractmethod
    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        """``[z, z', z'', z''']`` with shape ``t.shape + (4, 2)``."""

    def derivatives(self, t: float | np.ndarray) -> np.ndarray:
        """Flat output and its first three derivatives at times ``t``.

        Parameters
        ----------
        t : float or array
            Times in seconds (any shape).

        Returns
        -------
        array, shape ``t.shape + (4, 2)``
            ``out[..., j, :]`` is the ``j``-th derivative of ``z_d`` at ``t``.
        """
        t = finite_array("t", t)
        out = np.asarray(self._derivatives(t), dtype=np.float64)
        if out.shape != (*t.shape, N_DERIVATIVES + 1, 2):
            raise ParameterError(
                f"{type(self).__name__}: derivatives must have shape {(*t.shape, 4, 2)}, "
                f"got {out.shape}"
            )
        if not np.all(np.isfinite(out)):
            raise ParameterError(f"{type(self).__name__}: reference is not finite on the grid")
        return out

    @property
    def domain(self) -> tuple[float, float]:
        """The times ``(t_first, t_last)`` the reference is defined on (a run must stay
        within them); every time, unless a subclass says otherwise."""
        return (-np.inf, np.inf)

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """The flat output ``z_d(t)``, shape ``t.shape + (2,)``."""
        return self.derivatives(t)[..., 0, :]

    def initial_state(self, offset: Sequence[float] = (0.0, 0.0), t0: float = 0.0) -> np.ndarray:
        """The paper's initial state: position ``z_d(t0) + offset``, speed and heading on the
        reference, ``x(0) = (z_d + offset, |z_d'|, atan2(z_d'))`` (docs/conventions.md)."""
        from sdtrack.model.plants import Unicycle

        offset = finite_array("initial_error", offset, last_dim=2)
        d = self.derivatives(np.float64(t0))
        x = Unicycle().flat_to_state(d[0], d[1])
        x = np.broadcast_to(x, (*offset.shape[:-1], 4)).copy()
        x[..., :2] += offset
        return x


@dataclass(frozen=True)
class Sinusoid(Reference):
    """``z_i(t) = A_i sin(w_i t + phi_i) + v_i t + c_i`` for ``i = 1, 2``.

    Parameters
    ----------
    amplitude, frequency, phase, velocity, offset : pairs of float
        ``A`` (m), ``w`` (rad/s), ``phi`` (rad), ``v`` (m/s), ``c`` (m) per axis.
    """

    amplitude: tuple[float, float] = (50.0, 0.0)
    frequency: tuple[float, float] = (2.0, 0.0)
    phase: tuple[float, float] = (0.0, 0.0)
    velocity: tuple[float, float] = (0.0, 1.0)
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency", "phase", "velocity", "offset"):
            arr = finite_array(name, getattr(self, name), last_dim=2)
            if arr.shape != (2,):
                raise ParameterError(f"Sinusoid.{name} must be a pair of numbers")
            object.__setattr__(self, name, (float(arr[0]), float(arr[1])))

    @classmethod
    def paper(cls) -> Sinusoid:
        """The paper's reference ``z_d(t) = (50 sin 2t, t)``."""
        return cls()

    @cached_property
    def _arrays(self) -> tuple[np.ndarray, ...]:
        """``A, w, phi, v, c`` as arrays (made once: the CT run evaluates the reference
        thousands of times)."""
        return tuple(np.asarray(getattr(self, name)) for name in
                     ("amplitude", "frequency", "phase", "velocity", "offset"))

    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        a, w, phase, v, offset = self._arrays
        arg = w * t[..., None] + phase
        s, c = np.sin(arg), np.cos(arg)
        z = a * s + v * t[..., None] + offset
        dz = a * w * c + v
        ddz = -a * w**2 * s
        dddz = -a * w**3 * c
        return np.stack([z, dz, ddz, dddz], axis=-2)


@dataclass(frozen=True)
class Circle(Reference):
    """``z(t) = center + radius (cos(w t + phi), sin(w t + phi))``.

    Parameters
    ----------
    radius : float, > 0 (m)
    angular_rate : float, non-zero (rad/s); the speed is ``radius |angular_rate|``
    center : pair of float (m)
    phase : float (rad)
    """

    radius: float = 20.0
    angular_rate: float = 0.5
    center: tuple[float, float] = (0.0, 0.0)
    phase: float = 0.0

    def __post_init__(self) -> None:
        positive_finite("radius", self.radius)
        if not np.isfinite(self.angular_rate) or self.angular_rate == 0.0:
            raise ParameterError(
                f"angular_rate must be a finite non-zero number (rad/s), got {self.angular_rate!r}"
            )
        finite_array("center", self.center, last_dim=2)

    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        w = float(self.angular_rate)
        arg = w * t + self.phase
        e = np.stack([np.cos(arg), np.sin(arg)], axis=-1)
        ep = np.stack([-np.sin(arg), np.cos(arg)], axis=-1)
        r = float(self.radius)
        return np.stack(
            [np.asarray(self.center) + r * e, r * w * ep, -r * w**2 * e, -r * w**3 * ep], axis=-2
        )


@dataclass(frozen=True)
class FigureEight(Reference):
    """Lemniscate of Gerono: ``z(t) = center + (a sin s, (a/2) sin 2s)``, ``s = w t + phi``.

    Its flat velocity ``a w (cos s, cos 2s)`` never vanishes (``cos s = 0`` gives
    ``cos 2s = -1``), so the unicycle's flatness maps are regular all along it.
    """

    size: float = 20.0
    angular_rate: float = 0.4
    center: tuple[float, float] = (0.0, 0.0)
    phase: float = 0.0

    def __post_init__(self) -> None:
        positive_finite("size", self.size)
        if not np.isfinite(self.angular_rate) or self.angular_rate == 0.0:
            raise ParameterError(
                f"angular_rate must be a finite non-zero number (rad/s), got {self.angular_rate!r}"
            )
        finite_array("center", self.center, last_dim=2)

    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        a, w = float(self.size), float(self.angular_rate)
        s = w * t + self.phase
        x = [a * np.sin(s), a * w * np.cos(s), -a * w**2 * np.sin(s), -a * w**3 * np.cos(s)]
        h = 0.5 * a
        y = [
            h * np.sin(2 * s),
            h * 2 * w * np.cos(2 * s),
            -h * 4 * w**2 * np.sin(2 * s),
            -h * 8 * w**3 * np.cos(2 * s),
        ]
        out = np.stack([np.stack([xi, yi], axis=-1) for xi, yi in zip(x, y, strict=True)], axis=-2)
        out[..., 0, :] += np.asarray(self.center)
        return out


@dataclass(frozen=True, eq=False)
class Spline(Reference):
    """A quintic interpolating spline through waypoints (``scipy.interpolate``).

    Degree 5 makes ``z'''`` continuous. At both ends the velocity is given (default: the
    chord direction between the first two / last two waypoints) and the acceleration is
    zero. It is defined on ``[times[0], times[-1]]`` (:attr:`domain`): ``simulate`` refuses
    a run that would read it past its last waypoint (a spline extrapolated grows without
    bound).

    Parameters
    ----------
    times : increasing sequence of float (s), at least 3
    waypoints : sequence of (x, y) (m), as many as ``times``
    start_velocity, end_velocity : pair of float or None (m/s)
    """

    times: tuple[float, ...]
    waypoints: tuple[tuple[float, float], ...]
    start_velocity: tuple[float, float] | None = None
    end_velocity: tuple[float, float] | None = None
    _spline: object = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = finite_array("times", self.times)
        p = finite_array("waypoints", self.waypoints, last_dim=2)
        if t.ndim != 1 or t.size < 3:
            raise ParameterError(f"times must be a 1-D sequence of at least 3 values, got {t!r}")
        if p.shape != (t.size, 2):
            raise ParameterError(
                f"waypoints must have shape ({t.size}, 2) to match times, got {p.shape}"
            )
        if np.any(np.diff(t) <= 0):
            raise ParameterError("times must be strictly increasing")
        v0 = (
            finite_array("start_velocity", self.start_velocity, last_dim=2)
            if self.start_velocity is not None
            else (p[1] - p[0]) / (t[1] - t[0])
        )
        v1 = (
            finite_array("end_velocity", self.end_velocity, last_dim=2)
            if self.end_velocity is not None
            else (p[-1] - p[-2]) / (t[-1] - t[-2])
        )
        bc = ([(1, v0), (2, np.zeros(2))], [(1, v1), (2, np.zeros(2))])
        from scipy.interpolate import make_interp_spline

        object.__setattr__(self, "_spline", make_interp_spline(t, p, k=5, bc_type=bc))

    @property
    def domain(self) -> tuple[float, float]:
        """From the first waypoint's time to the last (no extrapolation)."""
        return (float(self.times[0]), float(self.times[-1]))

    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        sp = self._spline
        return np.stack([sp(t, nu=j) for j in range(N_DERIVATIVES + 1)], axis=-2)


class CallableReference(Reference):
    """A user-supplied reference.

    Parameters
    ----------
    fn : callable
        ``fn(t)`` for a float array ``t`` returns an array of shape ``t.shape + (4, 2)``:
        ``[z, z', z'', z''']``. It is checked on every evaluation (shape, finiteness).
    name : str
    """

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], name: str = "user") -> None:
        if not callable(fn):
            raise ParameterError(f"CallableReference: fn must be callable, got {fn!r}")
        self.fn = fn
        self.name = name

    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(t), dtype=np.float64)

    def __repr__(self) -> str:
        return f"CallableReference({self.name!r})"


REFERENCES: dict[str, type[Reference]] = {
    "sinusoid": Sinusoid,
    "circle": Circle,
    "figure_eight": FigureEight,
    "spline": Spline,
}


def check_reference(reference: Any) -> None:
    """Raise :class:`ParameterError` unless ``reference`` is a Reference or a non-empty
    sequence of them (what :func:`sdtrack.run.simulate.simulate` takes)."""
    if isinstance(reference, Reference):
        return
    if isinstance(reference, list | tuple) and reference and all(
            isinstance(r, Reference) for r in reference):
        return
    raise ParameterError("reference must be a Reference or a non-empty sequence of Reference "
                         f"objects, got {describe(reference)}")
