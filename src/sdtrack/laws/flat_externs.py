"""The general laws of Section III where the tracer cannot record them to the end: state
machines of the one loop whose non-traceable part is an extern (:mod:`sdtrack.ir.externs`).

:class:`AveragingSD`
    the general SD law (Steps 1-3) with the averaging law (11) by the error-controlled
    adaptive Gauss-Kronrod quadrature (or a fixed rule, ``nodes``) and its fallback (8)
    (:func:`sdtrack.laws.flat.steering_average`): data-dependent bisection, which a traced
    program and a board's bounded step exclude. The state machine (the state
    ``(y_{k-1}, U_{k-1})``, the estimate (29), the held sample of ``lost_samples``) is the
    traced SD law's (:mod:`sdtrack.laws.timestamps`); the step from the estimate to ``U_k``
    (the flag, the target (31) or (13), (11)) is one extern, which counts the fallback (8)
    and the unconverged quadratures on the loop's status channel. On a plant whose dynamics
    are defined on numpy arrays only, the estimate (29) is an extern too.
:class:`ArrayMapsCTHold`
    CT+Hold of the general method with the linearizing law on the plant's numpy flatness
    maps (``flat_output``, ``alpha``) as an extern, in CT+Hold's delay line.

Both run on the numpy reference engine in float64 (no C form, no fixed point), with every
feature of the loop: timing faults, noise, limits, metrics-only runs and sweeps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.ir import FLOAT64
from sdtrack.ir.externs import Extern, config_name, register
from sdtrack.laws import timestamps as ts
from sdtrack.laws.contract import DigitalController
from sdtrack.laws.cthold import MAX_DELAY, CTHold
from sdtrack.model.plants.capabilities import capabilities
from sdtrack.validation import nonnegative_int

_TINY = np.finfo(float).tiny
_NO_C = ("its averaging quadrature bisects where the integrand needs it (data-dependent "
         "control flow); on a plant with a diagonal g1 the law with a fixed rule, "
         "FlatEstimatorPredictor(nodes=N), is traced and runs as C")


def _same_plant(law: Any, plant: Any) -> None:
    """An extern law is built for one plant (its externs call that plant's maps)."""
    if plant is not law.plant and plant != law.plant:
        raise ParameterError(f"{type(law).__name__} was built for the plant "
                             f"{law.plant.name!r} and cannot control {plant!r}; build it "
                             "from the plant it controls (state_machine(plant))")


def _rows(values: tuple, n: int) -> np.ndarray:
    """``n`` per-loop inputs as one array ``(B, n)``."""
    first = values[:n]
    shape = np.shape(first[0]) if first else None
    if shape is not None and len(shape) == 1 and all(
            type(v) is np.ndarray and v.shape == shape for v in first):
        return np.array(first).T.copy()  # (np.stack's result, a third of its cost)
    return np.stack(np.broadcast_arrays(*first), -1)


def _period(value: np.ndarray) -> float:
    """The sample period of the run (one for every loop)."""
    v = np.asarray(value)
    if v.size and bool(np.all(v == v.flat[0])):
        return float(v.flat[0])
    t = np.unique(v)
    if t.size != 1:
        raise ParameterError("the general SD law's averaging runs with one period for every "
                             f"loop of a run, got {t.size} periods")
    return float(t[0])


class _ExternEstimator:
    """The estimator (29) of a plant defined on numpy arrays only, as an extern: the same
    estimator built on ``FLOAT64`` (``R_q`` over the plant's array dynamics)."""

    def __init__(self, estimator: Any, plant: Any) -> None:
        n, p = plant.n_states, plant.n_inputs
        step = estimator.build(FLOAT64, plant)
        self.lag = estimator.lag
        self.structure = ("extern", estimator.name)

        def numpy(*a):
            return tuple(step(a[:n], a[n:n + p], a[n + p]))

        self.extern = register(Extern(
            config_name("flat.estimate", plant, estimator.name), n + p + 1, n, numpy,
            title=f"the estimator {estimator.name} (29) on the plant {plant.name!r}'s numpy "
                  "dynamics",
            why_no_c="the plant's dynamics are defined on numpy arrays only (write "
                     "vector_field(xp) against xp)"))

    def build(self, xp: Any, plant: Any) -> Any:
        name = self.extern.name

        def estimate(x, u, h):
            return xp.call(name, *x, *u, h)

        return estimate


def averaging_extern(config: Any, plant: Any) -> Extern:
    """Step 1-2 of the general SD law from the estimate, as an extern: inputs ``x_hat``
    (``n``), the reference flags at ``t_k`` and ``t_{k+1}`` (``r m`` each, derivative-major),
    ``T`` and ``e^{A_d T}`` (``r r``, row-major); outputs ``U_k`` (``p``); counts
    ``averaging_fallback`` (8) and ``quadrature_unconverged`` (11)."""
    from sdtrack.laws.flat import _Hermite, steering_average

    n, p, r, m = plant.n_states, plant.n_inputs, plant.flat_order, plant.flat_dim
    herm = _Hermite(r)
    options = dict(nodes=config.nodes, rtol=config.rtol, max_depth=config.max_depth,
                   max_intervals=config.max_intervals, max_condition=config.max_condition)

    def numpy(*a):
        x_hat = _rows(a, n)
        b = len(x_hat)
        zd_k = _rows(a[n:], r * m).reshape(b, r, m)
        zd_k1 = _rows(a[n + r * m:], r * m).reshape(b, r, m)
        period = _period(a[n + 2 * r * m])
        phi = _rows(a[n + 2 * r * m + 1:], r * r).reshape(b, r, r)
        if np.all(phi == phi[:1]):
            phi = phi[0]  # shared gains: the one transition
        zeta = plant.flat_output(x_hat)
        target = np.broadcast_to(config.target(plant, x_hat, zd_k, zd_k1, phi), zeta.shape)
        out, fallback, res = steering_average(plant, zeta, target, period, hermite=herm,
                                              **options)
        return (*(out[:, j] for j in range(p)), fallback & np.all(np.isfinite(out), -1),
                ~res.converged)

    key = (None if config.mu is None else config.mu.tobytes(), tuple(options.items()))
    return register(Extern(
        config_name("flat.averaging", plant, key), n + 2 * r * m + 1 + r * r, p, numpy,
        counters=("averaging_fallback", "quadrature_unconverged"),
        title="the averaging law (11) by adaptive quadrature, fallback (8)" if config.nodes
        is None else f"the averaging law (11) by a {config.nodes}-node Gauss rule",
        why_no_c=_NO_C))


class AveragingSD(DigitalController):
    """The general SD law of Section III with (11) as an extern (see the module docstring):
    what :meth:`FlatEstimatorPredictor.state_machine` gives where the law is not traced.

    Parameters
    ----------
    config : FlatEstimatorPredictor
        The law's options (gains or ``mu``, estimator, ``nodes``, ``rtol``, ``max_depth``,
        ``max_intervals``, ``max_condition``, ``lost_samples``; no timestamps).
    plant : FlatPlant
        The plant it controls.
    """

    name = "sd"
    requires = frozenset()
    timestamps = False

    def __init__(self, config: Any, plant: Any) -> None:
        from sdtrack.laws.flat import chain_gains, default_gains

        if config.timestamps:
            raise ParameterError("timestamps need the traced general SD law: "
                                 f"{config.traced_refusal(plant)}")
        self.config, self.plant = config, plant
        self.order = r = plant.flat_order
        self.chain = chain_gains(config.gains_input or default_gains(plant), r)
        self.predict_lost = config.predict_lost
        self.timing_inputs = ts.timing_inputs(False, self.predict_lost)
        traced = config.estimator.lag == 0 or "xp_dynamics" in capabilities(plant)
        self.estimator = (config.estimator if traced
                          else _ExternEstimator(config.estimator, plant))
        self.averaging = averaging_extern(config, plant)
        self.param_names = ("period", *(f"phi.{i}.{j}" for i in range(r) for j in range(r)))

    @property
    def structure(self) -> tuple:
        return ("flat-sd-averaging", self.averaging.name, self.estimator.structure,
                self.order, *self.timing_inputs)

    def gains(self) -> tuple[np.ndarray, ...]:
        return ()

    def params(self, period: float) -> dict[str, np.ndarray]:
        """``T`` and ``e^{A_d T}`` (31)."""
        from sdtrack.laws.flat import _transition

        phi = _transition(tuple(self.chain), float(period))
        out = {"period": np.asarray(period, dtype=float)}
        out.update({f"phi.{i}.{j}": np.asarray(phi[i, j]) for i in range(self.order)
                    for j in range(self.order)})
        return out

    def supports(self, plant: Any) -> None:
        _same_plant(self, plant)

    def counter_events(self, totals: dict[str, int]) -> list[str]:
        c = self.config
        found = []
        if totals.get("averaging_fallback"):
            found.append(f"time-averaged fallback (8) used {totals['averaging_fallback']} "
                         "time(s): int g1 singular or ill-conditioned (condition >= "
                         f"{c.max_condition:g})")
        if totals.get("quadrature_unconverged"):
            found.append(f"averaging quadrature (11) did not reach rtol={c.rtol:g} "
                         f"{totals['quadrature_unconverged']} time(s) (max_depth="
                         f"{c.max_depth}, max_intervals={c.max_intervals})")
        return found

    def _control(self, xp: Any, xh: tuple, r_k: tuple, r_k1: tuple, p: Any) -> tuple:
        r, m = self.order, self.plant.flat_dim
        flags = [r_k[j][c] for j in range(r) for c in range(m)]
        flags += [r_k1[j][c] for j in range(r) for c in range(m)]
        phi = [p[f"phi.{i}.{j}"] for i in range(r) for j in range(r)]
        return xp.call(self.averaging.name, *xh, *flags, p["period"], *phi)

    def init(self, xp, plant, y, ref_now, ref_next, p):
        return ts.sd_init(self, xp, plant, y,
                          lambda xh: self._control(xp, xh, ref_now, ref_next, p))

    def step(self, xp, plant, state, y, ref_now, ref_next, p):
        return ts.sd_step(self, xp, plant, state, y, p,
                          lambda xh: self._control(xp, xh, ref_now, ref_next, p))

    def __repr__(self) -> str:
        return f"AveragingSD({self.config!r}, plant={self.plant.name!r})"


def linearizing_extern(plant: Any) -> Extern:
    """The linearizing law of the general method on the plant's numpy maps, as an extern:
    inputs the sample ``y`` (``n``), ``z_d ... z_d^(r)`` (``(r + 1) m``, derivative-major)
    and ``c_0 ... c_{r-1}``; outputs ``u = alpha(flag(y), z_d^(r) - sum_j c_j (z^(j) -
    z_d^(j)))`` (``p``)."""
    from sdtrack.laws.flat import flat_linearizing_input

    n, p, r, m = plant.n_states, plant.n_inputs, plant.flat_order, plant.flat_dim

    def numpy(*a):
        x = _rows(a, n)
        ref = _rows(a[n:], (r + 1) * m).reshape(len(x), r + 1, m)
        c = _rows(a[n + (r + 1) * m:], r)
        if np.all(c == c[:1]):
            u = flat_linearizing_input(plant, c[0], x, ref)
        else:  # per-loop gains
            u = np.stack([flat_linearizing_input(plant, c[b], x[b:b + 1], ref[b:b + 1])[0]
                          for b in range(len(x))])
        return tuple(u[:, j] for j in range(p))

    return register(Extern(
        config_name("flat.linearizing", plant), n + (r + 1) * m + r, p, numpy,
        title=f"the linearizing law on the plant {plant.name!r}'s numpy flatness maps",
        why_no_c="the plant's flatness maps are defined on numpy arrays only (write "
                 "flat_flag(xp, x) and input_from_flag(xp, flag) against xp)"))


class ArrayMapsCTHold(CTHold):
    """CT+Hold of the general method with the linearizing law as an extern (see the module
    docstring): what :meth:`FlatCTHold.state_machine` gives where the law is not traced."""

    requires = frozenset()

    def __init__(self, chain: np.ndarray, delay: int, plant: Any) -> None:
        from sdtrack.laws.flat import chain_gains

        self.plant = plant
        self.order = plant.flat_order
        self.chain = chain_gains(chain, self.order)
        self.delay = nonnegative_int("delay", delay, MAX_DELAY)
        self.param_names = tuple(f"c.{j}" for j in range(self.order))
        self.linearizing = linearizing_extern(plant)

    @property
    def structure(self) -> tuple:
        return ("flat-cthold-extern", self.linearizing.name, self.delay)

    def gains(self) -> tuple[np.ndarray, ...]:
        return ()

    def params(self, period: float) -> dict[str, np.ndarray]:
        return {f"c.{j}": np.asarray(c) for j, c in enumerate(self.chain)}

    def supports(self, plant: Any) -> None:
        _same_plant(self, plant)

    def kappa(self, xp: Any, plant: Any, y: tuple, ref: tuple, p: Any) -> tuple:
        r, m = self.order, plant.flat_dim
        flags = [ref[j][c] for j in range(r + 1) for c in range(m)]
        return xp.call(self.linearizing.name, *y, *flags,
                       *(p[f"c.{j}"] for j in range(r)))

    def __repr__(self) -> str:
        return f"ArrayMapsCTHold(delay={self.delay}, plant={self.plant.name!r})"
