"""Integral action on the flat error of the SD laws (sdtrack.laws.integral), issue 21.

The oracle is a plain loop written here from the module docstring's equations (I1)-(I5):
the RK4 estimator of tests/independent.py, the augmented error dynamics as a 6x6 matrix
built by hand from ``(s - p_I)(s^2 + k1 s + k2)`` and its ``scipy.linalg.expm``, the
averaging law (32) with the angle wrapped by complex numbers, ``numpy.clip`` for the
saturation, and the truth written out by hand and integrated by DOP853.
"""

from __future__ import annotations

from pathlib import Path

import independent
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from sdtrack.errors import ParameterError
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.flat import FlatEstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.plants.actuated import with_actuator_lag
from sdtrack.model.references import Circle, Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

PAPER = Sinusoid.paper()
LINE = Sinusoid(amplitude=(0.0, 0.0), frequency=(0.0, 0.0), velocity=(5.0, 0.0))
T = 0.03
K1, K2 = 14.0, 100.0
DOC = Path(__file__).resolve().parents[1] / "docs" / "robustness.md"


def _augmented(pole):
    """``e^{A_I T}`` of (I2) on ``(sigma_1, sigma_2, e_1, e_2, e'_1, e'_2)``."""
    d0, d1, d2 = -pole * K2, K2 - pole * K1, K1 - pole  # (s - p)(s^2 + k1 s + k2)
    i2, z2 = np.eye(2), np.zeros((2, 2))
    a = np.block([[z2, i2, z2], [z2, z2, i2], [-d0 * i2, -d1 * i2, -d2 * i2]])
    return expm(a * T)


def _oracle(ref, x0, n, pole, bias=(0.0, 0.0), drag_v=0.0, limits=None, anti_windup=True,
            integrate="measured"):
    """The law of (I1)-(I5), one step at a time. ``integrate="planned"``: the integral
    propagated by the first rows of ``e^{A_I T}`` instead of (I4) (the variant the module
    docstring says does not remove a bias)."""
    def field(x, u):
        dv = u[0] + bias[0] - (x[2] / drag_v if drag_v else 0.0)
        return np.array([x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), dv, u[1] + bias[1]])

    psi = _augmented(pole)
    xs, us = [np.asarray(x0, float)], []
    sigma = np.zeros(2)
    sent_prev = None
    for k in range(n):
        dk = ref.derivatives(np.array([k * T, (k + 1) * T]))
        x_hat = xs[0] if k == 0 else independent.rk4(xs[k - 1], sent_prev, T)
        e = x_hat[2] * np.array([np.cos(x_hat[3]), np.sin(x_hat[3])])
        w = np.concatenate([sigma, x_hat[:2] - dk[0][0], e - dk[0][1]])
        t = dk[1][1] + (psi @ w)[4:]
        turn = np.angle(np.exp(1j * (np.arctan2(t[1], t[0]) - np.arctan2(e[1], e[0]))))
        u = np.array([(np.linalg.norm(t) - np.linalg.norm(e)) / T, turn / T])
        omega = 1.0
        if limits is not None:
            sent = np.clip(u, -np.asarray(limits), np.asarray(limits))
            if anti_windup:
                omega = float(np.prod(np.asarray(limits)
                                      / (np.asarray(limits) + np.abs(u - sent))))
        else:
            sent = u
        if integrate == "planned":
            sigma = (psi @ w)[:2]
        else:
            sigma = sigma + omega * T * (xs[k][:2] - dk[0][0])
        sent_prev = sent
        sol = solve_ivp(lambda _t, s, v=sent: field(s, v), (0.0, T), xs[k], method="DOP853",
                        rtol=1e-12, atol=1e-12)
        xs.append(sol.y[:, -1])
        us.append(sent)
    return np.array(xs), np.array(us)


def _position_error(res):
    return np.linalg.norm(res.states[:, :2] - res.reference[:, 0, :], axis=1)


