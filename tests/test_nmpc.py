"""The predictive SD law against its peer, the same problem (P1) solved by IPOPT (CasADi:
the extras ``mpc`` and ``test``; skipped without it, except in CI, where it must run).
Issue 12: within 10 % of the NMPC's error."""

import os

import numpy as np
import pytest

if os.environ.get("CI") != "true":
    pytest.importorskip("casadi")

from sdtrack.laws.nmpc import nmpc_error, simulate_nmpc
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
    if lim is not None:
        assert np.all(run.states[:, 2] >= 0.5 - 1e-6)  # IPOPT's constraint tolerance
        assert np.all(np.abs(run.inputs) <= lim)
    peer = nmpc_error(run, PAPER, 0.03)
    ours = float(simulate(law, PAPER, x0, 0.03, 3.99).metrics()["max_error_after_2s_m"])
    assert ours <= 1.1 * peer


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
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * scale,
                                       err_msg=f"w = {w}")
