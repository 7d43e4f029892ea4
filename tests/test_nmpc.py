"""The predictive SD law against its peer, the same problem (P1) solved by IPOPT (CasADi:
the extras ``mpc`` and ``test``; skipped without it, except in CI, where it must run).
Issue 12: within 10 % of the NMPC's error."""

import os

import numpy as np
import pytest

if os.environ.get("CI") != "true":
    pytest.importorskip("casadi")

from sdtrack.controllers.nmpc import nmpc_error, simulate_nmpc
from sdtrack.controllers.predictive import PredictiveSD
from sdtrack.references import Sinusoid
from sdtrack.simulate import simulate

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
