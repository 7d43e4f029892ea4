"""The predictive SD law against its peer, the same problem (P1) solved by IPOPT (CasADi:
the extras ``mpc`` and ``test``; skipped without it, except in CI, where it must run).
Issue 12: within 10 % of the NMPC's error. The peer is a state machine of the one loop (its
solve an extern, its warm start law state): the loop's timing faults, metrics-only runs and
refusals are checked here too."""

import os
import re

import numpy as np
import pytest
from independent_timing import mild_fault_trace

if os.environ.get("CI") != "true":
    pytest.importorskip("casadi")

from sdtrack.errors import ParameterError
from sdtrack.experiments.nmpc import nmpc_error, simulate_nmpc
from sdtrack.laws.nmpc import NMPCPeer
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

pytestmark = pytest.mark.skipif(
    not __import__("sdtrack.engine.c_build", fromlist=["available"]).available(),
    reason="the predictive law's solver runs compiled C only (no C compiler here)")
PAPER = Sinusoid(amplitude=(50.0, 0.0), frequency=(2.0, 0.0), velocity=(0.0, 1.0))


@pytest.mark.parametrize("lim", [None, (400.0, 60.0), (200.0, 40.0), (400.0, 30.0)])
def test_law_within_ten_percent_of_the_nmpc(lim):
    """H = 10 at T = 30 ms, every limit pair of the issue (with V >= 0.5) and none."""
    x0 = PAPER.initial_state((10.0, 2.0))
    law = PredictiveSD(10, limits=lim, v_min=None if lim is None else 0.5)
    run = simulate_nmpc(law, PAPER, x0, 0.03, 3.99)
    assert run.failures == 0
    assert run.seconds_per_step.shape == (133,) and np.all(run.seconds_per_step > 0)
    if lim is not None:
        assert np.all(run.states[:, 2] >= 0.5 - 1e-6)  # IPOPT's constraint tolerance
        assert np.all(np.abs(run.inputs) <= lim)
    peer = nmpc_error(run, PAPER, 0.03)
    ours = float(simulate(law, PAPER, x0, 0.03, 3.99).metrics()["max_error_after_2s_m"])
    assert ours <= 1.1 * peer


GENTLE = Sinusoid(amplitude=(2.0, 0.0), frequency=(1.0, 0.0), velocity=(0.0, 1.0))


def _oracle_law(peer, period):
    """The peer as a board runs it, for the event-driven oracle: the estimate (29) by DOP853
    (tests/independent.py) from the sample and input of its last run, the plan shifted, and
    the period's solve (the peer's extern) with the step ``k`` the oracle knows (and the
    periods since the last run, which shift the warm start)."""
    from independent import hold

    from sdtrack.laws.sd import error_transition

    phi = error_transition(peer.law.k1, peer.law.k2, period)
    h2 = 2 * peer.law.horizon
    mem = {"plan": np.zeros(h2), "k": 0}
    z0 = peer.reference.derivatives(0.0)[:2].ravel()

    def law(y, k, s_k, last):
        x_hat = y if k == 0 else hold(mem["y"], mem["u"], period)
        out = peer.solve.numpy(*x_hat, *z0, mem["k"], (k - mem["k"]) * period, float(k == 0),
                               period, phi[1, 0], phi[1, 1], *mem["plan"])
        assert out[h2] == k
        mem["plan"], mem["u"], mem["y"] = np.array(out[:h2]), np.array(out[h2 + 1:h2 + 3]), y
        mem["k"] = k
        return mem["u"]

    return law


