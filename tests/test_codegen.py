"""Generated C: its primitives against sdtrack.fixed.intops, SIL bit-exactness against the
Python simulation (an independent implementation of the same arithmetic), the C99 rules,
PIL on an emulated Cortex-M4, and the refusals at the CLI."""

from __future__ import annotations

import ctypes
import dataclasses
import itertools
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.deploy import generate
from sdtrack.deploy.law import cordic_source, runtime_source
from sdtrack.deploy.sil import run_sil
from sdtrack.engine.compiler import HOST_FLAGS, STRICT_FLAGS
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.fixed.formats import TypeTable, autoscale
from sdtrack.fixed.intops import NUMPY_INTOPS as I
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import record_ranges

CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
REF = Sinusoid()
X0 = REF.initial_state((10.0, 2.0))
PLANT = Unicycle()
PERIOD, T_END = 0.03, 3.99


def _table(law, word, rounding="Nearest", overflow="Saturate", margin=2.0) -> TypeTable:
    ranges = record_ranges(law, REF, X0, PERIOD, T_END, plant=PLANT)
    t = autoscale(ranges, word, margin)
    return TypeTable({k: dataclasses.replace(v, rounding=rounding, overflow=overflow)
                      for k, v in t.types.items()})


# ---- the C primitives against intops ----------------------------------------------------

@pytest.fixture(scope="module")
def prims(tmp_path_factory):
    if CC is None:
        pytest.skip("no C compiler on this machine")
    d = tmp_path_factory.mktemp("prims")
    src = "\n".join(["#include <stdint.h>", runtime_source("fixed_runtime.c"),
                     *cordic_source(24), runtime_source("quantize_runtime.c"),
                     (Path(__file__).parent / "c" / "primitives.c").read_text()])
    (d / "p.c").write_text(src)
    subprocess.run([CC, *STRICT_FLAGS, *HOST_FLAGS, "-fPIC", "-shared", "p.c", "-o", "p.so"],
                   cwd=d, check=True)
    lib = ctypes.CDLL(str(d / "p.so"))
    i64, i, u32p, dbl = ctypes.c_int64, ctypes.c_int, ctypes.POINTER(ctypes.c_uint32), \
        ctypes.c_double
    sigs = {"t_round_shift": [i64, i, i], "t_cast": [i64, i, i, i, i, i, u32p],
            "t_div_cast": [i64, i64, i, i, i, i, i, i, u32p],
            "t_sqrt_cast": [i64, i, i, i, i, i, i, i, u32p], "t_wrap": [i64, i64, i64],
            "t_atan2": [i64, i64, i, i], "t_quantize": [dbl, dbl, i, i, i, i, dbl, u32p]}
    for name, args in sigs.items():
        getattr(lib, name).argtypes = args
        getattr(lib, name).restype = i64
    lib.t_sincos.argtypes = [i64, i, ctypes.POINTER(i64), ctypes.POINTER(i64)]
    return lib


def _cnt():
    return np.zeros((1, 1), dtype=np.int64)


