"""Fuzzing the CLI with generated and mutated input files (issue 10).

Scenario files, type tables and sweep files are generated from their schemas and mutated
(wrong types, out of range, missing, extra, huge, NaN, unicode and odd path characters,
corrupted text), then run through the CLI entry points in-process with short horizons.
Every run must end in success (exit 0) or in a ConfigError/ParameterError reported with
exit status 2; no other exception, and no file written outside ``--out``.

Most generated inputs are refused before any simulation, which keeps this fast; the valid
ones run 2 to 4 periods. Figures are replaced by empty files (their content is tested
elsewhere): what matters here is where files land.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections import Counter
from pathlib import Path

import pytest
import typer.main
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sdtrack.cli.main as cli
import sdtrack.run.plots
from sdtrack.errors import ConfigError, ParameterError

runner = CliRunner()
COMMAND = typer.main.get_command(cli.app)  # built once: invoking the Typer app rebuilds it
SCALE = float(os.environ.get("SDTRACK_FUZZ_SCALE", "1"))
"""Multiplies the number of examples (1: 8 000 runs of 10 500 generated files)."""
EXAMPLES = {"simulate": 2500, "autoscale": 2000, "sweep": 2000, "types": 1500}
FILES_PER_RUN = {"simulate": 2, "autoscale": 1, "sweep": 1, "types": 1}


@pytest.fixture(autouse=True)
def _reference_engine(monkeypatch):
    """The commands would compile a C kernel for every random type table (the C engine bakes
    the table in); the CLI's robustness is the same on the numpy reference engine, which
    compiles nothing (and the valid runs are 2 to 4 periods long)."""
    monkeypatch.setenv("SDTRACK_ENGINE", "numpy")


def fuzz_settings(test: str):
    return settings(max_examples=max(int(EXAMPLES[test] * SCALE), 1), deadline=None,
                    derandomize=True, database=None, suppress_health_check=list(HealthCheck))

# ---- a TOML writer for generated values (NaN and inf included) -------------------------------


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k), ensure_ascii=False)} = {_value(x)}"
                                for k, x in v.items()) + " }"
    raise TypeError(v)


def to_toml(data: dict) -> str:
    """Top-level scalars first, then one ``[table]`` per dict value (inline below that)."""
    head = [f"{json.dumps(str(k), ensure_ascii=False)} = {_value(v)}"
            for k, v in data.items() if not isinstance(v, dict)]
    tables = [f"[{json.dumps(str(k), ensure_ascii=False)}]\n"
              + "".join(f"{json.dumps(str(a), ensure_ascii=False)} = {_value(b)}\n"
                        for a, b in v.items())
              for k, v in data.items() if isinstance(v, dict)]
    return "\n".join(head) + "\n\n" + "\n".join(tables)


# ---- strategies -------------------------------------------------------------------------------

ODD_TEXT = st.text(alphabet=st.characters(exclude_categories=("Cs",)), max_size=12)
ODD_PATHS = st.sampled_from(["../x", "a/../../b", "", ".", "..", "[red]x", "x[/]", "é/ü",
                             "a\\b", "types.toml", "missing.toml", "dir/", "~", "$HOME",
                             "p.py:P", "nope.py:X", "math:sqrt", ":", "a:b:c"])
JUNK = st.one_of(st.booleans(), st.integers(-10**20, 10**20),
                 st.floats(allow_nan=True, allow_infinity=True), ODD_TEXT, ODD_PATHS,
                 st.lists(st.integers(-3, 3), max_size=3), st.just({"x": 1}))
_MISSING = object()
HUGE = st.sampled_from([1e9, 1e12, 1e300, 10**18, -1e9, float("nan"), float("inf")])


def field(valid, p_valid: float = 0.9):
    """A field: valid with probability ``p_valid``, else junk, a huge or NaN value, or
    missing."""
    bad = st.one_of(JUNK, HUGE, st.just(_MISSING))
    return st.integers(0, 99).flatmap(lambda i: valid if i < 100 * p_valid else bad)




def _drop_missing(d):
    if isinstance(d, dict):
        return {k: _drop_missing(v) for k, v in d.items() if v is not _MISSING}
    return d


PAIR = st.lists(st.floats(-20, 20), min_size=2, max_size=2)
SMALL_PAIR = st.lists(st.floats(-1, 1), min_size=2, max_size=2)  # a car with a large
# initial error diverges, and DOP853 then takes seconds per hold interval: kept out for speed
REFERENCE = st.one_of(
    st.fixed_dictionaries({"type": field(st.just("sinusoid")), "amplitude": field(PAIR),
                           "velocity": field(st.just([0.0, 1.0]))}),
    st.fixed_dictionaries({"type": field(st.just("circle")),
                           "radius": field(st.floats(1, 50))}),
    st.fixed_dictionaries({"type": field(st.just("figure_eight")),
                           "size": field(st.floats(5, 50))}),
    st.fixed_dictionaries({"type": st.just("spline"),
                           "times": field(st.just([0.0, 1.0, 2.0])),
                           "waypoints": field(st.lists(PAIR, min_size=3, max_size=3))}),
)
GAINS = {"k1": field(st.sampled_from([14.0, 10.0])),  # few values: few compilations
         "k2": field(st.sampled_from([100.0, 60.0]))}
OPTIONS = {"estimator": field(st.sampled_from(["rk4", "RK4"])),  # one kernel
           "delay": field(st.just(1))}
KIND_OPTIONS = {"sd": ("estimator",), "cthold": ("delay",), "ct": ()}
"""Each law kind's options (the case schema has one options model per kind)."""


