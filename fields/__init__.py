"""Taichi field layouts: the Gaussian store and the per-view buffers, nothing else."""
