"""The engine: one traced loop, kernels cached by content, plants' parameters as runtime data."""

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from sdtrack.engine import cache, codegen
from sdtrack.errors import ParameterError
from sdtrack.ir.program import trace_loop
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.model.plants import CurvatureUnicycle, KinematicCar, Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

REF = Sinusoid.paper()
X0 = REF.initial_state(np.array([10.0, 2.0]))


@dataclass(frozen=True)
class GainUnicycle(Unicycle):
    """A unicycle whose acceleration input passes through a gain (a plant parameter)."""

    gain: float = 1.0

    def _scaled(self, xp, u):
        return (xp.parameter("plant.gain", self.gain) * u[0], u[1])

    def vector_field(self, xp):
        f = super().vector_field(xp)
        return lambda x, u: f(x, self._scaled(xp, u))

    def zoh_step(self, xp):
        step = super().zoh_step(xp)
        return lambda x, u, tau: step(x, self._scaled(xp, u), tau)


def _kernel_name(law, plant, fixed=False, flavour="numpy"):
    return cache.kernel_name(codegen.module_source(trace_loop(law, plant, fixed), flavour))


def test_plant_parameter_is_runtime_data_not_a_stale_kernel():
    """Two values of a plant parameter share one kernel and give each their own answer,
    equal to the numpy reference engine; gain 1 is the plain unicycle bit for bit."""
    law = EstimatorPredictor()
    runs = {}
    for g in (1.0, 2.0):
        plant = GainUnicycle(gain=g)
        a = simulate(law, REF, X0, 0.03, 3.99, plant=plant)
        b = simulate(law, REF, X0, 0.03, 3.99, plant=plant, engine="numpy")
        np.testing.assert_allclose(a.states, b.states, rtol=1e-12, atol=1e-9)
        runs[g] = a
    assert _kernel_name(law, GainUnicycle(gain=1.0)) == _kernel_name(law, GainUnicycle(gain=2.0))
    plain = simulate(law, REF, X0, 0.03, 3.99)
    np.testing.assert_array_equal(runs[1.0].states, plain.states)
    # A doubled actuator gain changes the closed loop by metres, not by rounding.
    assert np.max(np.abs(runs[2.0].states[..., :2] - runs[1.0].states[..., :2])) > 1.0


def test_cache_key_changes_with_law_plant_and_version(monkeypatch):
    law = EstimatorPredictor()
    base = _kernel_name(law, Unicycle())
    assert _kernel_name(EstimatorPredictor(k1=3.0, k2=9.0), Unicycle()) == base  # values
    assert _kernel_name(EstimatorPredictor(estimator="rk2"), Unicycle()) != base  # law
    assert _kernel_name(law, GainUnicycle()) != base  # plant
    assert _kernel_name(law, Unicycle(), fixed=True) != base  # arithmetic
    monkeypatch.setattr(cache, "__version__", "999.0")
    cache.runtime_fingerprint.cache_clear()
    try:
        assert _kernel_name(law, Unicycle()) != base  # package version
    finally:
        monkeypatch.undo()
        cache.runtime_fingerprint.cache_clear()
    assert _kernel_name(law, Unicycle()) == base


@pytest.mark.skipif(not __import__("shutil").which("gcc") and not __import__("shutil").which(
    "cc"), reason="the C engine needs a C compiler")
def test_a_new_process_loads_the_kernel_instead_of_compiling(tmp_path):
    """The C engine's library and the reference loop's module are built once into the cache
    folder; a new process loads them (the files stay untouched) and gives the same answer; a
    damaged module is rewritten from the program, not trusted."""
    env = {**os.environ, cache.ENV_VAR: str(tmp_path)}

    def run(engine):
        out = subprocess.run([sys.executable, str(Path(__file__).with_name("warm_check.py")),
                              engine], env=env,
                             capture_output=True, text=True, check=True, timeout=300)
        return out.stdout.strip()

    cold = run("c")
    libs = {f: f.stat().st_mtime_ns for f in tmp_path.glob("sdtrack_c_*.so")}
    assert libs  # compiled once
    assert run("c") == cold
    assert {f: f.stat().st_mtime_ns for f in tmp_path.glob("sdtrack_c_*.so")} == libs
    assert run("numpy") == cold  # the reference loop: the C engine's bits
    modules = list(tmp_path.glob("sdtrack_kernel_*.py"))
    assert modules
    for f in modules:
        f.write_text("raise RuntimeError('damaged')\n")
    assert run("numpy") == cold


