"""The initial point cloud of a scene: COLMAP triangulation with known poses, a user PLY, or random
points in the visual hull. Which one was used is always recorded in ``InitialPoints.method``.

* ``colmap_points``: pycolmap SIFT extraction, exhaustive matching (with geometric verification)
  and triangulation with the scene's poses fixed, keeping two-view tracks (the calls of [data §2.2]).
  Colours are COLMAP's, read from the scene's images.
* ``ply_points``: a PLY in the scene's world frame (e.g. a MASt3R dense cloud).
* ``random_hull_points``: uniform in the unit sphere, kept where the point falls inside the image and
  the mask (when the view has one) of every view.
* ``thin_to_training_pixels``: a voxel-grid thinning of a dense cloud (the PatchMatch fusion) to
  what the training resolution can use.
* ``initial_points(scene, init)`` picks one; ``init="auto"`` tries COLMAP and falls back to random
  points with a warning, recording the reason in ``fallback_reason``.

All points are in the scene's world frame (``Scene.to_unit`` maps them to the training frame).
"""

from __future__ import annotations

import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import trimesh

from dpgs_ti.config import ColmapInitConfig, RandomInitConfig
from scenes.colmap import COLMAP_PIXEL_OFFSET
from scenes.scene import Scene

INIT_CHOICES = ("colmap", "random", "auto")


class ColmapInitError(RuntimeError):
    """COLMAP triangulation gave no usable point cloud."""


@dataclass
class InitialPoints:
    """xyz: (N, 3) float64 world units; rgb: (N, 3) float32 in [0, 1].

    method: "colmap" | "ply" | "random" (what was used); requested: what was asked for;
    fallback_reason: why "auto" fell back to random points, else None; stats: counts and timings.
    """

    xyz: np.ndarray
    rgb: np.ndarray
    method: str
    requested: str
    fallback_reason: str | None = None
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.xyz)


def _write_images(scene: Scene, image_dir: Path) -> list[str]:
    names = []
    for k, view in enumerate(scene.views):
        name = f"{k:03d}.png"
        rgb8 = np.clip(np.round(view.image * 255.0), 0, 255).astype(np.uint8)
        cv2.imwrite(str(image_dir / name), cv2.cvtColor(rgb8, cv2.COLOR_RGB2BGR))
        names.append(name)
    return names


