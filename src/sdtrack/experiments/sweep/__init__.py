"""Sweeps and Monte Carlo studies: grids and random draws of closed loops, run in batches
in-process or on Dask, stored chunk by chunk so that an interrupted sweep resumes."""

from sdtrack.config.sweep import SweepSpec, load_sweep, parse_sweep
from sdtrack.experiments.sweep.execute import run_sweep
from sdtrack.experiments.sweep.report import load_results, summarize, sweep_report

__all__ = ["SweepSpec", "load_results", "load_sweep", "parse_sweep", "run_sweep",
           "summarize", "sweep_report"]
