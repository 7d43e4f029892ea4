"""The per-step law runner the ROS controller node runs (no ROS package needed).

The stepper is given what a node has, one step at a time: the sample (the previous one
again on a lost step), the reference rows at ``t_k`` and ``t_{k+1}`` and, for the
timestamp-aware law, a timing row measured from the sample instants. Its inputs must be
those of :func:`simulate` (the C loop, run over the whole horizon) on the samples that loop
took: the same law, not a second implementation of it.
"""

from __future__ import annotations

import numpy as np
import pytest

from sdtrack.deploy.ros.compiled import CompiledLawStepper
from sdtrack.engine.c_build import available
from sdtrack.errors import ParameterError
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.laws.steering import SteeringSD
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import reference_grid, simulate
from sdtrack.run.stepper import LawStepper, StepInput, timing_row
from sdtrack.run.timing import Timing

T = 0.03
T_END = 3.99
N = 133


def _paper():
    ref = Sinusoid.paper()
    return ref, ref.initial_state(np.array([10.0, 2.0]))


def _run_stepper(stepper, samples, grid, rows=None, fresh=None):
    out = []
    y = None
    for k in range(N):
        if fresh is None or fresh[k]:
            y = samples[k]
        ti = None if rows is None else rows[k]
        out.append(stepper.step(StepInput(y, grid[k], grid[k + 1], ti)))
    return np.array(out)


NO_CC = pytest.mark.skipif(not available(), reason="the C steppers need a C compiler (cc, "
                           "gcc or clang, or the ziglang wheel)")
STEPPERS = [LawStepper, pytest.param(CompiledLawStepper, marks=NO_CC)]
STEPPER_IDS = ["numpy", "c"]


@pytest.mark.parametrize("stepper", STEPPERS, ids=STEPPER_IDS)
@pytest.mark.parametrize("law", [EstimatorPredictor(14.0, 100.0, "rk4"),
                                 EstimatorPredictor(14.0, 100.0, "exact"),
                                 CTHold(14.0, 100.0, 1)],
                         ids=["sd-rk4", "sd-exact", "cthold"])
def test_stepper_gives_the_loops_inputs(law, stepper):
    """The reference loop's module (B = 1) and the C engine's kernel (one lane) one step at a
    time give the C loop's inputs bit for bit (the same program, the engines' same bits)."""
    ref, x0 = _paper()
    res = simulate(law, ref, x0, T, T_END)
    grid = reference_grid([ref], res.times)[0]
    u = _run_stepper(stepper(law, Unicycle(), T), res.states, grid)
    assert np.array_equal(u, res.inputs)


@pytest.mark.parametrize("stepper", STEPPERS, ids=STEPPER_IDS)
@pytest.mark.parametrize("law", [EstimatorPredictor(14.0, 100.0, "rk4"),
                                 SteeringSD((400.0, 60.0), 0.5)], ids=["sd", "sd_steer"])
def test_stepper_saturates_like_the_loop(law, stepper):
    ref, x0 = _paper()
    limits = (400.0, 60.0)
    res = simulate(law, ref, x0, T, T_END, input_limits=limits)
    assert np.abs(res.inputs[:, 1]).max() == 60.0  # the limit acts
    grid = reference_grid([ref], res.times)[0]
    u = _run_stepper(stepper(law, Unicycle(), T, limits), res.states, grid)
    assert np.array_equal(u, res.inputs)


@pytest.mark.parametrize("stepper", STEPPERS, ids=STEPPER_IDS)
def test_timestamp_law_from_measured_instants(stepper):
    """The timestamp-aware law under jitter and lost samples: the timing row measured from
    the sample instants (interval since the last run, time to the next nominal instant,
    fresh) gives the loop's inputs."""
    ref, x0 = _paper()
    law = EstimatorPredictor(14.0, 100.0, "rk4", timestamps=True)
    timing = Timing(jitter=0.1 * T, sample_loss=0.1, seed=3)
    res = simulate(law, ref, x0, T, T_END, timing=timing)
    grid = reference_grid([ref], res.times)[0]
    table = timing.table(T, N, 1)[0]
    fresh = table[:, 2] > 0.5
    assert 5 < (~fresh).sum() < 30
    s = res.sample_times
    rows, last = [], 0.0
    for k in range(N):
        rows.append(timing_row(T if k == 0 else s[k] - last, (k + 1) * T - s[k],
                               bool(fresh[k]), 0.0))
        last = s[k]
    u = _run_stepper(stepper(law, Unicycle(), T), res.sample_states, grid, rows, fresh)
    np.testing.assert_allclose(u, res.inputs, rtol=1e-12, atol=1e-9)


