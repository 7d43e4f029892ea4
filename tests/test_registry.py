"""The law registry (every feature works on every law or is refused with one message) and the
four silent wrong answers of the one-loop issue, each a test.

Every cell of the law x feature table is run: a supported feature must change the run the
way it says (timing faults, limits and noise move the states; limits bound the inputs; a
metrics-only run gives the full run's metrics; fixed point stays near float64), a refused one
must raise the registry's own message before any work. The sweep test checks each recorded
axis of every row against a direct ``simulate`` of that case: a draw that never reaches the
law (the predictive law's gains once) shows as a mismatch.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from sdtrack.config.scenario import parse_scenario
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.sweep import parse_sweep
from sdtrack.experiments.sweep.execute import run_chunk
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.fixed.formats import autoscale
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.laws.registry import FEATURES, LAWS, feature_table, refusal
from sdtrack.laws.steering import SteeringSD
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import record_ranges, simulate
from sdtrack.run.timing import Timing, TimingTrace

PAPER = Sinusoid.paper()
X0 = PAPER.initial_state((10.0, 2.0))
T, T_END, STEADY = 0.01, 1.2, 0.6
DOCS = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
LAW_OBJECTS = {
    "sd": lambda: EstimatorPredictor(14.0, 100.0, "rk4"),
    "sd_ts": lambda: EstimatorPredictor(14.0, 100.0, "rk4", timestamps=True),
    "cthold": lambda: CTHold(14.0, 100.0),
    "sd_steer": lambda: SteeringSD((400.0, 60.0), 0.5),
    "predictive": lambda: PredictiveSD(3),
}


def _run(law, **kw):
    return simulate(law, PAPER, X0, T, T_END, steady_state_from=STEADY, **kw)


def _refused(law, feature):
    return pytest.raises(ParameterError, match=re.escape(refusal(law, feature)))


def test_the_docs_table_is_the_registry():
    text = DOCS.read_text()
    assert feature_table() in text, "docs/architecture.md: regenerate the law x feature table"


def test_every_law_kind_has_a_law_object_or_is_the_ct_law():
    assert set(LAWS) == {*LAW_OBJECTS, "ct"}


@pytest.mark.parametrize("kind", sorted(LAW_OBJECTS))
def test_timing_faults_act_or_are_refused(kind):
    law = LAW_OBJECTS[kind]()
    timing = Timing(jitter=0.2 * T, latency=0.3 * T, sample_loss=0.2, seed=4)
    if refusal(law, "timing") is not None:
        with _refused(law, "timing"):
            _run(law, timing=timing)
        return
    a, b = _run(law), _run(law, timing=timing)
    assert np.max(np.abs(a.states - b.states)) > 1e-3  # the faults reach the loop


@pytest.mark.parametrize("kind", sorted(LAW_OBJECTS))
def test_a_truth_plant_acts_or_is_refused(kind):
    from sdtrack.model.truth import perturb

    law = LAW_OBJECTS[kind]()
    truth = perturb(Unicycle(), bias={"x4": 0.5}, lag=0.01)
    if refusal(law, "truth") is not None:
        with _refused(law, "truth"):
            _run(law, truth=truth)
        return
    a, b = _run(law), _run(law, truth=truth)
    assert b.states.shape[-1] == 6  # the loop integrates the truth: its actuator states too
    assert np.max(np.abs(a.states[..., :2] - b.states[..., :2])) > 1e-3


@pytest.mark.parametrize("kind", sorted(LAW_OBJECTS))
def test_fixed_point_runs_or_is_refused(kind):
    law = LAW_OBJECTS[kind]()
    if refusal(law, "fixed") is not None:
        with _refused(law, "fixed"):
            _run(law, arithmetic=FixedPoint(autoscale({"measurement.1": (-1.0, 1.0)}, 16)))
        return
    table = autoscale(record_ranges(law, PAPER, X0, T, T_END), 16)
    a, b = _run(law), _run(law, arithmetic=FixedPoint(table))
    diff = np.max(np.abs(a.states[..., :2] - b.states[..., :2]))
    assert 0 < diff < 0.5  # 16-bit quantization: not the float run, and close to it


@pytest.mark.parametrize("kind", sorted(LAW_OBJECTS))
def test_limits_noise_and_metrics_only(kind):
    law = LAW_OBJECTS[kind]()
    for f in ("limits", "noise", "metrics"):
        assert refusal(law, f) is None
    free = _run(law)
    limited = _run(law, input_limits=(30.0, 20.0))
    u = np.abs(limited.inputs)
    assert np.all(u[..., 0] <= 30.0) and np.all(u[..., 1] <= 20.0)
    assert np.max(np.abs(free.inputs[..., 1])) > 20.0  # the limit binds
    noisy = _run(law, noise_std=(0.01, 0.01, 0.0, 0.0), seed=2)
    assert np.max(np.abs(noisy.states - free.states)) > 1e-4
    only = _run(law, keep="metrics")
    full = free.metrics(STEADY)
    for name in ("rms_error_m", "max_error_after_2s_m", "final_error_m", "max_abs_u1"):
        np.testing.assert_allclose(only.values[name], full[name], rtol=1e-12)


@pytest.mark.parametrize("kind", sorted(LAW_OBJECTS))
def test_codegen_and_sil_run_or_are_refused(kind, tmp_path):
    from sdtrack.deploy import generate
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import ToolchainError, find_cc

    law = LAW_OBJECTS[kind]()
    if refusal(law, "codegen") is not None:
        with _refused(law, "codegen"):
            generate(law, Unicycle(), T)
    else:
        assert "sdtrack_step" in generate(law, Unicycle(), T).source
    if refusal(law, "sil") is not None:
        with _refused(law, "sil"):
            run_sil(law, PAPER, X0, T, T_END, plant=Unicycle(), workdir=tmp_path)
        return
    try:
        find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")
    res = run_sil(law, PAPER, X0, T, T_END, plant=Unicycle(), workdir=tmp_path)
    assert max(res.mismatch().values()) <= 1e-12


@pytest.mark.parametrize("kind", sorted(k for k in LAW_OBJECTS
                                        if refusal(k, "pil") is not None))
def test_pil_refusals(kind):
    from sdtrack.deploy.pil import run_pil

    law = LAW_OBJECTS[kind]()
    with _refused(law, "pil"):
        run_pil(law, PAPER, X0, T, T_END, plant=Unicycle(), arithmetic=None)


@pytest.mark.parametrize("kind", sorted(LAWS))
def test_scenario_files_refuse_with_the_registry_message(kind):
    base = {"name": "x", "period": T, "t_end": T_END, "steady_state_from": STEADY,
            "controller": {"kind": "sd" if kind == "sd_ts" else kind,
                           **({"timestamps": True} if kind == "sd_ts" else {})}}
    asks = {"timing": {"timing": {"jitter_fraction": 0.1}},
            "fixed": {"arithmetic": "fixed", "word_length": 16},
            "limits": {"limits": {"u1": 100.0, "u2": 50.0}},
            "truth": {"truth": {"lag": 0.01}}}
    for feature, patch in asks.items():
        message = refusal(kind, feature)
        if message is None:
            parse_scenario({**base, **patch})
        else:
            with pytest.raises(ConfigError, match=re.escape(message)):
                parse_scenario({**base, **patch})


# ---- the four defects --------------------------------------------------------------------

def test_predictive_with_timing_runs_it_not_ignores_it():
    """Defect 1: the predictive law returned the perfect-timing states bit for bit. It runs
    the timing model now (tests/test_timing.py checks it against the event-driven oracle);
    a bad timing argument is refused by type."""
    law = PredictiveSD(10)
    faulty = _run(law, timing=Timing(jitter=0.001, latency=0.001, sample_loss=0.1, seed=2))
    nominal = _run(law)
    assert np.max(np.abs(faulty.states - nominal.states)) > 1e-3
    assert faulty.sample_states is not None
    with pytest.raises(ParameterError, match=r"timing must be a sdtrack\.run\.timing\.Timing or "
                                             r"None, got 'garbage'"):
        _run(law, timing="garbage")


def test_a_timing_error_quotes_type_and_shape_not_the_array():
    trace = TimingTrace(sample_times=np.arange(41) * T)
    with pytest.raises(ParameterError) as err:
        _run(EstimatorPredictor(), timing=trace)
    text = str(err.value)
    assert "Timing(trace=...)" in text and "0.03" not in text and len(text) < 200


def test_predictive_scenario_with_timing_runs_it():
    """Defect 2: a [timing] table on the predictive law wrote the metrics without it."""
    from sdtrack.config.scenario import run_scenario

    body = {"name": "p", "period": T, "t_end": T_END, "steady_state_from": STEADY,
            "controller": {"kind": "predictive", "horizon": 5}}
    timed = parse_scenario({**body, "timing": {"jitter_fraction": 0.1, "sample_loss": 0.1}},
                           "p")
    a, b = run_scenario(timed, "."), run_scenario(parse_scenario(body, "p"), ".")
    assert np.max(np.abs(a.states - b.states)) > 1e-3
    assert a.sample_states is not None


def _direct(spec, row, controller):
    base = spec.case_base({a: row[a] for a in spec.axes})
    x0 = PAPER.initial_state((row["initial_error_x"], row["initial_error_y"]))
    limits = None if base.limits is None else (base.limits.u1, base.limits.u2)
    if controller == "predictive":
        law = PredictiveSD(base.controller.horizon, limits=limits,
                           v_min=None if base.limits is None else base.limits.v_min,
                           k1=row["k1_value"], k2=row["k2_value"])
    else:
        law = EstimatorPredictor(row["k1_value"], row["k2_value"], base.controller.estimator)
    timing = None
    if base.timing is not None:
        from dataclasses import replace

        timing = replace(base.timing.build(base.period, Path(".")),
                         loop_ids=np.array([[spec.seed, row["case"]]]))
    n = round(spec.t_end / base.period)
    return simulate(law, PAPER, x0, base.period, n * base.period, keep="metrics",
                    steady_state_from=spec.steady_state_from, timing=timing,
                    input_limits=limits)


@pytest.mark.parametrize("controller", ["predictive", "sd"])
def test_every_recorded_sweep_axis_reaches_the_law(controller):
    """Defect 3: a predictive sweep stored three k1 draws beside identical metrics; and
    (defect 2) its timing axis reached nothing."""
    grid = ({"horizon": [3, 5], "timing.jitter_fraction": [0.0, 0.05]}
            if controller == "predictive"
            else {"timing.jitter_fraction": [0.0, 0.2], "period": [0.02, 0.03]})
    spec = parse_sweep({"t_end": T_END, "steady_state_from": STEADY, "seed": 11,
                        "chunk_size": 3, "grid": grid,
                        "base": {"controller": controller, "period": T},
                        "random": {"samples": 3,
                                   "initial_error": {"distribution": "disk", "radius": 5.0},
                                   "k1": {"distribution": "uniform", "low": 5.0, "high": 30.0},
                                   "k2": {"distribution": "uniform", "low": 50.0,
                                          "high": 200.0}}})
    for chunk in range(spec.n_chunks):
        df = run_chunk(spec.model_dump_json(), chunk)
        assert df["k1_value"].nunique() == 3
        assert df["rms_error_m"].nunique() == 3  # the draws change the runs
        for _, row in df.iterrows():
            direct = _direct(spec, row, controller)
            for name in ("rms_error_m", "max_error_after_2s_m", "final_error_m",
                         "max_abs_u1", "max_abs_u2", "min_speed"):
                np.testing.assert_allclose(row[name], direct.values[name], rtol=1e-12,
                                           err_msg=f"{name} of case {row['case']}")


@dataclass(frozen=True)
class _GainTwo(Unicycle):
    """A unicycle whose actuators have gain 2: another plant with the unicycle's states."""

    def vector_field(self, xp):
        f = super().vector_field(xp)
        return lambda x, u: f(x, (2.0 * u[0], 2.0 * u[1]))

    def zoh_step(self, xp):
        step = super().zoh_step(xp)
        return lambda x, u, tau: step(x, (2.0 * u[0], 2.0 * u[1]), tau)


