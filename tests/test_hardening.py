"""The defects of issue 10, each with its reproduction: refused before work, clearly."""

import json
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sdtrack.cli.main import app
from sdtrack.config.scenario import check_scenario, load_scenario, parse_scenario
from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.sweep import load_results, parse_sweep, run_sweep
from sdtrack.experiments.sweep.execute import check_sweep
from sdtrack.experiments.sweep.store import chunk_path
from sdtrack.fixed.formats import fraction_length_for, max_fraction_length, parse_type_table
from sdtrack.model.references import Sinusoid, check_reference
from sdtrack.validation import check_run_size

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
runner = CliRunner()
SHORT = 'period = 0.03\nt_end = 0.6\nsteady_state_from = 0.3\n'
TINY_SWEEP = {
    "name": "tiny", "seed": 1, "t_end": 0.6, "steady_state_from": 0.3, "chunk_size": 10,
    "grid": {"period": [0.03, 0.05]},
    "random": {"samples": 30, "initial_error": {"distribution": "disk", "radius": 5.0}},
}


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


# ---- 1. size guards -------------------------------------------------------------------------

def test_huge_scenario_refused_with_estimate_and_way_out(tmp_path):
    sc = _write(tmp_path / "big.toml", "period = 0.01\nt_end = 1e9\n")
    res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "TiB of memory" in res.output and "shorter t_end" in res.output
    assert not (tmp_path / "o").exists()


def test_check_run_size_gives_the_estimate():
    nbytes, seconds = check_run_size(10, 100, 4, 2, what="x")
    assert 10 * 101 * 6 * 8 <= nbytes < 10 * 101 * 20 * 8 and seconds > 0
    with pytest.raises(ParameterError, match=r"thing: 1,000,000 loop\(s\).*GiB.*way"):
        check_run_size(10**6, 10**4, 4, 2, what="thing", way_out="way")


def test_huge_sweep_horizon_refused_before_the_store(tmp_path):
    sweep = _write(tmp_path / "w.toml", json_to_toml({**TINY_SWEEP, "t_end": 1e9}))
    res = runner.invoke(app, ["sweep", str(sweep), "--out", str(tmp_path / "s")])
    assert res.exit_code == 2 and "one chunk" in res.output and "TiB" in res.output
    assert "smaller chunk_size" in res.output and not (tmp_path / "s").exists()


def test_huge_samples_chunk_cost_does_not_grow():
    spec = parse_sweep({"t_end": 4.0, "grid": {"period": [0.01 * (i + 1) for i in range(10)]},
                        "random": {"samples": 10**8, "initial_error":
                                   {"distribution": "disk", "radius": 10.0},
                                   "k1": {"distribution": "uniform", "low": 10, "high": 20}}})
    assert spec.n_chunks == 10 * 10**4
    t0 = time.perf_counter()
    d = spec.draws(3, 5_000_000, 5_010_000)
    assert time.perf_counter() - t0 < 1.0
    assert d["initial_error"].shape == (10_000, 2) and d["k1"].shape == (10_000,)
    # a case's draw does not depend on the range it is drawn in
    small = spec.draws(3, 5_000_500, 5_000_600)
    np.testing.assert_array_equal(small["k1"], d["k1"][500:600])
    assert check_sweep(spec, "unused-store") > 3600  # the estimate is returned, it is large


def test_huge_grid_not_materialised(tmp_path):
    t0 = time.perf_counter()
    spec = parse_sweep({"grid": {"k1": list(np.linspace(1, 20, 1000)),
                                 "k2": list(np.linspace(1, 200, 1000)),
                                 "delay": list(range(65))}, "base": {"controller": "cthold"}})
    assert time.perf_counter() - t0 < 5.0
    assert spec.n_points == 65 * 10**6 and spec.grid_point(65 * 10**6 - 1)["delay"] == 64
    with pytest.raises(ParameterError, match="chunks"):
        run_sweep(spec, tmp_path / "s")
    assert not (tmp_path / "s").exists()


# ---- 2. sweep stores ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_store(tmp_path_factory):
    store = tmp_path_factory.mktemp("tiny") / "s"
    run_sweep(parse_sweep(TINY_SWEEP), store)
    return store


