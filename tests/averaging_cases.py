"""Random estimate/target flag pairs for the unicycle's averaging law, and (32) written
independently of sdtrack: shared by tests/test_averaging.py and
benchmarks/bench_averaging.py."""

from __future__ import annotations

import numpy as np


def closed_form_32(start: np.ndarray, end: np.ndarray, period: float) -> np.ndarray:
    """(32): ``((|t| - |e|) / T, wrap(atan2 t - atan2 e) / T)`` with ``e``, ``t`` the flat
    velocities of the flags ``start``, ``end`` (``(B, 2, 2)``), wrap into (-pi, pi]."""
    e, t = start[:, 1], end[:, 1]
    turn = np.arctan2(t[:, 1], t[:, 0]) - np.arctan2(e[:, 1], e[:, 0])
    turn = np.where(turn > np.pi, turn - 2 * np.pi, np.where(turn <= -np.pi,
                                                               turn + 2 * np.pi, turn))
    return np.stack([np.hypot(*t.T) - np.hypot(*e.T), turn], -1) / period


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.uniform(-np.pi, np.pi, n)
    return np.stack([np.cos(a), np.sin(a)], -1)


def random_steering_cases(rng: np.random.Generator, n: int, period: float = 0.03,
                          min_dip: float = 1e-4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` pairs of flags ``[z, z']`` (estimate at 0, target at ``T``), shape ``(n, 2, 2)``
    each, and the minimum speed of each steering cubic relative to its larger end speed.

    Half are generic (end velocities and the position step drawn independently, as the
    closed loop produces them after a large initial error); half are built to dip: the
    cubic's velocity ``p'(nu) = v* + w (nu - nu*) + q (nu - nu*)^2`` passes at a distance
    ``|v*| = d S`` from the origin at a random ``nu*`` in ``(0, T)``, with ``d`` log-uniform in
    ``[min_dip, 1]`` and ``S`` log-uniform in [0.5, 50] m/s. A cubic is its own Hermite
    interpolant, so the law's steering polynomial is exactly this one.
    """
    half = n // 2
    z0 = rng.uniform(-100, 100, (n, 2))
    speed = np.exp(rng.uniform(np.log(0.5), np.log(50.0), n))
    # generic half
    g = slice(0, half)
    e = speed[g, None] * _unit(rng, half) * rng.uniform(0.2, 1.5, (half, 1))
    t = speed[g, None] * _unit(rng, half) * rng.uniform(0.2, 1.5, (half, 1))
    step = period * (0.5 * (e + t) + speed[g, None] * rng.normal(0, 0.3, (half, 2)))
    starts = [np.stack([z0[g], e], 1)]
    ends = [np.stack([z0[g] + step, t], 1)]
    # dipping half
    k = n - half
    d = slice(half, n)
    dip = np.exp(rng.uniform(np.log(min_dip), 0.0, k))
    nu = rng.uniform(0.05, 0.95, k) * period
    vstar = (dip * speed[d])[:, None] * _unit(rng, k)
    w = (speed[d] / period * rng.uniform(0.5, 3.0, k))[:, None] * _unit(rng, k)
    q = (speed[d] / period**2)[:, None] * rng.normal(0, 1.0, (k, 2))

    def vel(x):
        return vstar + w * x[:, None] + q * x[:, None] ** 2

    def pos(x):  # int_0^nu of vel, with x = nu - nu*
        return vstar * x[:, None] + w * x[:, None] ** 2 / 2 + q * x[:, None] ** 3 / 3

    a, b = -nu, period - nu
    starts.append(np.stack([z0[d], vel(a)], 1))
    ends.append(np.stack([z0[d] + pos(b) - pos(a), vel(b)], 1))
    start, end = np.concatenate(starts), np.concatenate(ends)
    return start, end, min_relative_speed(start, end, period)


def min_relative_speed(start: np.ndarray, end: np.ndarray, period: float,
                       samples: int = 401) -> np.ndarray:
    """min |p'| / max(|p'(0)|, |p'(T)|) on a grid of ``samples`` points (an upper bound of
    the true minimum), for the Hermite cubic."""
    p0, v0, p1, v1 = start[:, 0], start[:, 1], end[:, 0], end[:, 1]
    c2 = (3 * (p1 - p0) / period - 2 * v0 - v1) / period
    c3 = (2 * (p0 - p1) / period + v0 + v1) / period**2
    s = np.linspace(0, period, samples)[None, :, None]
    v = v0[:, None] + 2 * c2[:, None] * s + 3 * c3[:, None] * s**2
    sp = np.hypot(v[..., 0], v[..., 1])
    return sp.min(1) / np.maximum(np.hypot(*v0.T), np.hypot(*v1.T))
