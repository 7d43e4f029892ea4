"""The multistep predictive SD law (P1) and its yardstick, the optimal ZOH bound (issue 12).

Tolerances: the Jacobian is checked against central differences (truncation ~h^2 ~ 1e-12
relative, rounding ~1e-16/h ~ 1e-10: 1e-6 is a wide margin); the exact ZOH step against the
plant's own (an independent implementation: the same function to rounding, 1e-12); the
tracking targets are the issue's numbers.
"""

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.engine import c_predictive as pk
from sdtrack.errors import ParameterError
from sdtrack.experiments.bound import BoundNotConverged, optimal_bound
from sdtrack.ir import FLOAT64
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD, check_speed_bound
from sdtrack.laws.steering import SteeringSD
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Circle, Sinusoid
from sdtrack.run.simulate import simulate

pytestmark = pytest.mark.skipif(
    not __import__("sdtrack.engine.c_build", fromlist=["available"]).available(),
    reason="the predictive law's solver runs compiled C only (no C compiler here)")
runner = CliRunner()
PAPER = Sinusoid(amplitude=(50.0, 0.0), frequency=(2.0, 0.0), velocity=(0.0, 1.0))
X0 = PAPER.initial_state((10.0, 2.0))
T, T_END = 0.03, 3.99


def _err(res):
    return float(res.metrics()["max_error_after_2s_m"])


def test_zoh_step_is_the_plants():
    step = Unicycle().zoh_step(FLOAT64)
    x = np.array([1.0, -2.0, 7.0, 0.3])
    for a, w in [(0.0, 0.0), (5.0, 1e-9), (-40.0, 3.0), (100.0, 33.4), (9.0, -200.0)]:
        want = np.array(step(tuple(x), (a, w), T))
        assert np.allclose(pk.zoh_state(x, a, w, T), want, rtol=1e-12, atol=1e-12)


def test_jacobian_against_central_differences():
    rng = np.random.default_rng(3)
    h_, m = 4, 4
    x = np.array([1.0, 2.0, 3.0, 0.4])
    u = rng.normal(size=2 * h_) * np.tile([50.0, 20.0], h_)
    zref = rng.normal(size=h_ * m + 2) + 1j * rng.normal(size=h_ * m + 2)
    zvel = rng.normal(size=h_ + 2) + 1j * rng.normal(size=h_ + 2)
    rows = 2 * m * h_ + 2
    r, jac = np.empty(rows), np.empty((rows, 2 * h_))
    pk.residuals(x, u, zref, zvel, 0, T, m, h_, 0.7, r, jac, True)
    num = np.empty_like(jac)
    rp, rm, scratch = np.empty(rows), np.empty(rows), np.empty((1, 1))
    for j in range(2 * h_):
        h = 1e-6 * max(1.0, abs(u[j]))
        up, um = u.copy(), u.copy()
        up[j] += h
        um[j] -= h
        pk.residuals(x, up, zref, zvel, 0, T, m, h_, 0.7, rp, scratch, False)
        pk.residuals(x, um, zref, zvel, 0, T, m, h_, 0.7, rm, scratch, False)
        num[:, j] = (rp - rm) / (2 * h)
    assert np.max(np.abs(jac - num)) <= 1e-6 * np.max(np.abs(jac))


def test_preview_rows_are_the_reference_over_the_horizon():
    """Row k of the preview is z_d(t_k + j T / M), j = 0 ... H M, then z_d'(t_k + i T),
    i = 0 ... H, as (x, y) pairs: checked against the reference's own derivatives at those
    instants, one instant at a time (an independent evaluation, to 1e-12 of its values)."""
    law = PredictiveSD(3, points=2)
    n = 7
    rows = law.preview_rows([PAPER], n, T)
    assert rows.shape == (1, n + 1, law.preview_width) == (1, 8, 2 * 7 + 2 * 4)
    for k in (0, 4, n):
        zr = [PAPER.derivatives(np.array([k * T + j * T / 2]))[0, 0] for j in range(7)]
        zv = [PAPER.derivatives(np.array([(k + i) * T]))[0, 1] for i in range(4)]
        np.testing.assert_allclose(rows[0, k], np.concatenate([*zr, *zv]), rtol=1e-12,
                                   atol=1e-12)


