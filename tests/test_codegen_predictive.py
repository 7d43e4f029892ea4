"""The predictive law on the board (issue 20): ``sdtrack codegen`` writes its C, SIL runs it.

The deliverable is the simulation's own solver text with the law's constants written in;
SIL runs it as the law of the simulation's one loop with its plant step and compares every input
with ``simulate()``: the same compiler semantics (IEEE order, ``-ffp-contract=off``) give
the same bits, and 1e-12 relative is the tolerance the float SIL of every law has.
"""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.deploy import generate
from sdtrack.deploy.predictive import (
    FLOAT32_FLAGS,
    FLOAT32_TOLERANCE,
    FPU_FLAGS,
    state_bytes,
)
from sdtrack.deploy.sil import run_sil
from sdtrack.engine.compiler import HOST_FLAGS, STRICT_FLAGS, ToolchainError, find_cc
from sdtrack.errors import ParameterError
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.timing import Timing

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PAPER = Sinusoid.paper()
X0 = PAPER.initial_state((10.0, 2.0))
T = 0.03
runner = CliRunner()


def _cc():
    try:
        return find_cc()
    except ToolchainError:
        pytest.skip("no C compiler")


@pytest.mark.parametrize(("law", "limits"), [
    (PredictiveSD(10), None),
    (PredictiveSD(5, limits=(400.0, 60.0), v_min=0.5), (400.0, 60.0)),
], ids=["H10", "H5-limits"])
def test_sil_gives_the_simulation_s_inputs(law, limits, tmp_path):
    _cc()
    res = run_sil(law, PAPER, X0, T, 3.99, plant=Unicycle(), input_limits=limits,
                  workdir=tmp_path)
    assert max(res.mismatch().values()) <= 1e-12
    np.testing.assert_allclose(res.states_c, res.states_sim, rtol=1e-12, atol=1e-12)
    if limits is not None:
        assert np.all(np.abs(res.inputs_c) <= np.asarray(limits))


@pytest.mark.parametrize("policy", ["skip", "hold", "abort"])
def test_sil_under_timing_faults_gives_the_simulation_s_inputs(policy, tmp_path):
    """The deliverable in the one loop under jitter, latency, lost samples and messages and
    overruns: the loop's timing rules (not a copy of them) around the generated C give the
    simulation's inputs and states to 1e-12 (measured: bit for bit), and the faults do
    move the run (it is not the nominal one)."""
    _cc()
    tm = Timing(jitter=0.003, latency=0.006, sample_loss=0.15, actuator_loss=0.1,
                overrun_probability=0.2, overrun_time=0.04, overrun_policy=policy, seed=5)
    law = PredictiveSD(5)
    res = run_sil(law, PAPER, X0, T, 1.5, plant=Unicycle(), timing=tm, workdir=tmp_path)
    assert max(res.mismatch().values()) <= 1e-12
    np.testing.assert_allclose(res.states_c, res.states_sim, rtol=1e-12, atol=1e-12)
    nominal = run_sil(law, PAPER, X0, T, 1.5, plant=Unicycle())
    assert np.abs(nominal.states_c - res.states_c).max() > 1e-3


