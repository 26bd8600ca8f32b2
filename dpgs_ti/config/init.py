"""The initial point cloud: COLMAP triangulation, random points (scenes/init_points.py) and the
store made from a cloud."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ColmapInitConfig:
    """pycolmap known-pose triangulation (scenes/init_points.py), calls as in [data §2.2]."""

    max_num_features: int = 8192  # SIFT features per image [data §2.2]
    # CPU threads for SIFT extraction and matching ([data §2.2] uses 2). One: in two threads the default
    # scene's cloud came out with 349 or 350 points from run to run (set_random_seed does not fix it), in
    # one it is the same every time, and 3 views take 0.5-0.6 s either way (measured 2026-12-20).
    num_threads: int = 1
    # Keep two-view tracks: with 3 views about 70% of the points are lost otherwise [data §2.2].
    ignore_two_view_tracks: bool = False
    # init="auto" falls back (loudly) to random points when COLMAP gives fewer points (our choice).
    min_points: int = 100


@dataclass(frozen=True)
class RandomInitConfig:
    """Random points in the visual hull (scenes/init_points.py)."""

    num_points: int = 100_000  # Inria 3DGS's random init of synthetic scenes uses 100k points
    seed: int = 0
    batch: int = 200_000  # candidates drawn per rejection-sampling round
    max_rounds: int = 200  # give up (with an error) when the hull is this hard to hit


@dataclass(frozen=True)
class PointInitConfig:
    """A store from a point cloud (3DGS create_from_pcd, as PGSR) [method §2.8]."""

    opacity: float = 0.1  # inverse_sigmoid(0.1) [method §2.8]
    neighbours: int = 3  # scale = sqrt(mean squared distance to the 3 nearest points) [method §2.8]
    min_squared_distance: float = 1e-7  # 3DGS clamp_min(distCUDA2, 1e-7) for duplicate points
    # The dense (PatchMatch) cloud is averaged on a voxel grid whose edge is this many training pixels
    # at the cloud's median depth (scenes.init_points.thin_to_training_pixels; 0 = keep every point).
    # A fusion holds ~1 point per consistent pixel per view (125K at 400x300, 3 views, 1.4-1.7 s/it);
    # one point per 2x2 pixels of surface, however many views saw it (13-14K points on the 800x600
    # synthetic scenes at quick), leaves the rest to densification within the Gaussian budget
    # (DensifyConfig.gaussians_per_pixel; README, "The initial cloud and the Gaussian budget").
    dense_voxel_px: float = 2.0