def test_the_law_pickles_after_it_is_traced():
    """A law whose solver extern was built (its structure read, as a trace does) still
    pickles, and the copy runs to the same bits (a sweep's workers may receive laws)."""
    import pickle

    law = PredictiveSD(3)
    assert law.structure  # builds and registers its extern
    copy = pickle.loads(pickle.dumps(law))
    np.testing.assert_array_equal(simulate(copy, PAPER, X0, T, 0.3).states,
                                  simulate(law, PAPER, X0, T, 0.3).states)


def test_law_is_causal():
    """U_k depends on y_{k-1}, never on y_k (estimator (29)): noise on the sample y_k
    changes U_{k+1} onward, not U_k."""
    law = PredictiveSD(5)
    n = round(1.2 / T)
    noise = np.zeros((n + 1, 4))
    base = simulate(law, PAPER, X0, T, n * T, measurement_noise=noise)
    k = 20
    noise[k, 0] = 0.05
    hit = simulate(law, PAPER, X0, T, n * T, measurement_noise=noise)
    assert np.array_equal(base.inputs[:k + 1], hit.inputs[:k + 1])
    assert not np.array_equal(base.inputs[k + 1], hit.inputs[k + 1])


def test_each_loop_is_the_same_alone_or_in_any_batch():
    """With noise, binding limits, several horizons and per-loop references, a loop's states
    and inputs are the same bits alone, in a batch and in threaded slices of it: the loops
    share nothing (the C loop keeps every work array per loop)."""
    from sdtrack.engine import c_build

    rng = np.random.default_rng(11)
    ref = Sinusoid.paper()
    x0 = ref.initial_state(rng.uniform(-10, 10, (5, 2)))
    noise = 1e-3 * rng.standard_normal((5, 134, 4))
    for law, lim in ((PredictiveSD(10), None),
                     (PredictiveSD(4, limits=(400.0, 60.0), v_min=0.5), (300.0, 50.0))):
        kw = dict(measurement_noise=noise, input_limits=lim)
        batch = simulate(law, ref, x0, 0.03, 3.99, **kw)
        for b in (0, 3):
            one = simulate(law, ref, x0[b], 0.03, 3.99, measurement_noise=noise[b],
                           input_limits=lim)
            assert np.array_equal(one.states, batch.states[b])
            assert np.array_equal(one.inputs, batch.inputs[b])
    refs = [Sinusoid.paper(), Circle(radius=20.0, angular_rate=0.5)]
    x0 = np.stack([r.initial_state((1.0, -1.0)) for r in refs])
    a = simulate(PredictiveSD(5), refs, x0, 0.03, 1.5)
    old = c_build.PARALLEL_FROM
    try:
        c_build.PARALLEL_FROM = 1  # threaded slices
        b = simulate(PredictiveSD(5), refs, x0, 0.03, 1.5)
    finally:
        c_build.PARALLEL_FROM = old
    assert np.array_equal(a.states, b.states)
    assert not np.array_equal(a.states[0], a.states[1])  # the references did reach the loops


def test_pass_limit_is_reported_and_the_plan_stays_feasible():
    """The QP's pass limit is a budget: with the default no paper run reaches it, without
    limits or under any pair (no event); with qp_passes = 1 under (200, 40) many
    subproblems stop there, simulate() says so in the events, and the inputs still keep the
    limits and the speed floor (each stopped step is feasible). A metrics-only run counts
    the same stops."""
    for pair in (None, (400.0, 60.0), (200.0, 40.0), (400.0, 30.0)):
        res = simulate(PredictiveSD(10, limits=pair, v_min=pair and 0.5), PAPER, X0, T, T_END)
        assert not res.events
    lim = (200.0, 40.0)
    law = PredictiveSD(10, limits=lim, v_min=0.5, qp_passes=1)
    runs = [simulate(law, PAPER, X0, T, T_END)]
    for r in runs:
        msg = [e for e in r.events if "stopped at its limit of 1 pass in" in e]
        assert len(msg) == 1 and f"in {int(r.counters['qp_capped'])} subproblems" in msg[0]
        assert int(r.counters["qp_capped"]) > 100  # many: the cap binds
        assert np.all(np.abs(r.inputs) <= np.asarray(lim) * (1 + 1e-12))
        assert r.states[:, 2].min() >= 0.5 - 1e-9
    m = simulate(law, PAPER, X0, T, T_END, keep="metrics")
    assert m.events == runs[0].events and m.counters == runs[0].counters