def test_truncated_and_swapped_chunks_are_detected_and_recomputed(tiny_store, tmp_path):
    good = load_results(tiny_store)
    store = tmp_path / "s"
    shutil.copytree(tiny_store, store)
    with open(chunk_path(store, 1), "r+b") as fh:
        fh.truncate(500)
    shutil.copy(chunk_path(store, 2), chunk_path(store, 4))
    with pytest.raises(ConfigError, match=r"corrupt \(part-000001, part-000004"):
        load_results(store)
    res = runner.invoke(app, ["sweep-report", str(store)])
    assert res.exit_code == 2 and "part-000001" in res.output
    info = run_sweep(parse_sweep(TINY_SWEEP), store, resume=True)
    assert info["computed"] == 2
    assert load_results(store).equals(good)
    assert chunk_path(store, 4).read_bytes() == chunk_path(tiny_store, 4).read_bytes()


def test_corrupt_spec_json_is_a_clear_error(tiny_store, tmp_path):
    store = tmp_path / "s"
    shutil.copytree(tiny_store, store)
    (store / "spec.json").write_text('{"spec": {"name": ')
    with pytest.raises(ConfigError, match=r"spec\.json is corrupt"):
        load_results(store)
    with pytest.raises(ConfigError, match=r"spec\.json is corrupt"):
        run_sweep(parse_sweep(TINY_SWEEP), store, resume=True)


# ---- 3. names -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["../../escaped", "", ".hidden", "a/b", "a\\b", "x" * 101])
def test_unsafe_names_refused(name, tmp_path):
    with pytest.raises(ConfigError, match="name must be a file stem"):
        parse_scenario({"name": name, "period": 0.03, "t_end": 3.0})
    with pytest.raises(ConfigError, match="name must be a file stem"):
        parse_sweep({"name": name})


# ---- 4. markup ------------------------------------------------------------------------------