def colmap_points(scene: Scene, work_dir: Path | None = None,
                  config: ColmapInitConfig = ColmapInitConfig()) -> InitialPoints:
    """Triangulate SIFT matches between the scene's views with their poses held fixed.

    work_dir: where the images, database.db and the sparse model go (a temporary folder if None).
    Raises ColmapInitError when no point survives.
    """
    if work_dir is None:
        with tempfile.TemporaryDirectory(prefix="dpgs_colmap_") as tmp:
            points = colmap_points(scene, Path(tmp), config)
        points.stats["work_dir"] = None  # deleted
        return points
    work_dir = Path(work_dir)
    image_dir, out_dir, db_path = work_dir / "images", work_dir / "sparse", work_dir / "database.db"
    image_dir.mkdir(parents=True, exist_ok=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    if db_path.exists():
        db_path.unlink()
    names = _write_images(scene, image_dir)
    view_of = {name: view for name, view in zip(names, scene.views)}

    times = {}
    # COLMAP logs every step at INFO; keep its warnings and errors only
    pycolmap.logging.minloglevel = max(pycolmap.logging.minloglevel, 1)
    t0 = time.perf_counter()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"  # the DB camera must equal the reconstruction's [data §2.2]
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.max_num_features = config.max_num_features
    extraction.num_threads = config.num_threads
    pycolmap.extract_features(db_path, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.PER_IMAGE,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    times["extract_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = config.num_threads
    pycolmap.match_exhaustive(db_path, matching_options=matching, device=pycolmap.Device.cpu)
    times["match_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    rec = pycolmap.Reconstruction()
    db = pycolmap.Database.open(db_path)
    try:
        db_images = db.read_all_images()
        keypoints = {im.name: db.num_keypoints_for_image(im.image_id) for im in db_images}
        verified_pairs = db.num_verified_image_pairs()
        for im in db_images:
            cam = db.read_camera(im.camera_id)
            c = view_of[im.name].camera
            cam.params = [c.fx, c.fy, c.cx + COLMAP_PIXEL_OFFSET, c.cy + COLMAP_PIXEL_OFFSET]
            db.update_camera(cam)
            rec.add_camera_with_trivial_rig(cam)
            pose = pycolmap.Rigid3d(pycolmap.Rotation3d(c.R), c.t)
            rec.add_image_with_trivial_frame(
                pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id), pose)
    finally:
        db.close()
    options = pycolmap.IncrementalPipelineOptions()
    options.triangulation.ignore_two_view_tracks = config.ignore_two_view_tracks
    rec = pycolmap.triangulate_points(rec, db_path, image_dir, out_dir, clear_points=True,
                                      options=options, refine_intrinsics=False)
    times["triangulate_s"] = time.perf_counter() - t0

    points = list(rec.points3D.values())
    if not points:
        raise ColmapInitError(f"COLMAP triangulated no points from {len(names)} views "
                              f"({sum(keypoints.values())} keypoints, {verified_pairs} verified pairs)")
    track_lengths = np.array([p.track.length() for p in points])
    stats = {"points": len(points), "keypoints": keypoints, "verified_pairs": int(verified_pairs),
             "two_view_tracks": int((track_lengths == 2).sum()),
             "longer_tracks": int((track_lengths > 2).sum()),
             "mean_reprojection_error_px": float(np.mean([p.error for p in points])), **times,
             "work_dir": str(work_dir)}
    xyz = np.array([p.xyz for p in points], dtype=np.float64)
    rgb = np.array([p.color for p in points], dtype=np.float32) / 255.0
    return InitialPoints(xyz, rgb, "colmap", "colmap", stats=stats)


def _inside_every_view(scene: Scene, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool: in front of, inside the image and inside the mask of every view; (N, 3) mean colour."""
    keep = np.ones(len(xyz), dtype=bool)
    colour = np.zeros((len(xyz), 3))
    for view in scene.views:
        cam = view.camera
        uv, z = cam.project(xyz)
        with np.errstate(invalid="ignore"):
            i = np.round(uv[:, 0])
            j = np.round(uv[:, 1])
            inside = (z > cam.near) & (i >= 0) & (i <= cam.width - 1) & (j >= 0) & (j <= cam.height - 1)
        ii = np.where(inside, i, 0).astype(np.int64)
        jj = np.where(inside, j, 0).astype(np.int64)
        if view.mask is not None:
            inside &= view.mask[jj, ii]
        keep &= inside
        colour += view.image[jj, ii]
    return keep, colour / len(scene.views)


def random_hull_points(scene: Scene, config: RandomInitConfig = RandomInitConfig()) -> InitialPoints:
    """``config.num_points`` points uniform in the unit sphere and inside every view's image and mask.

    Colours are the mean of the views' pixels the point projects to. Raises ValueError when the hull
    is too small to fill within ``config.max_rounds`` rounds of ``config.batch`` candidates.
    """
    rng = np.random.default_rng(config.seed)
    kept_xyz, kept_rgb, drawn, total = [], [], 0, 0
    for _ in range(config.max_rounds):
        d = rng.normal(size=(config.batch, 3))
        unit = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.random((config.batch, 1)) ** (1.0 / 3.0)
        xyz = scene.to_world(unit)
        keep, colour = _inside_every_view(scene, xyz)
        kept_xyz.append(xyz[keep])
        kept_rgb.append(colour[keep])
        drawn += config.batch
        total += int(keep.sum())
        if total >= config.num_points:
            break
    else:
        raise ValueError(f"scene {scene.source}: only {total} of {drawn} random points fall inside every "
                         f"view's image and mask; the visual hull is (nearly) empty")
    xyz = np.concatenate(kept_xyz)[: config.num_points]
    rgb = np.concatenate(kept_rgb)[: config.num_points].astype(np.float32)
    stats = {"points": len(xyz), "candidates": drawn, "hull_fraction_of_unit_sphere": total / drawn,
             "seed": config.seed, "masks": all(v.mask is not None for v in scene.views)}
    return InitialPoints(xyz, rgb, "random", "random", stats=stats)


def ply_points(path) -> InitialPoints:
    """Points (and colours, if stored) of a PLY file in the scene's world frame."""
    from dpgs_ti.io.ply import load_ply

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing point cloud file {path}")
    loaded = load_ply(path)
    if not hasattr(loaded, "vertices") or len(loaded.vertices) == 0:
        raise ValueError(f"{path}: no points")
    xyz = np.asarray(loaded.vertices, dtype=np.float64)
    if not np.all(np.isfinite(xyz)):
        raise ValueError(f"{path}: points contain NaN or inf")
    colours = loaded.colors if isinstance(loaded, trimesh.PointCloud) else loaded.visual.vertex_colors
    has_colours = colours is not None and len(colours) == len(xyz)
    rgb = (np.asarray(colours)[:, :3] / 255.0 if has_colours else np.full((len(xyz), 3), 0.5)).astype(np.float32)
    stats = {"points": len(xyz), "file": str(path), "colours": "from file" if has_colours else "none in file: grey 0.5"}
    return InitialPoints(xyz, rgb, "ply", str(path), stats=stats)


def write_ply(path, points: InitialPoints) -> Path:
    """Write the points with 8-bit colours as a binary PLY (float32 xyz, world units)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rgb8 = np.clip(np.round(points.rgb * 255.0), 0, 255).astype(np.uint8)
    trimesh.PointCloud(points.xyz, colors=rgb8).export(path)
    return path


def training_pixel_footprint(xyz: np.ndarray, scene: Scene) -> float:
    """World-unit size of one training pixel at the cloud's distance: the median, over every view
    and every point (N, 3, world) in front of it, of z / f (f = the mean of fx and fy)."""
    sizes = []
    for view in scene.views:
        cam = view.camera
        z = (xyz @ cam.R.T + cam.t)[:, 2]
        sizes.append(z[z > 0] / (0.5 * (cam.fx + cam.fy)))
    sizes = np.concatenate(sizes)
    if len(sizes) == 0:
        raise ValueError(f"{scene.source}: no initial point lies in front of any camera")
    return float(np.median(sizes))


def thin_to_training_pixels(points: InitialPoints, scene: Scene, voxel_px: float) -> InitialPoints:
    """Average the points (and colours) in each cell of a world-aligned voxel grid whose edge is
    ``voxel_px`` training pixels at the cloud's distance (training_pixel_footprint).

    A dense fusion has about one point per consistent pixel of every view, and a surface seen by k
    views appears k times; after thinning a surface patch holds one point per voxel_px x voxel_px
    training pixels however many views saw it. voxel_px <= 0 returns the points unchanged.
    The result records the counts and the voxel edge in ``stats["thinning"]``."""
    if voxel_px <= 0 or len(points) == 0:
        return points
    edge = voxel_px * training_pixel_footprint(points.xyz, scene)
    cells = np.floor((points.xyz - points.xyz.min(axis=0)) / edge).astype(np.int64)
    _, cell_of, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    cell_of = cell_of.ravel()

    def cell_mean(values):
        return np.stack([np.bincount(cell_of, weights=values[:, k]) for k in range(values.shape[1])], axis=1) \
            / counts[:, None]

    stats = dict(points.stats, thinning={"rule": f"voxel edge = {voxel_px:g} training pixels at the median depth",
                                         "voxel_px": voxel_px, "voxel_world": edge, "points_before": len(points),
                                         "points_after": int(len(counts))})
    return InitialPoints(cell_mean(points.xyz), cell_mean(points.rgb.astype(np.float64)).astype(np.float32),
                         points.method, points.requested, points.fallback_reason, stats)


def initial_points(scene: Scene, init: str = "auto", work_dir: Path | None = None,
                   colmap_config: ColmapInitConfig = ColmapInitConfig(),
                   random_config: RandomInitConfig = RandomInitConfig()) -> InitialPoints:
    """The scene's initial point cloud by ``init``: "colmap", "random", "auto" or a path to a PLY.

    "auto" uses COLMAP unless it fails or yields fewer than ``colmap_config.min_points`` points;
    then it warns and uses random hull points, with the reason in ``fallback_reason``.
    """
    if init not in INIT_CHOICES:
        if str(init).lower().endswith(".ply"):
            return ply_points(init)
        raise ValueError(f"init={init!r}: expected one of {INIT_CHOICES} or a .ply file")
    if init == "random":
        return random_hull_points(scene, random_config)
    if init == "colmap":
        return colmap_points(scene, work_dir, colmap_config)
    try:
        points = colmap_points(scene, work_dir, colmap_config)
        reason = None if len(points) >= colmap_config.min_points else (
            f"COLMAP gave only {len(points)} points (< min_points {colmap_config.min_points})")
    except (ColmapInitError, RuntimeError, ValueError) as err:
        points, reason = None, f"COLMAP failed: {err}"
    if reason is None:
        points.requested = "auto"
        return points
    warnings.warn(f"init='auto' on {scene.source}: {reason}; FALLING BACK to random points in the visual hull",
                  RuntimeWarning, stacklevel=2)
    fallback = random_hull_points(scene, random_config)
    fallback.requested, fallback.fallback_reason = "auto", reason
    return fallback
