"""An independent, deliberately plain event-driven simulation of a board's timing.

One loop, time-ordered events (releases, actuations, grid instants) in a Python list, the
plant integrated by DOP853 between consecutive events, the scheduler written as plain
if/else per release. It shares no code with ``sdtrack.run.timing`` or the generated loop, so
agreement is evidence that the table and the loop do what ``docs/timing.md`` says.
"""

from __future__ import annotations

import heapq

import numpy as np
from independent import ct_control, hold
from scipy.linalg import expm


def simulate_timed(law, ref, x0, period, n_steps, sample_times, computation_times,
                   sample_lost, actuator_lost, policy):
    """``law(y, k, s_k, last_run_instant)`` -> input. Returns the states on the grid
    ``k T`` (N+1, n) and at the sample instants (N+1, n)."""
    T = period
    s = np.asarray(sample_times, float) - sample_times[0]
    x = np.asarray(x0, float)
    t = 0.0
    u = law(x, 0, 0.0, 0.0)  # U_0, applied from t = 0
    applied = u
    grid = np.full((n_steps + 1, x.size), np.nan)
    at_samples = np.full((n_steps + 1, x.size), np.nan)
    grid[0] = x
    pending: list = []  # (time, sequence, input or None for a lost message)
    seq = 0

    def advance(to):
        nonlocal x, t, applied
        while pending and pending[0][0] <= to:
            when, _, value = heapq.heappop(pending)
            if when > t:
                x = hold(x, applied, when - t)
                t = when
            if value is not None:
                applied = value
        if to > t:
            x = hold(x, applied, to - t)
            t = to

    def output(when, value, lost):
        nonlocal seq
        heapq.heappush(pending, (when, seq, None if lost else value))
        seq += 1

    busy_until = -np.inf
    register = x.copy()  # what the ADC register holds for the law
    last_run = 0.0
    checkpoints = sorted([(k * T, 0, k) for k in range(1, n_steps + 1)]
                         + [(s[k], 1, k) for k in range(n_steps + 1)])
    for when, kind, k in checkpoints:
        advance(when)
        if kind == 0:
            grid[k] = x
            continue
        at_samples[k] = x
        if k == 0:  # U_0 is applied from t = 0; its computation may still keep the CPU
            done = computation_times[0]
            busy_until = done if policy != "abort" or done < s[1] else s[1]
            continue
        if k == n_steps:
            continue  # the horizon ends: no job
        if busy_until > when:
            continue  # skipped release: the CPU is still busy
        y = x.copy() if not sample_lost[k] else register
        done = when + computation_times[k]
        if done < s[k + 1]:
            register = y
            value = law(y, k, when, last_run)
            last_run = when
            output(done, value, actuator_lost[k])
            busy_until = done
        elif policy == "abort":
            busy_until = s[k + 1]  # killed at the next release, nothing kept
        else:
            register = y
            value = law(y, k, when, last_run)
            last_run = when
            busy_until = done
            if policy == "skip":
                output(done, value, actuator_lost[k])
            else:  # hold: written at the first release after it is done
                later = [v for v in s[k + 1:] if v >= done]
                if later:
                    output(later[0], value, actuator_lost[k])
    return grid, at_samples


def cthold0(ref, k1=14.0, k2=100.0, period=0.03):
    """CT+Hold without delay: ``kappa(y_k, t_k)`` at the release ``k`` (nominal reference)."""
    def law(y, k, s_k, last):
        return ct_control(y, ref.derivatives(k * period)[:3], k1, k2)
    return law


def sd_timestamps_step(x_hat, ref, s_k, t_next, k1=14.0, k2=100.0):
    """(30)-(32) from an exact estimate at the sample instant ``s_k``, the reference there
    (evaluated exactly), the target at the next nominal instant with ``e^{A_d h}`` by a 4x4
    ``expm`` and ``h = t_next - s_k``."""
    h = t_next - s_k
    i2 = np.eye(2)
    a_d = np.block([[np.zeros((2, 2)), i2], [-k2 * i2, -k1 * i2]])
    d_k, d_k1 = ref.derivatives(s_k), ref.derivatives(t_next)
    e = x_hat[2] * np.array([np.cos(x_hat[3]), np.sin(x_hat[3])])
    xi = np.concatenate([x_hat[:2] - d_k[0], e - d_k[1]])
    target = np.concatenate([d_k1[0], d_k1[1]]) + expm(a_d * h) @ xi
    t = target[2:]
    turn = np.angle(np.exp(1j * (np.arctan2(t[1], t[0]) - np.arctan2(e[1], e[0]))))
    return np.array([(np.linalg.norm(t) - np.linalg.norm(e)) / h, turn / h])


def mild_fault_trace(n, period, seed):
    """Jitter +-2 %, computation 1-5 % of T, two overruns (1.05 T, 1.1 T), one lost sample,
    one lost actuator message: faults the predictive law survives (under
    tests/test_timing.py's ``_fault_trace`` it loses tracking, and its loop is then too
    sensitive to rounding to compare trajectories); the NMPC peer's test uses it too."""
    rng = np.random.default_rng(seed)
    times = np.arange(n + 1) * period + rng.uniform(-0.02, 0.02, n + 1) * period
    times[0] = 0.0
    comp = rng.uniform(0.01, 0.05, n + 1) * period
    comp[[9, 25]] = np.array([1.05, 1.1]) * period
    lost_s = np.zeros(n + 1, bool)
    lost_s[17] = True
    lost_a = np.zeros(n + 1, bool)
    lost_a[13] = True
    return times, comp, lost_s, lost_a
