"""What a cold ``sdtrack reproduce`` spends compiling: a lower bound on its wall time.

``sdtrack reproduce`` on an empty kernel cache, in this process (its workers fork from it),
with every compiler call of the kernel cache (:func:`sdtrack.engine.c_build.build`) timed.
Prints each kernel's compile time and source size, their sum (CPU seconds, each compiler
being one process on one core), that sum over the machine's cores (no schedule of those
compiles can finish sooner, whatever runs beside them) and the run's wall time, against it.

Run: ``python benchmarks/bench_cold_compile.py``. One run; the machine may be shared and
noisy.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="sdtrack-cold-") as tmp:
        log = Path(tmp) / "compiles.txt"
        os.environ["SDTRACK_CACHE_DIR"] = str(Path(tmp) / "cache")
        from sdtrack.engine import compiler

        tool = compiler.run_tool

        def timed(cmd, what, cwd=None, *args, **kwargs):
            start = time.perf_counter()
            out = tool(cmd, what, cwd, *args, **kwargs)
            size = sum(os.path.getsize(Path(cwd or ".") / c) for c in cmd
                       if str(c).endswith(".c") and (Path(cwd or ".") / c).exists())
            with log.open("a") as f:  # the workers are processes: one line each, appended
                f.write(f"{time.perf_counter() - start:.3f} {size}\n")
            return out

        compiler.run_tool = timed
        from typer.testing import CliRunner

        from sdtrack.cli.main import app

        start = time.perf_counter()
        res = CliRunner().invoke(app, ["reproduce", "--out", str(Path(tmp) / "out")])
        wall = time.perf_counter() - start
        if res.exit_code != 0:
            sys.exit(f"reproduce failed: {res.output[-2000:]}")
        rows = [tuple(map(float, line.split())) for line in log.read_text().splitlines()]
    cores = os.cpu_count() or 1
    total = sum(t for t, _ in rows)
    print(f"== cold sdtrack reproduce: {len(rows)} kernels compiled ({cores} cores) ==")
    print(f"{'compile [s]':>12} {'source [kB]':>12}")
    for t, size in sorted(rows, reverse=True):
        print(f"{t:>12.2f} {size / 1e3:>12.1f}")
    print(f"compilers' time, summed              {total:8.2f} s")
    print(f"over {cores} cores (a bound on the wall)    {total / cores:8.2f} s")
    print(f"reproduce's wall time                 {wall:8.2f} s "
          f"({wall / (total / cores):.2f} x the bound)")


if __name__ == "__main__":
    main()
