"""Forward-mode derivatives through a backend ``xp``: a plant's maps differentiated along a
direction, written once against ``xp`` and evaluated on any backend (numpy, the tracer).

A :class:`Jet` is a value with its rate of change ``(v, v')`` along a direction; the
:class:`TangentBackend` around a backend ``xp`` evaluates a map written against ``xp`` on
jets, giving the map's value and its directional derivative, both as ``xp`` values (so the
derivative is traced, compiled and cast like any other operation). This is what extending a
flat plant by first-order actuators needs of its flatness maps (eq. 2): the flag's next
derivative ``z^(r) = d/dt z^(r-1)(x)`` along the dynamics (1), and the rate ``u'`` of
``u = alpha(z, ..., z^(r))`` along the flag (:mod:`sdtrack.model.plants.actuated`).

A zero rate is ``None`` (no instruction is recorded for it); a rate that is cast is cast to
the signal ``<signal>.rate``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def _plus(a: Any, b: Any) -> Any:
    if a is None:
        return b
    if b is None:
        return a
    return a + b


def _times(a: Any, b: Any) -> Any:
    return None if a is None or b is None else a * b


class Jet:
    """A value and its rate ``(v, v')``; ``rate`` None is a zero rate.

    Arithmetic follows the rules of differentiation; comparisons compare the values (the
    selections of :meth:`TangentBackend.where` then take both parts from the same branch).
    """

    __slots__ = ("rate", "value")
    __array_ufunc__ = None  # numpy defers to the reflected operators below

    def __init__(self, value: Any, rate: Any = None) -> None:
        self.value = value
        self.rate = rate

    def __add__(self, o: Any) -> Jet:
        o = lift(o)
        return Jet(self.value + o.value, _plus(self.rate, o.rate))

    __radd__ = __add__

    def __neg__(self) -> Jet:
        return Jet(-self.value, None if self.rate is None else -self.rate)

    def __sub__(self, o: Any) -> Jet:
        return self + (-lift(o))

    def __rsub__(self, o: Any) -> Jet:
        return lift(o) + (-self)

    def __mul__(self, o: Any) -> Jet:
        o = lift(o)
        return Jet(self.value * o.value,
                   _plus(_times(self.rate, o.value), _times(self.value, o.rate)))

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> Jet:
        o = lift(o)
        q = self.value / o.value
        if o.rate is None:
            return Jet(q, None if self.rate is None else self.rate / o.value)
        num = _plus(self.rate, -(q * o.rate))
        return Jet(q, num / o.value)

    def __rtruediv__(self, o: Any) -> Jet:
        return lift(o) / self

    def __lt__(self, o: Any) -> Any:
        return self.value < lift(o).value

    def __le__(self, o: Any) -> Any:
        return self.value <= lift(o).value

    def __gt__(self, o: Any) -> Any:
        return self.value > lift(o).value

    def __ge__(self, o: Any) -> Any:
        return self.value >= lift(o).value

    def __repr__(self) -> str:
        return f"Jet({self.value!r}, {self.rate!r})"


def lift(v: Any) -> Jet:
    """``v`` as a jet (a value that is not one has a zero rate)."""
    return v if isinstance(v, Jet) else Jet(v)


def rate_or_zero(v: Any) -> Any:
    """The rate of ``v`` (the float ``0.0`` where it is zero)."""
    r = lift(v).rate
    return 0.0 if r is None else r


class TangentBackend:
    """The backend ``xp`` on jets: each operation gives its value on ``xp`` and its rate by
    the chain rule (see the module docstring).

    Parameters
    ----------
    xp : backend
        The backend the values and rates are computed on (``FLOAT64``, a tracer).
    """

    def __init__(self, xp: Any) -> None:
        self.xp = xp
        self.name = getattr(xp, "name", "")

    @staticmethod
    def function(fn: Callable[..., Any]) -> Callable[..., Any]:
        return fn

    def _cast(self, value: Any, signal: str) -> Any:
        # plain numbers (a constant rate) cannot be cast in a traced program: they stay
        if value is None or isinstance(value, int | float):
            return value
        return self.xp.cast(value, signal)

    def cast(self, a: Any, signal: str) -> Jet:
        a = lift(a)
        return Jet(self.xp.cast(a.value, signal), self._cast(a.rate, f"{signal}.rate"))

    def constant(self, value: Any, signal: str) -> Jet:
        return Jet(self.xp.constant(value, signal))

    def parameter(self, name: str, value: float) -> Jet:
        return Jet(self.xp.parameter(name, value))

    def sqrt(self, a: Any) -> Jet:
        a = lift(a)
        s = self.xp.sqrt(a.value)
        return Jet(s, None if a.rate is None else a.rate / (s + s))

    def sin(self, a: Any) -> Jet:
        a = lift(a)
        return Jet(self.xp.sin(a.value), _times(self.xp.cos(a.value), a.rate))

    def cos(self, a: Any) -> Jet:
        a = lift(a)
        r = _times(self.xp.sin(a.value), a.rate)
        return Jet(self.xp.cos(a.value), None if r is None else -r)

    def atan2(self, y: Any, x: Any) -> Jet:
        y, x = lift(y), lift(x)
        value = self.xp.atan2(y.value, x.value)
        num = _plus(_times(x.value, y.rate), None if x.rate is None else -(y.value * x.rate))
        if num is None:
            return Jet(value)
        return Jet(value, num / (x.value * x.value + y.value * y.value))

    def wrap_angle(self, a: Any) -> Jet:
        a = lift(a)
        return Jet(self.xp.wrap_angle(a.value), a.rate)

    def abs(self, a: Any) -> Jet:
        a = lift(a)
        if a.rate is None:
            return Jet(self.xp.abs(a.value))
        return Jet(self.xp.abs(a.value), self.xp.where(a.value < 0.0, -a.rate, a.rate))

    def where(self, cond: Any, a: Any, b: Any) -> Jet:
        a, b = lift(a), lift(b)
        rate = None
        if a.rate is not None or b.rate is not None:
            rate = self.xp.where(cond, rate_or_zero(a), rate_or_zero(b))
        return Jet(self.xp.where(cond, a.value, b.value), rate)

    def __repr__(self) -> str:
        return f"TangentBackend({self.xp!r})"
