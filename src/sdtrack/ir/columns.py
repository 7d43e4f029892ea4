"""The per-step timing table's columns: the contract between the scheduler
(:func:`sdtrack.run.timing.timing_table`, which fills the table) and the one sampled-data loop
(:mod:`sdtrack.engine.codegen`, ``engine/c/loop.c``, which reads it) and the tracer (a
timestamp-aware law's leaves ``timing.<name>``).
"""

COLUMNS = ("interval", "remaining", "fresh", "offset", "d1", "d2", "run", "pre", "apply",
           "delay", "grid")
"""Columns of the per-step table the loop reads, ``TM[k, c]``:

``interval``, ``remaining``, ``fresh``
    what a timestamp-aware law reads (its leaves ``timing.<name>``, sources
    ``("ti", c)``): the board-measured time since the last step the law ran, the board time to
    the next nominal instant ``(k + 1) T - sigma_k``, and 1 for a fresh sample (0: lost);
``offset``
    ``s_k - k T`` (plant time; any size under clock drift);
``d1``, ``d2``
    the two hold intervals of step ``k``: the applied input is held ``d1`` after ``s_k``,
    then the input after the actuation is held ``d2``, ``d1 + d2 = s_{k+1} - s_k``;
``run``
    1 if the law runs at step ``k`` (0: a skipped release or an aborted job: its state and
    output are discarded);
``pre``
    1 if a late output is written to the actuator at the release ``s_k`` (overrun ``hold``);
``apply``
    1 if the pending output reaches the plant at ``s_k + d1`` (0: none, or lost);
``delay``
    what a timestamp-aware law reads too: the board-measured time from the sample of the
    last step it ran to the write of that step's output (its computation time, or for the
    overrun policy ``hold`` the release it was written at); 0 at ``k = 0``;
``grid``
    the most grid instants ``g T`` that one step ``[s_k, s_{k+1})`` of the loop holds (the
    same in every row): the loop writes the states on the nominal grid from the step that
    holds each instant, up to this many per step (1 under perfect timing; under drift, a step
    may hold none or several).
"""
LAW_COLUMNS = ("interval", "remaining", "fresh", "delay")
"""The timing leaves a law may read (columns ``COLUMNS.index(name)`` of the table)."""