def test_cli_codegen_and_sil_of_the_predictive_example(tmp_path):
    _cc()
    out = tmp_path / "c"
    r = runner.invoke(app, ["codegen", str(EXAMPLES / "predictive.toml"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == ["README.md", "sdtrack_law.c",
                                                      "sdtrack_law.h"]
    r = runner.invoke(app, ["sil", str(EXAMPLES / "predictive.toml"), "--out",
                            str(tmp_path / "s")])
    assert r.exit_code == 0 and "SIL passed" in r.output, r.output


def _compile(folder, cc, *flags):
    return subprocess.run([*cc, *STRICT_FLAGS, *flags, "-c", "sdtrack_law.c", "-o", "law.o"],
                          cwd=folder, capture_output=True, text=True, check=False)


def _undefined(nm, obj):
    out = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True)
    return {line.split()[-1] for line in out.stdout.splitlines() if line.strip()}


def test_the_deliverable_is_strict_c99_without_a_heap(tmp_path):
    """-Wall -Wextra -Wconversion -pedantic -Werror on the host and, where the toolchain is
    installed, for a Cortex-M4 with its FPU; no malloc or free is called; the state's work
    arrays are checked against the solver's sizes at compile time (a wrong size in the
    header does not compile)."""
    cc = _cc()
    generate(PredictiveSD(10), Unicycle(), T).write(tmp_path)
    proc = _compile(tmp_path, cc, *HOST_FLAGS)
    assert proc.returncode == 0, proc.stderr
    if shutil.which("nm"):
        assert not _undefined("nm", tmp_path / "law.o") & {"malloc", "free", "calloc"}
    if shutil.which("arm-none-eabi-gcc"):
        arm = subprocess.run(["arm-none-eabi-gcc", *STRICT_FLAGS, "-O2", "-mcpu=cortex-m4",
                              "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-c",
                              "sdtrack_law.c", "-o", "law_m4.o"], cwd=tmp_path,
                             capture_output=True, text=True, check=False)
        assert arm.returncode == 0, arm.stderr
        assert not (_undefined("arm-none-eabi-nm", tmp_path / "law_m4.o")
                    & {"malloc", "free", "calloc"})
    header = (tmp_path / "sdtrack_law.h").read_text()
    line = next(ln for ln in header.splitlines() if ln.startswith("#define SDTRACK_WORK_INTS"))
    n = int(line.split()[-1])
    (tmp_path / "sdtrack_law.h").write_text(header.replace(line, f"#define SDTRACK_WORK_INTS "
                                                                 f"{n - 1}"))
    assert _compile(tmp_path, cc, *HOST_FLAGS).returncode != 0


def test_what_the_generated_predictive_law_cannot_do_is_refused():
    from sdtrack.deploy.pil import run_pil

    law = PredictiveSD(5)
    with pytest.raises(ParameterError, match="takes its reference preview from the caller"):
        generate(law, Unicycle(), T, reference=PAPER)
    with pytest.raises(ParameterError, match="runtime_parameters=True"):
        generate(law, Unicycle(), T, runtime_parameters=True)
    from sdtrack.model.plants import KinematicCar

    with pytest.raises(ParameterError, match="is written for the unicycle"):
        generate(law, KinematicCar(), T)
    with pytest.raises(ParameterError, match="one k1 and one k2"):
        generate(PredictiveSD(5, k1=np.array([10.0, 14.0])), Unicycle(), T)
    with pytest.raises(ParameterError, match="lost_samples = 'predict' under"):
        run_sil(PredictiveSD(5, lost_samples="predict"), PAPER, X0, T, 1.2, plant=Unicycle(),
                timing=Timing(jitter=0.003))
    with pytest.raises(ParameterError, match="nominal sample instants"):
        run_pil(law, PAPER, X0, T, 1.2, plant=Unicycle(), arithmetic=None,
                timing=Timing(jitter=0.003))
    from sdtrack.laws import EstimatorPredictor

    with pytest.raises(ParameterError, match="float32 applies to the predictive law only"):
        run_pil(EstimatorPredictor(), PAPER, X0, T, 1.2, plant=Unicycle(), arithmetic=None,
                float32=True)


def test_pil_closes_the_loop_on_the_cortex_m4(tmp_path):
    """The double-precision step on QEMU's Cortex-M4 (newlib's libm, double in software),
    the loop closed on the target by the law's own ZOH step: inputs and states within 1e-9
    relative of the simulation (measured 1e-12: newlib's sin and cos against glibc's, carried
    by a loop that tracks). The state's size on the target is the host's (the same C99
    layout), and a longer horizon costs more instructions per step."""
    from sdtrack.deploy.pil import cross_available, run_pil

    if not cross_available():
        pytest.skip("PIL needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm "
                    "(Debian packages)")
    import ctypes

    runs = {}
    for h in (5, 10):
        law = PredictiveSD(h)
        res = run_pil(law, PAPER, X0, T, 3.99, plant=Unicycle(), arithmetic=None,
                      workdir=tmp_path / f"h{h}")
        assert res.passed and max(res.mismatch().values()) <= 1e-9, res.report()
        sil = tmp_path / f"sil{h}"
        run_sil(law, PAPER, X0, T, 0.3, plant=Unicycle(), workdir=sil)
        lib = ctypes.CDLL(str(next(sil.glob("libsdtrack_sil_*.so")).resolve()))
        lib.sdtrack_state_size.restype = ctypes.c_size_t
        assert res.state_bytes == lib.sdtrack_state_size()
        assert res.flash_bytes > 0 and res.stack_bytes > 0
        runs[h] = res
    assert runs[10].instructions_per_step > runs[5].instructions_per_step


def _m4_float32(folder, name):
    """Cross-compile the float32 deliverable for a Cortex-M4 with its FPU, every warning an
    error and -Wdouble-promotion on."""
    return subprocess.run(["arm-none-eabi-gcc", *STRICT_FLAGS, *FLOAT32_FLAGS, "-O2",
                           "-mcpu=cortex-m4", "-mthumb", *FPU_FLAGS, "-DSDTRACK_PLANT_STEP",
                           "-c", "sdtrack_law.c", "-o", name], cwd=folder,
                          capture_output=True, text=True, check=False)


def test_the_float32_deliverable_has_no_double_in_it(tmp_path):
    """--float32 writes the same solver text built with SD_FLOAT32: strict C99 with
    -Wdouble-promotion -Werror on the host and for a Cortex-M4 with -mfloat-abi=hard
    -mfpu=fpv4-sp-d16, so no float is promoted to double anywhere (a literal without f, a
    double function); the M4 object calls no soft double routine (__aeabi_d*), no malloc,
    and the float functions of <math.h>; the double build of the same law calls the double
    ones. The README's state size is sizeof(sdtrack_state), computed with the ABI's
    alignment, on the host."""
    import ctypes

    cc = _cc()
    claw = generate(PredictiveSD(10), Unicycle(), T, float32=True)
    assert claw.real == "float"
    claw.write(tmp_path)
    assert "#define SD_FLOAT32" in claw.source and "typedef float sdtrack_real" in claw.header
    proc = _compile(tmp_path, cc, *HOST_FLAGS, *FLOAT32_FLAGS)
    assert proc.returncode == 0, proc.stderr
    lib = subprocess.run([*cc, *STRICT_FLAGS, *HOST_FLAGS, *FLOAT32_FLAGS, "-fPIC", "-shared",
                          "sdtrack_law.c", "-o", "law.so", "-lm"], cwd=tmp_path,
                         capture_output=True, text=True, check=False)
    assert lib.returncode == 0, lib.stderr
    so = ctypes.CDLL(str((tmp_path / "law.so").resolve()))
    so.sdtrack_state_size.restype = ctypes.c_size_t
    size = so.sdtrack_state_size()
    assert size == state_bytes(10, PredictiveSD(10).points, float32=True)
    assert f"{size} bytes at H = 10" in claw.readme
    if not shutil.which("arm-none-eabi-gcc"):
        pytest.skip("the Cortex-M4 build needs gcc-arm-none-eabi (Debian package)")
    arm = _m4_float32(tmp_path, "law_m4.o")
    assert arm.returncode == 0, arm.stderr
    calls = _undefined("arm-none-eabi-nm", tmp_path / "law_m4.o")
    assert not {c for c in calls if c.startswith("__aeabi_d")}, calls
    assert not calls & {"malloc", "free", "calloc", "sin", "cos", "sqrt", "atan2"}
    assert {"sinf", "cosf", "atan2f"} <= calls
    d64 = tmp_path / "d64"
    d64.mkdir()
    generate(PredictiveSD(10), Unicycle(), T).write(d64)
    arm = subprocess.run(["arm-none-eabi-gcc", *STRICT_FLAGS, "-O2", "-mcpu=cortex-m4",
                          "-mthumb", "-c", "sdtrack_law.c", "-o", "law_m4.o"], cwd=d64,
                         capture_output=True, text=True, check=False)
    assert arm.returncode == 0, arm.stderr
    calls = _undefined("arm-none-eabi-nm", d64 / "law_m4.o")
    assert {"sin", "cos", "atan2", "__aeabi_dmul"} <= calls


@pytest.mark.parametrize(("law", "limits"), [
    (PredictiveSD(10), None),
    (PredictiveSD(5, limits=(400.0, 60.0), v_min=0.5), (400.0, 60.0)),
], ids=["H10", "H5-limits"])
def test_float32_sil_stays_within_float_s_resolution_of_the_simulation(law, limits,
                                                                       tmp_path):
    """The float32 law in closed loop with the simulation's double plant step, against the
    double simulate(). The tolerance (FLOAT32_TOLERANCE, 5e-2 relative to max(|value|, 1))
    is derived from float's unit roundoff u = 2^-24: the law fits positions of up to 50 m
    (the paper's sinusoid), held to u 50 = 3e-6 m, and one period's input moves a position
    by T^2 / 2 = 4.5e-4 m per m/s^2, so each rounding of a residual moves a planned input by
    about u 50 / (T^2 / 2) = 6.6e-3; the pass mark is 7.5 of those (the residuals, the
    normal matrix and the line search all round; the loop tracks, so steps do not add up).
    Measured: inputs 8.5e-4 (H10) and 8.3e-3 (H5 with limits), states 8.4e-4 and 1.9e-3.
    The mismatch is not 0 either: above 1e-9, the C does compute in float."""
    _cc()
    res = run_sil(law, PAPER, X0, T, 3.99, plant=Unicycle(), input_limits=limits,
                  float32=True, workdir=tmp_path)
    assert res.claw.real == "float"
    worst = max(res.mismatch().values())
    assert 1e-9 < worst <= FLOAT32_TOLERANCE, res.report()
    states = np.abs(res.states_c - res.states_sim) / np.maximum(np.abs(res.states_sim), 1.0)
    assert states.max() <= FLOAT32_TOLERANCE
    if limits is not None:
        assert np.all(np.abs(res.inputs_c) <= np.asarray(limits))


def test_cli_codegen_and_sil_of_the_predictive_example_in_float32(tmp_path):
    """sdtrack codegen --float32 writes float C; sdtrack sil --float32 passes at the
    predictive law's float budget (the other laws' 1e-3 is not its)."""
    _cc()
    out = tmp_path / "c"
    r = runner.invoke(app, ["codegen", str(EXAMPLES / "predictive.toml"), "--out", str(out),
                            "--float32"])
    assert r.exit_code == 0 and "(float)" in r.output, r.output
    assert "sdtrack_real" in (out / "sdtrack_law.h").read_text()
    r = runner.invoke(app, ["sil", str(EXAMPLES / "predictive.toml"), "--float32", "--out",
                            str(tmp_path / "s")])
    assert r.exit_code == 0 and "SIL passed (<=" in r.output, r.output


def test_float32_pil_runs_on_the_cortex_m4_s_fpu(tmp_path):
    """The float32 step on QEMU's Cortex-M4 with -mfloat-abi=hard -mfpu=fpv4-sp-d16, the FPU
    enabled at reset (CPACR, pil_startup_fpu.c), the loop closed on the target by the law's
    own float ZOH step: within FLOAT32_TOLERANCE of the double simulation (its derivation:
    test_float32_sil_...; the target adds the plant's float step and newlib's sinf, cosf;
    measured on the example, its limits on: 8.2e-3 at H = 5, 2.2e-3 at H = 10). The image holds no
    soft double routine (the double image does); the state is the host's sizeof; and the
    FPU does the work: the same image started without CPACR faults at the first float
    instruction, and each step takes fewer instructions than the double step."""
    from sdtrack.deploy.pil import cross_available, run_pil

    if not cross_available():
        pytest.skip("PIL needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm "
                    "(Debian packages)")
    for h in (5, 10):
        law = PredictiveSD(h)
        f32 = run_pil(law, PAPER, X0, T, 3.99, plant=Unicycle(), arithmetic=None,
                      float32=True, workdir=tmp_path / f"f{h}")
        f64 = run_pil(law, PAPER, X0, T, 3.99, plant=Unicycle(), arithmetic=None,
                      workdir=tmp_path / f"d{h}")
        assert f32.real == "float" and f32.tolerance == FLOAT32_TOLERANCE
        assert f32.passed and max(f32.mismatch().values()) <= FLOAT32_TOLERANCE, f32.report()
        assert f32.double_routines == () and "__aeabi_dmul" in f64.double_routines
        assert f32.state_bytes == state_bytes(h, law.points, float32=True)
        assert f32.state_bytes < f64.state_bytes
        assert f32.flash_bytes > 0 and f32.stack_bytes > 0
        assert f32.instructions_per_step < f64.instructions_per_step
    folder = tmp_path / "f5"
    gcc = ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-Os", *FPU_FLAGS]
    subprocess.run([*gcc, "-c", "pil_startup.c", "-o", "off.o"], cwd=folder, check=True)
    subprocess.run([*gcc, "--specs=rdimon.specs", "-T", "pil_cortex_m4.ld", "-Wl,--gc-sections",
                    "off.o", "pil_main.o", "sdtrack_law.o", "-o", "off.elf", "-lm"],
                   cwd=folder, check=True)
    from sdtrack.deploy.pil import QEMU_ARGS

    run = subprocess.run(["qemu-system-arm", *QEMU_ARGS, "-kernel", "off.elf"], cwd=folder,
                         capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode != 0 and "PIL: fault" in run.stdout + run.stderr
    assert "ticks" not in run.stdout