def test_c_primitives_equal_intops(prims):
    """Every primitive the generated C calls gives intops' bits (and overflow flags) on random
    values of both signs, ties included, every rounding and overflow mode."""
    rng = np.random.default_rng(7)
    c = ctypes.c_uint32(0)
    for _ in range(3000):
        v = int(rng.integers(-2**40, 2**40))
        if rng.random() < 0.3:
            v = (v >> 8) << 8 | int(rng.choice([0, 64, 128, 192]))  # exact ties at s = 8
        s = int(rng.integers(-6, 30))
        mode = int(rng.integers(0, 6))
        word = int(rng.integers(2, 33))
        sgn, om = int(rng.integers(0, 2)), int(rng.integers(0, 2))
        assert prims.t_round_shift(v, s, mode) == int(I.round_shift(np.int64(v), s, mode))
        cn = _cnt()
        c.value = 0
        got = prims.t_cast(v, s, mode, word, sgn, om, ctypes.byref(c))
        assert got == int(I.cast(np.array([v]), s, mode, word, sgn, om, cn, 0)[0])
        assert c.value == cn[0, 0]
        b = int(rng.integers(-2**20, 2**20)) if rng.random() > 0.02 else 0
        sn, sd = int(rng.integers(0, 12)), int(rng.integers(0, 6))
        cn, c.value = _cnt(), 0
        got = prims.t_div_cast(v, b, sn, sd, mode, word, sgn, om, ctypes.byref(c))
        want = I.div_cast(np.array([v]), np.array([b]), sn, sd, mode, word, sgn, om, cn, 0)
        assert got == int(want[0]) and c.value == cn[0, 0]
        a = int(rng.integers(-2**10, 2**40))
        up, ss = int(rng.integers(0, 3)), int(rng.integers(0, 10))
        cn, c.value = _cnt(), 0
        got = prims.t_sqrt_cast(a, ss, up, 31, mode, word, sgn, om, ctypes.byref(c))
        want = I.sqrt_cast(np.array([a]), ss, up, 31, mode, word, sgn, om, cn, 0)
        assert got == int(want[0]) and c.value == cn[0, 0]
        pi_raw = int(rng.integers(3, 2**20))
        two_pi = 2 * pi_raw + int(rng.integers(-1, 2))
        assert prims.t_wrap(v, pi_raw, two_pi) == int(I.wrap_angle_raw(
            np.array([v]), pi_raw, two_pi)[0])
        x, y = (int(rng.integers(-2**28, 2**28)) for _ in range(2))
        assert prims.t_atan2(y, x, 1, 1) == int(I.atan2(np.array([y]), np.array([x]), 1, 1,
                                                        24)[0])
        cc, ss_ = ctypes.c_int64(), ctypes.c_int64()
        prims.t_sincos(v, -11, ctypes.byref(cc), ctypes.byref(ss_))
        wc, ws = I.sincos(np.array([v]), -11, 24)
        assert (cc.value, ss_.value) == (int(wc[0]), int(ws[0]))
        real = float(rng.standard_normal() * 10.0 ** rng.integers(-3, 4))
        if rng.random() < 0.2:
            real = float(np.round(real * 4) / 4 + 0.125 * rng.integers(0, 2))  # ties
        frac = int(rng.integers(-4, 20))
        cn, c.value = _cnt(), 0
        got = prims.t_quantize(real, 2.0 ** frac, mode, word, sgn, om, 4.0e18, ctypes.byref(c))
        want = I.adc(np.array([real]), frac, mode, word, sgn, om, cn, 0)
        assert got == int(want[0]) and c.value == cn[0, 0]


# ---- SIL: the compiled C in closed loop against the simulation ---------------------------

@needs_cc
@pytest.mark.parametrize("law", [EstimatorPredictor(), CTHold(delay=1)], ids=["sd", "cthold"])
@pytest.mark.parametrize("word", [8, 12, 16, 24, 32])
def test_sil_bit_true_every_word_length(law, word):
    res = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT,
                  arithmetic=FixedPoint(_table(law, word)))
    assert res.bit_true, res.report()
    assert res.overflows_c == res.overflows_sim


@needs_cc
@pytest.mark.parametrize("rounding,overflow", list(itertools.product(
    ("Floor", "Ceiling", "Zero", "Nearest", "Round", "Convergent"), ("Saturate", "Wrap"))))
def test_sil_bit_true_every_rounding_and_overflow_mode(rounding, overflow):
    """At 10 bits with no head-room (margin 1) the paper's SD law saturates or wraps in most
    modes: the C must do so exactly where the simulation does."""
    law = EstimatorPredictor()
    res = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT,
                  arithmetic=FixedPoint(_table(law, 10, rounding, overflow, margin=1.0)))
    assert res.bit_true, res.report()
    assert res.overflows_c == res.overflows_sim


@needs_cc
def test_sil_general_method_car_fixed_and_float():
    from sdtrack.config.scenario import digital_run, load_scenario

    sc = load_scenario(EXAMPLES / "car.toml")
    for update in ({}, {"arithmetic": "fixed", "word_length": 16}):
        run = digital_run(sc.model_copy(update=update), EXAMPLES)
        res = run_sil(run.controller, run.reference, run.x0, run.period, run.t_end,
                      plant=run.plant, arithmetic=run.arithmetic)
        if run.arithmetic is None:
            assert max(res.mismatch().values()) <= 1e-12
        else:
            assert res.bit_true, res.report()