def _qp_instance(rng, horizon):
    """A random subproblem of (P1)'s shape: A = J'J (damped) of a random J, bounds around
    d = 0 (some at 0: inputs on their limits; some infinite), floor slacks >= 0 (some at 0,
    and every one infinite in a fifth of the instances: no speed floor)."""
    n = 2 * horizon
    jac = rng.standard_normal((3 * n, n)) * rng.uniform(0.1, 10.0, n)
    a = jac.T @ jac
    a[np.diag_indices(n)] = a.diagonal() * (1 + 1e-3) + 1e-9
    g = rng.standard_normal(n) * rng.uniform(0.1, 100.0)
    lo = -rng.uniform(0.0, 2.0, n) * (rng.uniform(size=n) > 0.2)
    hi = rng.uniform(0.0, 2.0, n) * (rng.uniform(size=n) > 0.2)
    lo[rng.uniform(size=n) < 0.1] = -math.inf
    hi[rng.uniform(size=n) < 0.1] = math.inf
    slack = rng.uniform(0.0, 0.05, horizon) * (rng.uniform(size=horizon) > 0.3)
    if rng.uniform() < 0.2:
        slack[:] = math.inf
    return a, g, lo, hi, slack


def _qp(a, g, lo, hi, slack, period):
    return pk.qp_step(a, g, lo, hi, slack, period, 4 * g.size + 4)


def test_qp_step_counts_its_passes_and_stops_feasible_at_its_cap():
    """The pass count is the law's qp_capped counter: on random instances that take p > 1
    passes to solve, a cap of c < p stops after exactly c passes, reported as -c (the
    active-set method adds or drops one constraint per pass), and the step it returns is
    still feasible; a cap of p returns +p and the same step as no cap."""
    rng = np.random.default_rng(21)
    period, seen = 0.03, 0
    for trial in range(200):
        horizon = (2, 3, 5, 8)[trial % 4]
        a, g, lo, hi, slack = _qp_instance(rng, horizon)
        n = g.size
        d, passes = _qp(a, g, lo, hi, slack, period)
        if passes < 3:
            continue
        seen += 1
        cap = int(rng.integers(1, passes))
        dc, pc = pk.qp_step(a, g, lo, hi, slack, period, cap)
        assert pc == -cap
        floors = np.zeros((horizon, n))
        floors[:, 0::2] = period * np.tril(np.ones((horizon, horizon)))
        finite = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)], [0.0]])
        tol = 1e-12 * (1 + np.abs(finite).max())
        assert np.all(dc >= lo - tol) and np.all(dc <= hi + tol)
        assert np.all(floors @ dc + slack >= -tol)
        de, pe = pk.qp_step(a, g, lo, hi, slack, period, passes)
        assert pe == passes and np.array_equal(de, d)
    assert seen >= 20  # enough instances needed several passes


