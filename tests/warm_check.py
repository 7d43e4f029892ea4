"""Run by ``tests/test_engine.py`` in a new process: one CT+Hold run on the engine named by
the first argument, printing its final error (the kernel cache is the test's)."""

import sys

import numpy as np

from sdtrack.laws import CTHold
from sdtrack.model.references import Sinusoid
from sdtrack.run.simulate import simulate

ref = Sinusoid.paper()
r = simulate(CTHold(delay=2), ref, ref.initial_state(np.array([1.0, 1.0])), 0.01, 0.5,
             engine=sys.argv[1])
print(repr(float(r.errors[-1])))
