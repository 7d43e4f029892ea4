"""The one sampled-data loop: traced programs, generated kernels and their disk cache."""
