"""The general method (Section III) and more plants: agreement with the closed form (32),
flatness maps, the averaging law, measured orders, python-control interop, and the general
laws with externs in the one loop (timing faults, metrics-only runs, counters, refusals)."""

import re

import numpy as np
import pytest

from sdtrack.errors import ParameterError
from sdtrack.experiments.plant_convergence import (
    closed_loop_errors,
    estimator_orders,
    plant_scenario,
)
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.flat import (
    FlatCTHold,
    FlatEstimatorPredictor,
    chain_gains,
    gains_from_poles,
)
from sdtrack.model.plants import CurvatureUnicycle, KinematicCar, Unicycle, get_plant
from sdtrack.model.references import Circle, FigureEight, Sinusoid
from sdtrack.run.metrics import fit_loglog_slope
from sdtrack.run.simulate import simulate

REF = Sinusoid.paper()
X0 = REF.initial_state((10.0, 2.0))
PLANTS = [Unicycle(), CurvatureUnicycle(), KinematicCar()]


def test_general_law_reproduces_the_closed_form_on_the_paper_scenario():
    """Requirement: within 1e-9 (measured: ~2e-12 with 48 Gauss nodes)."""
    closed = simulate(EstimatorPredictor(), REF, X0, 0.03, 3.99)
    general = simulate(FlatEstimatorPredictor(), REF, X0, 0.03, 3.99, plant=Unicycle())
    assert np.max(np.abs(general.states - closed.states)) < 1e-9
    assert np.max(np.abs(general.inputs - closed.inputs)) < 1e-9 * np.max(np.abs(closed.inputs))


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.name)
def test_flatness_maps_invert_the_dynamics(plant, rng):
    """beta(flat_output(x)) = x, and alpha applied to the flag with the z^(r) that the
    dynamics produce (finite difference along f + G u) returns u."""
    x = rng.normal(size=(6, plant.n_states)) * 0.5
    x[:, 2 if plant.n_states == 4 else 3] = rng.uniform(1, 5, 6)
    u = rng.normal(size=(6, plant.n_inputs))
    flag = plant.flat_output(x)
    np.testing.assert_allclose(plant.beta(flag), x, atol=1e-12)
    h = 1e-6
    dx = plant.dynamics(x, u)
    top = (plant.flat_output(x + h * dx)[:, -1] - plant.flat_output(x - h * dx)[:, -1]) / (2 * h)
    np.testing.assert_allclose(plant.alpha(np.concatenate([flag, top[:, None]], 1)), u,
                               atol=2e-7)


def test_curvature_unicycle_averaging_is_not_the_time_average():
    """g1 = diag(1, v): U2 of (11) is (heading change) / (path length), not (1/T) int kappa.
    Checked on one step from a state on a circle: holding U lands the heading on the
    target's to the quadrature's precision."""
    plant = CurvatureUnicycle()
    ref = Circle(radius=10.0, angular_rate=0.5)
    x0 = plant.beta(ref.derivatives(0.0)[:2][None])[0]
    res = simulate(FlatEstimatorPredictor(gains=(25.0, 10.0), estimator="ideal"), ref, x0,
                   0.1, 0.2, plant=plant)
    # on the reference: the target is the reference itself, the heading advances by w T
    np.testing.assert_allclose(res.states[1, 3] - res.states[0, 3], 0.5 * 0.1, rtol=1e-8)
    np.testing.assert_allclose(res.inputs[0, 1], 1 / 10.0, rtol=1e-8)  # curvature 1/R


def test_fallback_when_int_g1_is_singular():
    """Starting at rest, g1 = diag(1, 0) at the start of the steering path: the law still
    returns a finite input, and the run reports the fallback (8) when it is used."""
    plant = CurvatureUnicycle()
    ref = Circle(radius=10.0, angular_rate=0.5)
    x0 = np.array([10.5, 0.0, 0.0, 1.0])
    ctrl = FlatEstimatorPredictor(gains=(25.0, 10.0), max_condition=1.0 + 1e-9)
    res = simulate(ctrl, ref, x0, 0.1, 0.3, plant=plant)
    assert np.all(np.isfinite(res.inputs))
    assert any("fallback (8)" in e for e in res.events)


