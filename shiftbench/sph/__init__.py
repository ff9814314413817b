"""Weakly-compressible SPH core: kernel sums, free-surface detection, the WCSPH solver."""
