"""Steady-state error against the word length: how many bits does the board need?

For each law (SD and CT+Hold on the paper scenario at ``T``) the float64 run's signal ranges
are recorded once; for every word length a type table is autoscaled from them and the law is
run bit-true in fixed point. The compiled law is shared by all word lengths.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.experiments.paper import PAPER_INITIAL_ERROR, paper_controller, paper_horizon
from sdtrack.experiments.tables import write_csv, write_markdown
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.fixed.fixedtypes import MAX_WORD, MIN_WORD
from sdtrack.fixed.formats import DEFAULT_MARGIN, autoscale
from sdtrack.model.references import Sinusoid
from sdtrack.run.metrics import STEADY_STATE_FROM
from sdtrack.run.plots import save_figure
from sdtrack.run.simulate import record_ranges, simulate

DEFAULT_WORDS = tuple(range(8, 33))
WORDLENGTH_COLUMNS = ("controller", "period_s", "word_length", "max_error_after_2s_m",
                      "steady_state_from_s", "rms_error_m", "overflow_count", "diverged")


def wordlength_study(
    out: Path,
    words: Sequence[int] = DEFAULT_WORDS,
    period: float = 0.030,
    margin: float = DEFAULT_MARGIN,
    cordic_iterations: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[dict]:
    """Run the study; write ``wordlength.csv``, ``wordlength.md`` and ``wordlength.{png,pdf}``.

    ``cordic_iterations`` defaults to ``min(word + 4, 40)`` for each word length (the
    :class:`FixedPoint` default).
    """
    words = sorted(set(int(w) for w in words))
    if not words or words[0] < MIN_WORD or words[-1] > MAX_WORD:
        raise ParameterError(f"word lengths must be integers in [{MIN_WORD}, {MAX_WORD}], "
                             f"got {words}")
    ref = Sinusoid.paper()
    x0 = ref.initial_state(PAPER_INITIAL_ERROR)
    t_end = paper_horizon(period)
    rows = []
    floats = {}
    for name in ("sd", "cthold"):
        ctrl = paper_controller(name)
        ranges = record_ranges(ctrl, ref, x0, period, t_end)
        floats[name] = float(simulate(ctrl, ref, x0, period, t_end)
                             .metrics()["max_error_after_2s_m"])
        for w in words:
            if progress:
                progress(f"{name} {w} bits")
            fx = FixedPoint(autoscale(ranges, w, margin), cordic_iterations=cordic_iterations)
            res = simulate(ctrl, ref, x0, period, t_end, arithmetic=fx)
            m = res.metrics()
            rows.append({
                "controller": name, "period_s": period, "word_length": w,
                "max_error_after_2s_m": float(m["max_error_after_2s_m"]),
                "steady_state_from_s": STEADY_STATE_FROM,
                "rms_error_m": float(m["rms_error_m"]),
                "overflow_count": int(sum(int(v.sum()) for v in res.overflow_counts.values())),
                "diverged": bool(res.diverged),
            })
    out = Path(out)
    write_csv(rows, out / "wordlength.csv", WORDLENGTH_COLUMNS)
    write_markdown(rows, out / "wordlength.md",
                   f"Steady-state error against the word length, T = {1e3 * period:g} ms",
                   WORDLENGTH_COLUMNS,
                   notes=f"float64 reference: SD {floats['sd']:.4g} m, CT+Hold "
                         f"{floats['cthold']:.4g} m. Tables autoscaled with margin {margin}.")
    fig, ax = plt.subplots(figsize=(7, 5), layout="constrained")
    for name, color, label in (("sd", "C0", "SD (proposed)"), ("cthold", "C3", "CT+Hold")):
        e = np.array([r["max_error_after_2s_m"] for r in rows if r["controller"] == name])
        ax.semilogy(words, np.where(np.isfinite(e), e, np.nan), "o-", color=color,
                    label=f"{label}, fixed point")
        ax.axhline(floats[name], color=color, ls=":", lw=1, label=f"{label}, float64")
    ax.set_xlabel("word length [bits]")
    ax.set_ylabel(f"max error for t ≥ {STEADY_STATE_FROM:g} s [m]")
    ax.set_title(f"Steady-state error against word length, T = {1e3 * period:g} ms")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out / "wordlength")
    return rows