@dataclass(frozen=True)
class _SameUnicycle(Unicycle):
    """A subclass with the unicycle's own dynamics."""


def test_predictive_law_runs_only_on_the_plant_it_predicts_with():
    """Defect 4: PredictiveSD simulated its own unicycle whatever plant it was given."""
    sd = EstimatorPredictor(14.0, 100.0, "exact")
    assert np.max(np.abs(_run(sd, plant=_GainTwo()).states - _run(sd).states)) > 1.0
    with pytest.raises(ParameterError, match=r"PredictiveSD cannot control the plant "
                                             r"'unicycle' \(_GainTwo\): it requires the plant "
                                             r"capability 'unicycle_hold', the unicycle's exact "
                                             r"ZOH step of \(25\)"):
        _run(PredictiveSD(3), plant=_GainTwo())
    same = _run(PredictiveSD(3), plant=_SameUnicycle())
    np.testing.assert_array_equal(same.states, _run(PredictiveSD(3)).states)


def test_predictive_gains_per_loop_are_each_loops_own():
    k1 = np.array([6.0, 14.0, 28.0])
    batch = _run(PredictiveSD(3, k1=k1), keep="metrics").values["rms_error_m"]
    alone = [float(_run(PredictiveSD(3, k1=k), keep="metrics").values["rms_error_m"])
             for k in k1]
    np.testing.assert_array_equal(batch, alone)
    assert len(set(alone)) == 3
    with pytest.raises(ParameterError, match=r"k1 must be in \(0, 1e\+12\], got \[1.0, -1.0\]"):
        PredictiveSD(3, k1=[1.0, -1.0])


def test_features_are_the_documented_ones():
    assert set(FEATURES) == {"timing", "fixed", "limits", "noise", "metrics", "sweep",
                             "codegen", "sil", "pil", "truth"}


def test_the_predictive_law_runs_on_the_engine_it_is_given():
    """engine='numpy' once ran another engine without a word: an argument silently
    ignored. It now runs the reference loop's module, the law's solver its C through ctypes,
    and gives the C engine's bits (its estimate and plant by the module's own operations);
    the removed engine='numba' is refused with what replaced it."""
    on_numpy = _run(PredictiveSD(5), engine="numpy")
    np.testing.assert_array_equal(on_numpy.states, _run(PredictiveSD(5), engine="c").states)
    with pytest.raises(ParameterError, match=r"engine='numba' is gone"):
        _run(PredictiveSD(5), engine="numba")