@needs_cc
def test_sil_float64_and_float32():
    """double: within 1e-12 of the simulation (-ffp-contract=off, same libm). float: the
    closed loop tracks within 1 % of the double law's error (float's 24-bit mantissa is far
    below the law's 0.067 m discretization error)."""
    law = EstimatorPredictor()
    res = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT)
    assert max(res.mismatch().values()) <= 1e-12
    single = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT, float32=True)
    z = REF.derivatives(single.times)[:, 0, :]
    late = single.times >= 2.0
    err = {name: np.max(np.hypot(*(x[late, :2] - z[late]).T))
           for name, x in (("c", single.states_c), ("sim", single.states_sim))}
    assert err["c"] == pytest.approx(err["sim"], rel=0.01)


# ---- the C99 rules ----------------------------------------------------------------------

@needs_cc
def test_fixed_point_step_is_integer_only_and_c99(tmp_path):
    law = EstimatorPredictor()
    claw = generate(law, PLANT, PERIOD, FixedPoint(_table(law, 16)))
    claw.write(tmp_path)
    assert "#include <math.h>" not in claw.source and "malloc" not in claw.source
    # -mgeneral-regs-only: any float or double in the step is a compile error on x86-64;
    # -fno-pic: the const name table then lies in .rodata, not in relocated data.
    flags = [*STRICT_FLAGS, "-Wvla", "-O2", "-fno-pic", "-DSDTRACK_NO_F64", "-c", "sdtrack_law.c"]
    extra = ["-mgeneral-regs-only"] if subprocess.run(
        [CC, "-dumpmachine"], capture_output=True, text=True).stdout.startswith("x86_64") else []
    subprocess.run([CC, *flags, *extra], cwd=tmp_path, check=True)
    nm = subprocess.run(["nm", "sdtrack_law.o"], cwd=tmp_path, capture_output=True, text=True)
    kinds = {line.split()[-2] for line in nm.stdout.splitlines() if len(line.split()) == 3}
    assert not kinds & set("bBdD"), nm.stdout  # no global mutable state


# ---- the CLI: codegen, sil, the refusals -------------------------------------------------

runner = CliRunner()


@needs_cc
def test_cli_sil_outputs_equal_the_simulate_csv(tmp_path, monkeypatch):
    """The C's U_k are the u columns of `sdtrack simulate`'s CSV, written the same way (the
    simulation on the Python reference loop, not on generated C)."""
    monkeypatch.setenv("SDTRACK_ENGINE", "numpy")
    sc = EXAMPLES / "paper_fixed16.toml"
    assert runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "sim")]).exit_code \
        == 0
    r = runner.invoke(app, ["sil", str(sc), "--out", str(tmp_path / "sil")])
    assert r.exit_code == 0, r.output
    import csv

    sim = list(csv.DictReader(open(tmp_path / "sim" / "paper_sd_T30ms_fixed16.csv")))
    sil = list(csv.DictReader(open(tmp_path / "sil" / "paper_sd_T30ms_fixed16.sil.csv")))
    assert len(sil) == len(sim) - 1
    for a, b in zip(sim, sil, strict=False):
        assert (a["u1"], a["u2"]) == (b["u1_c"], b["u2_c"])