@pytest.mark.parametrize("drag", [None, 2.0])
def test_the_law_is_the_loop_of_its_equations(drag):
    """Paper run with an acceleration and a turn-rate bias: the truth's bias hold is exact
    (the unicycle's step with ``u + b``) and the oracle's DOP853 at 1e-12, so the loops
    agree to 1e-10 (measured 5e-13). With a 2 s speed drag too the truth is RK4 (48 steps
    per 2 s), within 1e-9 m of DOP853 per period, which the loop's transient (U ~ 1e3)
    amplifies: 1e-6 (measured 2e-7 on the states, 4.5e-6 on inputs of ~1e3)."""
    n = 60
    x0 = PAPER.initial_state((10.0, 2.0))
    truth = perturb(Unicycle(), bias={"x3": 5.0, "x4": 0.5},
                    **({} if drag is None else {"drag": {"x3": drag}}))
    ours = simulate(EstimatorPredictor(K1, K2, estimator="rk4", integral=-10.0), PAPER, x0, T,
                    n * T, truth=truth)
    xs, us = _oracle(PAPER, x0, n, -10.0, bias=(5.0, 0.5), drag_v=drag or 0.0)
    tol = 1e-10 if drag is None else 1e-6
    np.testing.assert_allclose(ours.states, xs, rtol=tol, atol=tol)
    np.testing.assert_allclose(ours.inputs, us, rtol=tol, atol=10 * tol)


def test_the_law_with_limits_is_the_loop_of_its_equations():
    """A circle run whose first second saturates both inputs: the law's own saturation, its
    estimate with the applied input and the held integral (I5) as the oracle's (the
    truth's bias hold is exact, the oracle's DOP853 to 1e-12)."""
    n = 60
    x0 = Circle().initial_state((2.0, 2.0))
    limits = (50.0, 5.0)
    truth = perturb(Unicycle(), bias={"x3": 3.0})
    law = EstimatorPredictor(K1, K2, estimator="rk4", integral=-10.0, input_limits=limits)
    ours = simulate(law, Circle(), x0, T, n * T, truth=truth, input_limits=limits)
    xs, us = _oracle(Circle(), x0, n, -10.0, bias=(3.0, 0.0), limits=limits)
    assert np.sum(np.any(np.abs(us) == limits, axis=1)) >= 10  # it does saturate
    np.testing.assert_allclose(ours.states, xs, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-9, atol=1e-9)


def test_the_general_law_is_the_paper_law_bit_for_bit():
    """On the unicycle the general method's EndpointSD with the integral computes (I3) from
    its flag rows, the paper law's from its velocity: the same operations, the same bits."""
    x0 = PAPER.initial_state((10.0, 2.0))
    truth = perturb(Unicycle(), bias={"x4": 0.5})
    for limits in (None, (300.0, 30.0)):
        a = simulate(EstimatorPredictor(K1, K2, estimator="rk4", integral=-10.0,
                                        input_limits=limits), PAPER, x0, T, 3.0, truth=truth)
        b = simulate(FlatEstimatorPredictor(estimator="rk4", integral=-10.0,
                                            input_limits=limits), PAPER, x0, T, 3.0,
                     truth=truth)
        np.testing.assert_array_equal(a.states, b.states)


ISSUE_21 = (  # truth, the issue's "SD as written" and "SD + integral (extra pole -10)"
    ("nothing", None, 0.059, 0.057),
    ("acceleration bias 5", {"bias": {"x3": 5.0}}, 0.117, 0.083),
    ("acceleration bias 20", {"bias": {"x3": 20.0}}, 0.383, 0.323),
    ("turn-rate bias 0.5", {"bias": {"x4": 0.5}}, 0.880, 0.267),
    ("turn-rate bias 2", {"bias": {"x4": 2.0}}, 3.54, 0.967),
    ("speed drag 10 s", {"drag": {"x3": 10.0}}, 0.180, 0.078),
    ("speed drag 1 s", {"drag": {"x3": 1.0}}, 1.74, 0.478),
    ("lag 5 ms", {"lag": 0.005}, 0.362, 0.301),
    ("lag 10 ms", {"lag": 0.010}, 0.798, 0.673),
    ("lag 20 ms", {"lag": 0.020}, 1.82, 1.57),
)


@pytest.fixture(scope="module")
def issue_table():
    """label -> (SD as written, SD + integral at -10): 8 s runs, max error for t >= 4 s."""
    x0 = PAPER.initial_state((10.0, 2.0))
    out = {}
    for label, kwargs, _, _ in ISSUE_21:
        truth = None if kwargs is None else (
            with_actuator_lag(Unicycle(), kwargs["lag"]) if "lag" in kwargs
            else perturb(Unicycle(), **kwargs))
        got = []
        for law in (EstimatorPredictor(K1, K2, estimator="rk4"),
                    EstimatorPredictor(K1, K2, estimator="rk4", integral=-10.0)):
            r = simulate(law, PAPER, x0, T, 266 * T, truth=truth, keep="metrics",
                         steady_state_from=4.0)
            got.append(float(r.values["max_error_after_2s_m"]))
        out[label] = tuple(got)
    return out


