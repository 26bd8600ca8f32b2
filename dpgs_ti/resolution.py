"""The resolution rule: pixel- and voxel-denominated constants as sizes that do not depend on the
training resolution (PixelRuleConfig, rule "focal").

The paper's and PGSR's constants were set for DTU at 800x600 (fx = 1446 px). Under the rule a
constant of v pixels is read as v pixels of that reference camera, i.e. an angle v / 1446 rad, and
becomes v * s training pixels with s = fx / 1446 (fx: median over the training cameras). Its size
at the object's depth z, v * s * z / fx = v * z / 1446, is then the same at every resolution of the
same cameras. Lengths in scene units that stand for "about a pixel" (TSDF voxel, truncation) are
read at the reference footprint (``reference_footprint``, unit-sphere units) and scale with the
run's footprint z / fx (z: median distance of the camera centres from the unit sphere's centre).

    setting                                  reference      converted (s = fx / 1446)
    confidence: reprojection error e          1 px cut-off   e counted in reference px (e_train / s),
                (C_geo = exp(-e), PGSR L_geo)                so cut-off and weight keep their angle
    confidence.patch_radius (NCC, C_pho, L_ncc) 7x7 patch    side 2r+1 nearest to 7 s (r >= 1)
    edges.depth_relative_step                 1 %/px         0.01 / s per training pixel (a slope
                                                             tan(theta) = 0.01 fx: the same angle)
    edges.partner_radius, normal_edge_dilation 3 px, 2 px    nearest to 3 s (>= 1), 2 s (>= 1)
    propagation.iterations t                  10 rings       t scales: nearest to 10 s (>= 1), so the
                                                             reach, t pixels, keeps its angle
                                                             (Table 5: 4..20 rings at 800x600 all
                                                             within 0.1 mm of each other)
    densify.abs_split_min_radius_px,          20 px          20 s
            max_screen_radius_px
    densify.max_gaussians                     6,000,000      min(6M, gaussians_per_pixel x W x H) of the
                                                             training frame, where the budget is set
    tsdf.voxel_size, tsdf.sdf_trunc           0.002, 0.008   x footprint / reference_footprint
                                                             (trunc also x trunc_factor)

Not converted: the SSIM window (L_rgb is computed at the images' own resolution, as 3DGS does at
every -r), the densification gradient thresholds (3DGS's NDC units), and the PatchMatch / fusion
settings of the dense initialisation, which runs before training on the photos.
"""

from __future__ import annotations

import math

import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import TrainConfig, override


def nearest_int(x: float, minimum: int = 1) -> int:
    """x rounded half up (2.5 -> 3, not Python's 2), at least ``minimum``."""
    return max(minimum, int(math.floor(x + 0.5)))


def pixel_scale(cameras: list[Camera], reference_focal_px: float) -> float:
    """s = median fx of ``cameras`` / reference_focal_px (training pixels per reference pixel)."""
    return float(np.median([c.fx for c in cameras])) / reference_focal_px


def pixel_footprint(cameras: list[Camera]) -> float:
    """Size of one pixel at the object's depth, in the cameras' units: median over the cameras of
    (distance of the centre from the origin, the unit sphere's centre) / fx."""
    return float(np.median([np.linalg.norm(c.center) / c.fx for c in cameras]))


def gaussian_budget(densify, cameras: list[Camera]) -> int:
    """densify.max_gaussians, lowered to densify.gaussians_per_pixel x W x H of the training frame
    (median over ``cameras``) where that budget is set (> 0)."""
    if densify.gaussians_per_pixel <= 0:
        return densify.max_gaussians
    pixels = float(np.median([c.width * c.height for c in cameras]))
    return min(densify.max_gaussians, int(round(densify.gaussians_per_pixel * pixels)))


def apply_pixel_rule(cfg: TrainConfig, cameras: list[Camera]) -> TrainConfig:
    """``cfg`` with its pixel- and voxel-denominated settings converted for ``cameras`` (the
    unit-sphere training cameras) by the rule of cfg.pixel_rule (module docstring). Rule "none"
    returns cfg unchanged; a cfg the rule was already applied to (pixel_rule.pixel_scale set) too."""
    rule = cfg.pixel_rule
    if rule.rule not in ("none", "focal"):
        raise ValueError(f"pixel_rule.rule must be 'none' or 'focal', got {rule.rule!r}")
    if rule.rule == "none" or rule.pixel_scale is not None:
        return cfg
    if not cameras:
        raise ValueError("apply_pixel_rule: no cameras")
    s = pixel_scale(cameras, rule.reference_focal_px)
    footprint = pixel_footprint(cameras)
    length = footprint / rule.reference_footprint
    confidence, edges, densify, tsdf = cfg.confidence, cfg.edges, cfg.densify, cfg.tsdf
    return override(cfg, {
        "confidence": {"error_unit_px": s,
                       "patch_radius": nearest_int(((2 * confidence.patch_radius + 1) * s - 1) / 2)},
        "propagation": {"iterations": nearest_int(cfg.propagation.iterations * s)},
        "edges": {"depth_relative_step": edges.depth_relative_step / s,
                  "partner_radius": nearest_int(edges.partner_radius * s),
                  "normal_edge_dilation": nearest_int(edges.normal_edge_dilation * s)},
        "densify": {"abs_split_min_radius_px": densify.abs_split_min_radius_px * s,
                    "max_screen_radius_px": densify.max_screen_radius_px * s,
                    "max_gaussians": gaussian_budget(densify, cameras)},
        "tsdf": {"voxel_size": tsdf.voxel_size * length, "sdf_trunc": tsdf.sdf_trunc * length * rule.trunc_factor},
        "pixel_rule": {"pixel_scale": s, "footprint": footprint},
    })