@pytest.mark.parametrize("name", ["curvature_unicycle", "car"])
def test_measured_orders(name):
    """Local error of R_q is O(h^(q+1)); the SD closed loop is O(T^2) (Proposition 1) and
    CT+Hold about O(T) (its delay). Tolerances: +-0.3 on the orders, [1.7, 2.4] for SD."""
    sc = plant_scenario(name)
    orders = estimator_orders(sc)
    for key, q in zip(("rk1", "rk2", "rk3", "rk4", "rk5"), range(1, 6), strict=True):
        assert orders[key] >= q + 1 - 0.3, (key, orders[key])
    periods = np.asarray(sc.periods)
    sd = closed_loop_errors(sc, "sd")
    ch = closed_loop_errors(sc, "cthold")
    assert 1.7 <= fit_loglog_slope(periods, sd) <= 2.4
    assert 0.7 <= fit_loglog_slope(periods, ch) <= 1.5
    assert np.all(sd < ch)


def test_mu_target_in_state_coordinates(rng):
    """(13): the target is the flag of x^d_{k+1} + mu (x_hat - x^d_k), scalar or matrix,
    computed independently here with the unicycle's closed-form maps."""
    plant = Unicycle()
    x_hat = rng.normal(size=(5, 4)) + np.array([0, 0, 5, 0])
    zd_k, zd_k1 = REF.derivatives(0.3)[:2][None], REF.derivatives(0.33)[:2][None]
    xd_k = plant.flat_to_state(zd_k[:, 0], zd_k[:, 1])
    xd_k1 = plant.flat_to_state(zd_k1[:, 0], zd_k1[:, 1])
    dx = x_hat - xd_k
    dx[:, 3] = np.angle(np.exp(1j * dx[:, 3]))
    mu_m = np.diag([0.5, 0.6, 0.7, 0.8])
    for mu, xt in ((0.5, xd_k1 + 0.5 * dx), (mu_m, xd_k1 + dx @ mu_m.T)):
        got = FlatEstimatorPredictor(mu=mu).target(plant, x_hat, zd_k, zd_k1, np.eye(2))
        z, dz = plant.state_to_flat(xt)
        np.testing.assert_allclose(got, np.stack([z, dz], 1), atol=1e-12)


def test_gain_validation():
    with pytest.raises(ParameterError, match="negative real parts"):
        chain_gains((-1.0, 2.0), 2)
    with pytest.raises(ParameterError, match="3 finite numbers"):
        chain_gains((1.0, 2.0), 3)
    assert gains_from_poles([-5, -5, -5]) == pytest.approx((125.0, 75.0, 15.0))
    with pytest.raises(ParameterError, match="mu must be"):
        FlatEstimatorPredictor(mu=1.5)
    with pytest.raises(ParameterError, match="plant must be one of"):
        get_plant("boat")
    with pytest.raises(ParameterError, match="wheelbase"):
        KinematicCar(wheelbase=0)


def test_cthold_general_equals_closed_form_on_the_unicycle():
    """alpha(flat_output(x), v) is (27) while the speed is positive. (Where (27) drives the
    speed through zero, alpha keeps |z'| as the speed and the two laws part: alpha's
    parametrization has the vehicle turn round instead of reversing.)"""
    from sdtrack.laws import CTHold

    ref = FigureEight(size=20.0, angular_rate=0.4)
    x0 = ref.initial_state((1.0, -0.5))
    closed = simulate(CTHold(), ref, x0, 0.01, 4.0)
    general = simulate(FlatCTHold(), ref, x0, 0.01, 4.0, plant=Unicycle())
    assert closed.states[:, 2].min() > 0
    np.testing.assert_allclose(general.states, closed.states, rtol=1e-9, atol=1e-9)


# ---- python-control ------------------------------------------------------------------------

control = pytest.importorskip("control")
flatsys = pytest.importorskip("control.flatsys")


def _unicycle_flatsys():
    """The unicycle written for python-control, independently of sdtrack."""

    def forward(x, u, params=None):
        c, s = np.cos(x[3]), np.sin(x[3])
        return [np.array([x[0], x[2] * c, u[0] * c - x[2] * u[1] * s]),
                np.array([x[1], x[2] * s, u[0] * s + x[2] * u[1] * c])]

    def reverse(zflag, params=None):
        z1, z2 = zflag
        v = np.hypot(z1[1], z2[1])
        x = np.array([z1[0], z2[0], v, np.arctan2(z2[1], z1[1])])
        u = np.array([(z1[1] * z1[2] + z2[1] * z2[2]) / v,
                      (z1[1] * z2[2] - z2[1] * z1[2]) / v**2])
        return x, u

    def update(t, x, u, params=None):
        return np.array([x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), u[0], u[1]])

    return flatsys.flatsys(forward, reverse, update, inputs=["u1", "u2"],
                           states=["x1", "x2", "x3", "x4"], name="unicycle_ct")


