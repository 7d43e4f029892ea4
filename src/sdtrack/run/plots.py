"""Plots of results, and the paper's figures."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sdtrack.errors import ParameterError

PLOT_KINDS = ("position", "speed", "heading", "inputs", "error")


def _label(result: Any) -> str:
    if result.period is None:
        return result.label or "CT"
    return result.label or f"{result.controller} T = {1e3 * result.period:g} ms"


def _stairs(ax: Any, times: np.ndarray, values: np.ndarray, **kw: Any) -> None:
    ax.stairs(values, times, baseline=None, **kw)


def plot_result(result: Any, kind: str = "position", ax: Any = None, **kwargs: Any) -> Any:
    """Plot one loop of ``result`` (see :meth:`SimulationResult.plot`)."""
    if kind not in PLOT_KINDS:
        raise ParameterError(f"kind must be one of {PLOT_KINDS}, got {kind!r}")
    if result.batch_shape:
        raise ParameterError("plot draws one loop; select one with result[i]")
    label = kwargs.pop("label", _label(result))
    t, x = result.times, result.states
    if kind == "inputs":
        if ax is None:
            _, ax = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
        for j in range(2):
            if result.period is None:
                ax[j].plot(t[:-1], result.inputs[:, j], label=label, **kwargs)
            else:
                _stairs(ax[j], t, result.inputs[:, j], label=label, **kwargs)
            ax[j].set_ylabel(result.plant.input_labels[j])
        ax[-1].set_xlabel("t [s]")
        return ax
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 5))
    if kind == "position":
        zd = result.reference_positions
        if (result.period is not None and result.references and not result.diverged
                and result.sample_times is None):
            _, x, _ = result.dense(10)  # the path between samples, from the exact ZOH step
        i, j = result.plant.position_states
        ax.plot(x[:, i], x[:, j], label=label, **kwargs)
        ax.plot(zd[:, 0], zd[:, 1], "k--", lw=0.8, label="reference")
        ax.set_xlabel("x1 [m]")
        ax.set_ylabel("x2 [m]")
    elif kind == "speed":
        ax.plot(t, x[:, result.plant.speed_index], label=label, **kwargs)
        ax.set_ylabel("speed V [m/s]")
    elif kind == "heading":
        ax.plot(t, x[:, result.plant.heading_index], label=label, **kwargs)
        ax.set_ylabel("heading [rad]")
    else:
        ax.semilogy(t, np.maximum(result.errors, 1e-12), label=label, **kwargs)
        ax.set_ylabel("position error [m]")
    if kind != "position":
        ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    return ax


def panel_figure(nrows: int, ncols: int, figsize: tuple[float, float], **kw: Any) -> Any:
    """``plt.subplots`` with fixed margins in inches instead of a layout engine: room for a
    suptitle, axes titles and labels. Without an engine a figure is laid out once, not at
    every save, and costs about a third less to write as PNG and PDF."""
    w, h = figsize
    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, **kw)
    fig.subplots_adjust(left=0.85 / w, right=1 - 0.2 / w, bottom=0.6 / h, top=1 - 0.75 / h,
                        wspace=0.28, hspace=0.32 if kw.get("sharex") else 0.45)
    return fig, axes


def save_figure(fig: Any, stem: Any, formats: tuple[str, ...] = ("png", "pdf")) -> list[Any]:
    """Save ``fig`` as ``stem.png`` and ``stem.pdf`` (atomically) and close it.

    What costs most in writing a figure is matplotlib making tick objects: base-10
    logarithmic axes with matplotlib's default minor ticks (2 ... 9 times each power of ten)
    get them at 2 and 5 only, and PNGs are compressed at zlib level 1 (a fast level; the files are
    about a tenth larger)."""
    import os
    from pathlib import Path

    from matplotlib import ticker

    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            # only matplotlib's own minor locator of a base-10 axis: a caller's stays
            if (axis.get_scale() == "log" and axis.isDefault_minloc
                    and getattr(axis.get_transform(), "base", None) == 10):
                axis.set_minor_locator(ticker.LogLocator(subs=(2.0, 5.0)))
                axis.isDefault_minloc = True
    written = []
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    for i, fmt in enumerate(formats):
        path = stem.with_suffix(f".{fmt}")
        tmp = path.with_name(f".{path.name}.tmp")
        fig.savefig(tmp, format=fmt, dpi=150,
                    **({"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}))
        if i == 0:
            fig.set_layout_engine("none")  # the layout is done: keep it for the other formats
        os.replace(tmp, path)
        written.append(path)
    plt.close(fig)
    return written
