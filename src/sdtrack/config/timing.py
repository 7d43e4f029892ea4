"""The ``[timing]`` table of scenario and sweep files, validated at the boundary.

Example (``examples/paper_jitter.toml``)::

    [timing]
    jitter_fraction = 0.1      # uniform sampling jitter, +-10 % of T (or jitter = 0.003 s)
    latency_fraction = 0.0     # computation latency tau_c / T in [0, 1) (or latency, s)
    overrun_probability = 0.0  # with overrun_periods (or overrun_time, s) in [1, 10]
    overrun_policy = "skip"    # skip | hold | abort
    sample_loss = 0.0          # probability in [0, 1)
    actuator_loss = 0.0        # probability in [0, 1)
    drift_ppm = 0.0            # |drift| <= 1e5 ppm
    seed = 0
    trace = "trace.csv"        # recorded instants (see sdtrack.run.timing.read_trace), relative
                               # to the file

Durations are seconds, or fractions of the period with the ``_fraction``/``_periods``
names (what a sweep over the period needs). Everything that depends on the period is
checked against it (:meth:`sdtrack.run.timing.Timing.check`) before anything runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from sdtrack.run.timing import MAX_DRIFT_PPM, MAX_OVERRUN_PERIODS, Timing, read_trace
from sdtrack.validation import integer_input

Seconds = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(strict=True, ge=0, lt=1, allow_inf_nan=False)]


class TimingConfig(BaseModel):
    """The timing faults of a board (:class:`sdtrack.run.timing.Timing`), as a file gives them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    jitter: Seconds | None = Field(None, description="half-width of the uniform jitter (s)")
    jitter_fraction: Annotated[float, Field(strict=True, ge=0, lt=0.5,
                                            allow_inf_nan=False)] | None = None
    latency: Seconds | None = Field(None, description="computation latency tau_c (s)")
    latency_fraction: Annotated[float, Field(strict=True, ge=0, lt=1,
                                             allow_inf_nan=False)] | None = None
    overrun_probability: Probability = 0.0
    overrun_time: Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)] | None = None
    overrun_periods: Annotated[float, Field(strict=True, ge=1, le=MAX_OVERRUN_PERIODS,
                                            allow_inf_nan=False)] | None = None
    overrun_policy: Literal["skip", "hold", "abort"] = "skip"
    sample_loss: Probability = 0.0
    actuator_loss: Probability = 0.0
    drift_ppm: Annotated[float, Field(strict=True, ge=-MAX_DRIFT_PPM, le=MAX_DRIFT_PPM,
                                      allow_inf_nan=False)] = 0.0
    seed: Annotated[int, BeforeValidator(integer_input), Field(ge=0, lt=2**63)] = 0
    trace: str | None = Field(None, description="CSV of recorded sample instants")

    def model_post_init(self, __context: object) -> None:
        for a, b in (("jitter", "jitter_fraction"), ("latency", "latency_fraction"),
                     ("overrun_time", "overrun_periods")):
            if getattr(self, a) is not None and getattr(self, b) is not None:
                raise ValueError(f"timing: give {a} (s) or {b}, not both")
        if self.overrun_probability > 0 and self.overrun_time is None \
                and self.overrun_periods is None:
            raise ValueError("timing.overrun_probability > 0 needs overrun_periods (in [1, 10]) "
                             "or overrun_time (s)")

    def inert_options(self, trace_times: bool | None = None) -> dict[str, str]:
        """The options of this table that act on nothing, each with why: an overrun's length
        or policy without overruns, a seed without faults to draw. A scenario's table must
        have none (:meth:`unused_option`); a sweep's option must act in some case (its
        ``overrun_probability`` axis may hold 0, the case without overruns).
        ``trace_times``: whether the trace has computation times (None: unknown, a trace
        may overrun)."""
        inert = {}
        if self.overrun_probability == 0:
            given = [k for k in ("overrun_time", "overrun_periods") if getattr(self, k)
                     is not None]
            may_overrun = self.trace is not None and trace_times is not False
            if self.overrun_policy != "skip" and not may_overrun:
                given.append("overrun_policy")
            for k in given:
                inert[k] = (f"timing.{k} acts on overruns, and this timing has none: give "
                            "timing.overrun_probability > 0" + (
                                " (or a trace of computation times)"
                                if k == "overrun_policy" else ""))
        faults = (self.jitter, self.jitter_fraction, self.latency, self.latency_fraction,
                  self.overrun_probability, self.sample_loss, self.actuator_loss,
                  self.drift_ppm)
        if self.seed != 0 and self.trace is None and not any(faults):
            inert["seed"] = ("timing.seed draws the timing faults, and this timing has none: "
                             "give a fault (jitter, latency, overruns, losses, drift)")
        return inert

    def unused_option(self) -> str | None:
        """Why an option of this table would act on nothing (None: each acts)."""
        return next(iter(self.inert_options().values()), None)

    def build(self, period: float, base_dir: str | Path | None = None,
              seed: int | None = None) -> Timing:
        """The :class:`~sdtrack.run.timing.Timing` at sample period ``period``; the trace (if any)
        is read from ``base_dir`` (None: only the model's parameters are built, no trace).

        Raises
        ------
        ParameterError
            A value out of its range (naming ``timing.<field>``).
        ConfigError
            A trace file that cannot be read.
        """
        def seconds(value, fraction):
            return value if value is not None else (fraction or 0.0) * period

        trace = None
        if self.trace is not None and base_dir is not None:
            trace = read_trace(Path(base_dir) / self.trace)
        over = self.overrun_time if self.overrun_periods is None else self.overrun_periods * period
        overruns = self.overrun_probability > 0  # (else a sweep's case without them)
        return Timing(jitter=seconds(self.jitter, self.jitter_fraction),
                      latency=seconds(self.latency, self.latency_fraction),
                      overrun_probability=self.overrun_probability,
                      overrun_time=over if overruns else None,
                      overrun_policy=self.overrun_policy if overruns or trace is not None
                      else "skip", sample_loss=self.sample_loss,
                      actuator_loss=self.actuator_loss, drift_ppm=self.drift_ppm,
                      seed=self.seed if seed is None else seed, trace=trace)

    def check(self, period: float, n_steps: int) -> None:
        """Refuse (``ValueError`` naming the field) what does not fit the period and the
        horizon; the trace file is checked where it is read."""
        self.build(period).check(period, n_steps, 1)
