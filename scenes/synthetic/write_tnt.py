"""The 360-degree Tanks-and-Temples-style writer: a COLMAP model with images, and the TNT
evaluation ground truth [eval §1.5].

The scene is built in the "GT frame" (metres, z up). The COLMAP model lives in its own frame,
related by a similarity: x_gt = s R x_colmap + t, written as ``<S>_trans.txt`` (as TNT's
alignment file maps the COLMAP reconstruction onto the laser scan). Layout:

    images/000001.jpg ...          renders (JPEG quality 95, as the TNT / GOF releases ship JPEGs)
    sparse/0/                      COLMAP binary model: one PINHOLE camera (COLMAP's principal point,
                                   = ours + 0.5), posed images, GT-sampled points3D with tracks
    depth/, normal_gt/, normal*/   per image stem, as in the DTU layout; depth in COLMAP units
    <S>.ply                        GT points seen by some view (GT frame, metres)
    <S>.json                       crop volume (Open3D SelectionPolygonVolume, GT frame)
    <S>_trans.txt                  4x4 COLMAP frame -> GT frame
    <S>_COLMAP_SfM.log             per image "k k 0" then the 4x4 camera-to-world (COLMAP frame)
    scene.json                     name, units, tau, files, degradation levels
"""

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pycolmap

from dpgs_ti.camera import Camera
from dpgs_ti.config import (DEFAULT_NORMAL_LEVEL, NORMAL_DEGRADE_LEVELS, SyntheticGroundTruthConfig,
                            SyntheticRenderConfig, SyntheticTntConfig)
from scenes.synthetic.catalogue import SCENES, build_geometry
from scenes.synthetic.groundtruth import count_views_seeing, sample_surface_grid, views_seeing
from scenes.synthetic.raster import albedo_at_points
from scenes.synthetic.rig import ring_cameras
from scenes.synthetic.views import render_views, write_image, write_points_ply, write_view_maps

COLMAP_PIXEL_OFFSET = 0.5  # COLMAP puts the centre of pixel (0, 0) at (0.5, 0.5); we put it at (0, 0)
CROP_HALF_SIZE_M = 1.0
CROP_Z_RANGE_M = (-0.05, 1.6)


def tnt_name(name: str) -> str:
    """The TNT-style file stem, e.g. statue_360 -> Statue360."""
    return "".join(part.capitalize() for part in name.split("_"))


def colmap_to_gt(config: SyntheticTntConfig) -> np.ndarray:
    """The 4x4 similarity x_gt = s R x_colmap + t (s = 1 / colmap_scale, a fixed oblique R)."""
    angle = np.radians(35.0)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    m = np.eye(4)
    m[:3, :3] = rotation / config.colmap_scale
    m[:3, 3] = [0.4, -0.25, 0.1]
    return m


def camera_in_colmap_frame(camera: Camera, gt_from_colmap: np.ndarray) -> Camera:
    """The same camera with the pose expressed in the COLMAP frame (its units are scaled by 1/s)."""
    scale = np.cbrt(np.linalg.det(gt_from_colmap[:3, :3]))
    rotation, offset = gt_from_colmap[:3, :3] / scale, gt_from_colmap[:3, 3]
    R = camera.R @ rotation
    t = (camera.R @ offset + camera.t) / scale
    return Camera(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height, R, t,
                  camera.near / scale, camera.far / scale, camera.name)


def crop_volume(gt_frame_half_size: float, z_range) -> dict:
    """An Open3D SelectionPolygonVolume around the statue (axis-aligned square in x, y)."""
    h = gt_frame_half_size
    return {"class_name": "SelectionPolygonVolume", "version_major": 1, "version_minor": 0,
            "orthogonal_axis": "Z", "axis_min": z_range[0], "axis_max": z_range[1],
            "bounding_polygon": [[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]]}


def _colmap_model(cameras_colmap: list[Camera], names: list[str], points_colmap: np.ndarray,
                  colors: np.ndarray, observations: list) -> pycolmap.Reconstruction:
    """One shared PINHOLE camera; observations[k] = [(image index, (x, y) in our pixels), ...]."""
    first = cameras_colmap[0]
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(
        model="PINHOLE", width=first.width, height=first.height, camera_id=1,
        params=[first.fx, first.fy, first.cx + COLMAP_PIXEL_OFFSET, first.cy + COLMAP_PIXEL_OFFSET]))
    keypoints = [[] for _ in cameras_colmap]
    tracks = []
    for obs in observations:
        track = pycolmap.Track()
        for image_index, xy in obs:
            track.add_element(image_index + 1, len(keypoints[image_index]))
            keypoints[image_index].append(np.asarray(xy) + COLMAP_PIXEL_OFFSET)
        tracks.append(track)
    for index, (camera, name) in enumerate(zip(cameras_colmap, names)):
        image = pycolmap.Image(name=name, keypoints=np.array(keypoints[index]).reshape(-1, 2), camera_id=1,
                               image_id=index + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(camera.R), camera.t))
    for xyz, track, color in zip(points_colmap, tracks, colors):
        rec.add_point3D(xyz, track, color)
    return rec