def test_flatsys_plant_is_driven_by_the_sd_law():
    from sdtrack.deploy.interop import FlatsysPlant

    plant = FlatsysPlant(_unicycle_flatsys(), actuated=(2, 3), flat_order=2)
    ref = Circle(radius=20.0, angular_rate=0.5)
    x0 = ref.initial_state((1.0, -1.0))
    theirs = simulate(FlatEstimatorPredictor(gains=(25.0, 10.0), nodes=16), ref, x0, 0.1, 1.0,
                      plant=plant)
    ours = simulate(FlatEstimatorPredictor(gains=(25.0, 10.0), nodes=16), ref, x0, 0.1, 1.0,
                    plant=Unicycle())
    np.testing.assert_allclose(theirs.states, ours.states, rtol=1e-7, atol=1e-7)


def test_export_to_control_matches_the_exact_step():
    from sdtrack.deploy.interop import to_control
    from sdtrack.ir import FLOAT64

    for plant in (Unicycle(), CurvatureUnicycle()):
        sys = to_control(plant)
        assert isinstance(sys, control.NonlinearIOSystem)
        x0 = np.array([1.0, 2.0, 3.0, 0.4])
        u = np.array([0.5, 0.2])
        resp = control.input_output_response(sys, [0.0, 0.3], np.tile(u, (2, 1)).T, x0,
                                             return_states=True,
                                             solve_ivp_kwargs={"rtol": 1e-11, "atol": 1e-11})
        expected = plant.hold_step()(tuple(x0), tuple(u), 0.3)
        np.testing.assert_allclose(resp.states[:, -1], np.broadcast_arrays(*expected), atol=1e-8)
    np.testing.assert_allclose(Unicycle().zoh_step(FLOAT64)(tuple(x0), tuple(u), 0.3),
                               Unicycle().hold_step()(tuple(x0), tuple(u), 0.3))