def test_the_loop_stepper_refuses_what_it_cannot_step():
    with pytest.raises(ParameterError, match=r"reads 54 values of reference preview per "
                                             r"step: give its rows \(N \+ 1, 54\)"):
        LawStepper(PredictiveSD(horizon=5), Unicycle(), T)  # the preview is missing
    with pytest.raises(ParameterError, match="does not preview its reference"):
        LawStepper(EstimatorPredictor(14.0, 100.0), Unicycle(), T, preview=np.zeros((3, 2)))
    with pytest.raises(ParameterError, match=r"give its rows \(N \+ 1, 54\).*got shape \(0, 0\)"):
        LawStepper(PredictiveSD(horizon=5), Unicycle(), T, preview="rows")
    with pytest.raises(ParameterError, match="preview: every value must be finite"):
        LawStepper(PredictiveSD(horizon=5), Unicycle(), T, preview=np.full((3, 54), np.nan))
    ref, _ = _paper()
    st = LawStepper(PredictiveSD(horizon=5), Unicycle(), T,
                    preview=PredictiveSD(horizon=5).preview_rows([ref], 10, T))  # (1, 11, 54)
    with pytest.raises(ParameterError, match=r"ref_now and ref_next must be \(4, 2\) arrays"):
        st.step(StepInput(np.zeros(4), np.zeros(8), np.zeros(8), None, 0))
    with pytest.raises(ParameterError, match="period"):
        LawStepper(EstimatorPredictor(14.0, 100.0), Unicycle(), -1.0)
    with pytest.raises(ParameterError, match="input_limits must be 2 numbers > 0"):
        LawStepper(EstimatorPredictor(14.0, 100.0), Unicycle(), T, (0.0, 1.0))


@pytest.mark.parametrize("stepper", STEPPERS, ids=STEPPER_IDS)
def test_new_gains_keep_the_state(stepper):
    """A gain update takes effect at the next step with the law's state kept: U_10 is (29)-(32)
    with the new gain from the state (y_9, U_9) of the old one (the independent loop's
    formulas, tests/independent.py)."""
    from independent import rk4, sd_control

    ref, x0 = _paper()
    law = EstimatorPredictor(14.0, 100.0, "rk4")
    res = simulate(law, ref, x0, T, T_END)
    grid = reference_grid([ref], res.times)[0]
    a = stepper(law, Unicycle(), T)
    for k in range(10):
        a.step(StepInput(res.states[k], grid[k], grid[k + 1]))
    a.set_law(EstimatorPredictor(12.0, 100.0, "rk4"))
    u10 = a.step(StepInput(res.states[10], grid[10], grid[11]))
    expected = sd_control(rk4(res.states[9], res.inputs[9], T), grid[10], grid[11], T,
                          12.0, 100.0)
    np.testing.assert_allclose(u10, expected, rtol=1e-9)
    assert not np.allclose(u10, res.inputs[10], rtol=1e-6)  # the new gain acts
    with pytest.raises(ParameterError, match="another program"):
        a.set_law(EstimatorPredictor(12.0, 100.0, "rk2"))


def _predictive_case():
    from sdtrack.config.scenario import digital_run, load_scenario

    root = __import__("pathlib").Path(__file__).resolve().parents[1] / "examples"
    return digital_run(load_scenario(root / "predictive.toml"), root)


@NO_CC
@pytest.mark.parametrize("stepper", STEPPERS, ids=STEPPER_IDS)
@pytest.mark.parametrize("faults", [False, True], ids=["perfect", "jitter-loss"])
def test_predictive_law_one_step_at_a_time(faults, stepper):
    """The predictive law one step at a time, on the reference module and on the C engine's
    kernel (its state machine, the estimate by the plant's hold and one call of its solver's
    C per step, with row k of its reference preview), gives simulate()'s inputs bit for bit,
    with perfect timing and with jitter and 10 % lost samples predicted over; the capped
    subproblems are counted as in simulate()."""
    from sdtrack.laws.predictive import PredictiveSD

    d = _predictive_case()
    law = d.controller
    timing = None
    if faults:
        law = PredictiveSD(horizon=law.horizon, limits=law.limits, v_min=law.v_min,
                           lost_samples="predict")
        timing = Timing(jitter=0.1 * T, sample_loss=0.1, seed=5)
    res = simulate(law, d.reference, d.x0, T, T_END, plant=d.plant, timing=timing,
                   input_limits=d.input_limits)
    st = stepper(law, d.plant, T, d.input_limits,
                 preview=law.preview_rows([d.reference], N, T)[0])
    table = (timing.table(T, N, 1)[0] if faults else
             np.array([timing_row(T, T, True, 0.0)] * (N + 1)))
    grid = reference_grid([d.reference], res.times)[0]
    samples = res.sample_states if faults else res.states
    u, y = [], None
    for k in range(N):
        if table[k, 2] > 0.5 or y is None:
            y = samples[k]
        u.append(st.step(StepInput(y, grid[k], grid[k + 1], table[k], k)))
    assert np.array_equal(np.array(u), res.inputs)
    assert st.counters == {"qp_capped": int(res.counters["qp_capped"])}
    with pytest.raises(ParameterError, match=r"give the step's index k in \[0, 133\]"):
        st.step(StepInput(y, grid[0], grid[1], table[0], None))
