"""Timing faults of a real board: the model, its checks and its deterministic per-loop draws.

The nominal loop samples at ``t_k = k T`` and holds ``U_k`` on ``[t_k, t_{k+1})``
(docs/conventions.md). A board does not. :class:`Timing` describes what goes wrong, and
:func:`timing_table` turns it, for a period, a horizon and a batch, into the per-step table
the one sampled-data loop of :mod:`sdtrack.engine.codegen` reads (as it reads the noise
array), one table per loop:

* the actual sample instant ``s_k = k T / (1 + rho) + delta_k``: sampling jitter ``delta_k``
  (uniform in ``[-jitter, jitter]``, or a trace of instants) and the board's clock drift
  ``rho`` (ppm; a fast clock, ``rho > 0``, samples early). ``s_0 = 0`` is the time origin;
* the computation time ``c_k`` (the latency ``tau_c``, or ``overrun_time`` with probability
  ``overrun_probability``, or a trace): the plant keeps the applied input on
  ``[s_k, s_k + c_k)`` and gets ``U_k`` after (the paper's CT+Hold ``d = 1`` is
  ``tau_c -> T``). A computation that reaches the next release overruns, with the
  real-time kernel's policy: ``abort`` (killed at the next release: the step is discarded,
  the plant holds its input), ``skip`` (it finishes; its output is applied when it is done,
  the releases it overlapped are skipped) or ``hold`` (it finishes; its output is held back
  to the first release after it, which runs as usual);
* lost samples (the law's ADC register keeps the previous sample; a timestamp-aware law is
  told, ``fresh = 0``) and lost actuator messages (the plant holds the previous input), with
  probabilities or a trace.

The board measures its instants with its own clock, ``sigma_k = (1 + rho) s_k``; it cannot
see ``rho``. A timestamp-aware law reads four per-step leaves: the measured interval since
the last step it ran, the time left to its next nominal instant ``(k + 1) T - sigma_k``,
whether the sample is fresh, and the measured delay from the last step's sample to the
write of its output.

Draws are deterministic: loop ``b`` of a batch draws from
``numpy.random.default_rng([seed, STREAM, b])`` (or ``[seed, STREAM, *id]`` for given loop
ids, as sweeps do), whatever the batch it runs in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sdtrack.errors import ConfigError, ParameterError
from sdtrack.ir.columns import COLUMNS, LAW_COLUMNS  # noqa: F401 - the table this module fills

OVERRUN_POLICIES = ("skip", "hold", "abort")
MAX_DRIFT_PPM = 1e5
MAX_OVERRUN_PERIODS = 10.0
STREAM = 0x7117
"""Tag of the timing draws' random stream (distinct from the noise's)."""


def _number(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False,
            hi_open: bool = False, unit: str = "") -> float:
    allowed = (f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
               f"{' ' + unit if unit else ''}")
    from sdtrack.validation import is_number

    if not is_number(value):
        raise ParameterError(f"{name} must be a number in {allowed}, got {value!r}")
    v = float(value)
    if (not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo)
            or (hi_open and v == hi)):
        raise ParameterError(f"{name} must be a number in {allowed}, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class TimingTrace:
    """JitterTime-style recorded timing: one row per sample instant ``t_0 ... t_N``.

    Parameters
    ----------
    sample_times : array (N+1,) or (B, N+1)
        Actual sample instants (s, plant time), strictly increasing, each within ``T/2`` of
        its nominal instant once shifted so that the first is 0; one row for every loop or
        one per loop.
    computation_times : array, optional
        The computation time of each step (s, ``>= 0``); default: the model's latency.
    sample_lost, actuator_lost : array of bool, optional
        Lost samples and lost actuator messages (the first sample cannot be lost).
    """

    sample_times: np.ndarray
    computation_times: np.ndarray | None = None
    sample_lost: np.ndarray | None = None
    actuator_lost: np.ndarray | None = None

    def __post_init__(self) -> None:
        times = _trace_array("sample_times", self.sample_times)
        object.__setattr__(self, "sample_times", times)
        for name in ("computation_times", "sample_lost", "actuator_lost"):
            v = getattr(self, name)
            if v is None:
                continue
            arr = _trace_array(name, v)
            if arr.shape[-1] != times.shape[-1]:
                raise ParameterError(f"trace {name} has {arr.shape[-1]} rows, sample_times "
                                     f"{times.shape[-1]}: one row per sample instant")
            if name == "computation_times" and np.any(arr < 0):
                raise ParameterError("trace computation_times must be >= 0 s")
            if name != "computation_times":
                if not np.all((arr == 0) | (arr == 1)):
                    raise ParameterError(f"trace {name} must hold 0/1 (or booleans)")
                arr = arr.astype(bool)
            object.__setattr__(self, name, arr)

    @property
    def n_rows(self) -> int:
        return int(self.sample_times.shape[-1])


def _trace_array(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"trace {name} must be an array of numbers") from None
    if arr.ndim not in (1, 2) or arr.shape[-1] < 2:
        raise ParameterError(f"trace {name} must have shape (N+1,) or (loops, N+1), got "
                             f"{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"trace {name} must be finite")
    return arr


def read_trace(path: str | Path) -> TimingTrace:
    """A :class:`TimingTrace` from a CSV file with a header: ``sample_time`` (s, required),
    and optionally ``computation_time`` (s), ``sample_lost``, ``actuator_lost`` (0/1).

    Raises
    ------
    ConfigError
        If the file cannot be read or a column is missing or malformed.
    """
    import csv

    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the timing trace ({err})") from None
    if not rows:
        raise ConfigError(f"{path}: the timing trace is empty")
    header = [h.strip() for h in rows[0]]
    known = ("sample_time", "computation_time", "sample_lost", "actuator_lost")
    unknown = [h for h in header if h not in known]
    if "sample_time" not in header or unknown:
        raise ConfigError(f"{path}: a timing trace needs the column sample_time and may have "
                          f"{list(known[1:])}; got columns {header}")
    cols: dict[str, list[float]] = {h: [] for h in header}
    for i, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ConfigError(f"{path}: line {i} has {len(row)} fields, the header "
                              f"{len(header)}")
        for h, cell in zip(header, row, strict=True):
            try:
                cols[h].append(float(cell))
            except ValueError:
                raise ConfigError(f"{path}: line {i}: {h} = {cell!r} is not a number") from None
    try:
        return TimingTrace(np.array(cols["sample_time"]),
                           *(np.array(cols[h]) if h in cols else None for h in known[1:]))
    except ParameterError as err:
        raise ConfigError(f"{path}: {err}") from None


@dataclass(frozen=True, eq=False)
class Timing:
    """The timing faults of a board (see the module docstring).

    Parameters
    ----------
    jitter : float
        Half-width (s) of the uniform sampling jitter, ``0 <= jitter < min(T, T / (1 + rho))
        / 2`` (larger would reorder samples).
    latency : float
        Computation latency ``tau_c`` (s), ``0 <= tau_c < T``.
    overrun_probability : float
        Probability in ``[0, 1)`` that a step's computation takes ``overrun_time`` instead.
    overrun_time : float, optional
        Computation time of an overrunning step (s), in ``[T, 10 T]``; needed when
        ``overrun_probability > 0``.
    overrun_policy : {"skip", "hold", "abort"}
        What the kernel does when a computation reaches the next release.
    sample_loss, actuator_loss : float
        Probabilities in ``[0, 1)`` of a lost sample and of a lost actuator message.
    drift_ppm : float
        The board clock's rate error in ppm, ``|rho| <= 1e5`` (``> 0``: fast, samples early),
        over any horizon. A fast clock's ``N`` samples end before ``N T``: the grid instants
        after the last one show the plant under the last input.
    seed : int
        Seed of the draws (``>= 0``).
    trace : TimingTrace, optional
        Recorded instants (and optionally computation times and losses) instead of draws.
    loop_ids : array of int (B,) or (B, m), optional
        The random stream of each loop of the batch, ``default_rng([seed, STREAM, *id])``
        (default: ``0 ... B - 1``); a sweep gives ``(sweep seed, case)``.
    """

    jitter: float = 0.0
    latency: float = 0.0
    overrun_probability: float = 0.0
    overrun_time: float | None = None
    overrun_policy: str = "skip"
    sample_loss: float = 0.0
    actuator_loss: float = 0.0
    drift_ppm: float = 0.0
    seed: int = 0
    trace: TimingTrace | None = field(default=None, repr=False)
    loop_ids: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        inf = math.inf
        object.__setattr__(self, "jitter", _number("timing.jitter", self.jitter, 0, inf,
                                                   hi_open=True, unit="s (and < T/2)"))
        object.__setattr__(self, "latency", _number("timing.latency", self.latency, 0, inf,
                                                    hi_open=True, unit="s (and < T)"))
        for name in ("overrun_probability", "sample_loss", "actuator_loss"):
            object.__setattr__(self, name, _number(f"timing.{name}", getattr(self, name), 0, 1,
                                                   hi_open=True))
        object.__setattr__(self, "drift_ppm", _number("timing.drift_ppm", self.drift_ppm,
                                                      -MAX_DRIFT_PPM, MAX_DRIFT_PPM,
                                                      unit="ppm"))
        if self.overrun_policy not in OVERRUN_POLICIES:
            raise ParameterError(f"timing.overrun_policy must be one of {OVERRUN_POLICIES}, "
                                 f"got {self.overrun_policy!r}")
        if self.overrun_time is not None:
            object.__setattr__(self, "overrun_time", _number(
                "timing.overrun_time", self.overrun_time, 0, inf, lo_open=True,
                hi_open=True, unit="s (and in [T, 10 T])"))
        elif self.overrun_probability > 0:
            raise ParameterError("timing.overrun_time (s, in [T, 10 T]) is needed when "
                                 "timing.overrun_probability > 0")
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or not 0 <= s < 2**63:
            raise ParameterError(f"timing.seed must be an integer in [0, 2**63), got {s!r}")
        if self.trace is not None:
            if not isinstance(self.trace, TimingTrace):
                raise ParameterError("timing.trace must be a TimingTrace (see read_trace)")
            t = self.trace
            for name, clash in (("jitter", self.jitter > 0), ("drift_ppm", self.drift_ppm != 0),
                                ("latency", t.computation_times is not None
                                 and self.latency > 0),
                                ("overrun_probability", t.computation_times is not None
                                 and self.overrun_probability > 0),
                                ("sample_loss", t.sample_lost is not None
                                 and self.sample_loss > 0),
                                ("actuator_loss", t.actuator_lost is not None
                                 and self.actuator_loss > 0)):
                if clash:
                    raise ParameterError(f"timing.{name} and a trace that gives the same "
                                         "quantity cannot both be set")

    def unused_option(self) -> str | None:
        """Why an option would act on nothing in a run (None: each acts): an overrun's length
        or policy without overruns (``simulate`` refuses it; a sweep's partial cases, whose
        axes add the overruns, may hold one)."""
        if self.overrun_probability == 0 and self.overrun_time is not None:
            return ("timing.overrun_time acts on overruns, and this timing has none: give "
                    "timing.overrun_probability > 0")
        if (self.overrun_policy != "skip" and self.overrun_probability == 0
                and (self.trace is None or self.trace.computation_times is None)):
            return (f"timing.overrun_policy = {self.overrun_policy!r} acts on overruns, and "
                    "this timing has none: give timing.overrun_probability > 0 or a trace of "
                    "computation times")
        return None

    @property
    def perfect(self) -> bool:
        """No fault at all (the nominal loop)."""
        return (self.trace is None and self.jitter == 0 and self.latency == 0
                and self.overrun_probability == 0 and self.sample_loss == 0
                and self.actuator_loss == 0 and self.drift_ppm == 0)

    @property
    def rho(self) -> float:
        return self.drift_ppm * 1e-6

    def check(self, period: float, n_steps: int, n_loops: int) -> None:
        """Refuse, naming the parameter, what does not fit period ``T`` and ``N`` steps."""
        T = period
        if self.jitter >= T / 2:
            raise ParameterError(f"timing.jitter = {self.jitter:g} s must be < T/2 = "
                                 f"{T / 2:g} s (larger jitter reorders samples)")
        if self.latency >= T:
            raise ParameterError(f"timing.latency = {self.latency:g} s must lie in [0, T) = "
                                 f"[0, {T:g}) s")
        if self.overrun_time is not None and not T <= self.overrun_time <= MAX_OVERRUN_PERIODS * T:
            raise ParameterError(f"timing.overrun_time = {self.overrun_time:g} s must lie in "
                                 f"[T, 10 T] = [{T:g}, {MAX_OVERRUN_PERIODS * T:g}] s")
        spacing = T / (1.0 + self.rho)  # the nominal spacing of the samples, in plant time
        if self.jitter >= spacing / 2:
            raise ParameterError(
                f"timing.jitter = {self.jitter:g} s must be < half the sample spacing, "
                f"T / (1 + drift) / 2 = {spacing / 2:g} s with timing.drift_ppm = "
                f"{self.drift_ppm:g} (larger jitter reorders samples)")
        if self.trace is not None:
            _check_trace(self.trace, T, n_steps, n_loops)
        if self.loop_ids is not None and len(self.loop_ids) != n_loops:
            raise ParameterError(f"timing.loop_ids has {len(self.loop_ids)} rows; the batch "
                                 f"has {n_loops} loops")

    def table(self, period: float, n_steps: int, n_loops: int,
              loop_ids: np.ndarray | None = None) -> np.ndarray:
        """The per-step table ``(n_loops, N+1, len(COLUMNS))`` the loop reads."""
        self.check(period, n_steps, n_loops)
        return timing_table(self, period, n_steps, n_loops,
                            self.loop_ids if loop_ids is None else loop_ids)


def _check_trace(trace: TimingTrace, T: float, n_steps: int, n_loops: int) -> None:
    if trace.n_rows != n_steps + 1:
        raise ParameterError(f"timing trace has {trace.n_rows} sample instants; the horizon "
                             f"needs N + 1 = {n_steps + 1} (t_0 ... t_N)")
    for name in ("sample_times", "computation_times", "sample_lost", "actuator_lost"):
        v = getattr(trace, name)
        if v is not None and v.ndim == 2 and v.shape[0] not in (1, n_loops):
            raise ParameterError(f"timing trace {name} has {v.shape[0]} rows of loops; the "
                                 f"batch has {n_loops}")
    times = np.atleast_2d(trace.sample_times)
    steps = np.diff(times, axis=-1)
    if np.any(steps <= 0):
        b, k = (int(i) for i in np.argwhere(steps <= 0)[0])
        raise ParameterError(f"timing trace sample_times must be strictly increasing; loop "
                             f"{b}: t_{k + 1} = {float(times[b, k + 1])!r} <= t_{k} = "
                             f"{float(times[b, k])!r}")
    off = times - times[:, :1] - np.arange(n_steps + 1) * T
    if np.any(np.abs(off) >= T / 2):
        b, k = (int(i) for i in np.argwhere(np.abs(off) >= T / 2)[0])
        raise ParameterError(f"timing trace sample_times: loop {b}, sample {k} lies "
                             f"{off[b, k]:.3g} s from its nominal instant k T (|offset| must "
                             f"be < T/2 = {T / 2:g} s)")


def _per_loop(v: np.ndarray, n_loops: int) -> np.ndarray:
    return np.broadcast_to(np.atleast_2d(v), (n_loops, v.shape[-1]))


def timing_table(timing: Timing, period: float, n_steps: int, n_loops: int,
                 loop_ids: np.ndarray | None = None) -> np.ndarray:
    """The per-step table of every loop (columns :data:`COLUMNS`); see the module docstring.

    Parameters
    ----------
    timing : Timing
        Already checked against ``period`` and ``n_steps`` (:meth:`Timing.check`).
    loop_ids : array of int (n_loops,) or (n_loops, m), optional
        The stream of each loop (default ``0 ... n_loops - 1``).
    """
    T, N = float(period), int(n_steps)
    ids = np.arange(n_loops) if loop_ids is None else np.asarray(loop_ids, dtype=np.int64)
    ids = ids.reshape(n_loops, -1)
    rnd = np.empty((n_loops, 4, N + 1))
    for b, i in enumerate(ids):
        rnd[b] = np.random.default_rng([timing.seed, STREAM, *(int(v) for v in i)]).random(
            (4, N + 1))
    k = np.arange(N + 1)
    tr = timing.trace
    if tr is not None:
        times = _per_loop(tr.sample_times, n_loops)
        offset = times - times[:, :1] - k * T
    else:
        offset = np.broadcast_to(k * T * (1.0 / (1.0 + timing.rho) - 1.0), (n_loops, N + 1)) \
            + timing.jitter * (2.0 * rnd[:, 0] - 1.0)
    offset = np.array(offset, dtype=float)
    offset[:, 0] = 0.0
    if tr is not None and tr.computation_times is not None:
        comp = np.array(_per_loop(tr.computation_times, n_loops), dtype=float)
    else:
        comp = np.full((n_loops, N + 1), timing.latency)
        if timing.overrun_probability > 0:
            comp = np.where(rnd[:, 1] < timing.overrun_probability, timing.overrun_time, comp)
    lost_s = (_per_loop(tr.sample_lost, n_loops) if tr is not None and tr.sample_lost is not None
              else rnd[:, 2] < timing.sample_loss).copy()
    lost_s[:, 0] = False
    lost_a = (_per_loop(tr.actuator_lost, n_loops)
              if tr is not None and tr.actuator_lost is not None
              else rnd[:, 3] < timing.actuator_loss)
    return _events(offset, comp, lost_s, np.asarray(lost_a, dtype=bool), T,
                   timing.overrun_policy, timing.rho)


_POLICIES = ("skip", "hold", "abort")


def _events(offset: np.ndarray, comp: np.ndarray, lost_s: np.ndarray, lost_a: np.ndarray,
            T: float, policy: str, rho: float) -> np.ndarray:
    """The scheduler: which steps run, when outputs reach the plant (one loop after the
    other, compiled: :func:`_schedule`)."""
    B, n1 = offset.shape
    tm = np.zeros((B, n1, len(COLUMNS)))
    _schedule()(np.ascontiguousarray(offset, dtype=float), np.ascontiguousarray(comp, dtype=float),
                np.ascontiguousarray(lost_s, dtype=np.bool_),
                np.ascontiguousarray(lost_a, dtype=np.bool_), float(T),
                _POLICIES.index(policy), float(rho), tm)
    return tm


def _schedule_loops(offset, comp, lost_s, lost_a, T, policy, rho, tm):
    """Fill ``tm (B, N+1, columns)``: for each loop, step by step, the release, the job, the
    write of its output and what reaches the plant (policy 0 skip, 1 hold, 2 abort)."""
    B, n1 = offset.shape
    N = n1 - 1
    (c_interval, c_remaining, c_fresh, c_offset, c_d1, c_d2, c_run, c_pre, c_apply, c_delay,
     c_grid) = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10
    for b in range(B):
        busy = -np.inf  # completion time of the job in progress
        late = np.nan  # completion of an overrunning job whose output waits
        late_lost = False
        last = 0  # the last step the law ran
        wrote = 0.0  # board time from the last run's sample to its output's write
        for k in range(n1):
            sk = k * T + offset[b, k]  # the actual instant (plant time)
            nxt = (k + 1) * T + offset[b, k + 1] if k < N else np.inf
            s_last = last * T + offset[b, last]
            waiting = not np.isnan(late)
            pre = waiting and late <= sk
            run = busy <= sk
            d1 = 0.0
            apply = False
            if policy == 0 and waiting and not pre and late < nxt:  # skip: applied when done
                d1 = late - sk
                apply = not late_lost
                late = np.nan
            tm[b, k, c_pre] = 1.0 if (pre and not late_lost) else 0.0
            if pre:
                wrote = (1.0 + rho) * (sk - s_last)
                late = np.nan
            tm[b, k, c_delay] = wrote if k > 0 else 0.0
            c = comp[b, k]
            fits = c < nxt - sk
            if run and fits:
                d1 = c
                apply = not lost_a[b, k]
            if run:
                busy = sk + c
            if policy == 2:
                if run and not fits:
                    run = False
                    busy = nxt
            elif run and not fits:
                late = sk + c
                late_lost = lost_a[b, k]
            if k == 0:
                run = True  # the first step always counts (U_0)
            if run:
                wrote = (1.0 + rho) * c
            board_k = (1.0 + rho) * offset[b, k] + rho * k * T  # sigma_k - k T
            board_last = (1.0 + rho) * offset[b, last] + rho * last * T
            tm[b, k, c_interval] = (k - last) * T + (board_k - board_last)
            tm[b, k, c_remaining] = T - board_k
            tm[b, k, c_fresh] = 1.0 if (run and not lost_s[b, k]) else 0.0
            tm[b, k, c_offset] = offset[b, k]
            if k < N:
                tm[b, k, c_d1] = d1
                tm[b, k, c_d2] = T + (offset[b, k + 1] - offset[b, k]) - d1
            tm[b, k, c_run] = 1.0 if run else 0.0
            tm[b, k, c_apply] = 1.0 if apply else 0.0
            if run:
                last = k
        tm[b, 0, c_interval] = T
        # the most grid instants g T one step [s_k, s_{k+1}) holds, by the loop's own test
        glo = 1
        most = 0
        for k in range(N):
            cnt = 0
            while glo + cnt <= N and (glo + cnt - k - 1) * T - offset[b, k + 1] < 0.0:
                cnt += 1
            most = max(most, cnt)
            glo += cnt
        for k in range(n1):
            tm[b, k, c_grid] = most


_SCHEDULE_BY: dict = {}


def _schedule(engine: str | None = None):
    """:func:`_schedule_loops`, compiled where it can be: its C twin
    (:mod:`sdtrack.engine.c_schedule`, the same bits) where a C compiler works, else this
    module's Python (one loop step at a time: slow on large batches). ``engine`` ("c" or
    "python") forces one."""
    from sdtrack.engine.c_build import available

    which = engine or ("c" if available() else "python")
    if which == "c" and ("c" not in _SCHEDULE_BY or (engine == "c" and not _SCHEDULE_BY["c"])):
        from sdtrack.engine import c_schedule
        from sdtrack.engine.compiler import ToolchainError

        try:
            c_schedule.load()
            _SCHEDULE_BY["c"] = c_schedule.schedule
        except (ToolchainError, OSError):
            if engine == "c":
                raise
            _SCHEDULE_BY["c"] = None  # not tried again at every timed run
    if which == "c" and _SCHEDULE_BY.get("c") is not None:
        return _SCHEDULE_BY["c"]
    return _schedule_loops


def perfect_table(period: float, n_steps: int) -> np.ndarray:
    """The table of perfect timing (one loop): ``s_k = k T``, no latency, nothing lost."""
    return timing_table(Timing(), period, n_steps, 1)
