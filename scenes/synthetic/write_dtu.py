"""The DTU / IDR / NeuS on-disk writer, with the evaluation ground truth of the DTU SampleSet.

Layout of one scene folder (world units: millimetres):

    image/000000.png ... 000048.png     8-bit RGB renders (DTU numbering of the 49 views)
    mask/000.png ... 048.png            object mask (the table is background), 3-channel 0/255
    cameras.npz                         world_mat_i = K [R | t] (4x4, world mm -> pixels),
                                        scale_mat_i (unit sphere -> world mm), their inverses,
                                        camera_mat_i (K as 4x4)
    depth/000000.npy                    float32 (H, W) z-depth in mm, 0 where empty (depth/ and the
                                        normal folders: every view, or scene.json's map_views)
    normal_gt/000000.npy                float32 (H, W, 3) camera frame, facing the camera
    normal/000000.npy                   the prior at the default level; normal_<level>/ the others
    Points/stl/stl{scan:03}_total.ply   GT surface points seen by some view, 0.2 mm lattice
    ObsMask/ObsMask{scan}_10.mat        ObsMask (nx, ny, nz) logical, BB (2, 3) double, Res (1, 1) double
    ObsMask/Plane{scan}.mat             P (4, 1) double: the table plane, P . [x, y, z, 1] > 0 above it
    mesh_gt.ply                         the GT mesh: faces that cover a pixel or carry a seen GT
                                        point in some view, world mm
    points_gt.ply                       noisy GT-sampled points with colours (a dense-init stand-in)
    scene.json                          scan, name, units, view sets, files, degradation levels
"""

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import scipy.io
import trimesh

from dpgs_ti.config import (DEFAULT_NORMAL_LEVEL, NORMAL_DEGRADE_LEVELS, SyntheticGroundTruthConfig,
                            SyntheticRenderConfig, SyntheticRigConfig)
from scenes.synthetic.catalogue import SCENES, SceneGeometry, build_geometry
from scenes.synthetic.groundtruth import count_views_seeing, observed_voxels, sample_surface_grid
from scenes.synthetic.raster import albedo_at_points
from scenes.synthetic.rig import dtu_cameras
from scenes.synthetic.views import render_views, write_image, write_points_ply, write_view_maps

SPHERE_MARGIN = 1.05  # the unit sphere of scale_mat encloses the scene with 5% to spare


def scan_number(name: str, config: SyntheticGroundTruthConfig = SyntheticGroundTruthConfig()) -> int:
    dtu_names = [n for n, spec in SCENES.items() if spec.kind == "dtu"]
    return config.scan_base + dtu_names.index(name)


