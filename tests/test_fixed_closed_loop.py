"""Fixed-point closed loops: agreement with float, the paper's 16-bit claims, overflow
accounting, type tables and determinism."""

import numpy as np
import pytest

from sdtrack.errors import ConfigError, ParameterError
from sdtrack.experiments.paper import (
    PAPER_INITIAL_ERROR,
    paper_controller,
    paper_horizon,
    shipped_type_table,
)
from sdtrack.fixed.fixed import FixedPoint, FixedPointOverflowError
from sdtrack.fixed.fixedtypes import NumericType
from sdtrack.fixed.formats import (
    TypeTable,
    autoscale,
    fraction_length_for,
    load_type_table,
    parse_type_table,
)
from sdtrack.ir.program import trace_loop
from sdtrack.ir.trace import TraceError, Tracer
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import record_ranges, simulate

REF = Sinusoid.paper()
X0 = REF.initial_state(PAPER_INITIAL_ERROR)
T = 0.03
T_END = paper_horizon(T)


@pytest.fixture(scope="module")
def ranges():
    return {c: record_ranges(paper_controller(c), REF, X0, T, T_END) for c in ("sd", "cthold")}


def _run(ctrl, fx, **kw):
    return simulate(paper_controller(ctrl), REF, X0, T, T_END, arithmetic=fx, **kw)


def test_32_bit_sd_agrees_with_float(ranges):
    """At 32 bits the quantization (LSB ~1e-7 m) leaves the loop within 1e-3 m of float."""
    fixed = _run("sd", FixedPoint(autoscale(ranges["sd"], 32)))
    flt = simulate(paper_controller("sd"), REF, X0, T, T_END)
    assert np.max(np.abs(fixed.states[:, :2] - flt.states[:, :2])) < 1e-3
    assert fixed.arithmetic == "fixed32"


def test_16_bit_sd_tracks_and_beats_16_bit_cthold():
    sd = _run("sd", FixedPoint(shipped_type_table("sd")))
    ch = _run("cthold", FixedPoint(shipped_type_table("cthold")))
    e_sd = float(sd.metrics()["max_error_after_2s_m"])
    e_ch = float(ch.metrics()["max_error_after_2s_m"])
    assert sd.arithmetic == "fixed16"
    assert e_sd <= 0.1
    assert e_sd < e_ch


def test_bit_identical_run_to_run_and_across_engines():
    fx = FixedPoint(shipped_type_table("sd"))
    a = _run("sd", fx)
    b = _run("sd", fx)
    c = _run("sd", fx, engine="numpy")
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.inputs, c.inputs)
    np.testing.assert_array_equal(a.states, c.states)


def test_fixed_batch_equals_single(rng):
    fx = FixedPoint(shipped_type_table("sd"))
    x0 = REF.initial_state(rng.uniform(-5, 5, (50, 2)))
    batch = simulate(paper_controller("sd"), REF, x0, T, 1.5, arithmetic=fx)
    one = simulate(paper_controller("sd"), REF, x0[13], T, 1.5, arithmetic=fx)
    np.testing.assert_array_equal(batch.states[13], one.states)


def test_outputs_are_on_the_output_grid():
    table = shipped_type_table("sd")
    res = _run("sd", FixedPoint(table))
    for j, name in enumerate(("u1", "u2")):
        raw = res.inputs[:, j] * 2.0 ** table[name].fraction_length
        np.testing.assert_array_equal(raw, np.round(raw))


def _with(table: TypeTable, **changes) -> TypeTable:
    types = dict(table.types)
    for name, t in changes.items():
        types[name] = t
    return TypeTable(types)


def test_overflow_is_counted_per_signal():
    small = _with(shipped_type_table("sd"), u1=NumericType(True, 16, 12))  # |u1| <= 8
    res = _run("sd", FixedPoint(small))
    assert res.overflow_counts["u1"] > 0
    assert res.overflow_counts["u2"] == 0
    assert any("u1" in e for e in res.events)
    assert np.max(np.abs(res.inputs[:, 0])) <= 8.0


def test_overflow_error_names_signal_step_and_value():
    small = _with(shipped_type_table("sd"), u1=NumericType(True, 16, 12))
    with pytest.raises(FixedPointOverflowError,
                       match=r"signal 'u1' at step k = 0 \(t = 0 s\), loop 0: value -807\.\d+ "
                             r"outside the range \[-8, 7\.99976\] of sfix16_12"):
        _run("sd", FixedPoint(small, on_overflow="error"))


