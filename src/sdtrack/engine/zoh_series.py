"""The series and step bounds the predictive law's loops share (numba kernel and C twin).

Kept apart from :mod:`sdtrack.engine.predictive_kernel` so that the C loop can read them
without importing numba (about 0.4 s per process). numba freezes them into the kernels it
caches on disk and only notices edits of ``predictive_kernel.py``: after changing a value
here, touch that file (or clear the kernel cache). ``tests/test_predictive.py`` compares the
numba and C loops bit for bit, so a stale kernel fails there.
"""

from __future__ import annotations

import math

import numpy as np

SERIES_BELOW = 0.5
"""Below this ``|phi|`` the shape functions are evaluated by their series."""
MAX_DV = 10.0
"""A Gauss-Newton step changes the speed at the end of a period by at most this (m/s)."""
MAX_DTH = 0.5
"""... and the heading turned over a period by at most this (rad)."""
N_SERIES = 10
# sinc = sum (-1)^n phi^2n / (2n+1)!, g = sum (-1)^n phi^(2n+1) / ((2n+1)! (2n+3)),
# h = sum (-1)^n phi^2n / ((2n)! (2n+3))  (moments of e^{i phi s} on [-1, 1], halved)
SINC = np.array([(-1.0) ** n / math.factorial(2 * n + 1) for n in range(N_SERIES)])
G = np.array([(-1.0) ** n / (math.factorial(2 * n + 1) * (2 * n + 3)) for n in range(N_SERIES)])
H = np.array([(-1.0) ** n / (math.factorial(2 * n) * (2 * n + 3)) for n in range(N_SERIES)])
