"""Run by ``tests/test_zig.py`` in a process whose PATH has no C compiler: everything
compiled must come from ``zig cc`` (the ziglang wheel) and give the bits of the Python
reference loop (IEEE order: ``-ffp-contract=off``; the reference engine's sin, cos and atan2
are the C library's, through a zig-compiled engine/c/libm.c; fixed point is integers)."""

import numpy as np

from sdtrack.deploy.sil import run_sil
from sdtrack.engine.compiler import ZIG_CC, find_cc
from sdtrack.experiments.paper import shipped_type_table
from sdtrack.fixed.fixed import FixedPoint
from sdtrack.laws import CTHold, EstimatorPredictor
from sdtrack.laws.predictive import PredictiveSD
from sdtrack.model.plants import Unicycle
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

assert find_cc() == ZIG_CC, find_cc()
ref = Sinusoid(amplitude=(50.0, 0.0), frequency=(2.0, 0.0), velocity=(0.0, 1.0))
x0 = ref.initial_state(np.random.default_rng(3).uniform(-10, 10, (3, 2)))
cases = [(EstimatorPredictor(), None), (CTHold(delay=1), None),
         (EstimatorPredictor(), FixedPoint(shipped_type_table("sd"))),
         (CTHold(), FixedPoint(shipped_type_table("cthold")))]
for law, fx in cases:
    a = simulate(law, ref, x0, 0.03, 1.5, arithmetic=fx, engine="numpy")
    c = simulate(law, ref, x0, 0.03, 1.5, arithmetic=fx, engine="c")
    assert np.array_equal(a.states, c.states, equal_nan=True), (law, fx)
    assert np.array_equal(a.inputs, c.inputs, equal_nan=True), (law, fx)
p = simulate(PredictiveSD(5), ref, x0, 0.03, 1.5, engine="c")  # kernel and solver by zig cc
assert p.metrics(1.0)["max_error_after_2s_m"].max() < 1e-3  # measured 2.1e-5 with gcc
for fx in (None, FixedPoint(shipped_type_table("sd"))):
    sil = run_sil(EstimatorPredictor(), ref, x0[0], 0.03, 1.5, plant=Unicycle(),
                  arithmetic=fx)
    assert max(sil.mismatch().values()) <= (0.0 if fx else 1e-12), sil.mismatch()
print("zig cc: C engine and SIL agree")