def test_issue_21_table_for_the_integral_column(issue_table):
    """The issue's table (8 s runs, max position error for t >= 4 s, an independent
    implementation). Its "SD as written" column is this harness's to the issue's rounding
    (0.5 %): the scenario is the same. The integral column is within 6 %: the issue does not
    say how its integral is discretised, and three discretisations of the same continuous
    integral (I4, the first row of e^{A_I T}, Euler on the estimate's error) spread up to
    7 % between themselves on these rows. The integral beats the law as written on every
    mismatch."""
    for label, kwargs, written, integral in ISSUE_21:
        got = issue_table[label]
        assert got[0] == pytest.approx(written, rel=5e-3, abs=5e-4), label
        assert got[1] == pytest.approx(integral, rel=0.06), label
        if kwargs is not None:
            assert got[1] < 0.9 * got[0], label


def test_docs_robustness_quotes_the_integral_table(issue_table):
    """docs/robustness.md's integral table is this harness's output to 3 decimals."""
    text = DOC.read_text()
    header = "| truth | SD as written | SD + integral, pole -10 | issue 21's integral column |"
    lines = text[text.index(header):].splitlines()[2:2 + len(ISSUE_21)]
    for line, (label, _, _, issue) in zip(lines, ISSUE_21, strict=True):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        assert cells[1:] == [f"{issue_table[label][0]:.3f}", f"{issue_table[label][1]:.3f}",
                             f"{issue:g}"], label


@pytest.mark.parametrize("bias", [{"x3": 3.0}, {"x4": 0.3}])
def test_a_constant_input_bias_is_removed_on_a_straight_reference(bias):
    """On a straight reference a body-frame input bias is constant in the flat frame: the
    law as written keeps a steady error of b T^2-order (53 mm / 26 mm), the integral
    decays it to rounding (the fixed point of (I4) is z(y_k) = z_d(t_k)); the integral
    propagated along the planned error (first row of e^{A_I T}) would leave > 1 mm."""
    x0 = LINE.initial_state((1.0, 1.0))
    truth = perturb(Unicycle(), bias=bias)
    written = _position_error(simulate(EstimatorPredictor(K1, K2, estimator="rk4"), LINE, x0,
                                       T, 333 * T, truth=truth))
    ours = _position_error(simulate(EstimatorPredictor(K1, K2, estimator="rk4",
                                                       integral=-10.0), LINE, x0, T, 333 * T,
                                    truth=truth))
    assert written[-1] > 0.02 and abs(written[-1] - written[166]) < 1e-9 * written[-1]
    assert ours[100] < 1e-3 * written[100]  # 3 s: decayed
    assert ours[-1] < 1e-9
    if "x3" in bias:
        xs, _ = _oracle(LINE, x0, 200, -10.0, bias=(3.0, 0.0), integrate="planned")
        planned = np.linalg.norm(xs[:, :2] - LINE.derivatives(np.arange(201) * T)[:, 0],
                                 axis=1)
        assert 1e-3 < planned[-1] < 0.1 * written[-1]


def _circle_run(**kwargs):
    x0 = Circle().initial_state((2.0, 2.0))
    limits = (50.0, 5.0)
    law = EstimatorPredictor(K1, K2, estimator="rk4", integral=-10.0, **kwargs)
    res = simulate(law, Circle(), x0, T, 10.02, truth=perturb(Unicycle(), bias={"x3": 3.0}),
                   input_limits=limits)
    return res, _position_error(res), limits


def test_anti_windup_keeps_the_track_where_the_integral_winds_up():
    """A circle (20 m, 10 m/s) with a 3 m/s^2 bias, an initial error of (2, 2) m and limits
    (50 m/s^2, 5 rad/s): the first second saturates. With anti-windup (I5) the error is
    under 1 cm from 3 s on; integrating regardless, the integral winds up during the
    saturation and the loop loses the track (the error beyond 10 m)."""
    res, held, limits = _circle_run(input_limits=(50.0, 5.0))
    _, err, _ = _circle_run(input_limits=(50.0, 5.0), anti_windup=False)
    t = res.times
    assert np.any(np.abs(res.inputs) >= np.asarray(limits) * (1 - 1e-12))
    assert np.max(held[t >= 3.0]) < 0.01
    assert np.max(err[t >= 3.0]) > 10.0