def test_cli_codegen_writes_three_files_and_refuses_a_full_folder(tmp_path):
    out = tmp_path / "c"
    r = runner.invoke(app, ["codegen", str(EXAMPLES / "paper_fixed16.toml"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "sdtrack_law.c",
                                                    "sdtrack_law.h"]
    before = {p: p.read_bytes() for p in out.iterdir()}
    r = runner.invoke(app, ["codegen", str(EXAMPLES / "paper.toml"), "--out", str(out)])
    assert r.exit_code == 2 and "--force" in r.output
    assert {p: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("scenario,fragment", [
    ("curvature_unicycle.toml", "not a traced law"),
])
def test_cli_codegen_refuses_untraced_laws(tmp_path, scenario, fragment):
    out = tmp_path / "c"
    r = runner.invoke(app, ["codegen", str(EXAMPLES / scenario), "--out", str(out)])
    assert r.exit_code == 2 and fragment in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_cli_codegen_refuses_a_table_without_a_signal(tmp_path):
    table = tmp_path / "t.toml"
    table.write_text('[signals]\n"u1" = { signed = true, word = 16, frac = 8 }\n')
    sc = tmp_path / "s.toml"
    sc.write_text((EXAMPLES / "paper.toml").read_text().replace(
        'name = "', 'arithmetic = "fixed"\ntype_table = "t.toml"\nname = "', 1))
    r = runner.invoke(app, ["codegen", str(sc), "--out", str(tmp_path / "c")])
    assert r.exit_code == 2 and "missing types" in r.output
    assert not (tmp_path / "c").exists()


def test_cli_sil_without_a_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-here")
    r = runner.invoke(app, ["sil", str(EXAMPLES / "paper.toml"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no C compiler" in r.output
    assert not (tmp_path / "o").exists()


def test_cli_pil_without_the_cross_toolchain(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    r = runner.invoke(app, ["pil", str(EXAMPLES / "paper_fixed16.toml"), "--out",
                            str(tmp_path / "o")])
    assert r.exit_code == 2 and "arm-none-eabi-gcc" in r.output
    assert not (tmp_path / "o").exists()


# ---- PIL on the emulated Cortex-M4 -------------------------------------------------------

def _have_cross() -> bool:
    from sdtrack.deploy.pil import cross_available

    return cross_available()


HAVE_CROSS = _have_cross()


@pytest.mark.skipif(not HAVE_CROSS, reason="PIL needs gcc-arm-none-eabi, "
                    "libnewlib-arm-none-eabi and qemu-system-arm (Debian packages)")
def test_pil_of_the_general_law_on_the_curvature_unicycle(tmp_path):
    """The general law is a numpy-array law that the generator traces (nodes = N): PIL takes
    it (an isinstance check on the controller once refused it)."""
    res = runner.invoke(app, ["pil", str(EXAMPLES / "curvature_unicycle_fixed16.toml"),
                              "--out", str(tmp_path / "o")])
    assert res.exit_code == 0 and "PIL passed" in res.output, res.output


@pytest.mark.skipif(not HAVE_CROSS, reason="PIL needs gcc-arm-none-eabi, "
                    "libnewlib-arm-none-eabi and qemu-system-arm (Debian packages)")
def test_pil_paper_sd_16bit_bit_true_on_cortex_m4(tmp_path):
    from sdtrack.config.scenario import digital_run, load_scenario
    from sdtrack.deploy.pil import run_pil

    run = digital_run(load_scenario(EXAMPLES / "paper_fixed16.toml"), EXAMPLES)
    res = run_pil(run.controller, run.reference, run.x0, run.period, run.t_end,
                  plant=run.plant, arithmetic=run.arithmetic, workdir=tmp_path)
    assert res.bit_true, res.report()
    assert res.flash_bytes <= 4096  # the targets for the 16-bit paper SD step
    assert 0 < res.stack_bytes <= 256
    assert res.static_ram_bytes == 0  # no global mutable state on the target either
    assert res.instructions_per_step > 0


@pytest.mark.skipif(not HAVE_CROSS, reason="PIL needs gcc-arm-none-eabi, "
                    "libnewlib-arm-none-eabi and qemu-system-arm (Debian packages)")
@pytest.mark.parametrize("law", [EstimatorPredictor(timestamps=True), CTHold()],
                         ids=["sd_ts", "cthold"])
def test_pil_under_timing_faults_is_bit_true(law, tmp_path, monkeypatch):
    """The board replays the timed run as the one loop recorded it (SIL: the same
    deliverable in loop.c): the sample the law read (the previous one when it was lost), the
    raw timestamps of a timestamp-aware law, the state of an aborted or skipped step
    discarded on the board; its raw outputs are the loop's, with the same overflow counts,
    and the loop's are the simulation's. Jitter, latency, losses and overruns at once, with
    the abort policy (the one that discards a computed state)."""
    from sdtrack.deploy.pil import run_pil
    from sdtrack.run.timing import Timing

    tm = Timing(jitter=0.004, latency=0.008, sample_loss=0.15, actuator_loss=0.1,
                overrun_probability=0.2, overrun_time=0.04, overrun_policy="abort", seed=9)
    ranges = record_ranges(law, REF, X0, PERIOD, T_END, plant=PLANT, timing=tm)
    fx = FixedPoint(autoscale(ranges, 16, 2.0))
    res = run_pil(law, REF, X0, PERIOD, T_END, plant=PLANT, arithmetic=fx, timing=tm,
                  workdir=tmp_path)
    assert res.bit_true and res.loop_bit_true, res.report()
    from sdtrack.deploy import pil
    from sdtrack.run.timing import COLUMNS

    table = tm.table(PERIOD, round(T_END / PERIOD), 1)[0]
    assert (table[:, COLUMNS.index("run")] < 0.5).any()  # the draw does discard steps
    assert (table[:, COLUMNS.index("fresh")] < 0.5).any()  # and loses samples
    board_data = pil.board_data

    def no_discard(rec):  # a board that keeps the state of every step
        return board_data(dataclasses.replace(rec, run=np.ones_like(rec.run)))

    monkeypatch.setattr(pil, "board_data", no_discard)
    wrong = run_pil(law, REF, X0, PERIOD, T_END, plant=PLANT, arithmetic=fx, timing=tm)
    assert wrong.loop_bit_true and not wrong.bit_true  # the discards make it bit-true


# ---- the reference on the board (--with-reference) ---------------------------------------

@needs_cc
@pytest.mark.parametrize("reference", [Sinusoid(), Sinusoid(amplitude=(3.0, 2.0),
                                                            frequency=(0.7, 1.3),
                                                            phase=(0.4, -2.0),
                                                            velocity=(0.5, -1.0),
                                                            offset=(1.0, -4.0))],
                         ids=["paper", "general"])
@pytest.mark.parametrize("law", [EstimatorPredictor(), CTHold()], ids=["sd", "cthold"])
@pytest.mark.parametrize("word", [16, 24, 32])
def test_generated_reference_within_its_bound_of_the_quantized_exact_one(reference, law, word,
                                                                        tmp_path):
    """The integer reference (phase accumulator + the law's CORDIC + one rounding) is within
    ``1 + |A w^j| (n + 4) 2^(f - 30)`` LSB of the exact reference quantized as the simulation
    quantizes it: one LSB of rounding plus the CORDIC's accumulated floor shifts (n of them,
    2^-30 each) and the angle's 2^-29 (SD reads z, z', CT+Hold z''). That is one LSB at 16
    and 24 bits for the paper's sinusoid. In float64 it is the formula to 1e-12."""
    from sdtrack.deploy.reference import error_bound_lsb, quantized_reference, sinusoid_parameters
    x0 = reference.initial_state((1.0, -1.0))
    ranges = record_ranges(law, reference, x0, PERIOD, T_END, plant=PLANT)
    fx = FixedPoint(autoscale(ranges, word, 2.0))
    times = np.arange(round(T_END / PERIOD) + 1) * PERIOD
    for arithmetic in ((fx, None) if word == 16 else (fx,)):
        claw = generate(law, PLANT, PERIOD, arithmetic, reference=reference)
        d = tmp_path / ("fixed" if arithmetic else "float")
        d.mkdir()
        claw.write(d)
        subprocess.run([CC, *STRICT_FLAGS, *HOST_FLAGS, "-fPIC", "-shared", "sdtrack_law.c",
                        "-o", "law.so", "-lm"], cwd=d, check=True)
        lib = ctypes.CDLL(str(d / "law.so"))
        el = ctypes.c_int32 if arithmetic else ctypes.c_double
        out = (el * (claw.n_der * 2))()
        got = np.empty((len(times), claw.n_der, 2))
        for k in range(len(times)):
            lib.sdtrack_reference(ctypes.c_uint32(k), out)
            got[k] = np.array(out[:]).reshape(claw.n_der, 2)
        if arithmetic:
            want = quantized_reference(reference, times, fx.table, set(claw.reference_types))
            params = sinusoid_parameters(reference)
            for (j, m), raw in want.items():
                a, w = params[m][0], params[m][1]
                bound = error_bound_lsb(a * w**j, claw.reference_types[j, m].fraction_length,
                                        fx.cordic_iterations)
                assert np.max(np.abs(got[:, j, m] - raw)) <= bound, (j, m, bound)
                if word <= 24 and reference == Sinusoid():
                    assert bound < 2  # one LSB
        else:  # float64, once
            exact = reference.derivatives(times)[:, :claw.n_der, :]
            assert np.allclose(got, exact, rtol=1e-12, atol=1e-12)


def test_with_reference_refuses_a_spline(tmp_path):
    r = runner.invoke(app, ["codegen", str(EXAMPLES / "spline_sd.toml"), "--out",
                            str(tmp_path / "c"), "--with-reference"])
    assert r.exit_code == 2 and "sinusoid and circle" in r.output
    assert not (tmp_path / "c").exists()


def test_every_named_signal_is_commented_with_its_equation():
    """No named signal of the shipped laws falls back to the "intermediate" comment."""
    import re

    from sdtrack.config.scenario import digital_run, load_scenario

    for name, update in (("paper_fixed16", {}), ("figure_eight_cthold", {}),
                         ("car", {"arithmetic": "fixed", "word_length": 16})):
        run = digital_run(load_scenario(EXAMPLES / f"{name}.toml").model_copy(update=update),
                          EXAMPLES)
        claw = generate(run.controller, run.plant, run.period, run.arithmetic)
        assert not re.findall(r"/\* ([\w.]+)[^*]*: intermediate \*/", claw.source), name


@needs_cc
def test_sil_counts_a_saturated_parameter_as_the_simulation_does():
    """A gain that does not fit its type is saturated and counted once per loop by the
    simulation's quantizer; sdtrack_init counts it once too."""
    law = EstimatorPredictor()
    table = _table(law, 16)
    types = dict(table.types)
    types["inv_period"] = dataclasses.replace(types["inv_period"], fraction_length=12)  # 33.3
    res = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT,
                  arithmetic=FixedPoint(TypeTable(types)))
    assert res.overflows_sim["inv_period"] == 1
    assert res.bit_true, res.report()


def test_c_primitives_at_the_extremes_equal_the_numpy_primitives(prims):
    """The edges: samples of +-inf, NaN and beyond 2^63 LSB through the ADC, shifts of 64 bits
    and more, in the C and the numpy primitives alike (scalars in, as one loop feeds them)."""
    c = ctypes.c_uint32(0)
    for value in (np.inf, -np.inf, np.nan, 1e19, -1e19, 4.0e18, 2.0**62, -0.0, 0.5, -0.5,
                  2.5, -2.5):
        for mode, om, sgn in itertools.product(range(6), range(2), range(2)):
            cn, c.value = _cnt(), 0
            got = prims.t_quantize(value, 2.0**8, mode, 16, sgn, om, 4.0e18, ctypes.byref(c))
            want = int(I.adc(np.array([value]), 8, mode, 16, sgn, om, cn, 0)[0])
            assert got == want, (value, mode)
            assert c.value == cn[0, 0]
    for v, s in itertools.product((5, -5, 2**40 + 3, -(2**40) - 3), (-70, -64, -63, 62, 63,
                                                                       64, 70)):
        for mode in range(6):
            want = int(I.round_shift(np.int64(v), s, mode))
            assert prims.t_round_shift(v, s, mode) == want


@needs_cc
@pytest.mark.parametrize("timing", [
    dict(jitter=0.003, seed=1), dict(latency=0.012, seed=2),
    dict(sample_loss=0.2, actuator_loss=0.1, seed=3),
    dict(overrun_probability=0.2, overrun_time=0.04, overrun_policy="skip", seed=4),
    dict(overrun_probability=0.2, overrun_time=0.04, overrun_policy="hold", seed=5),
    dict(overrun_probability=0.2, overrun_time=0.04, overrun_policy="abort", seed=6)],
    ids=["jitter", "latency", "losses", "skip", "hold", "abort"])
@pytest.mark.parametrize("law", [EstimatorPredictor(timestamps=True), EstimatorPredictor(),
                                 CTHold()], ids=["sd_ts", "sd", "cthold"])
def test_sil_with_timing_faults_is_bit_true(law, timing):
    """SIL's loop (the simulation's loop.c with the deliverable as its law) follows the
    simulation's timing draws (the timestamp-aware law gets its timestamps through
    sdtrack_set_timestamps): the same inputs, states and overflow counts in float64 and in
    16-bit fixed point."""
    from sdtrack.run.timing import Timing

    tm = Timing(**timing)
    res = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT, timing=tm)
    assert res.bit_true and np.array_equal(res.states_c, res.states_sim), res.report()
    ranges = record_ranges(law, REF, X0, PERIOD, T_END, plant=PLANT, timing=tm)
    res = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT, timing=tm,
                  arithmetic=FixedPoint(autoscale(ranges, 16, 2.0)))
    assert res.bit_true and np.array_equal(res.states_c, res.states_sim), res.report()


@needs_cc
@pytest.mark.parametrize("fixed", [False, True], ids=["float64", "fixed16"])
def test_sil_under_actuator_limits(fixed):
    """With |u1| <= 200, |u2| <= 40 the saturation binds (the SD law asks for more): SIL clips
    as the simulation does and stays bit-true."""
    from sdtrack.experiments.paper import shipped_type_table

    law = EstimatorPredictor()
    fx = FixedPoint(shipped_type_table("sd")) if fixed else None
    res = run_sil(law, REF, X0, PERIOD, T_END, plant=PLANT, arithmetic=fx,
                  input_limits=(200.0, 40.0))
    assert res.bit_true, res.report()
    assert np.array_equal(np.abs(res.inputs_c).max(axis=0), [200.0, 40.0])


# ---- SIL's timing against the independent event-driven oracle -----------------------------

@needs_cc
@pytest.mark.parametrize("lose_late", [False, True], ids=["faults", "lost-late"])
@pytest.mark.parametrize("policy", ["skip", "hold", "abort"])
def test_sil_timing_matches_the_independent_event_simulation(policy, lose_late):
    """The generated C of CT+Hold without delay in SIL's loop, under a trace of jitter,
    overruns (steps 5, 12, 20, 27), lost samples and lost actuator messages (and, with
    ``lose_late``, the messages of two overrunning jobs): its grid states and its states at
    the sample instants are those of tests/independent_timing.py, an event-driven simulation
    that shares no code with the loop, its law (27) in numpy and its plant DOP853 between
    events. Tolerance: DOP853 at rtol 1e-12 over 40 steps through the loop's sensitivity,
    as the simulation's own test (tests/test_timing.py). A wrong edit of a timing rule in
    the loop SIL runs moves a state by far more."""
    from independent_timing import cthold0, simulate_timed

    from sdtrack.run.timing import Timing, TimingTrace

    n, period = 40, 0.01
    ref = Sinusoid(amplitude=(2.0, 0.0), frequency=(1.0, 0.0), velocity=(0.0, 1.0))
    x0 = ref.initial_state((0.3, -0.2))
    rng = np.random.default_rng(1)
    times = np.arange(n + 1) * period + rng.uniform(-0.2, 0.2, n + 1) * period
    times[0] = 0.0
    comp = rng.uniform(0.1, 0.5, n + 1) * period
    comp[[5, 12, 20, 27]] = np.array([1.3, 2.5, 1.05, 3.2]) * period
    lost_s = np.zeros(n + 1, bool)
    lost_s[[7, 8, 15, 30]] = True
    lost_a = np.zeros(n + 1, bool)
    lost_a[[10, 13, 22, 33] + ([5, 20] if lose_late else [])] = True
    timing = Timing(trace=TimingTrace(times, comp, lost_s, lost_a), overrun_policy=policy)
    res = run_sil(CTHold(delay=0), ref, x0, period, n * period, plant=PLANT, timing=timing)
    assert res.bit_true, res.report()
    grid, at_samples = simulate_timed(cthold0(ref, period=period), ref, x0, period, n, times,
                                      comp, lost_s, lost_a, policy)
    np.testing.assert_allclose(res.states_c, grid, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(res.sample_states_c, at_samples, rtol=1e-8, atol=1e-9)


@needs_cc
def test_c_engine_runs_the_fixed_point_car_with_the_reference_bits():
    """The fixed-point loop of the C engine writes the hold's plant parameters (the car's
    wheelbase) as values: it builds (it once wrote their names and fell back to numpy) and
    gives the reference engine's bits."""
    from sdtrack.config.scenario import digital_run, load_scenario
    from sdtrack.run.simulate import simulate

    sc = load_scenario(EXAMPLES / "car.toml")
    run = digital_run(sc.model_copy(update={"arithmetic": "fixed", "word_length": 16}),
                      EXAMPLES)
    args = (run.controller, run.reference, run.x0, run.period, run.t_end)
    ref = simulate(*args, plant=run.plant, arithmetic=run.arithmetic, engine="numpy")
    c = simulate(*args, plant=run.plant, arithmetic=run.arithmetic, engine="c")
    assert np.array_equal(c.states, ref.states) and np.array_equal(c.inputs, ref.inputs)
