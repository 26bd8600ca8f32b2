"""PatchMatch multi-view stereo and the fusion of its depth maps (issue 8)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PatchMatchConfig:
    """Per-view plane PatchMatch stereo, Gipuma/ACMM-like [data §3 item 2; issue 8]."""

    iterations: int = 4  # red-black sweeps (both colours each); Gipuma uses 8, ACMM 3 + refinement; at 800x600
    #   4 reach 90% of the textured_object pixels within 1% as 6 do, in 2/3 of the time (tools/bench_mvs.py)
    patch_radius: int = 3  # 7x7 NCC patch, as the confidence map (PGSR multi_view_patch_size = 3) [method §2.6]
    ncc_eps: float = 1e-8  # added to var_r * var_s, as the confidence map [method §2.6]
    top_k: int = 2  # matching cost = mean of the k best source costs (ACMM/Gipuma best-k; k = 2 of the neighbours)
    max_cost: float = 2.0  # 1 - NCC is in [0, 2]; a patch leaving an image costs this
    far_offset: int = 5  # checkerboard candidates at distance 1 and this (odd: the other colour) (Gipuma)
    perturbation: float = 0.25  # refinement range at sweep 0, a fraction of the depth range and of a unit
    #   normal, halved every sweep (Gipuma/COLMAP perturbation schedule)
    grazing_cos: float = 0.1  # planes seen within ~6 deg of edge-on are rejected (homography degenerate)
    seed: int = 0


@dataclass(frozen=True)
class FusionConfig:
    """Geometric consistency filtering and fusion of PatchMatch depth maps (COLMAP stereo_fusion)."""

    max_cost: float = 0.5  # a pixel enters only if its matching cost 1 - NCC <= 0.5 (NCC >= 0.5)
    max_reprojection_px: float = 1.0  # forward-backward error (COLMAP max_reproj_error = 2; 1 as the confidence map)
    max_relative_depth: float = 0.01  # |z_s - z| / z (COLMAP max_depth_error = 0.01)
    max_normal_deg: float = 10.0  # angle between the two views' normals (COLMAP max_normal_error = 10)
    min_consistent_views: int = 1  # other views that must agree (COLMAP min_num_pixels = 5 counts the ref
    #   too, but with 3 views at most 2 can agree)