def bounding_sphere(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre of the bounding box and the radius (x SPHERE_MARGIN) of the sphere around it."""
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0
    return centre, float(np.linalg.norm(vertices - centre, axis=1).max() * SPHERE_MARGIN)


def scale_matrix(centre: np.ndarray, radius: float) -> np.ndarray:
    """x_world = scale_mat @ x_unit: a uniform scale by radius and a translation to centre."""
    m = np.diag([radius, radius, radius, 1.0])
    m[:3, 3] = centre
    return m


def noisy_init_points(points: np.ndarray, owners: np.ndarray, geometry: SceneGeometry, centre, radius,
                      rng: np.random.Generator, config: SyntheticGroundTruthConfig, octaves: int):
    """points_gt.ply: init_points samples of the seen GT points + N(0, init_noise^2) per axis, coloured
    by the solid albedo, plus init_outlier_fraction grey outliers uniform in the bounding sphere."""
    pick = rng.choice(len(points), size=min(config.init_points, len(points)), replace=False)
    inliers = points[pick] + rng.normal(scale=config.init_noise_mm, size=(len(pick), 3))
    albedo = albedo_at_points(points[pick], geometry.face_object[owners[pick]], geometry.material_rows, octaves)
    n_out = int(round(config.init_outlier_fraction * len(pick)))
    direction = rng.normal(size=(n_out, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    outliers = centre + direction * radius * rng.uniform(0, 1, size=(n_out, 1)) ** (1 / 3)
    colors = np.concatenate([albedo * 255.0, np.full((n_out, 3), 128.0)])
    return np.concatenate([inliers, outliers]), np.clip(np.round(colors), 0, 255).astype(np.uint8)


def write_dtu_scene(name: str, out_dir, width: int = 800, height: int = 600, seed: int = 0,
                    rig: SyntheticRigConfig = SyntheticRigConfig(),
                    render: SyntheticRenderConfig = SyntheticRenderConfig(),
                    truth: SyntheticGroundTruthConfig = SyntheticGroundTruthConfig(),
                    map_views=None, progress=None) -> Path:
    """Render the named DTU-kind scene into out_dir/name and return that folder (see module doc).

    map_views: the views whose depth/, normal_gt/ and normal prior maps are written (None: all 49;
    images, masks, cameras and the evaluation ground truth are always complete). progress: called
    with a line per stage (None: silent)."""
    say = progress or (lambda line: None)
    timing = {}
    start = time.perf_counter()
    folder = Path(out_dir) / name
    scan = scan_number(name, truth)
    rng = np.random.default_rng(seed)
    geometry = build_geometry(name, seed)
    centre, radius = bounding_sphere(geometry.vertices)
    cameras = dtu_cameras(centre, width, height, rng, rig)
    timing["build"] = time.perf_counter() - start

    say(f"{name}: rendering {len(cameras)} views at {width}x{height}")
    views = render_views(geometry, cameras, rng, render)
    timing["render"] = views.seconds
    t = time.perf_counter()
    for sub in ("image", "mask"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    scale_mat = scale_matrix(centre, radius)
    npz = {}
    for index, (camera, r, image) in enumerate(zip(cameras, views.renders, views.images)):
        write_image(folder / "image" / f"{index:06d}.png", image)
        in_mask = (r.face_id >= 0) & (geometry.face_object[np.maximum(r.face_id, 0)] > 0)
        write_image(folder / "mask" / f"{index:03d}.png", np.repeat(in_mask[..., None], 3, axis=2).astype(np.uint8) * 255)
        world_mat = np.eye(4)
        world_mat[:3] = camera.P
        camera_mat = np.eye(4)
        camera_mat[:3, :3] = camera.K
        npz.update({f"world_mat_{index}": world_mat, f"world_mat_inv_{index}": np.linalg.inv(world_mat),
                    f"scale_mat_{index}": scale_mat, f"scale_mat_inv_{index}": np.linalg.inv(scale_mat),
                    f"camera_mat_{index}": camera_mat, f"camera_mat_inv_{index}": np.linalg.inv(camera_mat)})
    np.savez(folder / "cameras.npz", **npz)
    stems = [f"{i:06d}" for i in range(len(cameras))]
    map_views = list(range(len(cameras))) if map_views is None else sorted(int(v) for v in map_views)
    say(f"{name}: writing images, masks and the depth / normal maps of {len(map_views)} views")
    levels = write_view_maps(folder, stems, views, cameras, rng, only=map_views)
    timing["write_views"] = time.perf_counter() - t

    say(f"{name}: evaluation ground truth (surface points, ObsMask, GT mesh)")
    t = time.perf_counter()
    points, owners = sample_surface_grid(geometry.vertices, geometry.faces, truth.point_spacing_mm)
    depths = views.depth_stack()
    seen = count_views_seeing(points, views.camera_rows, depths, truth.visibility_tolerance_px) > 0
    stl, stl_owners = points[seen], owners[seen]
    write_points_ply(folder / "Points" / "stl" / f"stl{scan:03d}_total.ply", stl)
    obs_mask, bb = observed_voxels(stl, views.camera_rows, depths, truth.obsmask_res_mm, truth.obsmask_margin_mm,
                                    truth.visibility_tolerance_px)
    (folder / "ObsMask").mkdir(exist_ok=True)
    scipy.io.savemat(folder / "ObsMask" / f"ObsMask{scan}_10.mat",
                     {"ObsMask": obs_mask, "BB": bb, "Res": np.array([[truth.obsmask_res_mm]])}, do_compression=True)
    plane = np.array([[0.0], [0.0], [1.0], [-truth.plane_offset_mm]])
    scipy.io.savemat(folder / "ObsMask" / f"Plane{scan}.mat", {"P": plane})
    seen_faces = np.union1d(views.seen_faces(), stl_owners)
    trimesh.Trimesh(geometry.vertices, geometry.faces[seen_faces], process=False).export(folder / "mesh_gt.ply")
    init_points, init_colors = noisy_init_points(stl, stl_owners, geometry, centre, radius, rng, truth,
                                                 render.texture_octaves)
    write_points_ply(folder / "points_gt.ply", init_points, init_colors)
    timing["ground_truth"] = time.perf_counter() - t
    timing["total"] = time.perf_counter() - start

    description = {
        "scan": scan, "name": name, "description": SCENES[name].description,
        "stresses": SCENES[name].stresses, "kind": "dtu", "units": "mm",
        "width": width, "height": height, "seed": seed, "num_views": len(cameras),
        "view_sets": {"small_overlap": list(truth.small_overlap), "large_overlap": list(truth.large_overlap)},
        "bounding_sphere": {"centre": centre.tolist(), "radius": radius},
        "files": {"images": "image/", "masks": "mask/", "cameras": "cameras.npz", "depth": "depth/",
                  "normal_gt": "normal_gt/", "stl": f"Points/stl/stl{scan:03d}_total.ply",
                  "obsmask": f"ObsMask/ObsMask{scan}_10.mat", "plane": f"ObsMask/Plane{scan}.mat",
                  "mesh_gt": "mesh_gt.ply", "points_gt": "points_gt.ply"},
        "map_views": map_views,
        "normal_priors": {"default": DEFAULT_NORMAL_LEVEL, "folders": levels,
                          "levels": {k: asdict(v) for k, v in NORMAL_DEGRADE_LEVELS.items()}},
        "points_gt": {"count": int(len(init_points)), "noise_mm": truth.init_noise_mm,
                      "outlier_fraction": truth.init_outlier_fraction},
        "ground_truth": {"stl_points": int(len(stl)), "spacing_mm": truth.point_spacing_mm,
                         "obsmask_res_mm": truth.obsmask_res_mm, "obsmask_margin_mm": truth.obsmask_margin_mm,
                         "obsmask_shape": list(obs_mask.shape), "plane": plane[:, 0].tolist(),
                         "mesh_faces": int(len(seen_faces)), "mesh_faces_total": int(len(geometry.faces))},
        "exposures": views.exposures.tolist(),
        "timing_s": timing,
    }
    (folder / "scene.json").write_text(json.dumps(description, indent=2))
    return folder