@pytest.mark.parametrize("policy", ["skip", "hold", "abort"])
def test_the_peer_runs_the_loop_s_timing_faults(policy):
    """Jitter, overruns, a lost sample and a lost message: the grid states agree with the
    event-driven oracle (DOP853 between events; the solve at the step the oracle knows, so
    the peer's preview index, recovered from the measured interval, is under test), and the
    faults change the run (they cost the peer its tracking here: 0.2-0.9 m against 3e-8 m).
    Tolerance: DOP853 at rtol 1e-12 against the exact ZOH, through IPOPT's solves at tol
    1e-12 (at the default 1e-8 a solve's iteration count, hence its result at ~1e-8, can
    change with the input's last bits, and the faulted loop amplifies that); measured
    1.6e-8 on states up to 750 (the heading winds), 3e-11 relative, over 2 traces x 3
    policies; rtol 1e-8 (atol 1e-7 near zero) leaves a margin of a hundred."""
    from independent_timing import simulate_timed

    from sdtrack.run.timing import Timing, TimingTrace

    n, period = 40, 0.03
    x0 = GENTLE.initial_state((0.3, -0.2))
    peer = NMPCPeer(PredictiveSD(5), GENTLE, tol=1e-12, max_iter=300)
    times, comp, lost_s, lost_a = mild_fault_trace(n, period, 1)
    timing = Timing(trace=TimingTrace(times, comp, lost_s, lost_a), overrun_policy=policy)
    ours = simulate(peer, GENTLE, x0, period, n * period, timing=timing)
    grid, _ = simulate_timed(_oracle_law(peer, period), GENTLE, x0, period, n, times, comp,
                             lost_s, lost_a, policy)
    np.testing.assert_allclose(ours.states, grid, rtol=1e-8, atol=1e-7)
    nominal = simulate(peer, GENTLE, x0, period, n * period)
    assert np.max(np.abs(ours.states - nominal.states)) > 1e-2
    assert ours.counters["solver_failed"] == 0


def test_the_peer_runs_metrics_only_and_refuses_c_and_fixed_point_with_one_message():
    """A metrics-only run gives the full run's metrics (1e-12 relative: the RMS is summed in
    another order); the C engine and fixed point are refused with the extern's message."""
    from sdtrack.experiments.paper import shipped_type_table
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.ir.externs import no_c_form

    x0 = PAPER.initial_state((10.0, 2.0))
    peer = NMPCPeer(PredictiveSD(5, limits=(400.0, 60.0), v_min=0.5), PAPER)
    full = simulate(peer, PAPER, x0, 0.03, 1.5)
    metrics = simulate(peer, PAPER, x0, 0.03, 1.5, keep="metrics", steady_state_from=1.0)
    for name, value in full.metrics(1.0).items():
        np.testing.assert_allclose(metrics.values[name], value, rtol=1e-12, err_msg=name)
    with pytest.raises(ParameterError, match=re.escape(no_c_form(peer.solve))):
        simulate(peer, PAPER, x0, 0.03, 1.5, engine="c")
    with pytest.raises(ParameterError, match="computes in float64"):
        simulate(peer, PAPER, x0, 0.03, 1.5, arithmetic=FixedPoint(shipped_type_table("sd")))
    with pytest.raises(ParameterError, match="built for another reference"):
        other = Sinusoid(amplitude=(40.0, 0.0), frequency=(2.0, 0.0), velocity=(0.0, 1.0))
        simulate(peer, other, other.initial_state((1.0, 0.0)), 0.03, 0.3)


def test_the_peer_s_zoh_step_is_the_plant_s():
    """The NMPC's own CasADi copy of the exact ZOH step (25), against DOP853 (an independent
    integration, rtol 1e-12): series branch (|phi| < 1e-3), either side of the switch and
    large turns. Closed form: cancellation in g leaves ~eps / phi^2 ~ 2e-10 relative at the
    switch, on a term of order a tau^2 phi; 1e-9 of the step's size is a wide margin."""
    import casadi as ca
    from independent import hold

    from sdtrack.laws.nmpc import _zoh

    x, u, tau = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("tau")
    step = ca.Function("zoh", [x, u, tau], [_zoh(ca, x, u[0], u[1], tau)])
    rng = np.random.default_rng(4)
    for w in (0.0, 1e-5, 0.0599, 0.0601, 3.0, -40.0, 200.0):
        for _ in range(5):
            x0 = np.array([*rng.uniform(-50, 50, 2), rng.uniform(0.5, 100), rng.uniform(-4, 4)])
            a, t = rng.uniform(-300, 300), rng.uniform(0.005, 0.04)
            got = np.asarray(step(x0, [a, w], t)).ravel()
            want = hold(x0, np.array([a, w]), t)
            scale = np.abs(x0[2]) * t + abs(a) * t * t + 1.0
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * scale)