def test_qp_step_solves_the_subproblem():
    """The law's Gauss-Newton subproblem (box limits and the cumulative speed floors) is
    solved, not approximated: on random strictly convex instances the active-set result is
    feasible, satisfies the KKT conditions with multipliers found independently (scipy's
    NNLS on the constraints active at it: residual <= 1e-7 of the gradient's scale; for a
    convex problem that certifies the optimum), and its cost is no higher than SLSQP's (run
    with ftol 1e-14), to 1e-12 relative, less what SLSQP gains to first order by ending
    slightly outside."""
    from scipy.optimize import minimize, nnls

    rng = np.random.default_rng(3)
    period = 0.03
    for trial in range(120):
        horizon = (1, 2, 3, 5, 8, 10)[trial % 6]
        a, g, lo, hi, slack = _qp_instance(rng, horizon)
        n = 2 * horizon
        d, passes = _qp(a, g, lo, hi, slack, period)
        assert 0 < passes < 4 * n + 4  # stopped at a solution, not at the cap
        floors = period * np.tril(np.ones((horizon, horizon)))  # rows on d[0::2]
        c = np.zeros((horizon, n))
        c[:, 0::2] = floors
        finite = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)], [0.0]])
        scale = 1e-12 * (1 + np.abs(finite).max())
        assert np.all(d >= lo - scale) and np.all(d <= hi + scale)
        assert np.all(c @ d + slack >= -scale)
        # KKT: grad = sum of the active constraints' normals times multipliers >= 0
        grad = a @ d + g
        normals = [np.eye(n)[i] for i in range(n) if d[i] <= lo[i] + scale]
        normals += [-np.eye(n)[i] for i in range(n) if d[i] >= hi[i] - scale]
        normals += [c[j] for j in range(horizon) if c[j] @ d + slack[j] <= period * scale]
        if normals:
            _, res = nnls(np.array(normals).T, grad)
        else:
            res = np.linalg.norm(grad)
        assert res <= 1e-7 * (np.abs(g).max() + np.abs(a).max() * np.abs(d).max())

        def cost(v, a=a, g=g):
            return 0.5 * v @ a @ v + g @ v

        ref = minimize(cost, np.zeros(n), jac=lambda v, a=a, g=g: a @ v + g, method="SLSQP",
                       bounds=list(zip(lo, hi, strict=True)),
                       constraints=[{"type": "ineq", "fun": lambda v, c=c, s=slack: c @ v + s,
                                     "jac": lambda v, c=c: c}],
                       options={"ftol": 1e-14, "maxiter": 1000})
        # SLSQP ends no lower, but for what it gains by ending a little outside (first order:
        # the gradient times the largest violation, in input units)
        x = ref.x
        viol = max(0.0, (lo - x).max(), (x - hi).max(), (-(c @ x + slack)).max() / period)
        allowance = np.abs(a @ x + g).sum() * viol
        assert cost(d) <= cost(x) + allowance + 1e-12 * abs(cost(x))


def test_tracks_without_limits_within_the_target():
    """Issue 12: <= 0.015 m at T = 30 ms without limits (the paper's law: 0.067 m)."""
    assert _err(simulate(PredictiveSD(10), PAPER, X0, T, T_END)) <= 0.015
    assert _err(simulate(EstimatorPredictor(), PAPER, X0, T, T_END)) > 0.05


def test_plans_within_the_limits_and_v_min():
    """|u| <= (400, 60), V >= 0.5: <= 0.02 m (the saturated SD law: 0.42 m); the applied
    inputs never reach the actuator's clip and the speed never falls below v_min."""
    lim = (400.0, 60.0)
    law = PredictiveSD(10, limits=lim, v_min=0.5)
    res = simulate(law, PAPER, X0, T, T_END)  # no actuator clip: the plan itself is feasible
    assert _err(res) <= 0.02
    assert np.all(np.abs(res.inputs) <= np.asarray(lim) * (1 + 1e-12))
    assert res.states[..., 2].min() >= 0.5 - 1e-9
    sd = simulate(EstimatorPredictor(), PAPER, X0, T, T_END, input_limits=lim)
    assert _err(sd) > 0.3


@pytest.mark.parametrize("lim", [(400.0, 60.0), (200.0, 40.0), (400.0, 30.0)])
def test_within_ten_percent_of_the_bound(lim):
    """Under each limit pair with V >= 0.5 the law is within 10 % of the best ZOH sequence
    found with full preview (the shipped bound, src/sdtrack/data/paper_bounds.toml, from
    benchmarks/bench_predictive.py: a least-squares fit of the whole input sequence, a
    different method on a different problem). Under (200, 40) and (400, 30) that bound lies
    above 2 cm; the saturated SD law gives 0.42-1.11 m."""
    from sdtrack.experiments.predictive import limits_label, shipped_bounds

    bound = shipped_bounds()[limits_label(lim)]
    res = simulate(PredictiveSD(10, limits=lim, v_min=0.5), PAPER, X0, T, T_END,
                   input_limits=lim)
    sd = simulate(EstimatorPredictor(), PAPER, X0, T, T_END, input_limits=lim)
    assert _err(res) <= 1.1 * bound < 0.4 < _err(sd)
    assert res.states[..., 2].min() >= 0.5 - 1e-9


