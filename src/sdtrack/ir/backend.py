"""The protocol every arithmetic backend satisfies."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Backend(Protocol):
    """Elementwise arithmetic a control law may use.

    Every function acts elementwise on whatever the backend's values are (numpy arrays with
    leading batch axes, traced nodes, fixed-point arrays, ...). A backend may also have
    ``repeat(count, body, carry)``, a loop (the tracer's, :meth:`sdtrack.ir.trace.Tracer.repeat`);
    code calls it through :func:`sdtrack.ir.trace.repeat`, a Python loop elsewhere.

    Attributes
    ----------
    name : str
        Short name, also written to ``metrics.csv`` as the ``arithmetic`` column.
    """

    name: str

    def function(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """Prepare an elementwise function for this backend (identity or compile)."""

    def cast(self, value: Any, signal: str) -> Any:
        """Quantize ``value`` to the numeric type of the named ``signal``."""

    def constant(self, value: Any, signal: str) -> Any:
        """Bring a float constant (array) into the backend, typed as ``signal``."""

    def parameter(self, name: str, value: Any) -> Any:
        """A plant parameter (``plant.<field>``): a runtime input when traced, so one
        compiled kernel serves every value."""

    def sqrt(self, a: Any) -> Any: ...

    def sin(self, a: Any) -> Any: ...

    def cos(self, a: Any) -> Any: ...

    def atan2(self, y: Any, x: Any) -> Any: ...

    def wrap_angle(self, a: Any) -> Any:
        """Wrap an angle into the half-open interval ``(-pi, pi]``."""

    def abs(self, a: Any) -> Any: ...

    def where(self, cond: Any, a: Any, b: Any) -> Any: ...