def test_controllers_refuse_plants_they_are_not_written_for():
    car = KinematicCar()
    x0 = np.zeros(car.n_states)
    for law in (EstimatorPredictor(), CTHold()):
        with pytest.raises(ParameterError, match=rf"{type(law).__name__} .*'car'"):
            simulate(law, REF, x0, 0.01, 0.1, plant=car)


def test_cthold_delay_line_matches_the_definition():
    """U_k = kappa(y_{k-d}, t_{k-d}) (kappa(y_0, t_0) for k < d), checked against the CT law
    (27) evaluated independently on the recorded samples."""
    from sdtrack.ir import FLOAT64
    from sdtrack.laws.cthold import linearizing_law

    kappa = linearizing_law(FLOAT64)
    for d in (0, 1, 3):
        res = simulate(CTHold(delay=d), REF, X0, 0.01, 0.5)
        ref = REF.derivatives(res.times)
        for k in range(res.inputs.shape[-2]):
            m = max(k - d, 0)
            r = tuple((ref[m, j, 0], ref[m, j, 1]) for j in range(3))
            u = kappa(tuple(res.states[m]), r, 14.0, 100.0)
            np.testing.assert_allclose(res.inputs[k], u, rtol=1e-13, atol=1e-12)


def _random_hold_cases(plant, rng, n=100):
    x = rng.normal(size=(n, plant.n_states))
    u = rng.normal(size=(n, plant.n_inputs))
    if plant.name == "car":
        x[:, 3] = rng.uniform(1, 20, n)  # speed
        x[:, 5] = rng.uniform(-0.5, 0.5, n)  # steering angle
        u *= [5.0, 1.0]
    else:
        x[:, 2] = rng.uniform(1, 20, n)
        u *= [5.0, 0.3]  # curvature up to ~1/m: heading rates up to ~20 rad/s
    return x, u


@pytest.mark.parametrize("plant", [KinematicCar(), CurvatureUnicycle()], ids=lambda p: p.name)
def test_rk_hold_step_agrees_with_dop853(plant, rng):
    """Plants without a closed form: hold_substeps RK4 steps per interval, within 1e-10
    (relative to max(1, |x|)) of DOP853 at rtol = atol = 1e-13, traced and on numpy alike."""
    from sdtrack.engine.run import reference_hold

    x, u = _random_hold_cases(plant, rng)
    step = reference_hold(plant)
    for tau in (0.01, 0.03):
        ref = plant.dop853_step(x, u, tau)
        got = np.stack(plant.hold_step()(tuple(x.T), tuple(u.T), tau), axis=-1)
        assert np.max(np.abs(got - ref) / np.maximum(1.0, np.abs(ref))) < 1e-10
        compiled = np.array([step(tuple(x[i]), tuple(u[i]), tau) for i in range(len(x))])
        np.testing.assert_array_equal(compiled, got)


@pytest.mark.parametrize("plant", [KinematicCar(), CurvatureUnicycle()], ids=lambda p: p.name)
def test_every_plant_batch_equals_alone_bit_for_bit(plant, rng):
    """The general law and the RK4 hold on a batch: each loop alone gives the same bits
    (the hold integrates each loop on its own fixed steps, not the batch as one system)."""
    from sdtrack.laws.flat import FlatEstimatorPredictor, default_gains
    from sdtrack.model.references import FigureEight

    ref = FigureEight(size=20.0, angular_rate=0.4)
    x0 = plant.beta(ref.derivatives(np.zeros(1))[:, :plant.flat_order])[0]
    batch = x0 + rng.normal(scale=0.3, size=(4, plant.n_states)) * (np.arange(plant.n_states) < 2)
    law = FlatEstimatorPredictor(gains=default_gains(plant))
    res = simulate(law, ref, batch, 0.05, 2.0, plant=plant)
    for i in (0, 3):
        alone = simulate(law, ref, batch[i], 0.05, 2.0, plant=plant)
        np.testing.assert_array_equal(res.states[i], alone.states)
    assert np.all(np.isfinite(res.states))