def test_overflow_error_on_a_measurement():
    small = _with(shipped_type_table("sd"), **{"measurement.x1": NumericType(True, 8, 4)})
    with pytest.raises(FixedPointOverflowError, match=r"signal 'measurement\.x1' at step"):
        _run("sd", FixedPoint(small, on_overflow="error"))


def test_missing_and_unknown_signals_are_clear_errors():
    table = shipped_type_table("sd")
    types = dict(table.types)
    del types["u2"]
    types["bogus"] = NumericType(True, 16, 8)
    with pytest.raises(ConfigError, match=r"missing types for signals \['u2'\].*unknown signals "
                                          r"\['bogus'\]"):
        _run("sd", FixedPoint(TypeTable(types)))


def test_shipped_tables_cover_their_laws_and_are_16_bit():
    for c in ("sd", "cthold"):
        table = shipped_type_table(c)
        table.check_signals(trace_loop(paper_controller(c), Unicycle(), fixed=True).signals)
        assert table.word_lengths == {16}


def test_autoscale_chooses_the_best_fitting_fraction():
    for m in (0.3, 1.0, 1.5, 100.0, 807.3):
        for w in (8, 16, 32):
            f = fraction_length_for(m, w, margin=2.0)
            assert 2.0 * m < 2.0 ** (w - 1 - f)  # fits
            assert 2.0 * m >= 2.0 ** (w - 2 - f)  # one more fraction bit would not


def test_autoscaled_table_has_no_overflow(ranges):
    res = _run("sd", FixedPoint(autoscale(ranges["sd"], 16)))
    assert sum(int(v.sum()) for v in res.overflow_counts.values()) == 0


def test_type_table_round_trip(tmp_path):
    table = shipped_type_table("sd")
    p = table.save(tmp_path / "t.toml")
    again = load_type_table(p)
    assert again.types == table.types


@pytest.mark.parametrize(
    "data, match",
    [
        ({"signals": {"u1": {"word": 40, "frac": 3}}}, r"u1.*word_length must be an integer"),
        ({"signals": {"u1": {"frac": 3}}}, "needs word and frac"),
        ({"signals": {"u1": {"word": 16, "frac": 3, "rounding": "Up"}}}, "rounding must be"),
        ({"signals": {}}, "non-empty"),
        ({"types": {}}, "unknown sections"),
        ({"defaults": {"sign": 1}, "signals": {"u1": {"word": 8, "frac": 0}}}, "defaults"),
    ],
)
def test_bad_type_tables(data, match):
    with pytest.raises(ConfigError, match=match):
        parse_type_table(data, "t.toml")


def test_malformed_type_table_file(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text("[signals\n")
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_type_table(p)


def test_fixed_point_options_validated():
    table = shipped_type_table("sd")
    with pytest.raises(ParameterError, match="cordic_iterations"):
        FixedPoint(table, cordic_iterations=0)
    with pytest.raises(ParameterError, match="on_overflow"):
        FixedPoint(table, on_overflow="warn")
    with pytest.raises(ParameterError, match="margin"):
        autoscale({"u1": (0, 1)}, 16, margin=0.5)


def test_tracer_rejects_unnamed_constants_and_branches():
    tr = Tracer()
    a = tr.leaf("a", ("y", 0))
    with pytest.raises(TraceError, match=r"unnamed constant 0\.5"):
        _ = a * 0.5
    with pytest.raises(TraceError, match="cannot branch"):
        bool(a)


def test_fixed_point_with_noise_and_saturation_engines_agree():
    fx = FixedPoint(shipped_type_table("sd"))
    kw = dict(noise_std=[0.02, 0.02, 0.05, 0.002], seed=4, input_limits=[500.0, 60.0],
              arithmetic=fx)
    a = simulate(paper_controller("sd"), REF, np.tile(X0, (3, 1)), T, 1.5, **kw)
    b = simulate(paper_controller("sd"), REF, np.tile(X0, (3, 1)), T, 1.5, engine="numpy", **kw)
    np.testing.assert_array_equal(a.states, b.states)
    assert np.all(np.abs(a.inputs) <= [500.0, 60.0])
