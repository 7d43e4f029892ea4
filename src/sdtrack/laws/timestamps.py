"""What a timestamp-aware SD law computes from the board's timestamps.

The board stamps each sample with its own clock, ``sigma_k``. A timestamp-aware law reads
four per-step leaves (:mod:`sdtrack.run.timing`): ``p["timing.interval"]`` the measured time
since the last step it ran, ``p["timing.remaining"] = h_k = (k + 1) T - sigma_k`` the time
left to the next nominal instant, ``p["timing.fresh"]`` (1, or 0 for a lost sample) and
``p["timing.delay"] = lambda`` the measured time from the last step's sample to the write
of its output (the latency). With them, the estimator (29) integrates over the actual
interval, ``U_{k-2}`` until ``lambda`` and ``U_{k-1}`` after, and predicts ``lambda`` further
to the expected write of ``U_k``; the error (30) is taken against the reference there, the
target (31) at the next nominal instant plus ``lambda`` uses ``e^{A_d h_k}``, and the
averaging law (32) divides by ``h_k``:

    xi       = [x_hat_{1,2} - z_d(sigma_k + lambda);  e - z_d'(sigma_k + lambda)]    (30)
    [z^t; t] = [z_d(t_{k+1} + lambda); z_d'(t_{k+1} + lambda)] + e^{A_d h_k} xi      (31)
    U_k      = (1/h_k) (|t| - |e|,  wrap(atan2(t) - atan2(e)))                        (32)

Everything is written against ``xp`` (no branch, no library call), so the law is traced,
compiled and runs in fixed point like the others: ``z_d(sigma_k)`` is the Taylor series of
the reference from ``t_k`` over the offset ``o_k = sigma_k - t_k = T - h_k`` with the
derivatives the loop feeds (up to ``z_d'''``), and ``e^{A_d h_k} = e^{A_d T} e^{A_d
(h_k - T)}`` with the second factor's series to :data:`TERMS` terms (the 2-norm
``|A_d (h - T)|`` is below 1.5 for ``|h - T| < T/2`` at the paper's gains and ``T``: a
relative remainder below 4e-3, below 1e-5 for ``|h - T| < 0.2 T``).
"""

from __future__ import annotations

from typing import Any

from sdtrack.errors import ParameterError

TIMING_INPUTS = ("interval", "remaining", "fresh", "delay")
"""The timing leaves a timestamp-aware law reads."""
LOST_SAMPLES = ("stale", "predict")
TERMS = 6
"""Terms of the series of ``e^{A_d (h - T)}``."""


def timing_options(timestamps: Any, lost_samples: Any) -> tuple[bool, bool]:
    """``(timestamps, predict on a lost sample)`` from a law's options, checked."""
    if not isinstance(timestamps, bool):
        raise ParameterError(f"timestamps must be True or False, got {timestamps!r}")
    if lost_samples is None:
        lost_samples = "predict" if timestamps else "stale"
    if lost_samples not in LOST_SAMPLES:
        raise ParameterError(f"lost_samples must be one of {LOST_SAMPLES}, got "
                             f"{lost_samples!r}")
    return timestamps, lost_samples == "predict"


def timing_inputs(timestamps: bool, predict_lost: bool) -> tuple[str, ...]:
    """The timing leaves a law with these options reads."""
    if timestamps:
        return TIMING_INPUTS
    return ("fresh",) if predict_lost else ()


def one(xp: Any) -> Any:
    return xp.constant(1.0, "timestamp.one")


def offset(xp: Any, p: Any) -> Any:
    """``o_k = sigma_k - t_k = T - h_k``: how late the sample is by the board's clock."""
    return xp.cast(p["period"] - p["timing.remaining"], "timestamp.offset")


def inverse_remaining(xp: Any, p: Any) -> Any:
    """``1 / h_k``."""
    return xp.cast(one(xp) / p["timing.remaining"], "timestamp.inv_remaining")


def actuation_offset(xp: Any, o: Any, p: Any) -> Any:
    """``o_k + lambda``: from ``t_k`` to the expected write of ``U_k``, ``lambda`` the
    measured delay of the last output (the latency, assumed to repeat)."""
    return xp.cast(o + p["timing.delay"], "timestamp.actuation_offset")


def estimates(xp: Any, estimator: Any, m: tuple, u1: tuple, u2: tuple, p: Any) -> tuple:
    """``(x_hat(s_k), x_hat(s_k + lambda))`` from the held sample ``m`` of the last step:
    ``U_{k-2}`` (``u2``) until ``U_{k-1}`` (``u1``) was written ``lambda`` after it, then
    ``U_{k-1}`` to the sample ``s_k`` (29), then on to the expected write of ``U_k``."""
    lam = p["timing.delay"]
    mid = estimator(m, u2, lam)
    rest = xp.cast(p["timing.interval"] - lam, "timestamp.hold_interval")
    x_s = estimator(mid, u1, rest)
    return x_s, estimator(x_s, u1, lam)