@pytest.mark.parametrize("engine", ["auto", "numpy"])
def test_metrics_only_run_matches_the_full_run(engine, rng):
    """keep="metrics" folds the metrics in while running (no trajectory kept): the same
    values as the full run's metrics (RMS: sequential sum against numpy's pairwise mean,
    1e-14 relative), in float and fixed point, diverging loops included."""
    from sdtrack.experiments.paper import shipped_type_table
    from sdtrack.fixed.fixed import FixedPoint

    x0 = REF.initial_state(rng.uniform(-10, 10, (16, 2)))
    x0[3, 2] = 0.0  # at rest: CT+Hold's heading rate (27) divides by the speed and diverges
    cases = [(EstimatorPredictor(), None, [400.0, 60.0]), (CTHold(), None, None),
             (EstimatorPredictor(), FixedPoint(shipped_type_table("sd")), [400.0, 60.0])]
    for law, fx, limits in cases:
        full = simulate(law, REF, x0, 0.03, 3.99, arithmetic=fx, engine=engine,
                        input_limits=limits)
        only = simulate(law, REF, x0, 0.03, 3.99, arithmetic=fx, engine=engine,
                        input_limits=limits, keep="metrics", steady_state_from=2.0)
        want = full.metrics(2.0)
        got = only.metrics()
        for name in want:
            np.testing.assert_allclose(got[name], want[name], rtol=1e-14, err_msg=name)
        np.testing.assert_array_equal(only.diverged, full.diverged)
        if isinstance(law, CTHold):
            assert full.diverged[3]
        for s, v in full.overflow_counts.items():
            np.testing.assert_array_equal(only.overflow_counts[s], v)
    with pytest.raises(ParameterError, match="steady_state_from"):
        only.metrics(1.0)
    with pytest.raises(ParameterError, match="keep must be one of"):
        simulate(EstimatorPredictor(), REF, x0, 0.03, 3.99, keep="all")


@pytest.mark.skipif(not __import__("sdtrack.engine.c_build", fromlist=["x"]).available(),
                    reason="the C engine needs a C compiler")
def test_parallel_driver_gives_the_serial_bits(rng, monkeypatch):
    """Large batches run on every core (the C engine's threads over slices of the batch);
    each loop is independent, so the bits are those of the serial run."""
    from sdtrack.engine import c_build

    x0 = REF.initial_state(rng.uniform(-10, 10, (64, 2)))
    law = EstimatorPredictor()
    serial = simulate(law, REF, x0, 0.03, 1.5, engine="c")
    monkeypatch.setattr(c_build, "PARALLEL_FROM", 2)
    parallel = simulate(law, REF, x0, 0.03, 1.5, engine="c")
    np.testing.assert_array_equal(parallel.states, serial.states)


def test_general_law_is_traced_where_the_plant_allows():
    """The general SD law on the unicycle (identity_input_gain, xp flatness maps) compiles
    to (29)-(32) operation for operation: the paper law's bits."""
    from sdtrack.laws.flat import FlatEstimatorPredictor

    paper = simulate(EstimatorPredictor(), REF, X0, 0.03, 3.99)
    general = simulate(FlatEstimatorPredictor(), REF, X0, 0.03, 3.99, plant=Unicycle())
    np.testing.assert_array_equal(general.states, paper.states)


def _car_case():
    from sdtrack.laws.flat import FlatEstimatorPredictor
    from sdtrack.model.references import FigureEight

    plant = KinematicCar()
    ref = FigureEight(size=20.0, angular_rate=0.3)
    x0 = plant.beta(ref.derivatives(np.zeros(1))[:, :3])[0] + [0.5, -0.5, 0, 0, 0, 0]
    return plant, ref, x0, FlatEstimatorPredictor(gains=(27.0, 27.0, 9.0))


