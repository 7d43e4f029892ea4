"""The predictive law on the board (issue 20): ``sdtrack codegen`` writes its C, SIL runs it.

The deliverable is the simulation's own solver text with the law's constants written in;
SIL drives it through ctypes with the simulation's plant step and compares every input
with ``simulate()``: the same compiler semantics (IEEE order, ``-ffp-contract=off``) give
the same bits, and 1e-12 relative is the tolerance the float SIL of every law has.
"""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sdtrack.cli import app
from sdtrack.codegen import generate
from sdtrack.codegen.build import HOST_FLAGS, STRICT_FLAGS, ToolchainError, find_cc
from sdtrack.codegen.sil import run_sil
from sdtrack.controllers.predictive import PredictiveSD
from sdtrack.errors import ParameterError
from sdtrack.references import Sinusoid
from sdtrack.systems import Unicycle
from sdtrack.timing import Timing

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
    law = PredictiveSD(5)
    with pytest.raises(ParameterError, match="written in double only"):
        generate(law, Unicycle(), T, float32=True)
    with pytest.raises(ParameterError, match="takes its reference preview from the caller"):
        generate(law, Unicycle(), T, reference=PAPER)
    with pytest.raises(ParameterError, match="runtime_parameters=True"):
        generate(law, Unicycle(), T, runtime_parameters=True)
    from sdtrack.systems import KinematicCar

    with pytest.raises(ParameterError, match="is written for the unicycle"):
        generate(law, KinematicCar(), T)
    with pytest.raises(ParameterError, match="one k1 and one k2"):
        generate(PredictiveSD(5, k1=np.array([10.0, 14.0])), Unicycle(), T)
    with pytest.raises(ParameterError, match="nominal sample instants"):
        run_sil(law, PAPER, X0, T, 1.2, plant=Unicycle(), timing=Timing(jitter=0.003))
    with pytest.raises(ParameterError, match="written in double only"):
        run_sil(law, PAPER, X0, T, 1.2, plant=Unicycle(), float32=True)


def test_pil_closes_the_loop_on_the_cortex_m4(tmp_path):
    """The double-precision step on QEMU's Cortex-M4 (newlib's libm, double in software),
    the loop closed on the target by the law's own ZOH step: inputs and states within 1e-9
    relative of the simulation (measured 1e-12: newlib's sin and cos against glibc's, carried
    by a loop that tracks). The state's size on the target is the host's (the same C99
    layout), and a longer horizon costs more instructions per step."""
    from sdtrack.codegen.pil import cross_available, run_pil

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
        lib = ctypes.CDLL(str(next(sil.glob("libsdtrack_law_*.so")).resolve()))
        lib.sdtrack_state_size.restype = ctypes.c_size_t
        assert res.state_bytes == lib.sdtrack_state_size()
        assert res.flash_bytes > 0 and res.stack_bytes > 0
        runs[h] = res
    assert runs[10].instructions_per_step > runs[5].instructions_per_step
