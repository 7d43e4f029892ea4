"""sdtrack: sampled-data trajectory tracking of differentially flat systems."""

__version__ = "0.1.0"