@pytest.mark.parametrize("kind", ["sd", "cthold"])
def test_car_general_laws_compiled_agree_with_the_numpy_laws(kind):
    """The car's traced laws against the numpy general laws as externs of the same loop (the
    endpoint form of (11) on arrays, :func:`sdtrack.laws.averaging.endpoint_average`; the
    linearizing law with the array flatness maps): independent implementations."""
    from sdtrack.laws.flat import FlatCTHold, FlatEstimatorPredictor

    plant, ref, x0, _ = _car_case()
    gains = (27.0, 27.0, 9.0)
    law = FlatEstimatorPredictor(gains=gains) if kind == "sd" else FlatCTHold(gains=gains)
    assert law.traced(plant) is not None
    compiled = simulate(law, ref, x0, 0.05, 5.0, plant=plant)
    arrays = simulate(law.with_externs(plant), ref, x0, 0.05, 5.0, plant=plant)
    np.testing.assert_allclose(compiled.states, arrays.states, rtol=1e-9, atol=1e-9)


def test_car_in_16_bit_fixed_point():
    """Autoscaled 16-bit types: no overflow, tracking within 2x the float law's steady-state
    error, and the compiled kernel and the numpy reference give the same bits."""
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.formats import autoscale
    from sdtrack.run.simulate import record_ranges

    plant, ref, x0, law = _car_case()
    table = autoscale(record_ranges(law, ref, x0, 0.05, 10.0, plant=plant), 16)
    fl = simulate(law, ref, x0, 0.05, 10.0, plant=plant).metrics(5.0)["max_error_after_2s_m"]
    fx = simulate(law, ref, x0, 0.05, 10.0, plant=plant, arithmetic=FixedPoint(table))
    ref_engine = simulate(law, ref, x0, 0.05, 10.0, plant=plant, arithmetic=FixedPoint(table),
                          engine="numpy")
    assert sum(int(v.sum()) for v in fx.overflow_counts.values()) == 0
    assert fx.metrics(5.0)["max_error_after_2s_m"] < 2 * fl
    np.testing.assert_array_equal(fx.inputs, ref_engine.inputs)


@pytest.mark.skipif(not __import__("sdtrack.engine.c_build", fromlist=["x"]).available(),
                    reason="the C engine needs a C compiler")
def test_reference_engine_gives_the_kernel_bits_in_float(rng):
    """The numpy reference engine calls the C library's sin, cos and atan2 as the C engine
    does (numpy's own may be SIMD versions differing in the last ulp): the C engine's bits,
    on a batch of 200."""
    x0 = REF.initial_state(rng.uniform(-10, 10, (200, 2)))
    for law in (EstimatorPredictor(), CTHold()):
        a = simulate(law, REF, x0, 0.03, 1.5, engine="c")
        b = simulate(law, REF, x0, 0.03, 1.5, engine="numpy")
        np.testing.assert_array_equal(a.states, b.states)


def test_reference_overflow_reported_at_its_first_sample():
    """``on_overflow = "error"`` names the first sample of a reference that leaves its type:
    z_d2 = t in sfix16_14 (range [-2, 2 - 2^-14]) first overflows at t = 67 T = 2.01 s."""
    import re

    from sdtrack.fixed.fixed import FixedPoint, FixedPointOverflowError
    from sdtrack.fixed.fixedtypes import NumericType
    from sdtrack.fixed.formats import TypeTable, autoscale
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import record_ranges, simulate

    ref, law = Sinusoid(), EstimatorPredictor()
    x0 = ref.initial_state((10.0, 2.0))
    types = dict(autoscale(record_ranges(law, ref, x0, 0.03, 3.99), 16, 2.0).types)
    types["reference.z.2"] = NumericType(True, 16, 14)
    with pytest.raises(FixedPointOverflowError, match=re.escape("'reference.z.2' at step k = 67 "
                                                                "(t = 2.01 s)")):
        simulate(law, ref, x0, 0.03, 3.99,
                 arithmetic=FixedPoint(TypeTable(types), on_overflow="error"))


# ---- the C engine -----------------------------------------------------------------------

needs_cc = pytest.mark.skipif(
    not any(__import__("shutil").which(c) for c in ("cc", "gcc", "clang")),
    reason="the C engine needs a C compiler")