def test_monte_carlo_percentile():
    """Initial errors in a 10 m disk, |u| <= (400, 60), V >= 0.5: 99th percentile <= 0.05 m
    (300 draws here; the benchmark runs 10 000)."""
    rng = np.random.default_rng(5)
    r = 10 * np.sqrt(rng.uniform(size=300))
    a = rng.uniform(-math.pi, math.pi, 300)
    x0 = np.stack([PAPER.initial_state(e) for e in np.stack([r * np.cos(a), r * np.sin(a)], 1)])
    res = simulate(PredictiveSD(10, limits=(400, 60), v_min=0.5), PAPER, x0, T, T_END,
                   input_limits=(400, 60), keep="metrics")
    e = res.values["max_error_after_2s_m"]
    assert np.percentile(e, 99) <= 0.05
    assert not res.events  # no subproblem stopped at the QP's pass limit
    assert np.all(res.values["min_speed"] >= 0.5 - 1e-9)
    assert np.all(res.values["max_abs_u2"] <= 60.0 * (1 + 1e-12))


# ---- the bound -----------------------------------------------------------------------------

CIRCLE = Circle(radius=20.0, angular_rate=0.5)


def test_bound_of_an_exactly_trackable_reference_is_zero():
    """A circle is a ZOH trajectory (constant speed, constant turn rate): from its own state
    the optimum is 0 m, whatever the start."""
    x0 = CIRCLE.initial_state((0.0, 0.0))
    u0 = np.zeros((40, 2))
    b = optimal_bound(CIRCLE, x0, T, 40 * T, starts=[u0, u0 + np.array([3.0, -0.2])],
                      steady_state_from=0.6)
    assert b.error <= 1e-8
    assert all(s["converged"] and s["error"] <= 1e-8 for s in b.starts)


def _window_error(res, ref, ss, points=4):
    """A law's max error over ``points`` per period of the window ``t >= ss`` (the plant's
    own dense output: independent of the bound's code)."""
    taus = np.arange(1, points + 1) * (res.period / points)
    x = Unicycle().intersample(res.states[:-1], res.inputs, taus)  # (N, M, 4)
    t = res.times[:-1, None] + taus[None, :]
    z = ref.derivatives(t.ravel())[:, 0, :].reshape(*t.shape, 2)
    e = np.hypot(x[..., 0] - z[..., 0], x[..., 1] - z[..., 1])
    return float(np.max(e[t >= ss - 1e-9]))


@pytest.mark.parametrize("objective", ["ls", "max"])
def test_bound_is_below_every_law(objective):
    """The yardstick is no worse than the laws it starts from (their inputs are feasible
    sequences) on its own objective: the max error over the window's points for "max", the
    sum of squares for "ls" (whose sample metric is then no worse than the saturated SD
    law's); it keeps the limits and converges from each start."""
    ref = PAPER
    x0 = ref.initial_state((1.0, 0.5))
    lim = (400.0, 60.0)
    t_end, ss = 0.75, 0.6
    sd = simulate(EstimatorPredictor(estimator="exact"), ref, x0, T, t_end, input_limits=lim)
    pred = simulate(PredictiveSD(5, limits=lim, v_min=0.5), ref, x0, T, t_end)
    b = optimal_bound(ref, x0, T, t_end, limits=lim, v_min=0.5, objective=objective,
                      starts=[sd.inputs, pred.inputs], steady_state_from=ss)
    if objective == "max":
        assert b.intersample_error <= min(_window_error(r, ref, ss) for r in (sd, pred)) * (
            1 + 1e-9)
    else:
        assert b.error <= float(sd.metrics(ss)["max_error_after_2s_m"])
    assert b.min_speed >= 0.5 - 1e-9 and b.max_abs_u[1] <= 60 * (1 + 1e-12)
    assert all(s["converged"] for s in b.starts)


def test_bound_not_converged_is_no_number():
    x0 = PAPER.initial_state((1.0, 0.5))
    with pytest.raises(BoundNotConverged, match="did not converge"):
        optimal_bound(PAPER, x0, T, 1.2, limits=(400, 60), v_min=0.5, max_nfev=1,
                      starts=[np.zeros((40, 2))], steady_state_from=0.6)


# ---- bad input: refused before any work, naming the parameter --------------------------------