def test_bracketed_paths_are_printed_verbatim(tmp_path):
    res = runner.invoke(app, ["simulate", "[/x].toml", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "[/x].toml" in res.output
    res = runner.invoke(app, ["simulate", "run[red]/s.toml", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "run[red]/s.toml" in res.output


def test_section_names_and_units_survive(tmp_path):
    _write(tmp_path / "t.toml", "[signals]\n")
    sc = _write(tmp_path / "s.toml", SHORT + 'arithmetic = "fixed"\ntype_table = "t.toml"\n')
    res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "a non-empty [signals] table" in res.output
    res = runner.invoke(app, ["wordlength", "--help"])
    assert "Sample period [ms]" in res.output


def test_piped_table_has_header_and_full_numbers(tmp_path):
    sc = _write(tmp_path / "s.toml", SHORT)
    res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "| T [s] |" in res.output and "…" not in res.output
    row = next(line for line in res.output.splitlines() if line.startswith("| sd "))
    err = float(row.split("|")[4])
    metrics = (tmp_path / "o" / "scenario.metrics.csv").read_text().splitlines()
    assert repr(err) in metrics[1]  # the full-precision number, as in the CSV


# ---- 5. plants ------------------------------------------------------------------------------

PLANT_HEAD = "from sdtrack.model.plants import FlatPlant\n"


@pytest.mark.parametrize("body, match", [
    ("class P(FlatPlant:\n    pass\n", "syntax error"),
    ("raise RuntimeError('boom')\n", "RuntimeError: boom"),
    ("from examples_my_plant import X\n", "ModuleNotFoundError"),
    ("class P(FlatPlant):\n    def f(self, x): ...\n", "does not define"),
    ("class P:\n    pass\n", "must be a FlatPlant subclass"),
])
def test_plant_file_errors(tmp_path, body, match):
    _write(tmp_path / "p.py", PLANT_HEAD + body)
    res = runner.invoke(app, ["convergence", "--plant", f"{tmp_path / 'p.py'}:P",
                              "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and match in res.output, res.output
    assert not (tmp_path / "o").exists()


def test_plant_needing_arguments(tmp_path):
    line = "    tau: float = 2.0  # s, speed lag (a parameter: a dataclass field)\n"
    src = (EXAMPLES / "my_plant.py").read_text()
    assert line in src
    src = src.replace(line, "    tau: float  # no default: the constructor needs it\n")
    _write(tmp_path / "p.py", src)
    res = runner.invoke(app, ["convergence", "--plant", f"{tmp_path / 'p.py'}:DraggedUnicycle",
                              "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "without arguments" in res.output


def test_relative_plant_resolved_from_the_scenario_folder(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    shutil.copy(EXAMPLES / "my_plant.py", tmp_path / "sub" / "p.py")
    sc = _write(tmp_path / "sub" / "s.toml", SHORT + 'plant = "p.py:DraggedUnicycle"\n')
    monkeypatch.chdir(tmp_path)
    plant, _, _ = check_scenario(load_scenario(sc), sc.parent)
    assert plant.name == "dragged_unicycle"
    with pytest.raises(ConfigError, match="no such file"):
        check_scenario(load_scenario(sc), tmp_path)


# ---- 6. type tables -------------------------------------------------------------------------

@pytest.mark.parametrize("frac", [64, -64, 61, -61])
def test_fraction_length_beyond_the_accumulator_refused(frac):
    with pytest.raises(ConfigError, match=r"frac = .* allows frac in \[-60, 60\]"):
        parse_type_table({"signals": {"u1": {"word": 16, "frac": frac}}})
    parse_type_table({"signals": {"u1": {"word": 16, "frac": int(np.sign(frac)) * 60}}})


def test_check_representable_for_api_tables():
    from sdtrack.fixed.fixedtypes import NumericType
    from sdtrack.fixed.formats import check_representable

    check_representable({"u1": NumericType(True, 16, 60)})
    with pytest.raises(ParameterError, match=r"signal 'u1': frac = 64"):
        check_representable({"u1": NumericType(True, 16, 64)})


def test_every_representable_fraction_length_runs():
    """The extremes the validator accepts run without an exception, on both engines."""
    from sdtrack.engine.c_build import available
    from sdtrack.fixed.fixed import FixedPoint
    from sdtrack.fixed.fixedtypes import NumericType
    from sdtrack.fixed.formats import TypeTable
    from sdtrack.laws import CTHold, EstimatorPredictor
    from sdtrack.run.simulate import record_ranges, simulate

    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    for ctrl in (EstimatorPredictor(), CTHold()):
        names = record_ranges(ctrl, ref, x0, 0.03, 0.09)
        for frac in (-max_fraction_length(16), max_fraction_length(16)):
            for word in (2, 32):
                table = TypeTable({k: NumericType(True, word, frac) for k in names})
                for engine in ("c", "numpy") if available() else ("numpy",):
                    simulate(ctrl, ref, x0, 0.03, 0.09, arithmetic=FixedPoint(table),
                             engine=engine)


def test_autoscale_stays_representable():
    for word in (2, 16, 32):
        for mag in (1e-300, 1e-30, 1.0, 1e30, 1e300):
            assert abs(fraction_length_for(mag, word)) <= max_fraction_length(word)


def test_type_that_cannot_hold_its_range_warns(tmp_path):
    _write(tmp_path / "t.toml", "")
    res = runner.invoke(app, ["autoscale", str(_write(tmp_path / "s.toml", SHORT)),
                              "--out", str(tmp_path / "t.toml")])
    assert res.exit_code == 0, res.output
    text = re.sub(r'^("u1" = \{ signed = true, word = 16, frac = )-?\d+', r"\g<1>14",
                  (tmp_path / "t.toml").read_text(), flags=re.M)
    assert "frac = 14," in text
    (tmp_path / "t.toml").write_text(text)
    sc = _write(tmp_path / "f.toml", SHORT + 'arithmetic = "fixed"\ntype_table = "t.toml"\n')
    res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "sfix16_14 of signal 'u1'" in res.output and "will overflow" in res.output


def test_unknown_section_message_keeps_its_brackets(tmp_path):
    with pytest.raises(ConfigError, match=r"allowed: \[defaults\], \[signals\]"):
        parse_type_table({"foo": {}})


# ---- 7. checks before work ------------------------------------------------------------------

def test_steady_state_after_horizon_refused_at_load():
    with pytest.raises(ConfigError, match=r"steady_state_from = 2\.0 s must lie before t_end"):
        parse_scenario({"period": 0.03, "t_end": 1.5})


def test_bad_out_found_before_simulating(tmp_path):
    (tmp_path / "file").write_text("x")
    sc = _write(tmp_path / "s.toml", SHORT)
    t0 = time.perf_counter()
    res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "file" / "o")])
    assert res.exit_code == 2 and "is not a folder" in res.output
    assert time.perf_counter() - t0 < 5 and (tmp_path / "file").read_text() == "x"


@pytest.mark.parametrize("random", [
    {"k1": {"distribution": "normal", "mean": 14.0, "std": 1.0}},
    {"k2": {"distribution": "uniform", "low": -1.0, "high": 5.0}},
    {"k1": {"distribution": "uniform", "low": [1.0, 2.0], "high": [3.0, 4.0]}},
])
def test_random_gains_that_can_be_nonpositive_refused(tmp_path, random):
    sweep = _write(tmp_path / "w.toml", json_to_toml({**TINY_SWEEP, "random": random}))
    res = runner.invoke(app, ["sweep", str(sweep), "--out", str(tmp_path / "s")])
    assert res.exit_code == 2 and re.search(r"random: k[12]: ", res.output), res.output
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("address", ["garbage", "tcp://", "http://x:1", "tcp://a b:1"])
def test_malformed_scheduler_refused_before_the_store(tmp_path, address):
    sweep = _write(tmp_path / "w.toml", json_to_toml(TINY_SWEEP))
    res = runner.invoke(app, ["sweep", str(sweep), "--out", str(tmp_path / "s"),
                              "--scheduler", address])
    assert res.exit_code == 2 and "scheduler must be a Dask address" in res.output
    assert not (tmp_path / "s").exists()


def test_unquoted_reference_axis_is_read(tmp_path):
    spec = parse_sweep({"grid": {"reference": {"amplitude": [[50.0, 0.0], [20.0, 0.0]]}}})
    assert spec.axes == ("reference.amplitude",) and spec.n_points == 2


# ---- 8. umask -------------------------------------------------------------------------------

def test_outputs_respect_the_umask(tmp_path):
    sc = _write(tmp_path / "s.toml", SHORT)
    old = os.umask(0o027)
    try:
        res = runner.invoke(app, ["simulate", str(sc), "--out", str(tmp_path / "o")])
    finally:
        os.umask(old)
    assert res.exit_code == 0, res.output
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "o").iterdir()}
    assert modes and set(modes.values()) == {0o640}, modes


# ---- 11. API edges --------------------------------------------------------------------------

def test_api_edges():
    with pytest.raises(ParameterError, match="reference must be a Reference"):
        check_reference(None)
    with pytest.raises(ParameterError, match="reference must be a Reference"):
        check_reference([])
    check_reference(Sinusoid.paper())
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.run.simulate import simulate

    ref = Sinusoid.paper()
    res = simulate(EstimatorPredictor(), ref, ref.initial_state((1.0, 0.0)), 0.03, 0.3)
    with pytest.raises(ParameterError, match="steady_state_from must be a finite number >= 0"):
        res.metrics(-1)
    with pytest.raises(ParameterError, match="steady_state_from must be a finite number >= 0"):
        res.metrics(float("nan"))


def json_to_toml(d: dict, prefix: str = "") -> str:
    """A small TOML writer for the nested dicts of these tests (tables and inline values)."""
    def val(v):
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        return json.dumps(v)

    head = [f"{k} = {val(v)}" for k, v in d.items() if not isinstance(v, dict)]
    tables = [f"\n[{prefix}{k}]\n" + "\n".join(f'"{a}" = {val(b)}' for a, b in v.items())
              for k, v in d.items() if isinstance(v, dict)]
    return "\n".join(head) + "\n" + "\n".join(tables) + "\n"


def test_diverged_loop_skips_the_intersample_integration(monkeypatch):
    """A diverged loop of a plant without an exact step once took ~25 s per 3 periods
    integrating its hold intervals for the intersample metric and the plot."""
    import matplotlib.pyplot as plt

    from sdtrack.experiments.tables import metrics_row
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.run.results import SimulationResult
    from sdtrack.run.simulate import simulate

    ref = Sinusoid.paper()
    res = simulate(EstimatorPredictor(), ref, ref.initial_state((1.0, 0.0)), 0.03, 0.3)
    states = res.states.copy()
    states[5:] = np.inf
    bad = SimulationResult(res.times, states, res.inputs, res.reference, res.controller,
                           res.period, res.arithmetic, res.plant, references=res.references)
    assert bad.diverged

    def no_dense(*args, **kwargs):
        raise AssertionError("dense() called for a diverged loop")

    monkeypatch.setattr(SimulationResult, "dense", no_dense)
    row = metrics_row(bad, "x.csv", 0.1)
    assert row["max_intersample_error_after_2s_m"] == np.inf
    fig, ax = plt.subplots()
    bad.plot("position", ax=ax)
    plt.close(fig)


def test_a_bad_reference_is_described_not_printed():
    """An error quotes a value's type and shape, never a whole array (issue 20)."""
    with pytest.raises(ParameterError, match=r"got ndarray of shape \(1000, 2\)$"):
        check_reference(np.zeros((1000, 2)))