def reference_at(xp: Any, ref: tuple, o: Any, orders: int, name: str = "reference") -> tuple:
    """``z_d^(j)(t + o)`` for ``j < orders``: Taylor series from ``t`` with the
    derivatives of ``ref`` (``ref[j][c]``, ``j = 0 ... 3``)."""
    top = len(ref) - 1
    powers = [None, o]
    for m in range(2, top + 1):
        powers.append(xp.cast(powers[-1] * o * xp.constant(1.0 / m, f"timestamp.inv.{m}"),
                              f"timestamp.{name}_offset_power.{m}"))  # o^m / m!
    out = []
    for j in range(orders):
        row = []
        for c in range(len(ref[j])):
            acc = ref[j][c]
            for m in range(1, top - j + 1):
                acc = acc + ref[j + m][c] * powers[m]
            row.append(xp.cast(acc, f"timestamp.{name}.{j}.{c + 1}"))
        out.append(tuple(row))
    return tuple(out)


def transition_rows(xp: Any, rows: dict[int, list], chain: list, eps: Any) -> dict[int, list]:
    """Rows of ``e^{A_d (T + eps)} = e^{A_d T} e^{A_d eps}`` from rows of ``e^{A_d T}``.

    ``A_d`` is the companion matrix of ``s^r + c_{r-1} s^(r-1) + ... + c_0`` (``chain`` the
    ``c_j``): a row vector times ``A_d`` is ``(-r_{r-1} c_0, r_0 - r_{r-1} c_1, ...)``.
    """
    r = len(chain)
    out = {}
    for i, row in rows.items():
        acc, term = list(row), list(row)
        for n in range(1, TERMS + 1):
            last = term[r - 1]
            ta = [-(last * chain[0])] + [term[j - 1] - last * chain[j] for j in range(1, r)]
            step = xp.constant(1.0 / n, f"timestamp.inv.{n}") if n > 1 else None
            term = [xp.cast(v * eps if step is None else v * eps * step,
                            f"timestamp.phi.{i}.{j}.term.{n}") for j, v in enumerate(ta)]
            acc = [a + t for a, t in zip(acc, term, strict=True)]
        out[i] = [xp.cast(a, f"timestamp.phi.{i}.{j}") for j, a in enumerate(acc)]
    return out


def held_sample(xp: Any, plant: Any, y: tuple, x_hat: tuple, fresh: Any) -> tuple:
    """What the law keeps for its next estimate: the sample, or on a lost sample
    (``fresh = 0``) its own estimate ``x_hat_k``, so that the estimator predicts from it
    (``fresh = None``: the sample, stale or not)."""
    if fresh is None:
        return tuple(xp.cast(v, f"held_sample.{s}") for v, s in zip(y, plant.state_names,
                                                                     strict=True))
    stale = one(xp) - fresh
    return tuple(xp.cast(fresh * v + stale * e, f"held_sample.{s}")
                 for v, e, s in zip(y, x_hat, plant.state_names, strict=True))


def sd_init(law: Any, xp: Any, plant: Any, y: tuple, control: Any) -> tuple:
    """``init`` of an SD law with these timing options (:class:`EstimatorPredictor` and the
    general ``EndpointSD`` share it): ``U_0 = control(y_0)``; the state is ``(y, U_0)``, with
    the held sample ``m_0`` for a law that predicts lost samples and ``U_{-1} = U_0`` (the
    plant holds ``U_0`` from ``t = 0``) for a timestamp-aware one."""
    u = control(y)
    if law.timestamps:
        return u, (*held_sample(xp, plant, y, y, None), *u, *u)
    if law.predict_lost:
        return u, (*held_sample(xp, plant, y, y, None), *u)
    return u, (*y, *u)


def sd_step(law: Any, xp: Any, plant: Any, state: tuple, y: tuple, p: Any,
            control: Any) -> tuple:
    """``step`` of an SD law (see :func:`sd_init`): the estimate (29) from the state, over the
    measured interval for a timestamp-aware law, then ``U_k = control(x_hat_k)``."""
    n, m = plant.n_states, plant.n_inputs
    if law.timestamps:
        if law.estimator.lag == 0:
            xs = xh = y
        else:
            xs, xh = estimates(xp, law.estimator.build(xp, plant), state[:n], state[n:n + m],
                               state[n + m:], p)
        u = control(xh)
        fresh = p["timing.fresh"] if law.predict_lost else None  # None: keep y
        return u, (*held_sample(xp, plant, y, xs, fresh), *u, *state[n:n + m])
    if law.estimator.lag == 0:  # "ideal": the current sample itself
        xh = y
    else:
        xh = law.estimator.build(xp, plant)(state[:n], state[n:], p["period"])
    u = control(xh)
    if law.predict_lost:
        return u, (*held_sample(xp, plant, y, xh, p["timing.fresh"]), *u)
    return u, (*y, *u)