def test_horizon_refusals():
    with pytest.raises(ParameterError, match=r"horizon must be an integer in \[1, 64\]"):
        PredictiveSD(0)
    with pytest.raises(ParameterError, match="horizon H = 10 is longer than the run's 5"):
        simulate(PredictiveSD(10), PAPER, X0, T, 5 * T)
    for bad in (0, 10_001, 2.5, True):
        with pytest.raises(ParameterError, match=r"qp_passes must be an integer in \[1, 10000\]"):
            PredictiveSD(10, qp_passes=bad)


@pytest.mark.parametrize("lim", [(0.0, 60.0), (400.0, -1.0), (float("nan"), 1.0)])
def test_limits_must_be_positive(lim):
    with pytest.raises(ParameterError, match=r"limits\.u[12] must be > 0"):
        PredictiveSD(5, limits=lim)


def test_v_min_above_the_reference_speed_refused():
    # the paper's reference slows to 1 m/s at its turns
    with pytest.raises(ParameterError, match=r"v_min = 1\.5 m/s is not below the reference's "
                                             r"speed 1 m/s"):
        check_speed_bound(PAPER, 1.5, T_END)
    check_speed_bound(PAPER, 0.5, T_END)


def test_infeasible_start_refused():
    x0 = X0.copy()
    x0[2] = 0.2
    with pytest.raises(ParameterError, match=r"infeasible start: x\(0\) has speed 0.2 m/s "
                                             r"below v_min = 0\.5"):
        simulate(PredictiveSD(5, v_min=0.5), PAPER, x0, T, T_END)
    with pytest.raises(ParameterError, match="infeasible start"):
        optimal_bound(PAPER, x0, T, T_END, v_min=0.5)


def _scenario(tmp_path, body):
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\nperiod = 0.03\nt_end = 0.75\nsteady_state_from = 0.6\n' + body)
    return p


