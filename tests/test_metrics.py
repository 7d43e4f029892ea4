"""Metrics against hand computations."""

import numpy as np

from sdtrack.run.metrics import fit_loglog_slope, tracking_metrics


def test_metrics_by_hand():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    ref = np.zeros((4, 2))
    pos = np.array([[3.0, 4.0], [0.0, 1.0], [0.0, 0.5], [0.3, 0.4]])
    u = np.array([[1.0, -2.0], [-3.0, 0.5], [0.0, 0.0]])
    speed = np.array([2.0, 1.0, 3.0, 0.5])
    m = tracking_metrics(t, pos, ref, u, speed)
    np.testing.assert_allclose(m["rms_error_m"], np.sqrt((25 + 1 + 0.25 + 0.25) / 4))
    np.testing.assert_allclose(m["max_error_after_2s_m"], 0.5)
    np.testing.assert_allclose(m["final_error_m"], 0.5)
    np.testing.assert_allclose(m["max_abs_u1"], 3.0)
    np.testing.assert_allclose(m["max_abs_u2"], 2.0)
    np.testing.assert_allclose(m["min_speed"], 0.5)


def test_metrics_batch_and_divergence():
    t = np.linspace(0, 3, 4)
    pos = np.zeros((2, 4, 2))
    pos[1, 2:] = np.nan
    m = tracking_metrics(t, pos, np.zeros((2, 4, 2)), np.zeros((2, 3, 2)), np.ones((2, 4)))
    assert m["max_error_after_2s_m"][0] == 0 and np.isinf(m["max_error_after_2s_m"][1])
    assert np.isinf(m["rms_error_m"][1])


def test_slope_of_a_power_law():
    T = np.array([0.001, 0.01, 0.1])
    assert abs(fit_loglog_slope(T, 3 * T**2) - 2) < 1e-12


def test_the_window_starts_at_its_first_sample():
    """The steady-state window holds t_k >= steady_state_from, its first sample included.
    Started on an instant whose error is larger than every later one, the windowed maximum
    is that error, computed here from the states alone; a window one sample late would miss
    it. Both result paths (the full run's metrics and the in-loop fold of a metrics-only
    run) and both compiled engines."""
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate

    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    period = 0.03
    full = simulate(EstimatorPredictor(), ref, x0, period, 3.99)
    e = np.hypot(*(full.states[:, :2] - ref.derivatives(full.times)[:, 0, :]).T)
    j = next(k for k in range(10, len(e) - 1) if e[k] > e[k + 1:].max())
    start = float(full.times[j])
    for engine in ("auto", "numpy"):
        run = simulate(EstimatorPredictor(), ref, x0, period, 3.99, engine=engine)
        only = simulate(EstimatorPredictor(), ref, x0, period, 3.99, engine=engine,
                        keep="metrics", steady_state_from=start)
        for got in (run.metrics(start)["max_error_after_2s_m"],
                    only.values["max_error_after_2s_m"]):
            np.testing.assert_allclose(got, e[j], rtol=1e-12)


def test_the_timed_window_starts_at_its_first_sample():
    """Under timing faults the metrics-only fold runs on the grid states of the timed loop
    (``track_state_at``): its windowed maximum, rms and final error are the ones computed
    here from the full timed run's states alone, on both engines."""
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate
    from sdtrack.run.timing import Timing

    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    period, timing = 0.03, Timing(jitter=0.004, latency=0.005, sample_loss=0.1, seed=2)
    law = EstimatorPredictor(lost_samples="predict")
    full = simulate(law, ref, x0, period, 3.99, timing=timing)
    e = np.hypot(*(full.states[:, :2] - ref.derivatives(full.times)[:, 0, :]).T)
    j = next(k for k in range(10, len(e) - 1) if e[k] > e[k + 1:].max())
    start = float(full.times[j])
    for engine in ("auto", "numpy"):
        only = simulate(law, ref, x0, period, 3.99, engine=engine, timing=timing,
                        keep="metrics", steady_state_from=start)
        np.testing.assert_allclose(only.values["max_error_after_2s_m"], e[j], rtol=1e-12)
        np.testing.assert_allclose(only.values["rms_error_m"], np.sqrt(np.mean(e**2)),
                                   rtol=1e-12)
        np.testing.assert_allclose(only.values["final_error_m"], e[-1], rtol=1e-12)
