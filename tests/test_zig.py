"""The fallback compiler: with no C compiler on the PATH (and no CC), the C engine and SIL
compile with ``zig cc`` from the ziglang wheel (the test extra; extra ``zig`` for users)
and give the Python reference loop's bits (issue 20: "where no system C compiler exists, the loop
must still compile"). Skipped without the wheel, except in CI, where it must run."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

if os.environ.get("CI") != "true":
    pytest.importorskip("ziglang")

HERE = Path(__file__).parent


def test_everything_compiles_with_zig_cc_when_cc_is_hidden(tmp_path):
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "SDTRACK_ENGINE")}
    env.update(PATH=str(empty), SDTRACK_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(HERE / "zig_check.py")], env=env,
                          capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "zig cc: C engine and SIL agree" in proc.stdout


def test_no_compiler_at_all_names_what_to_install(monkeypatch, tmp_path):
    import importlib.util

    from sdtrack.engine import compiler as build

    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "ziglang" else real(name, *a))
    with pytest.raises(build.ToolchainError, match=r'pip install "sdtrack\[zig\]"'):
        build.find_cc()
