"""The protocol of a plant sdtrack can simulate and control.

A plant is input affine, ``x' = f(x) + G(x) u`` (paper eq. 1), with a flat output
``z = h(x)`` and flatness maps ``x = beta(z, z', ...)``, ``u = alpha(z, z', ...)`` (eq. 2).

Elementwise functions (those a law or the simulator calls at every step) are *factories*:
``plant.vector_field(xp)`` returns ``f(x, u)`` built for the arithmetic backend ``xp``, where
``x`` and ``u`` are tuples of components (each an array with the batch shape, or a scalar
inside a compiled kernel). Flatness maps work on numpy arrays with a trailing component axis.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class FlatSystem(Protocol):
    """A differentially flat, input-affine plant.

    Attributes
    ----------
    name : str
    state_names, input_names : tuple of str
    n_states, n_inputs : int
    """

    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def n_states(self) -> int: ...

    @property
    def n_inputs(self) -> int: ...

    def vector_field(self, xp: Any) -> Callable[[tuple, tuple], tuple]:
        """``f(x) + G(x) u`` as an elementwise function of component tuples."""

    def zoh_step(self, xp: Any) -> Callable[[tuple, tuple, Any], tuple] | None:
        """Exact state after holding ``u`` for ``tau`` (``None`` if no closed form)."""

    def flat_to_state(self, z: np.ndarray, dz: np.ndarray) -> np.ndarray:
        """``x = beta(z, z')`` on arrays with a trailing component axis."""

    def flat_to_input(self, dz: np.ndarray, ddz: np.ndarray) -> np.ndarray:
        """``u = alpha(z', z'')`` on arrays with a trailing component axis."""

    def state_to_flat(
        self, x: np.ndarray, u: np.ndarray | None = None
    ) -> tuple[np.ndarray, ...]:
        """``(z, z')`` from the state, and ``z''`` too when ``u`` is given."""
