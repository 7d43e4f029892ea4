"""Benchmark: the generated C step on the host, against the Python fixed-point kernel.

The paper's SD law (T = 30 ms, 133 periods): the generated 16-bit fixed-point step
(``sdtrack_step`` on raw samples) and the float64 step (``sdtrack_step_f64``), compiled with
``cc -O2 -ffp-contract=off``, replay the recorded samples of one closed loop many times
(``benchmarks/bench_step.c``: the median of 15 rounds, ns per step). The fixed-point step is
also built with ``-DSDTRACK_UNROLL``, as the C engine builds it (the same bits): replaying one
loop's samples over and over, the predictor learns the default build's branches, so the
branch-free build gains nothing here, where it does on the C engine's batches of loops.
Beside them, the same law in the compiled Python fixed-point kernel: a batch of 1000 loops,
median wall time per loop-step (law, ADC and the exact plant hold; the C figures are the law alone).

Run: ``python benchmarks/bench_codegen.py [--quick]``.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from timing import median_time

from sdtrack.config.scenario import digital_run, load_scenario
from sdtrack.deploy import generate
from sdtrack.deploy.pil import _c_array
from sdtrack.deploy.sil import run_sil
from sdtrack.engine.compiler import HOST_FLAGS, STRICT_FLAGS, find_cc
from sdtrack.run.simulate import reference_grid, simulate

HERE = Path(__file__).resolve().parent
EXAMPLES = HERE.parent / "examples"


def _c_doubles(name: str, dims: str, values: np.ndarray) -> str:
    def nest(a):
        if a.ndim == 1:
            return "{" + ", ".join(repr(float(v)) for v in a) + "}"
        return "{" + ", ".join(nest(b) for b in a) + "}"

    rows = ",\n    ".join(nest(v) for v in values)
    return f"static const double {name}{dims} = {{\n    {rows}}};\n"


def c_step_ns(run, fixed: bool, repeats: int, extra: tuple[str, ...] = ()) -> float:
    cc = find_cc()
    arith = run.arithmetic if fixed else None
    sim = simulate(run.controller, run.reference, run.x0, run.period, run.t_end,
                   plant=run.plant, arithmetic=arith)
    claw = generate(run.controller, run.plant, run.period, arith)
    ref = reference_grid([run.reference], sim.times)[0, :, :claw.n_der, :]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        claw.write(d)
        n = len(sim.inputs)
        if fixed:  # the raw samples the law read in the one loop (SIL's record)
            rec = run_sil(run.controller, run.reference, run.x0, run.period, run.t_end,
                          plant=run.plant, arithmetic=arith).record
            y, r = rec.y, rec.ref
            data = (f"#define PIL_STEPS {n}\n#define BENCH_OUT sdtrack_raw\n"
                    "#define BENCH_STEP sdtrack_step\n"
                    + _c_array("pil_y", "sdtrack_raw", "[PIL_STEPS][SDTRACK_NX]", y)
                    + _c_array("pil_ref", "sdtrack_raw",
                               "[PIL_STEPS][2][SDTRACK_NDER][SDTRACK_NZ]", r))
        else:
            r = np.stack([ref[:-1], ref[1:]], axis=1)
            data = (f"#define PIL_STEPS {n}\n#define BENCH_OUT double\n"
                    "#define BENCH_STEP sdtrack_step_f64\n"
                    + _c_doubles("pil_y", "[PIL_STEPS][SDTRACK_NX]", np.asarray(sim.states)[:n])
                    + _c_doubles("pil_ref", "[PIL_STEPS][2][SDTRACK_NDER][SDTRACK_NZ]", r))
        (d / "bench_data.h").write_text(data)
        (d / "bench_step.c").write_text((HERE / "bench_step.c").read_text())
        subprocess.run([*cc, *STRICT_FLAGS, *HOST_FLAGS, *extra, "sdtrack_law.c", "bench_step.c",
                        "-o", "bench", "-lm"], cwd=d, check=True)
        out = subprocess.run([str(d / "bench"), str(repeats)], capture_output=True, text=True,
                             check=True)
        return float(out.stdout.split()[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    args = ap.parse_args()
    repeats = 50 if args.quick else 300
    run = digital_run(load_scenario(EXAMPLES / "paper_fixed16.toml"), EXAMPLES)
    fixed_ns = c_step_ns(run, True, repeats)
    unrolled_ns = c_step_ns(run, True, repeats, ("-DSDTRACK_UNROLL",))
    float_ns = c_step_ns(run, False, repeats)
    n_loops = 1000
    x0 = np.broadcast_to(run.x0, (n_loops, 4))
    steps = n_loops * round(run.t_end / run.period)

    def kernel():  # the C engine's fixed-point loop (the simulation, one core)
        simulate(run.controller, run.reference, x0, run.period, run.t_end, plant=run.plant,
                 arithmetic=run.arithmetic, keep="metrics", engine="c")

    kernel()  # compile or load, then time
    py_ns = median_time(kernel, 3 if args.quick else 7) / steps * 1e9
    print("== the paper's SD law, T = 30 ms, one step on the host (medians) ==")
    print(f"generated C, 16-bit fixed point (sdtrack_step, -O2): {fixed_ns:8.1f} ns/step")
    print(f"the same, -O2 -DSDTRACK_UNROLL (CORDIC unrolled):     {unrolled_ns:8.1f} ns/step")
    print(f"generated C, float64 (sdtrack_step_f64, -O2):        {float_ns:8.1f} ns/step")
    print(f"simulation's fixed-point loop (law + ADC + plant):   {py_ns:8.1f} ns/step")
    print(f"ratio simulation loop-step / generated step:         {py_ns / fixed_ns:8.2f}")
    print(f"ratio generated fixed point / float64 C:             {fixed_ns / float_ns:8.2f}")


if __name__ == "__main__":
    main()