def test_bring_your_own_plant_example_runs(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from typer.testing import CliRunner

    from sdtrack.cli.main import app

    example = Path(__file__).resolve().parents[1] / "examples" / "my_plant.py"
    out = subprocess.run([sys.executable, str(example)], capture_output=True, text=True,
                         check=True).stdout
    sd, ch = (float(line.split("error")[1].split()[0]) for line in out.splitlines())
    assert sd < ch
    result = CliRunner().invoke(app, ["convergence", "--plant", f"{example}:DraggedUnicycle",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    rows = (tmp_path / "convergence_dragged_unicycle.csv").read_text().splitlines()
    slope = float(next(r for r in rows if "SD (rk4)" in r).split(",")[-1])
    assert 1.8 <= slope <= 2.2
    bad = CliRunner().invoke(app, ["convergence", "--plant", "nope.py:X"])
    assert bad.exit_code == 2 and "cannot load it" in bad.output


# ---- the general laws with externs in the one loop --------------------------------------


class _QuadratureUnicycle(Unicycle):
    """The unicycle without the closed-form shortcut: (11) by the adaptive quadrature (an
    extern), which (32) checks."""

    identity_input_gain = False


def _sd_oracle_law(ref, period, k1=14.0, k2=100.0):
    """The SD law (29)-(32) as a board runs it, for the event-driven oracle: at each run the
    estimate from the sample and input of its last run (RK4, tests/independent.py), then
    (30)-(32); independent of sdtrack."""
    from independent import rk4, sd_control

    mem = {}

    def law(y, k, s_k, last):
        d = ref.derivatives(np.array([k * period, (k + 1) * period]))
        x_hat = y if k == 0 else rk4(mem["y"], mem["u"], period)
        u = sd_control(x_hat, d[0], d[1], period, k1, k2)
        mem["y"], mem["u"] = np.array(y, float), u
        return u

    return law


def _faults(n, period, seed):
    """Jitter +-20 %, computation 10-50 % of T, four overruns, lost samples and actuator
    messages (the trace of tests/test_timing.py's loop-against-oracle test)."""
    rng = np.random.default_rng(seed)
    times = np.arange(n + 1) * period + rng.uniform(-0.2, 0.2, n + 1) * period
    times[0] = 0.0
    comp = rng.uniform(0.1, 0.5, n + 1) * period
    comp[[5, 12, 20, 27]] = np.array([1.3, 2.5, 1.05, 3.2]) * period
    lost_s = np.zeros(n + 1, bool)
    lost_s[[7, 8, 15, 30]] = True
    lost_a = np.zeros(n + 1, bool)
    lost_a[[10, 13, 22, 33]] = True
    return times, comp, lost_s, lost_a


@pytest.mark.parametrize("policy", ["skip", "hold", "abort"])
def test_general_sd_law_with_externs_under_faults_matches_the_event_oracle(policy):
    """The adaptive general SD law (its averaging step an extern) gains the loop's timing
    faults: under jitter, overruns, lost samples and actuator messages its grid states and
    its states at the sample instants agree with the independent event-driven simulation
    (DOP853 between every event, (30)-(32) as the law; tests/independent_timing.py), and the
    faults change the run. Tolerance: (11) by the quadrature is (32) to its rtol 1e-12
    (test_averaging.py) and DOP853 runs at rtol 1e-12, so through 40 steps of the loop's
    sensitivity a few 1e-12 of the ~2 m states; measured 5e-15 (3 traces x 3 policies);
    1e-10 leaves a margin for the accumulated 1e-12 steps."""
    from independent_timing import simulate_timed

    from sdtrack.run.timing import Timing, TimingTrace

    n, period = 40, 0.01
    ref = Sinusoid(amplitude=(2.0, 0.0), frequency=(1.0, 0.0), velocity=(0.0, 1.0))
    x0 = ref.initial_state((0.3, -0.2))
    plant = _QuadratureUnicycle()
    law = FlatEstimatorPredictor()
    assert law.traced(plant) is None  # the law with its extern runs
    times, comp, lost_s, lost_a = _faults(n, period, 1)
    timing = Timing(trace=TimingTrace(times, comp, lost_s, lost_a), overrun_policy=policy)
    ours = simulate(law, ref, x0, period, n * period, plant=plant, timing=timing)
    grid, at_samples = simulate_timed(_sd_oracle_law(ref, period), ref, x0, period, n, times,
                                      comp, lost_s, lost_a, policy)
    np.testing.assert_allclose(ours.states, grid, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.sample_states, at_samples, rtol=1e-10, atol=1e-10)
    nominal = simulate(law, ref, x0, period, n * period, plant=plant)
    assert np.max(np.abs(ours.states - nominal.states)) > 1e-3
    assert ours.counters["quadrature_unconverged"] == 0


def test_general_cthold_with_externs_under_faults_matches_the_event_oracle():
    """The general CT+Hold on numpy flatness maps (an extern) with d = 0 under the same
    faults: the event oracle with (27) at each release (CT+Hold's own oracle law); the
    tolerance as for the SD law (measured 2e-15)."""
    from independent_timing import cthold0, simulate_timed

    from sdtrack.laws.flat_externs import ArrayMapsCTHold
    from sdtrack.run.timing import Timing, TimingTrace

    n, period = 40, 0.01
    ref = Sinusoid(amplitude=(2.0, 0.0), frequency=(1.0, 0.0), velocity=(0.0, 1.0))
    x0 = ref.initial_state((0.3, -0.2))
    law = FlatCTHold(delay=0).with_externs(Unicycle())
    assert isinstance(law, ArrayMapsCTHold)
    times, comp, lost_s, lost_a = _faults(n, period, 2)
    timing = Timing(trace=TimingTrace(times, comp, lost_s, lost_a), overrun_policy="skip")
    ours = simulate(law, ref, x0, period, n * period, timing=timing)
    grid, at_samples = simulate_timed(cthold0(ref, period=period), ref, x0, period, n, times,
                                      comp, lost_s, lost_a, "skip")
    np.testing.assert_allclose(ours.states, grid, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ours.sample_states, at_samples, rtol=1e-10, atol=1e-10)


def test_general_law_with_externs_runs_metrics_only_and_per_loop_counters():
    """A metrics-only run (what sweeps use) gives the full run's metrics (the RMS summed in
    another order: 1e-12 relative), and the counters of (8) and (11) are per loop: of two
    loops, the one starting at rest (int g1 = diag(T, int v) with int v small: condition
    above 6) counts the fallback and an unconverged quadrature, the moving one (condition
    int v / T = 5 at its speed of 5 m/s) neither, alone or in the batch."""
    plant = CurvatureUnicycle()
    ref = Circle(radius=10.0, angular_rate=0.5)
    moving = plant.beta(ref.derivatives(0.0)[:2][None])[0] + [0.3, 0.0, 0.0, 0.0]
    rest = np.array([10.5, 0.0, 0.0, 1.0])
    law = FlatEstimatorPredictor(gains=(25.0, 10.0), max_condition=6.0)
    x0 = np.stack([moving, rest])
    full = simulate(law, ref, x0, 0.1, 2.0, plant=plant)
    metrics = simulate(law, ref, x0, 0.1, 2.0, plant=plant, keep="metrics")
    for name, value in full.metrics().items():
        np.testing.assert_allclose(metrics.values[name], value, rtol=1e-12, err_msg=name)
    for name in ("averaging_fallback", "quadrature_unconverged"):
        counts = full.counters[name]
        assert counts[0] == 0 and counts[1] > 0, name
        np.testing.assert_array_equal(metrics.counters[name], counts)
    alone = simulate(law, ref, rest, 0.1, 2.0, plant=plant)
    for name in ("averaging_fallback", "quadrature_unconverged"):
        assert alone.counters[name] == full.counters[name][1]
    np.testing.assert_array_equal(alone.states, full.states[1])
    assert any("fallback (8) used" in e for e in full.events)


def test_the_general_law_with_externs_is_refused_c_and_fixed_point_with_one_message():
    from sdtrack.experiments.paper import shipped_type_table
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.ir.externs import get, no_c_form

    plant = CurvatureUnicycle()
    ref = Circle(radius=10.0, angular_rate=0.5)
    x0 = plant.beta(ref.derivatives(0.0)[:2][None])[0]
    law = FlatEstimatorPredictor(gains=(25.0, 10.0))
    machine = law.state_machine(plant)
    message = no_c_form(get(machine.averaging.name))
    assert "FlatEstimatorPredictor(nodes=N)" in message
    with pytest.raises(ParameterError, match=re.escape(message)):
        simulate(law, ref, x0, 0.1, 0.5, plant=plant, engine="c")
    with pytest.raises(ParameterError, match=r"fixed point needs the traced law: .*give nodes=N"):
        simulate(law, ref, x0, 0.1, 0.5, plant=plant,
                 arithmetic=FixedPoint(shipped_type_table("sd")))
    with pytest.raises(ParameterError, match="was built for the plant"):
        simulate(machine, ref, x0, 0.1, 0.5, plant=KinematicCar())


def test_general_law_with_externs_predicts_lost_samples():
    """lost_samples='predict' runs with the extern form too (the traced state machine of
    the SD law around the extern): noise-free, with the exact estimator (the plant's own hold
    step) the prediction is the state itself, so 20 % lost samples change nothing (to
    rounding: 1e-9), while the law reading the stale sample as new tracks worse."""
    from sdtrack.run.timing import Timing

    plant = CurvatureUnicycle()
    ref = Circle(radius=10.0, angular_rate=0.5)
    x0 = plant.beta(ref.derivatives(0.0)[:2][None])[0] + [0.3, -0.2, 0.0, 0.0]
    lossy = Timing(sample_loss=0.2, seed=5)
    nominal = simulate(FlatEstimatorPredictor(gains=(25.0, 10.0), estimator="exact"), ref, x0,
                       0.05, 3.0, plant=plant)
    pred = simulate(FlatEstimatorPredictor(gains=(25.0, 10.0), estimator="exact",
                                           lost_samples="predict"), ref, x0, 0.05, 3.0,
                    plant=plant, timing=lossy)
    np.testing.assert_allclose(pred.states, nominal.states, rtol=1e-9, atol=1e-9)
    stale = simulate(FlatEstimatorPredictor(gains=(25.0, 10.0), estimator="exact"), ref, x0,
                     0.05, 3.0, plant=plant, timing=lossy)
    assert np.max(np.abs(stale.states - nominal.states)) > 1e-3
