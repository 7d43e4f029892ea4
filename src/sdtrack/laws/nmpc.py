"""The peer of the predictive SD law: the same problem (P1) solved by IPOPT (CasADi).

Optional (``pip install sdtrack[mpc]``). Same causality (the estimate (29) from
``y_{k-1}, U_{k-1}``, by the plant's own hold step), same exact ZOH model, same cost
(positions at ``M`` points per period over ``H`` periods, the terminal flat-velocity and
effort terms) and constraints (``|u_i| <= L_i``, ``V >= V_min`` at the end of every period),
but each period's problem is solved to IPOPT's tolerance (single shooting, exact derivatives
by CasADi's AD), warm-started from the previous plan shifted by the periods since it.

:class:`NMPCPeer` is a state machine of the one loop like every law: its state is the last
sample and input, the warm-start plan and the step it was computed at; its solve is an extern
(:mod:`sdtrack.ir.externs`) with a CasADi implementation, one loop at a time, so it runs on the
numpy reference engine with the loop's timing faults, noise, limits and metrics-only runs.
The step index of the preview advances by the board's measured interval since the last run
(``timing.interval``, rounded to periods), so a skipped or discarded step does not shift it.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from sdtrack.errors import ParameterError
from sdtrack.ir.externs import Extern, config_name, register
from sdtrack.laws.contract import DigitalController
from sdtrack.laws.predictive import PredictiveSD


def casadi_available() -> bool:
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def _zoh(ca, x, a, w, tau):
    """The exact ZOH step of (25) in CasADi (series for ``|phi| < 1e-3``)."""
    phi = 0.5 * w * tau
    small = ca.fabs(phi) < 1e-3
    phi_s = ca.if_else(small, 1.0, phi)
    sinc = ca.if_else(small, 1 - phi**2 / 6 + phi**4 / 120, ca.sin(phi_s) / phi_s)
    g = ca.if_else(small, phi / 3 - phi**3 / 30,
                   (ca.sin(phi_s) - phi_s * ca.cos(phi_s)) / phi_s**2)
    c, s = ca.cos(x[3] + phi), ca.sin(x[3] + phi)
    travel = (x[2] * tau + 0.5 * a * tau**2) * sinc
    bend = 0.5 * a * tau**2 * g
    return ca.vertcat(x[0] + travel * c - bend * s, x[1] + travel * s + bend * c,
                      x[2] + a * tau, x[3] + w * tau)


_NMPC_PARAMS = ("period", "phi.1.0", "phi.1.1")


def _problem(law: PredictiveSD, period: float, max_iter: int, tol: float) -> Any:
    """The CasADi solver of (P1) for ``law`` at ``period``: decision ``2H`` inputs,
    parameters ``x_hat``, the reference points and the terminal velocity."""
    import casadi as ca

    h, m = law.horizon, law.points
    u = ca.SX.sym("u", 2 * h)
    p = ca.SX.sym("p", 4 + 2 * h * m + 2)  # x_hat, reference points, terminal velocity
    x = p[:4]
    cost = 0
    speeds = []
    for i in range(h):
        a, w = u[2 * i], u[2 * i + 1]
        for j in range(1, m + 1):
            xm = _zoh(ca, x, a, w, j * period / m)
            q = 4 + 2 * (i * m + j - 1)
            cost += 0.5 * ((xm[0] - p[q]) ** 2 + (xm[1] - p[q + 1]) ** 2)
        x = _zoh(ca, x, a, w, period)
        speeds.append(x[2])
    tv = law.terminal * period
    cost += 0.5 * tv**2 * ((x[2] * ca.cos(x[3]) - p[-2]) ** 2
                           + (x[2] * ca.sin(x[3]) - p[-1]) ** 2)
    cost += 0.5 * law.effort * (period**2 / 2) ** 2 * ca.sumsqr(u)
    g = ca.vertcat(*speeds)
    return ca.nlpsol("p1", "ipopt", {"x": u, "p": p, "f": cost, "g": g},
                     {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                      "ipopt.max_iter": max_iter, "ipopt.tol": tol,
                      "ipopt.warm_start_init_point": "yes"})


def solve_extern(law: PredictiveSD, reference: Any, max_iter: int, tol: float,
                 seconds: list[float] | None = None) -> Extern:
    """One period of the NMPC as an extern, one loop per call. Inputs: ``x_hat`` (4), ``z_d``
    at the run's start (checked against ``reference``: the preview is this reference's)
    and ``z_d'`` there (2 + 2), the step of the last run, the measured interval since it,
    ``first`` (1 at ``k = 0``),
    ``T``, the error transition's second row (the SD warm start of ``k = 0``) and the plan
    (``2H``). Outputs: the plan, the step ``k`` and ``U_k`` (the plan's first input within
    the limits). Counts ``solver_failed``; appends the wall time of each IPOPT solve to
    ``seconds``."""
    h, m = law.horizon, law.points
    lim = np.minimum(np.asarray(law.limits, dtype=float), 1e19)
    box = np.tile(lim, h)
    v_min = -1e19 if law.v_min is None else law.v_min
    solvers: dict[float, Any] = {}

    def numpy(*a):
        from sdtrack.engine.c_predictive import sd_input

        x_hat, z0 = np.array(a[:4]), np.array(a[4:8]).reshape(2, 2)
        k_last, interval, first, period, phi21, phi22 = a[8:14]
        plan = np.array(a[14:])
        if first > 0.5:
            k = 0
            r0 = reference.derivatives(np.array([0.0, period]))
            if not np.allclose(r0[0, :2], z0, rtol=1e-12, atol=1e-12):
                raise ParameterError("the NMPCPeer was built for another reference than the "
                                     "run's: build it with the reference you simulate")
            plan = np.tile(sd_input(x_hat, r0[0, 0], r0[0, 1], r0[1, 1], phi21, phi22,
                                    period), h)
        else:
            d = min(max(1, round(interval / period)), h)  # periods since the last run
            k = int(k_last) + max(1, round(interval / period))
            plan = np.concatenate([plan[2 * d:], np.tile(plan[-2:], d)])
        zq = reference.derivatives((k * m + 1 + np.arange(h * m)) * (period / m))[:, 0, :]
        dz = reference.derivatives(np.array([(k + h) * period]))[0, 1, :]
        if period not in solvers:
            solvers[period] = _problem(law, period, max_iter, tol)
        solver = solvers[period]
        t0 = time.perf_counter()
        sol = solver(x0=np.clip(plan, -box, box), p=np.concatenate([x_hat, zq.ravel(), dz]),
                     lbx=-box, ubx=box, lbg=v_min, ubg=1e19)
        if seconds is not None:
            seconds.append(time.perf_counter() - t0)
        failed = not solver.stats()["success"]
        plan = np.asarray(sol["x"]).ravel()
        u = np.clip(plan[:2], -np.asarray(law.limits), np.asarray(law.limits))
        return (*plan, float(k), *u, int(failed))

    config = (law.horizon, law.points, law.effort, law.terminal, law.limits, law.v_min,
              float(law.k1), float(law.k2), max_iter, tol, reference)
    return register(Extern(config_name("nmpc.solve", *config), 14 + 2 * h, 2 * h + 3, numpy,
                           vectorized=False, counters=("solver_failed",),
                           title="one period of the NMPC peer, (P1) by IPOPT",
                           why_no_c="IPOPT runs through CasADi in Python; the predictive "
                                    "law (kind = 'predictive') is the C form of (P1)"))


class NMPCPeer(DigitalController):
    """The NMPC peer of ``law`` (see the module docstring) in the one loop.

    Parameters
    ----------
    law : PredictiveSD
        The problem (P1): its ``H``, ``M``, weights, limits, ``v_min`` and gains (the SD warm
        start at ``k = 0``).
    reference : Reference
        The reference it previews (the run's; checked at ``k = 0``).
    max_iter, tol : int, float
        IPOPT's iteration limit and tolerance.
    """

    name = "nmpc"
    requires = frozenset({"unicycle_states", "unicycle_hold"})
    timing_inputs = ("interval",)
    param_names = _NMPC_PARAMS

    def __init__(self, law: PredictiveSD, reference: Any, *, max_iter: int = 100,
                 tol: float = 1e-8) -> None:
        if not isinstance(law, PredictiveSD):
            raise ParameterError(f"law must be a PredictiveSD (the problem (P1)), got "
                                 f"{type(law).__name__}")
        if np.ndim(law.k1) or np.ndim(law.k2):
            raise ParameterError("the NMPC peer takes scalar gains k1, k2")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ParameterError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        if not (isinstance(tol, int | float) and 0 < tol < 1):
            raise ParameterError(f"tol must be a number in (0, 1), got {tol!r}")
        if not casadi_available():
            raise ParameterError("the NMPC peer needs CasADi: pip install 'sdtrack[mpc]'")
        self.law, self.reference = law, reference
        self.solve_seconds: list[float] = []
        """The wall time of every IPOPT solve of the peer's runs, in call order."""
        self.solve = solve_extern(law, reference, max_iter, tol, self.solve_seconds)

    @property
    def structure(self) -> tuple:
        return ("nmpc", self.solve.name)

    def gains(self) -> tuple[np.ndarray, ...]:
        return ()

    def params(self, period: float) -> dict[str, np.ndarray]:
        from sdtrack.laws.sd import error_transition

        phi = error_transition(self.law.k1, self.law.k2, period)
        return {"period": np.asarray(period, dtype=float),
                "phi.1.0": np.asarray(phi[1, 0]), "phi.1.1": np.asarray(phi[1, 1])}

    def supports(self, plant: Any) -> None:
        self.law.supports(plant)

    def counter_events(self, totals: dict[str, int]) -> list[str]:
        n = totals.get("solver_failed", 0)
        return [f"IPOPT did not report success in {n} NMPC solve(s)"] if n else []

    def _solve(self, xp, x_hat, ref_now, p, state, first):
        h2 = 2 * self.law.horizon
        plan = state[6:6 + h2] if state else (0.0,) * h2
        k_last = state[6 + h2] if state else 0.0
        out = xp.call(self.solve.name, *x_hat, *ref_now[0], *ref_now[1], k_last,
                      p["timing.interval"],
                      first, p["period"], p["phi.1.0"], p["phi.1.1"], *plan)
        return out[h2 + 1:], out[:h2 + 1]

    def init(self, xp, plant, y, ref_now, ref_next, p):
        u, rest = self._solve(xp, y, ref_now, p, None, 1.0)
        return u, (*y, *u, *rest)

    def step(self, xp, plant, state, y, ref_now, ref_next, p):
        x_hat = plant.hold(xp)(state[:4], state[4:6], p["period"])  # (29)
        u, rest = self._solve(xp, x_hat, ref_now, p, state, 0.0)
        return u, (*y, *u, *rest)
