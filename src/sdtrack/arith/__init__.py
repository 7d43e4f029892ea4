"""Arithmetic backends the control laws are written against (DESIGN.md §3, principle 2).

A control law is written once as an *elementwise* function of the backend ``xp``: it uses
``xp.sqrt``, ``xp.sin``, ``xp.cos``, ``xp.atan2``, ``xp.wrap_angle``, ``xp.where``,
arithmetic operators, and marks every named signal with ``xp.cast(value, "signal")``.
Constants the law needs (``1/T``, the entries of ``e^{A_d T}``, gains) enter through
``xp.constant(value, "name")`` once, outside the time loop.

Backends
--------
``FLOAT64``
    numpy float64 arrays with leading batch axes; ``cast`` is a no-op.
``NUMBA_FLOAT64``
    the same law compiled by numba into a scalar kernel that the simulator loops over the
    batch; bit-for-bit independent of the batch size.
"""

from sdtrack.arith.base import Backend
from sdtrack.arith.floating import FLOAT64, NUMBA_FLOAT64, get_backend

__all__ = ["FLOAT64", "NUMBA_FLOAT64", "Backend", "get_backend"]
