"""The causal input-disturbance observer of the SD law (sdtrack.laws.observer).

The oracle is a plain loop written here from the equations (O1)-(O3) of the module's
docstring, on top of the paper's law of tests/independent.py (its RK4 estimator, its
(30)-(32) with a 4x4 expm), the truth written out by hand and integrated by DOP853.
"""

from __future__ import annotations

import independent
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sdtrack.errors import ConfigError, ParameterError
from sdtrack.laws import EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.model.truth import perturb
from sdtrack.run.simulate import simulate

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
T = 0.03


def _oracle(model, bias, drag_v, n, gain=1.0):
    """The observer loop from (O1)-(O3), one step at a time."""
    def field(x, u):
        dv = u[0] + bias[0] - (x[2] / drag_v if drag_v else 0.0)
        return np.array([x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), dv, u[1] + bias[1]])

    xs, us = [np.asarray(X0, float)], []
    s_prev, xa_prev = None, None
    d = np.zeros(2)  # constant: d_k; ramp: the filtered mean f_k
    d_used = np.zeros(2)
    for k in range(n):
        dk = REF.derivatives(np.array([k * T, (k + 1) * T]))
        if k == 0:
            x_hat = xs[0]
            sent = independent.sd_control(x_hat, dk[0], dk[1], T, 14.0, 100.0)
        else:
            y_prev = xs[k - 1]
            r = y_prev[2:] - xa_prev
            r[1] = np.angle(np.exp(1j * r[1]))
            d, d_est, d_comp = independent.observer_update(model, gain, d, d_used, r, T)
            d_used = d_est
            x_hat = independent.rk4(y_prev, s_prev + d_est, T)
            sent = independent.sd_control(x_hat, dk[0], dk[1], T, 14.0, 100.0) - d_comp
        xa_prev = x_hat[2:].copy()
        s_prev = sent
        sol = solve_ivp(lambda t, s, u=sent: field(s, u), (0.0, T), xs[k], method="DOP853",
                        rtol=1e-12, atol=1e-12)
        xs.append(sol.y[:, -1])
        us.append(sent)
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("model", ["constant", "ramp"])
def test_the_observer_is_the_loop_of_its_equations(model):
    n = 60
    truth = perturb(Unicycle(), bias={"x3": 5.0, "x4": 0.5}, drag={"x3": 2.0})
    ours = simulate(EstimatorPredictor(estimator="rk4", observer=model, observer_gain=0.7),
                    REF, X0, T, n * T, truth=truth)
    xs, us = _oracle(model, (5.0, 0.5), 2.0, n, gain=0.7)
    # the truth's RK4 hold (48 steps per 2 s of drag, i.e. 16) against DOP853
    np.testing.assert_allclose(ours.states, xs, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ours.inputs, us, rtol=1e-7, atol=1e-6)


def _error(law, truth, t_end=7.98, steady=4.0):
    r = simulate(law, REF, X0, T, t_end, truth=truth, keep="metrics",
                 steady_state_from=steady)
    return float(r.values["max_error_after_2s_m"])


def test_issue_21_targets_for_biases_and_drag():
    """Input biases up to 20 m/s^2 and 2 rad/s: SD + observer within 1.05x its nominal error
    (the law as written: 2 to 60x); speed drag with the ramp model: <= 0.12 m at 1 s and
    <= 0.065 m at 10 s (8 s runs, max error for t >= 4 s, as the issue's first table)."""
    const = EstimatorPredictor(estimator="rk4", observer="constant")
    ramp = EstimatorPredictor(estimator="rk4", observer="ramp")
    nominal = _error(const, None)
    for bias in ({"x3": 5.0}, {"x3": 20.0}, {"x4": 0.5}, {"x4": 2.0}):
        truth = perturb(Unicycle(), bias=bias)
        assert _error(const, truth) <= 1.05 * nominal
        assert _error(EstimatorPredictor(estimator="rk4"), truth) > 1.9 * nominal
    assert _error(ramp, perturb(Unicycle(), drag={"x3": 1.0})) <= 0.12
    assert _error(ramp, perturb(Unicycle(), drag={"x3": 10.0})) <= 0.065


