"""Scenes: how the loaders build cameras (scenes/) [data §2], and the synthetic DTU-format
benchmark's generator (scenes/synthetic)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SceneLoadConfig:
    """How the DTU/COLMAP loaders build cameras (scenes/dtu.py, scenes/colmap.py)."""

    # near = max(d - m r, 0.01 r), far = d + m r for a camera at distance d from the centre of the
    # scene's bounding sphere of radius r; m > 1 keeps the DTU table, which pokes out of the unit
    # sphere, inside the depth range (our choice, not from a reference).
    depth_range_margin: float = 2.0
    # |K[0,1]| / fx below which the skew of a decomposed world_mat is dropped (recorded in
    # Scene.meta["max_dropped_skew"]); cv2.decomposeProjectionMatrix leaves ~1e-12 of round-off.
    max_dropped_skew: float = 1e-4
    # COLMAP scenes: the unit sphere is the cameras' bounding sphere enlarged by this factor
    # (getNerfppNorm of Inria 3DGS / 2DGS uses 1.1 [eval §1.5]).
    camera_sphere_enlarge: float = 1.1


# --------------------------------------------------------------------------------------------------
# Synthetic DTU-format benchmark (scenes/synthetic)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticRigConfig:
    """The 49-view DTU-like camera cap and intrinsics, in world millimetres."""

    reference_width: int = 1600  # DTU images are 1600x1200 [eval §1.2]
    reference_height: int = 1200
    fx: float = 2892.0  # approximate DTU intrinsics at 1600x1200 (MVSNet cam files) [eval §1.2]
    fy: float = 2883.0
    cx: float = 823.0  # the principal point is off-centre in DTU [eval §1.2]
    cy: float = 619.0
    rows: int = 7  # 49 views on a 7x7 grid [data §5]
    columns: int = 7
    elevation_deg: tuple = (20.0, 56.0)  # elevation of the first and the last row [data §5: 20-60 deg]
    azimuth_step_deg: float = 8.0  # 22 -> 25 is 3 steps (24 deg), 25 -> 28 the next row [data §5: 20-25 deg]
    azimuth_centre_deg: float = -90.0  # the cap looks at the object from -y
    distance_mm: tuple = (500.0, 580.0)  # camera distance range from the scene centre [data §5: 500-700]
    aim_jitter_mm: float = 4.0  # each camera aims at the centre plus this much noise (no perfect symmetry)
    roll_jitter_deg: float = 1.0
    near_mm: float = 100.0
    far_mm: float = 1500.0


@dataclass(frozen=True)
class SyntheticRenderConfig:
    """Image formation of the synthetic views (our choices, documented in README)."""

    ambient: float = 0.25  # Lambertian shading: ambient + sum_k max(0, n . l_k) * intensity_k
    light_directions: tuple = ((0.3, -0.5, 0.8), (-0.6, -0.2, 0.5))  # world directions towards the lights
    light_intensities: tuple = (0.6, 0.3)
    background: tuple = (0.06, 0.06, 0.07)  # empty pixels (DTU backgrounds are dark)
    exposure_range: tuple = (0.9, 1.1)  # per-view gain drawn uniformly in this range ("exposure change")
    image_noise_sigma: float = 0.004  # additive Gaussian sensor noise (image in [0, 1]) before 8-bit rounding
    texture_octaves: int = 4  # solid value noise octaves (SIFT-friendly detail from 1/f down to 1/(8 f))
    supersample: int = 2  # colour rendered at 2x2 samples per pixel and box-averaged (anti-aliased edges)


@dataclass(frozen=True)
class SyntheticGroundTruthConfig:
    """Evaluation ground truth in the DTU SampleSet format."""

    point_spacing_mm: float = 0.2  # stl points: 0.2 mm spacing (DTUeval density) [eval §1.1]
    visibility_tolerance_px: float = 3.0  # a GT point is seen when |z - D| < this many pixel footprints
    obsmask_res_mm: float = 2.0  # ObsMask voxel size [data §5]
    obsmask_margin_mm: float = 10.0  # voxels within 10 mm of a seen surface along a view ray ("_10") [eval §1.1]
    plane_offset_mm: float = 1.0  # P = (0, 0, 1, -1): completeness uses GT points 1 mm above the table [eval §1.1]
    init_points: int = 100_000  # points_gt.ply: a stand-in for a dense learned initialisation
    init_noise_mm: float = 0.5  # isotropic Gaussian noise on points_gt.ply
    init_outlier_fraction: float = 0.01  # extra points uniform in the bounding sphere
    scan_base: int = 201  # synthetic scans are numbered 201, 202, ... (no clash with DTU's 1-128)
    small_overlap: tuple = (22, 25, 28)  # DTU small-overlap triple [eval §1.3]
    large_overlap: tuple = (23, 24, 33)  # DTU large-overlap triple [eval §1.3]


@dataclass(frozen=True)
class NormalDegradeLevel:
    """One strength of the monocular-normal stand-in [data §3: noise 5-15 deg, bias 3-10 deg, ...].

    Pixel sizes are given at 800 px image width and scale with the image.
    """

    noise_deg: float  # per-pixel angular noise (std of the tangent perturbation)
    noise_correlation_px: float  # Gaussian blur of the noise field (networks' errors are correlated)
    edge_blur_px: float  # Gaussian blur of the normals, applied within edge_band_px of depth edges
    edge_band_px: float
    bias_deg: float  # per-view low-frequency rotation (a global part plus a smooth 3x3-grid part)
    wrong_patches: int  # number of elliptical patches replaced by a wrong, smooth normal
    patch_radius_px: float


NORMAL_DEGRADE_LEVELS = {
    # A loose analogy to the paper's priors (Table 6): Metric3Dv2 best, Omnidata worst.
    "fine": NormalDegradeLevel(3.0, 1.5, 2.0, 3.0, 2.0, 0, 20.0),  # Metric3Dv2-like, the default [paper]
    "medium": NormalDegradeLevel(7.0, 2.0, 4.0, 6.0, 5.0, 2, 25.0),  # StableNormal-like
    "coarse": NormalDegradeLevel(14.0, 3.0, 8.0, 10.0, 10.0, 5, 35.0),  # Omnidata-like
}
DEFAULT_NORMAL_LEVEL = "fine"  # DP-GS uses Metric3Dv2 [paper §4]


@dataclass(frozen=True)
class SyntheticTntConfig:
    """The 360-degree Tanks-and-Temples-style scene (metres, like TNT)."""

    rings: tuple = ((0.9, 2.4, 32), (1.8, 2.2, 28))  # (camera height m, horizontal radius m, count) per ring
    aim_height_m: float = 0.7
    focal_per_width: float = 0.7  # fx = 0.7 W (about 71 deg horizontal field of view)
    near_m: float = 0.3
    far_m: float = 12.0
    tau_m: float = 0.01  # F-score threshold for this scene (as Barn / Meetingroom) [eval §1.5]
    point_spacing_m: float = 0.0025  # GT points at tau/4 (the evaluator thins at tau/2) [eval §1.5]
    colmap_scale: float = 0.6  # the COLMAP frame differs from the GT frame by this similarity
    colmap_points: int = 3000  # GT-sampled points3D with tracks in the COLMAP model
