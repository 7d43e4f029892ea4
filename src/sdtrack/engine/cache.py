"""The on-disk kernel cache: generated modules named by the hash of their content.

A reference-loop module's text (:func:`sdtrack.engine.codegen.module_source`) is hashed
together with the package version and the source of every module the text imports (the float
and integer primitives). The module is written once to ``<cache>/<hash>.py`` and imported from
there; the C engine's libraries live in the same folder (:mod:`sdtrack.engine.c_build`), so a
new process loads a kernel instead of compiling it. Since the name *is* the content, a
changed law, plant, primitive or package version gives a new name: an entry can never be
stale, only unused.

The folder is ``platformdirs.user_cache_dir("sdtrack")/kernels``, or ``$SDTRACK_CACHE_DIR``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
from functools import cache
from pathlib import Path
from types import ModuleType

from sdtrack import __version__

ENV_VAR = "SDTRACK_CACHE_DIR"
_RUNTIME_MODULES = ("engine/array_math.py", "fixed/intops.py",
                    "fixed/fixedtypes.py", "fixed/fixed.py")
_LOADED: dict[str, ModuleType] = {}


def cache_dir() -> Path:
    """Where kernel modules are kept (created on first use)."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_dir("sdtrack")) / "kernels"


@cache
def runtime_fingerprint() -> str:
    """Hash of the package version and the primitives' sources."""
    h = hashlib.sha256(f"sdtrack {__version__}".encode())
    root = Path(__file__).resolve().parent.parent
    for rel in _RUNTIME_MODULES:
        h.update((root / rel).read_bytes())
    return h.hexdigest()


def kernel_name(source: str) -> str:
    """The module name of a kernel: ``sdtrack_kernel_<hash of source and runtime>``."""
    h = hashlib.sha256(runtime_fingerprint().encode())
    h.update(source.encode())
    return f"sdtrack_kernel_{h.hexdigest()[:24]}"


def _write(path: Path, source: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(source)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)  # atomic: a concurrent process sees the old file or the new one
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@cache
def _private_dir() -> Path:
    return Path(tempfile.mkdtemp(prefix="sdtrack-kernels-"))


def load(source: str) -> ModuleType:
    """Import the kernel module with this text, writing it to the cache first if needed."""
    name = kernel_name(source)
    module = _LOADED.get(name)
    if module is not None:
        return module
    folder = cache_dir()
    path = folder / f"{name}.py"
    try:
        if not path.is_file() or path.read_text() != source:
            _write(path, source)
    except OSError:
        # An unwritable cache: keep the kernel in a private folder for this process only.
        path = _private_dir() / f"{name}.py"
        _write(path, source)
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _LOADED[name] = module
    return module
