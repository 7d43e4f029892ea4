"""What every controller provides to the simulator.

A *digital* controller is an elementwise law ``law(y, u_prev, first, r_m, r_k, r_k1, p)``
that returns ``U_k`` as a tuple of input components, where

* ``y`` is the measurement the law consumes at step ``k``: the sample ``y_m``,
  ``m = max(k - lag, 0)``;
* ``u_prev`` is ``U_{k-1}`` (zeros at ``k = 0``), ``first`` is ``k < lag``;
* ``r_m``, ``r_k``, ``r_k1`` are the reference ``(z_d, z_d', z_d'')`` at ``t_m``, ``t_k``,
  ``t_{k+1}``, each a tuple of 2-tuples;
* ``p`` is the tuple of per-loop constants returned by :meth:`DigitalController.constants`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError


def gain_array(name: str, value: Any) -> np.ndarray:
    """A gain as a float array (scalar or batch-shaped); finite and > 0."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number > 0 (or an array of them)") from None
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ParameterError(f"{name} must be finite and > 0, got {value!r}")
    return arr


class DigitalController(ABC):
    """A law evaluated once per period and held by the ZOH.

    Attributes
    ----------
    name : str
        ``"sd"`` or ``"cthold"`` (the ``controller`` column of ``metrics.csv``).
    lag : int
        The law at step ``k`` consumes the sample ``y_{k-lag}``.
    constant_names : tuple of str
        Signal names of the constants, each brought into the backend once with
        ``xp.constant(value, name)`` (where a fixed-point backend quantizes it).
    """

    name: str
    lag: int
    constant_names: tuple[str, ...]

    @property
    @abstractmethod
    def key(self) -> tuple:
        """What determines the compiled law (not the numeric constants)."""

    @abstractmethod
    def constants(self, period: float) -> tuple[np.ndarray, ...]:
        """Per-loop constants of the law (arrays broadcastable to the batch shape)."""

    @abstractmethod
    def build(self, xp: Any, plant: Any) -> Callable[..., tuple]:
        """The elementwise law for ``plant`` on backend ``xp``."""

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The broadcast shape of the gains (``()`` for scalar gains)."""
        return np.broadcast_shapes(*(np.shape(g) for g in self.gains()))

    @abstractmethod
    def gains(self) -> tuple[np.ndarray, ...]: ...