def test_anti_windup_changes_nothing_without_saturation():
    """Limits never reached: (I5)'s excess is exactly 0 in float64, omega = 1, and the run is
    the one without limits bit for bit."""
    x0 = PAPER.initial_state((10.0, 2.0))
    truth = perturb(Unicycle(), bias={"x4": 0.5})
    free = simulate(EstimatorPredictor(K1, K2, integral=-10.0), PAPER, x0, T, 3.0, truth=truth)
    lim = simulate(EstimatorPredictor(K1, K2, integral=-10.0, input_limits=(1e6, 1e6)), PAPER,
                   x0, T, 3.0, truth=truth, input_limits=(1e6, 1e6))
    assert np.max(np.abs(free.inputs)) < 1e5
    np.testing.assert_array_equal(free.states, lim.states)
    np.testing.assert_array_equal(free.inputs, lim.inputs)


def test_loop_limits_with_an_integral_the_law_is_not_told_are_refused():
    law = EstimatorPredictor(integral=-10.0)
    with pytest.raises(ParameterError, match="give the law the same limits"):
        simulate(law, Circle(), Circle().initial_state((2.0, 2.0)), T, 0.3,
                 input_limits=(50.0, 5.0))


@pytest.mark.parametrize("limits", [None, (400.0, 40.0)])
def test_the_integral_runs_in_fixed_point_and_as_bit_true_generated_c(limits):
    """24-bit fixed point within 1e-3 m of float64 over 1.5 s of the paper run (with limits:
    its transient saturates, through (I5)'s sqrt-written |.|), the generated C bit-true,
    its comments citing (I3)-(I5)."""
    from sdtrack.deploy.law import generate
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import ToolchainError, find_cc
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale
    from sdtrack.run.simulate import record_ranges

    law = EstimatorPredictor(K1, K2, estimator="rk4", integral=-10.0, input_limits=limits)
    x0 = PAPER.initial_state((10.0, 2.0))
    truth = perturb(Unicycle(), bias={"x4": 0.5})
    fx = FixedPoint(autoscale(record_ranges(law, PAPER, x0, T, 1.5, truth=truth), 24))
    fixed = simulate(law, PAPER, x0, T, 1.5, truth=truth, arithmetic=fx, input_limits=limits)
    flt = simulate(law, PAPER, x0, T, 1.5, truth=truth, input_limits=limits)
    if limits is not None:
        assert np.any(np.abs(flt.inputs) >= np.asarray(limits) * (1 - 1e-12))
    assert 0 < np.max(np.abs(fixed.states[:, :2] - flt.states[:, :2])) < 1e-3
    source = generate(law, Unicycle(), T).source
    assert "integral.sigma.1" in source and "(I3)" in source and "(I4)" in source
    if limits is not None:
        assert "(I5)" in source
    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    assert run_sil(law, PAPER, x0, T, 1.5, plant=Unicycle(), truth=truth, arithmetic=fx,
                   input_limits=limits).bit_true


def test_the_general_law_s_integral_on_a_third_order_plant_removes_a_bias():
    """The lagged unicycle (r = 3, the model is the truth plus an acceleration bias on the
    speed): the general SD law with the integral removes the bias on a straight reference,
    the law without it keeps a steady error."""
    plant = with_actuator_lag(Unicycle(), 0.01)
    x0 = plant.beta(LINE.derivatives(0.0)[:3][None])[0]
    x0[:2] += (0.5, 0.5)
    truth = perturb(plant, bias={"x3": 2.0})
    gains = (125.0, 75.0, 15.0)
    err = []
    for integral in (None, -5.0):
        law = FlatEstimatorPredictor(gains=gains, estimator="rk4", integral=integral)
        res = simulate(law, LINE, x0, T, 12.0, plant=plant, truth=truth)
        err.append(_position_error(res))
    assert err[0][-1] > 1e-3
    assert err[1][-1] < 1e-6 * err[0][-1]


