"""The plant's traced hold step as the reference engine runs it, on one loop's scalars (for
tests: the loops run the same generated text)."""

from typing import Any

import numpy as np

from sdtrack.engine import cache, codegen
from sdtrack.ir.program import trace_hold


def reference_hold(plant: Any) -> Any:
    """``step(x, u, tau)``: the traced hold of ``plant`` from the kernel cache."""
    program, params = trace_hold(plant)
    hold = cache.load(codegen.hold_module_source(program, params)).hold
    h = np.array([v for _, v in params], dtype=float)

    def step(x: tuple, u: tuple, tau: float) -> tuple:
        out = hold(tuple(np.float64(v) for v in x), tuple(np.float64(v) for v in u),
                   np.float64(tau), h)
        return tuple(float(v) for v in out)

    return step
