"""Compiling generated C on the host: finding the compiler, the strict flags, running a tool.

Every build uses the flags the generated code must pass warning-free
(:data:`STRICT_FLAGS`), with ``-Werror``: a warning fails the build.
"""

from __future__ import annotations

import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

from sdtrack.errors import SdtrackError

STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wconversion", "-pedantic", "-Werror")
HOST_FLAGS = ("-O2", "-ffp-contract=off")


class ToolchainError(SdtrackError):
    """A compiler or emulator the command needs is missing or failed."""


ZIG_CC = (sys.executable, "-m", "ziglang", "cc")
"""The fallback compiler: ``zig cc`` (clang) from the ``ziglang`` wheel (extra ``zig``),
run as its documented ``python -m ziglang``."""


def find_cc() -> tuple[str, ...]:
    """The host C compiler, as the command that runs it.

    ``$CC`` if set (it may hold arguments, ``CC="zig cc"``; a compiler that is not there is
    an error, not a fallback), else ``cc``, ``gcc`` or ``clang`` on the PATH, else
    :data:`ZIG_CC` where the ``ziglang`` wheel is installed (``pip install "sdtrack[zig]"``):
    the C engine, SIL and ``sdtrack codegen``'s checks then compile with zig's clang.

    Raises
    ------
    ToolchainError
        If none is found, saying what to install.
    """
    if os.environ.get("CC", "").strip():
        cmd = shlex.split(os.environ["CC"])
        path = shutil.which(cmd[0])
        if path:
            return (path, *cmd[1:])
        raise ToolchainError(f"no C compiler found: CC = {os.environ['CC']!r} is not on the "
                             "PATH; install it, or unset CC to use cc, gcc, clang or zig cc")
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return (path,)
    if importlib.util.find_spec("ziglang") is not None:
        return ZIG_CC
    raise ToolchainError(
        "no C compiler found (looked for cc, gcc and clang on the PATH, and the ziglang "
        "wheel); install one (Debian: apt-get install gcc), set CC, or install zig's: "
        'pip install "sdtrack[zig]"')


def harness_file(name: str) -> str:
    """The text of a packaged C file (``deploy/c/<name>``: the runtimes and harnesses)."""
    return resources.files("sdtrack.deploy").joinpath("c", name).read_text(encoding="utf-8")


def run_tool(cmd: list[str], what: str, cwd: Path | None = None,
             timeout: float = 300) -> subprocess.CompletedProcess:
    """Run a build tool; a failure is a :class:`ToolchainError` quoting its output."""
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                              check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise ToolchainError(f"{what} failed: {err}") from None
    if proc.returncode != 0:
        out = (proc.stderr or proc.stdout).strip().splitlines()
        raise ToolchainError(f"{what} failed (exit {proc.returncode}): "
                             + (" | ".join(out[:8]) or f"no output from {cmd[0]}"))
    return proc
