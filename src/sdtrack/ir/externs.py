"""External functions: what a traced law calls that the tracer cannot express.

A law written against ``xp`` may call ``xp.call(name, *args)``: the tracer records one
instruction, the call, with a fixed number of float inputs and outputs per loop
(:class:`Extern`). What the tracer cannot write as straight-line arithmetic (a solver, an
adaptive quadrature with data-dependent bisection, a plant defined on numpy arrays only) is
then one function, called from inside ``step`` the way diffrax calls a root finder inside an
implicit solver:

* the Python emitter (:mod:`sdtrack.ir.emit`) writes a call of :func:`call`, which runs the
  extern's numpy implementation on the whole batch (``vectorized``) or loop by loop;
* the C emitters write a call of the extern's C symbol, and refuse an extern that has none
  with the one message of :func:`no_c_form`; ``engine="auto"`` then runs the loop on the
  numpy reference engine and ``engine="c"`` is refused with that message;
* fixed point refuses every extern (:func:`no_fixed_form`): an extern computes in float64.

An extern may count, loop by loop, what the run's status channel reports
(:data:`sdtrack.laws.status.COUNTERS`, e.g. the averaging fallback (8), the predictive law's
capped subproblems): its numpy implementation returns, after its outputs, one count per loop
for each of its ``counters``, and its C symbol writes them after its outputs, which
:func:`call` and the C loop add to the loop's counter rows.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError


@dataclass(frozen=True)
class Extern:
    """One external function of ``n_in`` float inputs and ``n_out`` float outputs per loop.

    Attributes
    ----------
    name : str
        Its name in the programs that call it (and in their text, hence their cache key):
        unique per implementation, e.g. with :func:`config_name`.
    n_in, n_out : int
        Inputs and outputs per loop.
    numpy : callable, optional
        ``numpy(*inputs) -> (*outputs, *counts)``: arrays of one value per loop
        (``vectorized``; the inputs broadcast to the batch) or floats (one loop per call).
    vectorized : bool
        Whether ``numpy`` takes the whole batch at once.
    c_symbol : str, optional
        ``void c_symbol(const double in[n_in], double out[n_out + len(counters)])``, defined
        by ``c_source``: the outputs, then one count per counter.
    c_source : str, optional
        The C text defining ``c_symbol`` (``<math.h>`` and ``<stdint.h>`` are included
        before it).
    c_library : callable, optional
        ``c_library() -> Path``: a shared library of the kernel cache that defines
        ``c_symbol`` (``c_source`` then only declares it), built once and linked by every
        kernel that calls the extern (a solver compiled once, not into each kernel).
    counters : tuple of str
        The status counters both implementations return after their outputs.
    title : str
        What it computes, for messages.
    why_no_c : str
        Without a C form: why, and what to use instead (quoted by :func:`no_c_form`).
    """

    name: str
    n_in: int
    n_out: int
    numpy: Callable[..., tuple] | None = None
    vectorized: bool = True
    c_symbol: str | None = None
    c_source: str | None = None
    c_library: Callable[[], Any] | None = None
    counters: tuple[str, ...] = ()
    title: str = "an external function"
    why_no_c: str = ""

    def __post_init__(self) -> None:
        for field_name in ("n_in", "n_out"):
            v = getattr(self, field_name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (field_name == "n_out"):
                raise ParameterError(f"Extern {field_name} must be an integer >= "
                                     f"{int(field_name == 'n_out')}, got {v!r}")
        if self.numpy is None and self.c_symbol is None:
            raise ParameterError(f"the extern {self.name!r} needs a numpy implementation or a "
                                 "C symbol")
        if (self.c_symbol is None) != (self.c_source is None):
            raise ParameterError(f"the extern {self.name!r}: give c_symbol and c_source "
                                 "together")


_REGISTRY: dict[str, Extern] = {}


def register(extern: Extern) -> Extern:
    """Make ``extern`` callable by name (``xp.call(extern.name, ...)``) in this process; a
    second registration of the same name replaces the first (the name must then mean the
    same function: it keys the compiled programs)."""
    if not isinstance(extern, Extern):
        raise ParameterError(f"register takes an Extern, got {type(extern).__name__}")
    _REGISTRY[extern.name] = extern
    return extern


def get(name: str) -> Extern:
    """The registered extern ``name``, or a :class:`ParameterError` naming the registered
    ones."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ParameterError(f"no extern named {name!r} is registered (register it with "
                             "sdtrack.ir.externs.register before tracing the law)") from None


def config_name(kind: str, *config: Any) -> str:
    """A name for the extern ``kind`` configured by ``config`` (reprs of frozen data: a
    plant, options), the same in every process: ``kind.<12 hex digits>``."""
    text = "|".join(f"{type(c).__module__}.{type(c).__qualname__}:{c!r}" for c in config)
    return f"{kind}.{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def no_c_form(extern: Extern) -> str:
    """The one message refusing C to an extern without a C form (the C emitters and
    ``engine="c"`` quote it)."""
    why = f": {extern.why_no_c}" if extern.why_no_c else ""
    return (f"the law calls the extern {extern.name!r} ({extern.title}), which has no C "
            f"form{why}; engine='auto' or 'numpy' runs it on the numpy reference engine")


def no_fixed_form(extern: Extern) -> str:
    """The one message refusing fixed point to a law that calls ``extern``."""
    return (f"the law calls the extern {extern.name!r} ({extern.title}), which computes in "
            "float64: fixed point needs a law the tracer records to the end")


def call(name: str, cnt: np.ndarray | None, slots: tuple[int, ...], *args: Any) -> tuple:
    """Run extern ``name`` on the batch (what the Python emitter writes for ``xp.call``).

    ``args`` are the inputs (arrays of one value per loop, or shared scalars); ``cnt`` the
    loop's counter rows (``(n_rows, B)``) and ``slots`` the rows of the extern's counters
    (None: not counted). Returns the ``n_out`` outputs, arrays of one value per loop."""
    ext = _REGISTRY[name]
    if ext.numpy is None:
        raise ParameterError(f"the extern {name!r} ({ext.title}) has no numpy implementation: "
                             "engine='c' runs it")
    values = [np.asarray(a, dtype=np.float64) for a in args]
    if len({v.shape for v in values}) > 1:
        values = np.broadcast_arrays(*values)
    shape = values[0].shape if values else ()
    if ext.vectorized:
        res = tuple(ext.numpy(*values))
    else:  # one loop at a time
        flat = [v.reshape(-1) for v in values]
        size = flat[0].size if flat else 1
        rows = [tuple(ext.numpy(*(float(f[b]) for f in flat))) for b in range(size)]
        res = tuple(np.array([row[j] for row in rows], dtype=np.float64).reshape(shape)
                    for j in range(ext.n_out + len(ext.counters)))
    if len(res) != ext.n_out + len(ext.counters):
        raise ParameterError(f"the extern {name!r} returned {len(res)} values, not its "
                             f"{ext.n_out} outputs and {len(ext.counters)} counts")
    outs = tuple(np.broadcast_to(np.asarray(r, dtype=np.float64), shape) if shape
                 else np.asarray(r, dtype=np.float64) for r in res[:ext.n_out])
    if cnt is not None:
        for slot, counts in zip(slots, res[ext.n_out:], strict=True):
            cnt[slot] += np.broadcast_to(np.asarray(counts, dtype=np.int64), cnt[slot].shape)
    return outs