@needs_cc
def test_c_engine_matches_the_reference_loop_and_keeps_loops_independent():
    """engine='c' runs the same program in the same IEEE order with the C library's scalar
    sin/cos/atan2, as the Python reference loop does: the same bits (with noise and binding
    limits);
    a loop gives the same bits alone, in any lane, in any batch, serial or threaded;
    metrics-only folds the same metrics."""
    from sdtrack.engine import c_build
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate

    ref, law = Sinusoid(), EstimatorPredictor()
    x0 = ref.initial_state(np.random.default_rng(3).uniform(-10, 10, (37, 2)))
    lim = np.array([400.0, 60.0])
    noise = 1e-3 * np.random.default_rng(4).standard_normal((37, 134, 4))
    kw = dict(input_limits=lim, measurement_noise=noise)
    a = simulate(law, ref, x0, 0.03, 3.99, engine="numpy", **kw)
    c = simulate(law, ref, x0, 0.03, 3.99, engine="c", **kw)
    assert np.array_equal(a.states, c.states) and np.array_equal(a.inputs, c.inputs)
    assert np.all(np.abs(c.inputs) <= lim)
    alone = simulate(law, ref, x0[5], 0.03, 3.99, engine="c", input_limits=lim,
                     measurement_noise=noise[5])
    assert np.array_equal(alone.states, c.states[5])
    old = c_build.PARALLEL_FROM
    try:
        c_build.PARALLEL_FROM = 1  # threaded slices
        threaded = simulate(law, ref, x0, 0.03, 3.99, engine="c", **kw)
    finally:
        c_build.PARALLEL_FROM = old
    assert np.array_equal(threaded.states, c.states)
    m = simulate(law, ref, x0, 0.03, 3.99, engine="c", keep="metrics", **kw)
    full = c.metrics()
    for k in ("max_error_after_2s_m", "final_error_m", "max_abs_u1", "max_abs_u2",
              "min_speed"):
        assert np.array_equal(m.values[k], full[k]), k
    assert np.allclose(m.values["rms_error_m"], full["rms_error_m"], rtol=1e-12, atol=0)


@needs_cc
def test_c_vector_engine_is_within_last_bits_and_keeps_loops_independent():
    """engine='c-vector' calls libmvec's vector sin/cos/atan2 (<= 4 ulp): on the contractive
    SD loop the states stay within 1e-10 m of the exact engines' (scale 50 m: ~1e-12
    relative), and a loop gives the same bits alone, in any lane, in any batch, threaded."""
    from sdtrack.engine import c_build
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate

    ref, law = Sinusoid(), EstimatorPredictor()
    x0 = ref.initial_state(np.random.default_rng(3).uniform(-10, 10, (37, 2)))
    a = simulate(law, ref, x0, 0.03, 3.99, engine="c")
    v = simulate(law, ref, x0, 0.03, 3.99, engine="c-vector")
    diff = np.max(np.abs(a.states - v.states))
    assert diff < 1e-10
    if __import__("platform").machine() == "x86_64":  # glibc has vector variants here:
        assert diff > 0  # not the same library (elsewhere the scalar library's bits)
    alone = simulate(law, ref, x0[5], 0.03, 3.99, engine="c-vector")
    assert np.array_equal(alone.states, v.states[5])
    old = c_build.PARALLEL_FROM
    try:
        c_build.PARALLEL_FROM = 1
        threaded = simulate(law, ref, x0, 0.03, 3.99, engine="c-vector")
    finally:
        c_build.PARALLEL_FROM = old
    assert np.array_equal(threaded.states, v.states)


@needs_cc
def test_c_engine_general_law_and_cthold():
    from sdtrack.laws import CTHold
    from sdtrack.laws.flat import FlatEstimatorPredictor
    from sdtrack.model.plants import KinematicCar
    from sdtrack.model.references import FigureEight, Sinusoid
    from sdtrack.run.simulate import simulate

    plant, ref = KinematicCar(), FigureEight(size=20.0, angular_rate=0.3)
    x0 = plant.beta(ref.derivatives(np.zeros(1))[:, :3])[0] + [0.5, -0.5, 0, 0, 0, 0]
    law = FlatEstimatorPredictor(gains=(27.0, 27.0, 9.0))
    a = simulate(law, ref, x0, 0.05, 10.0, plant=plant, engine="numpy")
    c = simulate(law, ref, x0, 0.05, 10.0, plant=plant, engine="c")
    assert np.array_equal(a.states, c.states)
    sin = Sinusoid()
    x0 = sin.initial_state((10.0, 2.0))
    a = simulate(CTHold(delay=1), sin, x0, 0.005, 3.99, engine="numpy")  # tracks: 0.19 m
    c = simulate(CTHold(delay=1), sin, x0, 0.005, 3.99, engine="c")
    assert np.array_equal(a.states, c.states)


