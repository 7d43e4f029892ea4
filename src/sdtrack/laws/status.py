"""The per-loop status channel of a run: what a law or the loop counts, loop by loop.

Every law reports the same way: a counter is one integer per loop of the batch, named in
:data:`COUNTERS`, and ``simulate()`` returns them in the result's ``counters`` (batch
shape) beside one line per nonzero counter in its ``events``. A sweep's cases, a ROS
node's diagnostics or a test read the counts, not the text.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

COUNTERS: dict[str, str] = {
    "qp_capped": "subproblems of the predictive law's QP stopped at its pass limit "
                 "(qp_passes): a feasible, not an optimal, step",
    "averaging_fallback": "steps of the general SD law on the time-averaged fallback (8): "
                          "int g1 singular or ill-conditioned",
    "quadrature_unconverged": "steps where the general SD law's averaging quadrature (11) "
                              "did not reach its rtol",
    "solver_failed": "steps where the NMPC peer's IPOPT did not report success",
    "overflows": "fixed-point values saturated or wrapped, all signals (per signal: "
                 "overflow_counts)",
}
"""Every counter, by name, with what it counts."""


@dataclass
class LoopStatus:
    """The status channel of one run of ``n_loops`` loops: per-loop ``counters`` and the
    run's ``events`` (lines of text worth reporting)."""

    n_loops: int
    counters: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)

    def count(self, name: str, per_loop: np.ndarray | int) -> None:
        """Add ``per_loop`` (one count per loop, or one for all) to counter ``name``."""
        if name not in COUNTERS:
            raise KeyError(f"unknown counter {name!r}; the counters are {tuple(COUNTERS)}")
        total = self.counters.setdefault(name, np.zeros(self.n_loops, dtype=np.int64))
        total += np.broadcast_to(np.asarray(per_loop, dtype=np.int64), (self.n_loops,))

    def total(self, name: str) -> int:
        """The count of ``name`` over every loop (0 if never counted)."""
        return int(self.counters[name].sum()) if name in self.counters else 0
