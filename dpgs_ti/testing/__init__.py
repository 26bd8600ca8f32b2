"""Test and benchmark support, no part of a run: exact scenes and their renderings (analytic,
gaussian_scenes), the float64 twin of the renderer (reference_render), ground-truth helpers
(depth_maps, init_quality), the benchmarks' timer (timing) and pair counts (pair_counts). Used by
tests/ and tools/ only; its layer sits above every other, so that no module of a run can import
it."""