def test_the_observer_runs_in_fixed_point_and_as_bit_true_generated_c():
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import ToolchainError, find_cc
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale
    from sdtrack.run.simulate import record_ranges

    law = EstimatorPredictor(estimator="rk4", observer="constant", observer_gain=0.5)
    truth = perturb(Unicycle(), bias={"x4": 0.5})
    table = autoscale(record_ranges(law, REF, X0, T, 1.5, truth=truth), 24)
    fx = FixedPoint(table)
    fixed = simulate(law, REF, X0, T, 1.5, truth=truth, arithmetic=fx)
    flt = simulate(law, REF, X0, T, 1.5, truth=truth)
    assert 0 < np.max(np.abs(fixed.states[:, :2] - flt.states[:, :2])) < 1e-3
    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    assert run_sil(law, REF, X0, T, 1.5, plant=Unicycle(), truth=truth,
                   arithmetic=fx).bit_true


@pytest.mark.parametrize("kwargs, message", [
    (dict(observer="kalman"), r"observer must be None or one of \('constant', 'ramp'\)"),
    (dict(observer="constant", observer_gain=0.0), r"observer_gain must be in \(0, 1\]"),
    (dict(observer="constant", observer_gain=1.5), r"observer_gain must be in \(0, 1\]"),
    (dict(observer="ramp", observer_gain=(0.5, 0.5, 0.5)), r"a number or 2 numbers"),
    (dict(observer="ramp", observer_gain="high"), r"a number or 2 numbers"),
    (dict(observer="constant", estimator="ideal"), r"needs a causal estimator"),
    (dict(observer="constant", timestamps=True), r"nominal timing options"),
    (dict(observer_gain=0.5), r"observer_gain = 0.5 needs an observer"),
])
def test_bad_observer_arguments_name_the_parameter(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        EstimatorPredictor(**kwargs)


def test_an_observer_with_input_limits_is_refused_before_any_work():
    """The law is not told the loop's saturation: (O1) would read it as a disturbance (a
    saturated run wound up to 165 m rms where the law without an observer kept 6.6 m)."""
    law = EstimatorPredictor(observer="constant")
    with pytest.raises(ParameterError, match="input_limits with an observer"):
        simulate(law, REF, X0, T, 0.3, input_limits=(30.0, 30.0))
    from sdtrack.run.timing import Timing

    with pytest.raises(ParameterError, match="timing faults with an observer"):
        simulate(law, REF, X0, T, 0.3, timing=Timing(sample_loss=0.1))
    simulate(law, REF, X0, T, 0.3, timing=Timing())  # perfect timing is the nominal loop


def test_a_scenario_names_the_observer_and_refuses_it_where_it_does_not_apply():
    from sdtrack.config.scenario import parse_scenario

    body = {"name": "x", "period": T, "t_end": 0.3, "steady_state_from": 0.1}
    sc = parse_scenario({**body, "controller": {"observer": "ramp", "observer_gain": [1.0, 0.5]}})
    law = sc.build_law(Unicycle())
    assert law.observer.model == "ramp" and law.observer.gain == (1.0, 0.5)
    with pytest.raises(ConfigError, match=r"controller\.observer: Extra inputs are not "
                                          r"permitted"):
        parse_scenario({**body, "controller": {"kind": "cthold", "observer": "constant"}})
    with pytest.raises(ConfigError, match="observer_gain"):
        parse_scenario({**body, "controller": {"observer": "constant", "observer_gain": 2.0}})
    with pytest.raises(ConfigError, match=r"observer_gain needs controller\.observer"):
        parse_scenario({**body, "controller": {"observer_gain": 0.3}})
    with pytest.raises(ConfigError, match=r"observer with \[limits\]"):
        parse_scenario({**body, "controller": {"observer": "ramp"},
                        "limits": {"u1": 30.0, "u2": 30.0}})