@needs_cc
@pytest.mark.parametrize("controller", ["sd", "cthold"])
def test_c_engine_fixed_point_gives_the_reference_loops_bits(controller):
    """In fixed point the C engine runs the generated integer-only law (an independent
    implementation of the primitives) with the scalar libm plant: states, inputs and overflow
    counts equal the Python reference loop's (numpy primitives), with per-loop gains read at
    run time."""
    from sdtrack.experiments.paper import shipped_type_table
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.laws import CTHold, EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate

    ref = Sinusoid()
    rng = np.random.default_rng(5)
    x0 = ref.initial_state(rng.uniform(-10, 10, (9, 2)))
    k1, k2 = rng.uniform(10, 18, 9), rng.uniform(80, 120, 9)
    law = EstimatorPredictor(k1, k2) if controller == "sd" else CTHold(k1, k2)
    fx = FixedPoint(shipped_type_table(controller))
    a = simulate(law, ref, x0, 0.03, 3.99, arithmetic=fx, engine="numpy")
    c = simulate(law, ref, x0, 0.03, 3.99, arithmetic=fx, engine="c")
    assert np.array_equal(a.states, c.states, equal_nan=True)
    assert np.array_equal(a.inputs, c.inputs, equal_nan=True)
    for name, counts in a.overflow_counts.items():
        assert np.array_equal(counts, c.overflow_counts[name]), name


def test_unknown_engine_override_is_refused(monkeypatch):
    """$SDTRACK_ENGINE is an input at the boundary: a value that names no engine is refused
    with the allowed ones, not silently ignored."""
    monkeypatch.setenv("SDTRACK_ENGINE", "gpu")
    with pytest.raises(ParameterError, match=r"\$SDTRACK_ENGINE must be 'c' or 'numpy'.*'gpu'"):
        simulate(EstimatorPredictor(), REF, X0, 0.03, 0.3)
    monkeypatch.setenv("SDTRACK_ENGINE", "numba")
    with pytest.raises(ParameterError, match=r"\$SDTRACK_ENGINE must be 'c' or 'numpy'"):
        simulate(EstimatorPredictor(), REF, X0, 0.03, 0.3)
    with pytest.raises(ParameterError, match=r"engine='numba' is gone.*'numpy'"):
        simulate(EstimatorPredictor(), REF, X0, 0.03, 0.3, engine="numba")
    monkeypatch.setenv("SDTRACK_ENGINE", "numpy")
    forced = simulate(EstimatorPredictor(), REF, X0, 0.03, 0.3)
    monkeypatch.delenv("SDTRACK_ENGINE")
    np.testing.assert_array_equal(forced.states, simulate(EstimatorPredictor(), REF, X0,
                                                          0.03, 0.3).states)


def test_reference_engines_libm_twins_agree_bit_for_bit(rng):
    """The numpy reference engine's sin, cos and atan2: the C library through
    engine/c/libm.c (with a compiler) and through Python's math module (without) give the same
    bits, on ordinary and on huge arguments, scalars and arrays alike."""
    from sdtrack.engine import array_math, c_libm
    from sdtrack.engine.c_build import available

    if not available():
        pytest.skip("no C compiler")
    c, nb = c_libm.functions(), array_math.math_module_libm()
    a = np.concatenate([rng.normal(scale=10.0, size=5000), [0.0, -0.0, 1e22, -3e300, np.pi,
                                                           np.inf, -np.inf, np.nan]])
    b = rng.normal(size=a.size)
    for name in ("sin", "cos"):
        np.testing.assert_array_equal(c[name](a), nb[name](a))
        assert c[name](0.5) == nb[name](0.5)
    np.testing.assert_array_equal(c["atan2"](a, b), nb["atan2"](a, b))
    np.testing.assert_array_equal(c["atan2"](a.reshape(4, -1), 1.0),
                                  nb["atan2"](a.reshape(4, -1), 1.0))


