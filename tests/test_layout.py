"""The package's layers (docs/architecture.md): each folder imports only those below it.

Read from the source with ``ast``, lazy imports inside functions included, so that an import
that runs against the layering fails here, not in a later refactoring.
"""

from __future__ import annotations

import ast
from pathlib import Path

import sdtrack

LAYERS = ("errors", "validation", "fixed", "ir", "model", "laws", "engine", "run", "config",
          "deploy", "experiments", "cli")
"""Bottom to top: ``sdtrack.<first part>`` of a module names its layer."""

EXCEPTIONS = {
    ("sdtrack.fixed.fixed", "sdtrack.ir.program"):
        "a fixed-point arithmetic names the reference rows of the traced program",
    ("sdtrack.fixed.formats", "sdtrack.ir.trace"):
        "a type table's accumulator width is the tracer's",
    ("sdtrack.fixed.formats", "sdtrack.run.results"):
        "a type table is written atomically like a result",
    ("sdtrack.engine.c_fixed", "sdtrack.deploy.law"):
        "the fixed-point loop runs the deliverable's sdtrack_step, as SIL does",
    ("sdtrack.engine.run", "sdtrack.run.timing"):
        "a timestamp-aware law under perfect timing reads the perfect table",
    ("sdtrack.laws.nmpc", "sdtrack.engine.c_predictive"):
        "the NMPC peer shares the predictive law's compiled ZOH step",
    ("sdtrack.laws.predictive", "sdtrack.engine.c_predictive"):
        "the law's solve is its solver's C, an extern the engine writes and builds",
    ("sdtrack.config.sweep", "sdtrack.experiments.sweep.execute"):
        "a sweep file's cases are checked by building them as the sweep does",
}
"""Imports against the layering, each with why it stays (the fewer the better)."""

SRC = Path(sdtrack.__file__).parent


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("sdtrack."):
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("sdtrack.")}
    return found


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        if parts:
            out["sdtrack." + ".".join(parts)] = path
    return out


def test_every_module_is_in_a_layer():
    unplaced = [m for m in _modules() if _layer(m) is None]
    assert not unplaced, f"modules outside every layer of LAYERS: {unplaced}"


def test_no_import_runs_against_the_layering():
    upward = []
    for module, path in _modules().items():
        mine = _layer(module)
        for target in _imports(path):
            theirs = _layer(target)
            if theirs is not None and theirs > mine and (module, target) not in EXCEPTIONS:
                upward.append(f"{module} ({LAYERS[mine]}) imports {target} ({LAYERS[theirs]})")
    assert not upward, "\n".join(upward)


def test_every_exception_is_still_needed():
    modules = _modules()
    stale = [pair for pair in EXCEPTIONS
             if pair[0] not in modules or pair[1] not in _imports(modules[pair[0]])]
    assert not stale, f"EXCEPTIONS lists imports that no longer exist: {stale}"


def test_the_checker_sees_a_lazy_upward_import(tmp_path):
    """The checker is not blind to an import inside a function (where most of them are)."""
    path = tmp_path / "m.py"
    path.write_text("def f():\n    from sdtrack.cli.main import app\n    return app\n")
    assert "sdtrack.cli.main" in _imports(path)
    assert _layer("sdtrack.cli.main") > _layer("sdtrack.laws.sd")