def write_tnt_scene(name: str, out_dir, width: int = 800, height: int = 600, seed: int = 0,
                    rig: SyntheticTntConfig = SyntheticTntConfig(),
                    render: SyntheticRenderConfig = SyntheticRenderConfig(),
                    truth: SyntheticGroundTruthConfig = SyntheticGroundTruthConfig()) -> Path:
    """Render the named TNT-kind scene into out_dir/name and return that folder (see module doc)."""
    timing = {}
    start = time.perf_counter()
    folder = Path(out_dir) / name
    stem = tnt_name(name)
    rng = np.random.default_rng(seed)
    geometry = build_geometry(name, seed)
    cameras = ring_cameras(width, height, rng, rig)
    views = render_views(geometry, cameras, rng, render)
    timing["render"] = views.seconds

    t = time.perf_counter()
    gt_from_colmap = colmap_to_gt(rig)
    scale = np.cbrt(np.linalg.det(gt_from_colmap[:3, :3]))
    colmap_from_gt = np.linalg.inv(gt_from_colmap)
    cameras_colmap = [camera_in_colmap_frame(c, gt_from_colmap) for c in cameras]
    stems = [f"{i + 1:06d}" for i in range(len(cameras))]
    (folder / "images").mkdir(parents=True, exist_ok=True)
    for s, image in zip(stems, views.images):
        write_image(folder / "images" / f"{s}.jpg", image)
    levels = write_view_maps(folder, stems, views, cameras, rng, depth_scale=scale)
    timing["write_views"] = time.perf_counter() - t

    t = time.perf_counter()
    points, owners = sample_surface_grid(geometry.vertices, geometry.faces, rig.point_spacing_m)
    depths = views.depth_stack()
    seen = count_views_seeing(points, views.camera_rows, depths, truth.visibility_tolerance_px) > 0
    gt_points, gt_owners = points[seen], owners[seen]
    write_points_ply(folder / f"{stem}.ply", gt_points)
    (folder / f"{stem}.json").write_text(json.dumps(crop_volume(CROP_HALF_SIZE_M, CROP_Z_RANGE_M), indent=1))
    np.savetxt(folder / f"{stem}_trans.txt", gt_from_colmap, fmt="%.12f")
    with open(folder / f"{stem}_COLMAP_SfM.log", "w") as log:
        for k, camera in enumerate(cameras_colmap):
            c2w = np.linalg.inv(camera.w2c)
            log.write(f"{k} {k} 0\n" + "\n".join(" ".join(f"{v:.12f}" for v in row) for row in c2w) + "\n")

    # points3D: GT points observed (by the depth test) in >= 2 views, with their projections as tracks.
    pick = rng.choice(len(gt_points), size=min(rig.colmap_points, len(gt_points)), replace=False)
    seen_by = views_seeing(gt_points[pick], views.camera_rows, depths, truth.visibility_tolerance_px)
    pixels = [camera.project(gt_points[pick])[0] for camera in cameras]
    kept = pick[seen_by.sum(axis=1) >= 2]
    observations = [[(view, pixels[view][row]) for view in np.nonzero(seen_by[row])[0]]
                    for row in np.nonzero(seen_by.sum(axis=1) >= 2)[0]]
    colors = np.round(255 * albedo_at_points(gt_points[kept], geometry.face_object[gt_owners[kept]],
                                             geometry.material_rows, render.texture_octaves)).astype(np.uint8)
    points_colmap = gt_points[kept] @ colmap_from_gt[:3, :3].T + colmap_from_gt[:3, 3]
    sparse = folder / "sparse" / "0"
    sparse.mkdir(parents=True, exist_ok=True)
    _colmap_model(cameras_colmap, [f"{s}.jpg" for s in stems], points_colmap, colors, observations).write(str(sparse))
    timing["ground_truth"] = time.perf_counter() - t
    timing["total"] = time.perf_counter() - start

    description = {
        "name": name, "tnt_name": stem, "description": SCENES[name].description,
        "stresses": SCENES[name].stresses, "kind": "tnt",
        "units": "colmap", "gt_units": "m", "colmap_to_gt_scale": float(scale), "tau": rig.tau_m,
        "width": width, "height": height, "seed": seed, "num_views": len(cameras),
        "files": {"images": "images/", "colmap_model": "sparse/0/", "depth": "depth/ (COLMAP units)",
                  "normal_gt": "normal_gt/", "gt_points": f"{stem}.ply", "crop": f"{stem}.json",
                  "alignment": f"{stem}_trans.txt", "trajectory": f"{stem}_COLMAP_SfM.log"},
        "normal_priors": {"default": DEFAULT_NORMAL_LEVEL, "folders": levels,
                          "levels": {k: asdict(v) for k, v in NORMAL_DEGRADE_LEVELS.items()}},
        "ground_truth": {"points": int(len(gt_points)), "spacing_m": rig.point_spacing_m,
                         "colmap_points3D": int(len(kept))},
        "exposures": views.exposures.tolist(),
        "timing_s": timing,
    }
    (folder / "scene.json").write_text(json.dumps(description, indent=2))
    return folder