@pytest.mark.parametrize("body, message", [
    ('[controller]\nkind = "predictive"\nhorizon = 0\n', "controller.horizon"),
    ('[controller]\nkind = "predictive"\nhorizon = 40\n', "horizon H = 40 is longer"),
    ('[controller]\nkind = "predictive"\nqp_passes = 0\n', "controller.qp_passes"),
    ('[controller]\nkind = "predictive"\n[limits]\nu1 = 0.0\n', "limits.u1"),
    ('[controller]\nkind = "predictive"\n[limits]\nv_min = 150.0\n',
     "v_min = 150 m/s is not below"),
    ('initial_state = [0.0, 0.0, 0.1, 0.0]\n[controller]\nkind = "predictive"\n[limits]\n'
     'v_min = 0.5\n', "infeasible start"),
    ('[limits]\nv_min = 0.5\n', "kept by kind = 'predictive' or 'sd_steer' only"),
    ('arithmetic = "fixed"\nword_length = 16\n[controller]\nkind = "predictive"\n',
     "does not support bit-true fixed point"),
])
def test_scenario_refusals_exit_2(tmp_path, body, message):
    res = runner.invoke(app, ["simulate", str(_scenario(tmp_path, body)), "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_bound_cli_reports_non_convergence_as_such(tmp_path, monkeypatch):
    import sdtrack.experiments.bound as bound

    real = bound.optimal_bound
    monkeypatch.setattr(bound, "optimal_bound", lambda *a, **k: real(*a, **{**k, "max_nfev": 1}))
    sc = _scenario(tmp_path, '[controller]\nkind = "predictive"\n[limits]\nu1 = 400.0\n'
                             'u2 = 60.0\nv_min = 0.5\n')
    res = runner.invoke(app, ["bound", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "did not converge" in res.output
    assert not (tmp_path / "o").exists()
    bad = runner.invoke(app, ["bound", str(sc), "--objective", "minmax"])
    assert bad.exit_code == 2 and "--objective must be one of" in bad.output


def _csv_rows(path):
    lines = path.read_text().splitlines()
    head = lines[0].split(",")
    return [dict(zip(head, line.split(","), strict=True)) for line in lines[1:]]


def test_bound_cli_rows_carry_the_ratio(tmp_path, monkeypatch):
    """`sdtrack bound` rows carry error / bound; the bound is recorded, so a later
    `sdtrack simulate` of the same problem (any law) gains the same columns, and a different
    problem (another period) does not."""
    from sdtrack.engine import cache

    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "cache"))
    body = ('initial_error = [1.0, 0.5]\n[limits]\nu1 = 400.0\nu2 = 60.0\nv_min = 0.5\n'
            '[controller]\nkind = "{kind}"\n')
    sc = _scenario(tmp_path, body.format(kind="predictive") + "horizon = 5\n")
    res = runner.invoke(app, ["bound", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    rows = _csv_rows(tmp_path / "o" / "s.bound.csv")
    for row in rows:
        assert math.isclose(float(row["bound_ratio"]),
                            float(row["max_error_after_2s_m"]) / float(row["bound_m"]),
                            rel_tol=1e-12)
    steer = _scenario(tmp_path, body.format(kind="sd_steer"))
    res = runner.invoke(app, ["simulate", str(steer), "--out", str(tmp_path / "s")])
    assert res.exit_code == 0, res.output
    (row,) = _csv_rows(tmp_path / "s" / "s.metrics.csv")
    assert float(row["bound_m"]) == float(rows[0]["bound_m"]) and row["bound_objective"] == "ls"
    assert math.isclose(float(row["bound_ratio"]),
                        float(row["max_error_after_2s_m"]) / float(row["bound_m"]),
                        rel_tol=1e-12)
    other = tmp_path / "t.toml"
    other.write_text(steer.read_text().replace("period = 0.03", "period = 0.025"))
    res = runner.invoke(app, ["simulate", str(other), "--out", str(tmp_path / "t")])
    assert res.exit_code == 0, res.output
    assert "bound_m" not in _csv_rows(tmp_path / "t" / "s.metrics.csv")[0]


def test_recorded_bounds_reach_the_reproduce_table(tmp_path, monkeypatch):
    """A bound recorded for t_end = 3.99 (a scenario, the benchmark) is found for the
    table's horizon 133 * 0.03 = 3.9899999999999998: the key counts periods."""
    from sdtrack.engine import cache
    from sdtrack.experiments import bound_store
    from sdtrack.experiments import predictive as ex

    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    lim, higher = ex.LIMIT_SETS[1], ex.LIMIT_SETS[2]
    shipped = ex.shipped_bounds()
    assert set(shipped) == {ex.limits_label(v) for v in ex.LIMIT_SETS}
    assert ex.recorded_bounds() == shipped  # a machine that never ran a bound
    for limits, value in ((lim, 0.0123), (higher, 1.0)):
        bound_store.record(bound_store.problem_key(PAPER, X0, 0.03, 3.99, limits, ex.V_MIN,
                                                   2.0, "ls", 4), value, "ls", "ok")
    got = ex.recorded_bounds()
    assert got[ex.limits_label(lim)] == 0.0123  # lower than the shipped one: it replaces it
    assert got[ex.limits_label(higher)] == shipped[ex.limits_label(higher)]  # higher: not


def test_shipped_bound_is_what_the_bound_finds():
    """The shipped bound of the problem without limits is what optimal_bound finds from the
    SD law's inputs here (a few seconds), to 1e-6 relative (the optimizer's ftol)."""
    from sdtrack.experiments import predictive as ex

    start = simulate(EstimatorPredictor(estimator="exact"), PAPER, X0, 0.03, 3.99).inputs
    b = optimal_bound(PAPER, X0, 0.03, 3.99, objective="ls", starts=[start], max_nfev=500)
    np.testing.assert_allclose(b.error, ex.shipped_bounds()[ex.limits_label(None)],
                               rtol=1e-6)


def test_bound_store_keeps_the_best_bound_found(tmp_path, monkeypatch):
    from sdtrack.engine import cache
    from sdtrack.experiments import bound_store

    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    args = (PAPER, X0, T, T_END, (400.0, 60.0), 0.5, 2.0)
    key = bound_store.problem_key(*args, "max", 4)
    bound_store.record(key, 0.02, "max", "ok")
    bound_store.record(key, 0.03, "max", "ok")  # a worse local optimum: not kept
    assert bound_store.lookup(*args) == {"bound_objective": "max", "bound_m": 0.02}
    bound_store.record(key, 0.015, "max", "ok")
    assert bound_store.lookup(*args)["bound_m"] == 0.015
    assert bound_store.lookup(PAPER, X0, T, T_END, (400.0, 60.0), None, 2.0) is None


# ---- constraint-aware steering ----------------------------------------------------------------

def test_steering_without_limits_is_the_papers_law():
    a = simulate(SteeringSD(), PAPER, X0, T, T_END)
    b = simulate(EstimatorPredictor(estimator="exact"), PAPER, X0, T, T_END)
    assert np.allclose(a.inputs, b.inputs, rtol=1e-9, atol=1e-9)


def test_steering_picks_the_closest_reachable_velocity():
    """Against a brute-force search of the reachable end-of-period flat velocities."""
    from sdtrack.laws.steering import steering_law

    rng = np.random.default_rng(11)
    lim, v_min = (200.0, 40.0), 0.5
    law = SteeringSD(lim, v_min)
    p = {k: float(v) for k, v in law.params(T).items()}
    for _ in range(20):
        xh = (0.0, 0.0, rng.uniform(1, 30), rng.uniform(-3, 3))
        ref_k = ((rng.normal(), rng.normal()), (rng.normal() * 20, rng.normal() * 20))
        ref_k1 = (ref_k[0], (rng.normal() * 20, rng.normal() * 20))
        u1, u2 = steering_law(FLOAT64, xh, ref_k, ref_k1, p)
        assert abs(u1) <= lim[0] * (1 + 1e-12) and abs(u2) <= lim[1] * (1 + 1e-12)
        assert xh[2] + u1 * T >= v_min - 1e-12
        # the target (31), computed here again
        e = xh[2] * np.exp(1j * xh[3])
        t = (complex(*ref_k1[1]) + p["phi21"] * (complex(xh[0], xh[1]) - complex(*ref_k[0]))
             + p["phi22"] * (e - complex(*ref_k[1])))
        a = np.linspace(-lim[0], lim[0], 801)
        w = np.linspace(-lim[1], lim[1], 801)
        aa, ww = np.meshgrid(a, w)
        ok = xh[2] + aa * T >= v_min
        dist = np.abs((xh[2] + aa * T) * np.exp(1j * (xh[3] + ww * T)) - t)
        best = np.min(dist[ok])
        got = abs((xh[2] + u1 * T) * np.exp(1j * (xh[3] + u2 * T)) - t)
        assert got <= best + 1e-9


@pytest.mark.parametrize("lim", [(400.0, 60.0), (200.0, 40.0), (400.0, 30.0)])
def test_steering_beats_saturating_afterwards(lim):
    """Within the limits and V >= 0.5, at most 0.6 of the saturated law's error (measured:
    0.14 against 0.42 m, 0.45 against 0.84 m, 0.49 against 1.11 m)."""
    res = simulate(SteeringSD(lim, 0.5), PAPER, X0, T, T_END)  # no actuator clip needed
    sat = simulate(EstimatorPredictor(estimator="exact"), PAPER, X0, T, T_END,
                   input_limits=lim)
    assert np.all(np.abs(res.inputs) <= np.asarray(lim) * (1 + 1e-12))
    assert res.states[..., 2].min() >= 0.5 - 1e-9
    assert _err(res) <= 0.6 * _err(sat)


@pytest.mark.parametrize(("k1", "k2", "x0"), [(14.0, 100.0, (10.0, 2.0, 20.0, 0.3)),
                                              (3.0, 7.0, (-5.0, 1.0, 5.0, 2.0))])
def test_initial_guess_is_the_sd_law(k1, k2, x0):
    """The SD target inside the predictive law's solver, against an independent (30)-(32).

    At ``k = 0`` the kernel starts from the SD law's input; one Gauss-Newton step with
    damping 1e12 moves it by ``|J^T r| / 1e12`` (measured 1e-10 relative), so ``U_0`` is the
    SD input to 1e-8. ``tests/independent.py`` computes it with ``scipy.linalg.expm`` and no
    code of sdtrack; a wrong gain, sign or angle wrap in the solver moves it by O(1).
    """
    from independent import sd_control

    x0 = np.asarray(x0, float)
    law = PredictiveSD(3, first_iterations=1, damping=1e12, k1=k1, k2=k2)
    res = simulate(law, PAPER, x0, T, 4 * T)
    d = PAPER.derivatives(np.array([0.0, T]))
    np.testing.assert_allclose(res.inputs[0], sd_control(x0, d[0], d[1], T, k1, k2),
                               rtol=1e-8)