@pytest.mark.parametrize("kwargs, message", [
    (dict(integral=0.0), r"integral \(the extra pole .*\) must be a finite number < 0"),
    (dict(integral=5.0), r"must be a finite number < 0"),
    (dict(integral=float("inf")), r"must be a finite number < 0"),
    (dict(integral=float("-inf")), r"must be a finite number < 0"),
    (dict(integral=float("nan")), r"must be a finite number < 0"),
    (dict(integral="fast"), r"integral must be None or the extra pole, a finite number < 0"),
    (dict(integral=True), r"integral must be None or the extra pole"),
    (dict(integral=-10.0, input_limits=(0.0, 1.0)), r"input_limits must be None or finite "
                                                    r"numbers > 0"),
    (dict(integral=-10.0, input_limits=(float("inf"), 1.0)), r"finite numbers > 0"),
    (dict(integral=-10.0, input_limits="high"), r"finite numbers > 0"),
    (dict(integral=-10.0, input_limits=(1.0, 2.0, 3.0)), r"input_limits must be 2 numbers"),
    (dict(integral=-10.0, anti_windup="yes"), r"anti_windup must be True or False"),
    (dict(input_limits=(10.0, 1.0)), r"give integral=<pole < 0> with them"),
    (dict(anti_windup=False), r"give integral=<pole < 0> with them"),
    (dict(integral=-10.0, timestamps=True), r"nominal timing: give timestamps=False"),
    (dict(integral=-10.0, observer="constant"), r"integral and observer"),
])
def test_bad_integral_arguments_name_the_parameter(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        EstimatorPredictor(**kwargs)


def test_the_general_law_refuses_the_integral_where_it_is_not_endpointsd():
    from sdtrack.model.plants import CurvatureUnicycle

    with pytest.raises(ParameterError, match="integral needs the traced general SD law"):
        FlatEstimatorPredictor(integral=-10.0, nodes=8).supports(CurvatureUnicycle())
    with pytest.raises(ParameterError, match="integral needs the traced general SD law: mu"):
        FlatEstimatorPredictor(integral=-10.0, mu=0.5).supports(Unicycle())
    with pytest.raises(ParameterError, match="input_limits must be 2 numbers > 0"):
        FlatEstimatorPredictor(integral=-10.0, input_limits=(1.0, 2.0, 3.0)).supports(
            Unicycle())
    with pytest.raises(ParameterError, match="finite number < 0"):
        FlatEstimatorPredictor(integral=1.0)


def test_lost_samples_need_the_law_that_predicts_them():
    """With lost_samples='stale' a lost sample's error is integrated twice (measured: the loop
    diverges at 20 % loss on a straight line), so it is refused; with 'predict' the integral
    takes the law's held estimate, and on the paper run with a 0.5 rad/s turn-rate bias and
    20 % of the samples lost it keeps under 0.6 m (measured 0.583 m) where the law without
    the integral keeps 1.067 m (timing seed 0)."""
    from sdtrack.run.timing import Timing

    x0 = PAPER.initial_state((10.0, 2.0))
    truth = perturb(Unicycle(), bias={"x4": 0.5})
    lossy = Timing(sample_loss=0.2)
    with pytest.raises(ParameterError, match="give the law lost_samples='predict'"):
        simulate(EstimatorPredictor(integral=-10.0), PAPER, x0, T, 0.3, timing=lossy)
    got = []
    for kw in (dict(), dict(integral=-10.0)):
        r = simulate(EstimatorPredictor(K1, K2, lost_samples="predict", **kw), PAPER, x0, T,
                     266 * T, truth=truth, timing=lossy, keep="metrics",
                     steady_state_from=4.0)
        got.append(float(r.values["max_error_after_2s_m"]))
    assert got[1] < 0.6 < got[0]


def test_per_loop_gains_are_the_loops_run_one_by_one():
    """A batch with per-loop gains (k1, k2): each loop's e^{A_I T} is its own."""
    x0 = PAPER.initial_state((10.0, 2.0))
    batch = simulate(EstimatorPredictor(k1=np.array([14.0, 10.0]), k2=np.array([100.0, 60.0]),
                                        integral=-10.0), PAPER, np.stack([x0, x0]), T, 1.5)
    for i, (k1, k2) in enumerate(((14.0, 100.0), (10.0, 60.0))):
        one = simulate(EstimatorPredictor(k1=k1, k2=k2, integral=-10.0), PAPER, x0, T, 1.5)
        np.testing.assert_array_equal(batch.states[i], one.states)
