"""Arithmetic backends the control laws are written against.

A control law is written once as an *elementwise* function of the backend ``xp``: it uses
``xp.sqrt``, ``xp.sin``, ``xp.cos``, ``xp.atan2``, ``xp.wrap_angle``, ``xp.where``,
arithmetic operators, and marks every named signal with ``xp.cast(value, "signal")``.
Constants the law needs (``1/T``, the entries of ``e^{A_d T}``, gains) enter through
``xp.constant(value, "name")`` once, outside the time loop.

Backends
--------
``FLOAT64``
    numpy float64 arrays with leading batch axes; ``cast`` is a no-op.
``Tracer`` (:mod:`sdtrack.ir.trace`)
    records the law as a program, which :mod:`sdtrack.engine` compiles to float64 or
    bit-true fixed-point kernels.
"""

from sdtrack.ir.backend import Backend
from sdtrack.ir.floating import FLOAT64, get_backend

__all__ = ["FLOAT64", "Backend", "get_backend"]