@st.composite
def controllers(draw) -> dict:
    """A ``[controller]`` table: a kind with its own options and gains, each field valid or
    not (``field``); one time in ten an option of another kind, which must be refused."""
    kind = draw(st.sampled_from(sorted(KIND_OPTIONS)))
    names = list(KIND_OPTIONS[kind])
    if draw(st.integers(0, 9)) == 0:
        names.append(draw(st.sampled_from(sorted(set(OPTIONS) - set(names)))))
    return draw(st.fixed_dictionaries({"kind": field(st.just(kind)), **GAINS,
                                       **{n: OPTIONS[n] for n in names}}))


CONTROLLER = controllers()
PERIOD_STEPS = st.tuples(st.sampled_from([0.03, 0.05]), st.integers(2, 4))


@st.composite
def scenarios(draw) -> dict:
    period, steps = draw(PERIOD_STEPS)
    data = draw(st.fixed_dictionaries({
        "name": field(st.sampled_from(["s", "run_1", "a.b-c"])),
        "plant": field(st.sampled_from(["unicycle", "unicycle", "car", "curvature_unicycle"])),
        "period": field(st.just(period)),
        "t_end": field(st.just(round(period * steps, 10))),
        "steady_state_from": field(st.just(period)),
        "initial_error": field(SMALL_PAIR),
        "controller": field(CONTROLLER),
        "reference": field(REFERENCE),
        "arithmetic": field(st.just("float64"), p_valid=0.7),
    }))
    if draw(st.integers(0, 3)) == 0:
        data["arithmetic"] = "fixed"
        data[draw(st.sampled_from(["word_length", "type_table"]))] = draw(field(
            st.sampled_from([8, 16, "types.toml"])))
    if draw(st.integers(0, 9)) == 0:
        data[draw(ODD_TEXT)] = draw(JUNK)  # an extra key
    return _drop_missing(data)


TABLE_SCENARIO = ('period = 0.03\nt_end = 0.09\nsteady_state_from = 0.03\n'
                  'arithmetic = "fixed"\ntype_table = "types.toml"\n')


def _base_table() -> dict:
    """The autoscaled 16-bit table of TABLE_SCENARIO, as TOML data."""
    import tomllib

    from sdtrack.fixed.formats import autoscale
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import record_ranges

    ref = Sinusoid.paper()
    ranges = record_ranges(EstimatorPredictor(), ref, ref.initial_state((0.0, 0.0)), 0.03, 0.09)
    return tomllib.loads(autoscale(ranges, 16).to_toml())


BASE_TABLE = _base_table()
SIGNALS = sorted(BASE_TABLE["signals"])
SIGNAL_SPEC = st.fixed_dictionaries({
    "word": field(st.integers(2, 32)), "frac": field(st.integers(-70, 70)),
    "signed": field(st.booleans()),
    "rounding": field(st.sampled_from(["Nearest", "Floor", "zero", "Up"]))})