def test_one_value_libm_path_gives_the_c_loops_bits(rng):
    """One value (a float, or an array of shape () or (1,), as a batch of one loop passes)
    and a small array go through Python's math module, not the C loop over arrays: the same
    bits and the same types on 20 000 random arguments of every magnitude, random bit
    patterns (subnormals, infinities, NaNs of any sign and payload) and the edge cases, in
    arrays of every small size, and on atan2 of every pair of edge cases (signed zeros,
    infinities and NaNs of either argument)."""
    from sdtrack.engine import c_libm
    from sdtrack.engine.c_build import available

    if not available():
        pytest.skip("no C compiler")
    short, arrays = c_libm.functions(), c_libm.functions(short=False)
    for name in ("sin", "cos", "atan2"):  # the load-time check chose the one-value path
        assert short[name].__qualname__ != arrays[name].__qualname__
    mags = np.exp(rng.uniform(-745.0, 709.0, 4000)) * rng.choice((-1.0, 1.0), 4000)
    patterns = rng.integers(0, 2**64, 4000, dtype=np.uint64).view(np.float64)
    a = np.concatenate([c_libm.probe_values(), rng.normal(size=4000),
                        rng.normal(scale=1e3, size=4000), rng.normal(scale=1e15, size=4000),
                        mags, patterns])

    def bits(v):
        return np.asarray(v, dtype=np.float64).view(np.int64)

    def check(name, *args):
        want = arrays[name](*args)
        got = [short[name](*(x[i:i + 1] for x in args)) for i in range(want.size)]
        assert all(type(g) is np.ndarray and g.shape == (1,) for g in got)
        np.testing.assert_array_equal(bits(np.concatenate(got)), bits(want))
        for form in (float, np.float64, np.asarray):
            got = [short[name](*(form(x[i]) for x in args)) for i in range(want.size)]
            assert all(type(g) is np.float64 for g in got)
            np.testing.assert_array_equal(bits(got), bits(want))
        for vector in range(len(args) if len(args) > 1 else 0):  # one of shape (1,), floats
            mixed = [short[name](*(x[i:i + 1] if j == vector else float(x[i])
                                   for j, x in enumerate(args))) for i in range(want.size)]
            np.testing.assert_array_equal(bits(np.concatenate(mixed)), bits(want))

    check("sin", a)
    check("cos", a)
    check("atan2", a, rng.permutation(a))
    edges = c_libm.probe_values(size=0)
    y, x = (v.ravel() for v in np.meshgrid(edges, edges))
    check("atan2", y, x)
    for name in ("sin", "cos"):  # small arrays (math module), larger ones (the C loop)
        want = bits(arrays[name](a))
        cuts = np.cumsum(rng.integers(2, c_libm.SMALL + 8, a.size // 2))
        parts = np.split(a, cuts[cuts < a.size])
        np.testing.assert_array_equal(bits(np.concatenate([short[name](p) for p in parts])),
                                      want)
        np.testing.assert_array_equal(bits(short[name](a[::-1])), want[::-1])
        strided = a[:2 * c_libm.SMALL:2]  # not contiguous
        np.testing.assert_array_equal(bits(short[name](strided)), want[:2 * c_libm.SMALL:2])
    m = a[:a.size // 10 * 10].reshape(10, -1)
    np.testing.assert_array_equal(bits(short["atan2"](m, 1.0)), bits(arrays["atan2"](m, 1.0)))
    np.testing.assert_array_equal(bits(short["atan2"](m[:1], m.T[:, :1])),
                                  bits(arrays["atan2"](m[:1], m.T[:, :1])))


def test_one_loop_hold_gives_the_batch_holds_bits(rng):
    """A batch of one loop runs the hold step on numpy floats (array_math.one_loop): bit for
    bit the generated hold of a whole batch on arrays, loop by loop, for the car, the
    curvature unicycle and the unicycle on random states, inputs and hold times (zero,
    huge, infinite and NaN states among them), with tau a float or of shape (1,); the
    result is arrays of shape (1,). A larger batch is handed over as arrays."""
    from sdtrack.engine import array_math, run
    from sdtrack.laws.flat import FlatEstimatorPredictor

    seen = []

    def spy(x, u, tau, h):
        seen.append({type(v) for v in (*x, *u, tau)})
        return x

    array_math.one_loop(spy)((np.ones(1),), (np.ones(1),), 0.1, None)
    array_math.one_loop(spy)((np.ones(2),), (np.ones(2),), 0.1, None)
    assert seen == [{np.float64}, {np.ndarray, float}]
    for plant in (KinematicCar(), CurvatureUnicycle(), Unicycle()):
        lp = trace_loop(FlatEstimatorPredictor().state_machine(plant), plant, False)
        module = run.kernel_module(lp, "numpy")
        h = np.array([v for _, v in lp.hold_params], dtype=float)
        b = 400
        x = rng.normal(scale=3.0, size=(plant.n_states, b))
        x[:, :8] = np.array([0.0, -0.0, 1e200, -1e300, np.inf, -np.inf, np.nan, 1e-310])[
            rng.permutation(8)]
        u = rng.normal(scale=2.0, size=(plant.n_inputs, b))
        u[:, 8:12] = [[np.inf], [np.nan], [0.0], [1e250]][rng.integers(4)]
        tau = rng.uniform(0.0, 0.1, b)
        tau[:2] = 0.0, np.inf
        with np.errstate(all="ignore"):
            want = np.array(module.hold_arrays(tuple(x), tuple(u), tau, h)).view(np.int64)
            for k in range(b):
                for t in (tau[k:k + 1], float(tau[k])):
                    got = module.hold(tuple(x[:, k:k + 1]), tuple(u[:, k:k + 1]), t, h)
                    assert all(type(v) is np.ndarray and v.shape == (1,) for v in got)
                    np.testing.assert_array_equal(np.concatenate(got).view(np.int64),
                                                  want[:, k])


def test_without_a_compiler_the_reference_engine_runs_and_the_predictive_law_is_refused(
        tmp_path):
    """With no C compiler ($CC names none): engine='auto' runs the numpy reference loop (a
    diverging loop gives NaN/inf states, as C's sin(inf) does, not Python's ValueError), the
    predictive law is refused with what to install, and $SDTRACK_ENGINE=c is an error
    naming the compiler, not a silent fallback."""
    env = {k: v for k, v in os.environ.items() if k != "SDTRACK_ENGINE"}
    env.update(CC=str(tmp_path / "no-such-cc"), SDTRACK_CACHE_DIR=str(tmp_path / "cache"))
    check = str(Path(__file__).with_name("no_cc_check.py"))
    out = subprocess.run([sys.executable, check, "auto"], env=env, capture_output=True,
                         text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr
    assert "auto True True" in out.stdout
    assert "predictive refused:" in out.stdout and "ziglang" in out.stdout
    env["SDTRACK_ENGINE"] = "c"
    forced = subprocess.run([sys.executable, check, "forced"], env=env, capture_output=True,
                            text=True, timeout=600, check=False)
    assert forced.returncode != 0
    assert "no-such-cc" in forced.stderr or "compiler" in forced.stderr


def test_the_engine_variable_reaches_the_predictive_law(monkeypatch):
    """$SDTRACK_ENGINE is checked for the predictive law too: a value that names no engine
    is refused, and numpy runs the reference loop's module (the law's solver is its C through
    ctypes there): the C engine's bits, not another engine's."""
    from sdtrack.laws.predictive import PredictiveSD

    monkeypatch.setenv("SDTRACK_ENGINE", "gpu")
    with pytest.raises(ParameterError, match=r"\$SDTRACK_ENGINE must be 'c' or 'numpy'"):
        simulate(PredictiveSD(3), REF, X0, 0.03, 0.3)
    monkeypatch.setenv("SDTRACK_ENGINE", "numpy")
    on_numpy = simulate(PredictiveSD(3), REF, X0, 0.03, 0.3)
    monkeypatch.delenv("SDTRACK_ENGINE")
    on_c = simulate(PredictiveSD(3), REF, X0, 0.03, 0.3, engine="c")
    np.testing.assert_array_equal(on_numpy.states, on_c.states)
