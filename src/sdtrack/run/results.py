"""The result of a simulation: data that writes CSV and plots itself."""

from __future__ import annotations

import csv
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.run.metrics import STEADY_STATE_FROM, position_error, positions, tracking_metrics

CSV_COLUMNS = ("t", "x1", "x2", "x3", "x4", "u1", "u2", "xd1", "xd2")


def _umask() -> int:
    """The process's file-creation mask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename, so that an
    interrupted run never leaves a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; a plain open() respects the umask
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def format_time(t: float) -> str:
    """An instant as a CSV cell: 12 significant digits, as the shortest float that reads so.

    ``t_k = k T`` is a float product that carries rounding noise in its last bits
    (``133 * 0.03 = 3.9899999999999998``); 12 significant digits drop that noise and keep
    every instant of a grid of up to 10^9 periods distinct.

    Examples
    --------
    >>> format_time(133 * 0.03)
    '3.99'
    >>> format_time(0.0)
    '0.0'
    """
    return repr(float(f"{float(t):.12g}"))


@dataclass
class SimulationResult:
    """Times, states, inputs and reference of a batch of closed loops.

    Attributes
    ----------
    times : array (N+1,)
        Sampling instants ``t_k`` (for the CT loop: the output grid).
    states : array (..., N+1, n)
        ``x(t_k)``; leading axes are the batch.
    inputs : array (..., N, p)
        ``U_k``, held on ``[t_k, t_{k+1})`` (for CT: ``u(t_k)``).
    reference : array (..., N+1, 3, 2)
        ``z_d, z_d', z_d''`` at ``t_k`` (batch axes may be of length 1: broadcast).
    controller : str
        ``"ct"``, ``"cthold"`` or ``"sd"``.
    period : float or None
        Sample period ``T`` (``None`` for CT).
    arithmetic : str
    plant : FlatSystem
    label : str
    events : list of str
        Things worth knowing about the run (divergence, integrator messages, ...).
    references : list of Reference
        The reference objects (one, or one per loop), for intersample evaluation.
    overflow_counts : dict of str -> array
        Fixed point only: per signal, the number of saturated/wrapped values of each loop.
    counters : dict of str -> array
        The run's status channel (:mod:`sdtrack.laws.status`): per counter the law and the loop
        keep (``qp_capped``, ``averaging_fallback``, ``quadrature_unconverged``,
        ``overflows``), its count in each loop (batch shape); the events say the same in
        words.
    sample_times, sample_states : arrays (..., N+1) and (..., N+1, n), or None
        A run with timing faults (:mod:`sdtrack.run.timing`): the actual sample instants ``s_k``
        and the states there (``states`` stay on the nominal grid ``t_k``).
    """

    times: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    reference: np.ndarray
    controller: str
    period: float | None
    arithmetic: str
    plant: Any
    label: str = ""
    events: list[str] = field(default_factory=list)
    references: list[Any] = field(default_factory=list, repr=False)
    overflow_counts: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    counters: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    sample_times: np.ndarray | None = field(default=None, repr=False)
    sample_states: np.ndarray | None = field(default=None, repr=False)
    steady_state_from: float = field(default=STEADY_STATE_FROM, repr=False)
    """The start (s) of the steady-state window of :meth:`metrics` (``simulate``'s)."""

    def __post_init__(self) -> None:
        finite = np.all(np.isfinite(self.states), axis=-1)
        if not np.all(finite):
            bad = ~finite
            first = np.argmax(bad, axis=-1)
            loops = np.argwhere(np.any(bad, axis=-1))
            n_bad = len(loops) if loops.ndim else 1
            idx = tuple(int(i) for i in loops[0]) if loops.size else ()
            k = int(first[idx]) if idx else int(first)
            self.events.append(
                f"diverged: {n_bad} loop(s) reached a non-finite state (first: loop {idx} at "
                f"t = {self.times[k]:g} s); their errors are reported as inf"
            )

    # ---- shapes and derived data -------------------------------------------------------

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.states.shape[:-2]

    @property
    def reference_positions(self) -> np.ndarray:
        """``z_d(t_k)`` broadcast to the batch, shape ``(..., N+1, 2)``."""
        shape = (*self.batch_shape, self.states.shape[-2], 2)
        return np.broadcast_to(self.reference[..., 0, :], shape)

    @property
    def positions(self) -> np.ndarray:
        """The position ``z(t_k)``: the plant's ``position_states``, shape ``(..., N+1, 2)``."""
        return positions(self.states, self.plant.position_states)

    @property
    def errors(self) -> np.ndarray:
        """Position error ``|z(t_k) - z_d(t_k)|``, shape ``(..., N+1)``."""
        return position_error(self.positions, self.reference_positions)

    def sample_errors(self) -> np.ndarray:
        """Position error at the actual sample instants, ``|z(s_k) - z_d(s_k)|``, shape
        ``(..., N+1)`` (the nominal grid's :attr:`errors` for a run with perfect timing):
        what the board samples, the paper's error at the sampling instants."""
        if self.sample_times is None:
            return self.errors
        if not self.references:
            raise ParameterError("this result does not carry its reference objects")
        t = self.sample_times
        if len(self.references) == 1:
            zd = self.references[0](t.ravel()).reshape((*t.shape, 2))
        else:
            flat = t.reshape(len(self.references), -1)
            zd = np.stack([r(row) for r, row in zip(self.references, flat, strict=True)])
            zd = zd.reshape((*t.shape, 2))
        return position_error(positions(self.sample_states, self.plant.position_states), zd)

    def max_sample_error(self, steady_state_from: float | None = None) -> np.ndarray:
        """Max of :meth:`sample_errors` over the samples at ``t_k >= steady_state_from``
        (the nominal instants, as the grid's ``max_error_after_2s_m``; default: the run's
        :attr:`steady_state_from`)."""
        from sdtrack.run.metrics import steady_window

        start = self.steady_state_from if steady_state_from is None else steady_state_from
        return np.max(self.sample_errors()[..., steady_window(self.times, start)], axis=-1)

    @property
    def diverged(self) -> np.ndarray:
        """True for loops whose state became non-finite."""
        return ~np.all(np.isfinite(self.states), axis=(-2, -1))

    def metrics(self, steady_state_from: float | None = None) -> dict[str, np.ndarray]:
        """The tracking metrics of :func:`sdtrack.run.metrics.tracking_metrics`, per loop,
        over the steady-state window from ``steady_state_from`` (default: the run's
        :attr:`steady_state_from`)."""
        return tracking_metrics(
            self.times,
            self.positions,
            self.reference_positions,
            self.inputs,
            self.states[..., self.plant.speed_index],
            self.steady_state_from if steady_state_from is None else steady_state_from,
        )

    def __getitem__(self, index: Any) -> SimulationResult:
        """Select loops of the batch, e.g. ``result[3]``."""
        if not self.batch_shape:
            raise ParameterError("this result holds a single loop; it cannot be indexed")
        ref = np.broadcast_to(self.reference, self.batch_shape + self.reference.shape[-3:])
        return SimulationResult(
            times=self.times,
            states=self.states[index],
            inputs=self.inputs[index],
            reference=ref[index],
            controller=self.controller,
            period=self.period,
            arithmetic=self.arithmetic,
            plant=self.plant,
            label=self.label,
            events=list(self.events),
            references=self._refs_for(index),
            overflow_counts={k: v[index] for k, v in self.overflow_counts.items()},
            counters={k: v[index] for k, v in self.counters.items()},
            sample_times=None if self.sample_times is None else self.sample_times[index],
            sample_states=None if self.sample_states is None else self.sample_states[index],
            steady_state_from=self.steady_state_from,
        )

    def _refs_for(self, index: Any) -> list[Any]:
        if len(self.references) <= 1:
            return list(self.references)
        picked = np.asarray(self.references, dtype=object)[index]
        return list(np.atleast_1d(picked))

    def dense(self, points_per_period: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Intersample trajectory from the plant's exact ZOH step with the held inputs.

        Returns
        -------
        times : array (N M + 1,)
        states : array (..., N M + 1, n)
        reference : array (..., N M + 1, 2), ``z_d`` on the same grid

        Raises
        ------
        ParameterError
            For the CT loop (already continuous) or a plant without an exact step.
        """
        if self.period is None or not hasattr(self.plant, "intersample"):
            raise ParameterError("dense output needs a sampled-data result of a plant with an "
                                 "exact ZOH step")
        if self.sample_times is not None:
            raise ParameterError("dense output holds the inputs on the nominal periods; a run "
                                 "with timing faults has other hold intervals (use its states "
                                 "on the grid and at the sample instants)")
        m = int(points_per_period)
        if m < 1:
            raise ParameterError(f"points_per_period must be an integer >= 1, got {m}")
        taus = np.arange(m) * (self.period / m)
        inner = self.plant.intersample(self.states[..., :-1, :], self.inputs, taus)
        states = np.concatenate(
            [inner.reshape((*self.batch_shape, -1, inner.shape[-1])), self.states[..., -1:, :]],
            axis=-2,
        )
        times = (np.arange(states.shape[-2]) * (self.period / m))
        if not self.references:
            raise ParameterError("this result does not carry its reference objects")
        zd = np.stack([r(times) for r in self.references])
        zd = zd.reshape((*self.batch_shape, *zd.shape[-2:])) if len(self.references) > 1 else zd[0]
        return times, states, np.broadcast_to(zd, (*self.batch_shape, *zd.shape[-2:]))

    def intersample_max_error(self, steady_state_from: float = STEADY_STATE_FROM,
                              points_per_period: int = 10) -> np.ndarray:
        """Max position error for ``t >= steady_state_from`` on the intersample grid."""
        times, states, zd = self.dense(points_per_period)
        err = position_error(positions(states, self.plant.position_states), zd)
        return np.max(err[..., times >= steady_state_from - 1e-9], axis=-1)

    # ---- output -------------------------------------------------------------------------

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write one loop as CSV with columns ``t,x1..xn,u1..up,xd1,xd2``.

        Row ``k`` holds ``t_k``, ``x(t_k)``, ``U_k`` (empty in the last row) and
        ``z_d(t_k)``. The file is written atomically. Every value but ``t`` is written in
        full precision (``repr``); ``t_k = k T`` is written to 12 significant digits
        (:func:`format_time`), so that it reads as written (``3.99``, not the product's
        ``3.9899999999999998``).
        """
        if self.batch_shape:
            raise ParameterError(
                f"to_csv writes one loop; this result has batch shape {self.batch_shape}; "
                "select one with result[i]"
            )
        import io

        n_in = self.inputs.shape[-1]
        zd = self.reference_positions
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        header = ["t", *self.plant.state_names, *self.plant.input_names, "xd1", "xd2"]
        w.writerow(header)
        for k, t in enumerate(self.times):
            u = [repr(float(v)) for v in self.inputs[k]] if k < len(self.inputs) else [""] * n_in
            w.writerow([format_time(t), *(repr(float(v)) for v in self.states[k]), *u,
                        repr(float(zd[k, 0])), repr(float(zd[k, 1]))])
        return atomic_write_text(path, buf.getvalue())

    def plot(self, kind: str = "position", ax: Any = None, **kwargs: Any) -> Any:
        """Plot one loop: ``kind`` in ``{"position", "speed", "heading", "inputs", "error"}``.

        Returns the matplotlib Axes (or array of Axes for ``"inputs"``).
        """
        from sdtrack.run.plots import plot_result

        return plot_result(self, kind=kind, ax=ax, **kwargs)

    def __repr__(self) -> str:
        return (
            f"SimulationResult(controller={self.controller!r}, period={self.period}, "
            f"arithmetic={self.arithmetic!r}, batch_shape={self.batch_shape}, "
            f"steps={len(self.times) - 1})"
        )


@dataclass
class MetricsResult:
    """A metrics-only run (``simulate(..., keep="metrics")``): the tracking metrics of every
    loop, folded in as the loop ran, and no trajectory.

    Attributes
    ----------
    values : dict of arrays with the batch shape
        :data:`sdtrack.run.metrics.METRIC_NAMES`, for the window from ``steady_state_from``.
    diverged : array of bool
        Loops whose state became non-finite.
    steady_state_from : float
    controller, period, arithmetic, plant, label, events, overflow_counts, counters
        As in :class:`SimulationResult`.
    """

    values: dict[str, np.ndarray]
    diverged: np.ndarray
    steady_state_from: float
    controller: str
    period: float
    arithmetic: str
    plant: Any
    label: str
    events: list[str] = field(default_factory=list)
    overflow_counts: dict[str, np.ndarray] = field(default_factory=dict)
    counters: dict[str, np.ndarray] = field(default_factory=dict)

    def metrics(self, steady_state_from: float | None = None) -> dict[str, np.ndarray]:
        """The metrics; ``steady_state_from`` must be the one the run was made with."""
        if steady_state_from is not None and abs(steady_state_from
                                                 - self.steady_state_from) > 1e-12:
            raise ParameterError(
                f"this metrics-only run folded its steady-state window from "
                f"{self.steady_state_from} s; rerun with steady_state_from="
                f"{steady_state_from} to get another window")
        return dict(self.values)
