"""The per-loop status channel (issue 20): every law's counters, loop by loop.

Each counter is checked against an independent count: the same loops run one at a time
(a loop's count cannot depend on the batch it runs in), and the number the run's events
state in words.
"""

import re

import numpy as np
import pytest

from sdtrack.fixed.fixed import FixedPoint
from sdtrack.fixed.formats import autoscale
from sdtrack.laws import EstimatorPredictor
from sdtrack.laws.flat import FlatEstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.laws.status import COUNTERS, LoopStatus
from sdtrack.model.plants import CurvatureUnicycle, Unicycle
from sdtrack.model.references import Circle, Sinusoid
from sdtrack.run.simulate import record_ranges, simulate

PAPER = Sinusoid.paper()
T = 0.03


def _alone(law, ref, x0, period, t_end, name, **kw):
    return np.array([int(simulate(law, ref, x, period, t_end, **kw).counters[name])
                     for x in x0])


def _stated(events, pattern):
    found = [re.search(pattern, e) for e in events]
    return sum(int(m.group(1)) for m in found if m)


def test_predictive_qp_stops_are_counted_per_loop():
    x0 = PAPER.initial_state(np.array([[10.0, 2.0], [-3.0, 1.0], [0.5, 0.5]]))
    law = PredictiveSD(10, limits=(200.0, 40.0), v_min=0.5, qp_passes=1)
    res = simulate(law, PAPER, x0, T, 1.5)
    counts = res.counters["qp_capped"]
    assert counts.shape == (3,) and counts.min() > 0
    np.testing.assert_array_equal(counts, _alone(law, PAPER, x0, T, 1.5, "qp_capped"))
    assert counts.sum() == _stated(res.events, r"in (\d+) subproblems")
    metrics_only = simulate(law, PAPER, x0, T, 1.5, keep="metrics", steady_state_from=0.5)
    np.testing.assert_array_equal(metrics_only.counters["qp_capped"], counts)
    assert not simulate(PredictiveSD(10), PAPER, x0, T, 1.5).counters["qp_capped"].any()


def test_fixed_point_overflows_are_counted_per_loop():
    x0 = PAPER.initial_state(np.array([[10.0, 2.0], [40.0, -30.0]]))
    law = EstimatorPredictor()
    table = autoscale(record_ranges(law, PAPER, x0[0], T, 3.99), word=16, margin=2.0)
    fx = FixedPoint(table)
    res = simulate(law, PAPER, x0, T, 3.99, arithmetic=fx)
    counts = res.counters["overflows"]
    assert counts[0] == 0 < counts[1]  # the ranges were recorded on loop 0 only
    np.testing.assert_array_equal(counts, _alone(law, PAPER, x0, T, 3.99, "overflows",
                                                 arithmetic=fx))
    np.testing.assert_array_equal(counts, sum(res.overflow_counts.values()))


def test_general_law_fallback_and_quadrature_are_counted_per_loop():
    plant = CurvatureUnicycle()
    ref = Circle(radius=10.0, angular_rate=0.5)
    x0 = np.array([[10.5, 0.0, 0.0, 1.0], [10.5, 0.0, 0.0, 1.2]])
    law = FlatEstimatorPredictor(gains=(25.0, 10.0), max_condition=1.0 + 1e-9)
    res = simulate(law, ref, x0, 0.1, 0.3, plant=plant)
    counts = res.counters["averaging_fallback"]
    assert counts.min() > 0
    np.testing.assert_array_equal(counts, _alone(law, ref, x0, 0.1, 0.3,
                                                 "averaging_fallback", plant=plant))
    assert counts.sum() == _stated(res.events, r"fallback \(8\) used (\d+) time")

    class _Quadrature(Unicycle):  # the unicycle's law through the general method
        identity_input_gain = False

    x0 = PAPER.initial_state(np.array([[40.0, -30.0], [0.1, 0.1]]))
    law = FlatEstimatorPredictor(max_depth=2)
    res = simulate(law, PAPER, x0, T, 0.99, plant=_Quadrature())
    counts = res.counters["quadrature_unconverged"]
    np.testing.assert_array_equal(counts, _alone(law, PAPER, x0, T, 0.99,
                                                 "quadrature_unconverged",
                                                 plant=_Quadrature()))
    assert counts.sum() == _stated(res.events, r"did not reach rtol=\S+ (\d+) time") > 0


def test_a_counter_has_a_name_from_the_list():
    status = LoopStatus(2)
    status.count("qp_capped", np.array([1, 2]))
    status.count("qp_capped", 1)
    np.testing.assert_array_equal(status.counters["qp_capped"], [2, 3])
    with pytest.raises(KeyError, match="unknown counter 'typo'"):
        status.count("typo", 1)
    assert set(COUNTERS) == {"qp_capped", "averaging_fallback", "quadrature_unconverged",
                             "solver_failed", "overflows"}