@st.composite
def type_tables(draw) -> dict:
    """The base table with a few signals replaced, removed or added, and odd sections."""
    sig = dict(BASE_TABLE["signals"])
    for name in draw(st.lists(st.sampled_from([*SIGNALS, "nosuch", "[x]"]), max_size=3,
                              unique=True)):
        sig[name] = draw(field(SIGNAL_SPEC, p_valid=0.8))
    data = {"signals": sig if draw(st.integers(0, 19)) else {}}
    if draw(st.booleans()):
        data["defaults"] = draw(field(st.fixed_dictionaries(
            {"overflow": field(st.sampled_from(["Saturate", "Wrap", "x"]))})))
    if draw(st.integers(0, 9)) == 0:
        data[draw(st.sampled_from(["foo", "signal", "[x]"]))] = {}
    return _drop_missing(data)


GRID_AXIS = st.sampled_from([
    ("period", [0.03, 0.05]), ("k1", [12.0]), ("k2", [90.0, 110.0]), ("delay", [1]),
    ("estimator", ["rk4"]), ("word_length", [12, 16]), ("noise_std", [0.01]),
    ("input_limit", [[150.0, 20.0]]), ("initial_error", [[1.0, 0.0]]),
    ("reference.amplitude", [[50.0, 0.0]]), ("arithmetic", ["float64"])])
BAD_GRID_AXIS = st.tuples(st.sampled_from(["period", "k1", "reference", "reference.nosuch",
                                           "bogus", "word_length", "input_limit"]),
                          st.one_of(JUNK, st.lists(JUNK, max_size=2)))
GRID = st.lists(st.integers(0, 99).flatmap(lambda i: GRID_AXIS if i < 90 else BAD_GRID_AXIS),
                max_size=2).map(dict)
DISK = st.fixed_dictionaries({"distribution": field(st.just("disk")),
                              "radius": field(st.floats(0.1, 10))})
GAIN = st.fixed_dictionaries({"distribution": field(st.sampled_from(["uniform", "normal"]),
                                                    p_valid=0.95),
                              "low": field(st.floats(1, 12)), "high": field(st.floats(12, 20))})


@st.composite
def sweeps(draw) -> dict:
    data = draw(st.fixed_dictionaries({
        "name": field(st.sampled_from(["w", "sweep_1"])),
        "seed": field(st.integers(0, 2**64)),
        "t_end": field(st.sampled_from([0.1, 0.15])),
        "steady_state_from": field(st.just(0.05)),
        "chunk_size": field(st.integers(1, 3)),
        "base": field(st.fixed_dictionaries({
            "controller": field(st.sampled_from(["sd", "cthold"])),
            "period": field(st.sampled_from([0.03, 0.05])),
            "arithmetic": field(st.just("float64"), p_valid=0.9)})),
        "grid": field(GRID),
        "random": field(st.fixed_dictionaries({
            "samples": field(st.sampled_from([1, 2, 3])),
            "initial_error": field(DISK), "k1": field(GAIN, p_valid=0.5)})),
    }))
    return _drop_missing(data)


CORRUPT = st.sampled_from(["", "truncate", "garbage", "bytes"])


def _corrupt(text: str, how: str) -> str | bytes:
    if how == "truncate":
        return text[: len(text) // 2]
    if how == "garbage":
        return text.replace("=", "= = [", 1)
    if how == "bytes":
        return text.encode() + b"\xff\xfe"
    return text


# ---- the harness ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    return root


@pytest.fixture(autouse=True)
def _fast_figures_and_recorded_errors(monkeypatch):
    """Empty figure files; every error the CLI reports is recorded with its type."""
    def fake_save(fig, stem, formats=("png", "pdf")):
        import matplotlib.pyplot as plt

        paths = []
        for fmt in formats:
            p = Path(stem).with_suffix(f".{fmt}")
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(b"")
            paths.append(p)
        plt.close(fig)
        return paths

    monkeypatch.setattr(sdtrack.run.plots, "save_figure", fake_save)
    seen: list[BaseException] = []
    real_fail = cli._fail

    def fail(err):
        seen.append(err)
        real_fail(err)

    monkeypatch.setattr(cli, "_fail", fail)
    return seen


SECONDS: Counter = Counter()
OUTCOMES: Counter = Counter()
"""(command, exit status) of every fuzzed run, checked by the last test."""


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if not p.is_dir()}


