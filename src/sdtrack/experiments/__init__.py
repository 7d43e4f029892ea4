"""Experiments: the paper's runs and figures, convergence studies."""
