"""The series coefficients and step bounds of the predictive law's solver.

``engine/c/predictive_solver.c`` takes them at run time (:mod:`sdtrack.engine.c_predictive`),
and ``sdtrack codegen`` writes them into the deliverable: one set of numbers for both.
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