def _run(label: str, case_dir: Path, inputs: dict[str, str | bytes], args: list[str],
         seen: list, monkeypatch) -> None:
    """Write the inputs into a fresh folder, run the command there, check the outcome."""
    if case_dir.exists():
        shutil.rmtree(case_dir)
    case_dir.mkdir()
    shutil.copy(Path(__file__).resolve().parents[1] / "examples" / "my_plant.py",
                case_dir / "p.py")
    for name, content in inputs.items():
        path = case_dir / name
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    before = _files(case_dir)
    seen.clear()
    monkeypatch.chdir(case_dir)
    t0 = time.perf_counter()
    res = runner.invoke(COMMAND, [*args, "--out", "out"])
    OUTCOMES[label, res.exit_code] += 1
    SECONDS[label, res.exit_code] += time.perf_counter() - t0
    if res.exit_code != 0:
        assert res.exit_code == 2 and isinstance(res.exception, SystemExit), (
            f"{args}: exit {res.exit_code}, {res.exception!r}\n{inputs}\n{res.output}")
        assert len(seen) == 1 and isinstance(seen[0], ConfigError | ParameterError), (
            f"{args}: {seen!r}\n{inputs}")
        assert res.output.startswith("error: ")
    new = _files(case_dir) - before
    outside = {f for f in new if not f.startswith("out" + os.sep) and f != "out"}
    assert not outside, f"{args} wrote outside --out: {outside}\n{inputs}"


@fuzz_settings("simulate")
@given(data=scenarios(), table=type_tables(), how=CORRUPT, which=st.integers(0, 3))
def test_fuzz_simulate(sandbox, _fast_figures_and_recorded_errors, monkeypatch,
                       data, table, how, which):
    """Generated scenario files (with a generated type table beside them) through
    ``simulate``."""
    text = to_toml(data)
    inputs = {"s.toml": _corrupt(text, how) if which == 0 else text,
              "types.toml": _corrupt(to_toml(table), how) if which == 1 else to_toml(table)}
    _run("simulate", sandbox / "sim", inputs, ["simulate", "s.toml"],
         _fast_figures_and_recorded_errors, monkeypatch)


@fuzz_settings("autoscale")
@given(data=scenarios(), how=CORRUPT)
def test_fuzz_autoscale(sandbox, _fast_figures_and_recorded_errors, monkeypatch,
                        data, how):
    """Generated scenario files through ``autoscale`` (its --out is a file: out/t.toml)."""
    inputs = {"s.toml": _corrupt(to_toml(data), how)}
    (sandbox / "auto").mkdir(exist_ok=True)
    _run("autoscale", sandbox / "auto", inputs, ["autoscale", "s.toml", "--out", "out/t.toml"],
         _fast_figures_and_recorded_errors, monkeypatch)


@fuzz_settings("sweep")
@given(data=sweeps(), how=CORRUPT)
def test_fuzz_sweep(sandbox, _fast_figures_and_recorded_errors, monkeypatch, data,
                    how):
    """Generated sweep files through ``sweep``."""
    inputs = {"w.toml": _corrupt(to_toml(data), how)}
    _run("sweep", sandbox / "sweep", inputs, ["sweep", "w.toml"], _fast_figures_and_recorded_errors,
         monkeypatch)


@fuzz_settings("types")
@given(table=type_tables(), how=CORRUPT)
def test_fuzz_type_tables(sandbox, _fast_figures_and_recorded_errors, monkeypatch,
                          table, how):
    """Generated type tables for a fixed-point scenario that is otherwise valid."""
    inputs = {"s.toml": TABLE_SCENARIO, "types.toml": _corrupt(to_toml(table), how)}
    _run("types", sandbox / "types", inputs, ["simulate", "s.toml"],
         _fast_figures_and_recorded_errors, monkeypatch)


def test_fuzz_reached_success_and_refusal():
    """The generators are not vacuous: every kind of input both ran and was refused, and
    together they generated at least 10 000 files."""
    if not OUTCOMES:
        pytest.skip("run together with the fuzz tests")
    print(dict(OUTCOMES), {k: round(v, 1) for k, v in SECONDS.items()})
    runs = Counter()
    for (label, code), n in OUTCOMES.items():
        assert code in (0, 2)
        runs[label] += n
    for label in EXAMPLES:
        assert OUTCOMES[label, 0] > 0 and OUTCOMES[label, 2] > 0, dict(OUTCOMES)
    files = sum(FILES_PER_RUN[label] * n for label, n in runs.items())
    if SCALE >= 1:
        assert files >= 10_000, (files, dict(OUTCOMES))
