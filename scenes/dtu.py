"""The DTU / IDR / NeuS on-disk layout -> Scene.

Layout (the NeuS/IDR DTU release, and what scenes.synthetic writes):

    <scene>/image/000000.png ...      the images; view i is the i-th in sorted order
    <scene>/mask/000.png ...          optional; 000000.png naming accepted too
    <scene>/cameras.npz               world_mat_i (world mm -> pixels), scale_mat_i (unit sphere -> mm);
                                      cameras_sphere.npz is accepted under the same keys
    <scene>/depth/000000.npy          optional ground-truth z-depth (mm, 0 = empty)
    <scene>/normal_gt/000000.npy      optional ground-truth normals (camera frame, facing the camera)
    <scene>/scene.json                optional, {"scan": N, ...}

K, R, t come from cv2.decomposeProjectionMatrix of P = world_mat @ scale_mat (the IDR
``load_K_Rt_from_P`` [eval §1.2]), which gives the camera in the unit-sphere frame; the Scene keeps
cameras in world millimetres and the scale_mat beside them.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import NormalPriorConfig, SceneLoadConfig
from scenes import imageio
from scenes.assemble import make_view, resolve_normals, with_depth_range
from scenes.scene import Scene

CAMERA_FILES = ("cameras.npz", "cameras_sphere.npz")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def is_dtu_folder(path: Path) -> bool:
    path = Path(path)
    return (path / "image").is_dir() and any((path / f).is_file() for f in CAMERA_FILES)


def camera_from_world_mat(world_mat: np.ndarray, scale_mat: np.ndarray, width: int, height: int,
                          name: str = "", max_skew: float = SceneLoadConfig.max_dropped_skew) -> tuple[Camera, float]:
    """Decompose P = world_mat @ scale_mat into a world-frame Camera.

    world_mat: (3|4, 4) world (mm) -> homogeneous pixels; scale_mat: (4, 4) unit sphere -> world,
    x_world = s x_unit + c. Returns the camera (world units, R, t world-to-camera) and the relative
    skew |K[0,1]|/fx that was dropped (an error above ``max_skew``).
    """
    P = (np.asarray(world_mat, dtype=np.float64)[:3, :4] @ scale_mat)[:3, :4]
    if np.linalg.det(P[:, :3]) < 0:  # P is homogeneous; pick the sign that puts the scene in front
        P = -P
    K, R, centre_h = cv2.decomposeProjectionMatrix(P)[:3]
    K = K / K[2, 2]
    skew = abs(K[0, 1]) / K[0, 0]
    if skew > max_skew:
        raise ValueError(f"camera {name!r}: world_mat has skew K[0,1]/fx = {skew:.3g} (> {max_skew:g})")
    centre_unit = centre_h[:3, 0] / centre_h[3, 0]
    centre_world = scale_mat[:3, :3] @ centre_unit + scale_mat[:3, 3]
    K[0, 1] = 0.0
    return Camera.from_K_Rt(K, R, -R @ centre_world, width, height, name=name), float(skew)


def _uniform_scale(scale_mat: np.ndarray, where: str) -> np.ndarray:
    scale_mat = np.asarray(scale_mat, dtype=np.float64)
    if scale_mat.shape != (4, 4):
        raise ValueError(f"{where}: scale_mat has shape {scale_mat.shape}, expected (4, 4)")
    s = scale_mat[0, 0]
    if not (s > 0 and np.allclose(scale_mat[:3, :3], s * np.eye(3), rtol=0, atol=1e-9 * s)
            and np.allclose(scale_mat[3], [0, 0, 0, 1])):
        raise ValueError(f"{where}: scale_mat is not a uniform scale + translation:\n{scale_mat}")
    return scale_mat


def _cameras_file(path: Path, cameras_file: str | None) -> Path:
    if cameras_file is not None:
        found = [path / cameras_file]
    else:
        found = [path / f for f in CAMERA_FILES if (path / f).is_file()]
    if not found or not found[0].is_file():
        raise FileNotFoundError(f"{path}: no camera file ({', '.join(CAMERA_FILES)})")
    if len(found) > 1:
        raise ValueError(f"{path}: both {found[0].name} and {found[1].name} exist; pass cameras_file= to choose")
    return found[0]


def _scan_number(path: Path) -> tuple[int | None, str | None]:
    info = path / "scene.json"
    if info.is_file():
        scan = json.loads(info.read_text()).get("scan")
        if scan is not None:
            return int(scan), str(info)
    m = re.search(r"scan(\d+)$", path.name)
    return (int(m.group(1)), "folder name") if m else (None, None)


def _one_of(candidates: list[Path], what: str) -> Path:
    found = [p for p in candidates if p.is_file()]
    if not found:
        raise FileNotFoundError(f"missing {what} (tried {', '.join(str(p) for p in candidates)})")
    if len(found) > 1:
        raise ValueError(f"ambiguous {what}: {', '.join(str(p) for p in found)}")
    return found[0]


def load_dtu(path, views=None, downscale=1, normals=None, cameras_file: str | None = None,
             config: SceneLoadConfig = SceneLoadConfig(),
             prior_config: NormalPriorConfig = NormalPriorConfig(), ground_truth: bool = True) -> Scene:
    """Load a DTU/IDR-layout folder as a Scene (cameras in world mm, ``scale_mat`` kept).

    views: indices into the sorted images (e.g. [22, 25, 28]); None = all, in order.
    downscale: integer factor for images, masks, GT and priors (cameras scaled to match).
    normals: None, a prior folder (absolute or relative to ``path``) or a priors.NormalSource.
    cameras_file: "cameras.npz" / "cameras_sphere.npz" when a folder holds both.
    ground_truth: False skips depth/ and normal_gt/ (e.g. held-out views, which need photos only).
    """
    path = Path(path)
    cam_path = _cameras_file(path, cameras_file)
    images = sorted(p for p in (path / "image").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    with np.load(cam_path) as npz:
        cams = {k: npz[k] for k in npz.files}
    indices = sorted(int(k[len("world_mat_"):]) for k in cams if re.fullmatch(r"world_mat_\d+", k))
    if indices != list(range(len(images))):
        raise ValueError(f"{cam_path} has {len(indices)} cameras (world_mat_i) but {path / 'image'} has "
                         f"{len(images)} images; they must match one to one (i = 0 .. N-1)")
    selected = list(range(len(images))) if views is None else [int(v) for v in views]
    for v in selected:
        if not 0 <= v < len(images):
            raise IndexError(f"view index {v} out of range: {path / 'image'} has {len(images)} images (0..{len(images) - 1})")
    first = f"scale_mat_{selected[0]}"
    if first not in cams:
        raise ValueError(f"{cam_path}: no {first}")
    scale_mat = _uniform_scale(cams[first], str(cam_path))
    source = resolve_normals(normals, path)
    mask_dir = path / "mask"
    has = {d: ground_truth and (path / d).is_dir() for d in ("depth", "normal_gt")}
    centre, radius = scale_mat[:3, 3], scale_mat[0, 0]
    scene_views, view_facts, max_skew = [], [], 0.0
    for v in selected:
        image_path = images[v]
        stem = image_path.stem
        key = f"scale_mat_{v}"
        if key not in cams or not np.allclose(cams[key], scale_mat, rtol=1e-9, atol=1e-9 * radius):
            raise ValueError(f"{cam_path}: {key} is missing or differs from {first}")
        h, w = imageio.read_raw(image_path).shape[:2]
        if not np.all(np.isfinite(cams[f"world_mat_{v}"])):  # before OpenCV's decomposition trips on it
            raise ValueError(f"{cam_path} world_mat_{v}: contains NaN or inf")
        camera, skew = camera_from_world_mat(cams[f"world_mat_{v}"], scale_mat, w, h, stem, config.max_dropped_skew)
        max_skew = max(max_skew, skew)
        stems = list(dict.fromkeys([stem, f"{v:03d}"]))  # the image's own name, then DTU's 3-digit one
        mask_path = (_one_of([mask_dir / f"{s}.png" for s in stems], f"mask of view {v}")
                     if mask_dir.is_dir() else None)
        view, facts = make_view(
            with_depth_range(camera, centre, radius, config), image_path, v, stem, downscale,
            mask_path=mask_path,
            depth_path=path / "depth" / f"{stem}.npy" if has["depth"] else None,
            normal_gt_path=path / "normal_gt" / f"{stem}.npy" if has["normal_gt"] else None,
            normals=source, prior_stems=stems, prior_config=prior_config)
        scene_views.append(view)
        view_facts.append(facts)
    scan, scan_from = _scan_number(path)
    meta = {"cameras_file": str(cam_path), "views": selected, "downscale": int(downscale),
            "max_dropped_skew": max_skew, "masks": mask_dir.is_dir(), **{f"has_{k}": val for k, val in has.items()},
            "normal_prior": None if source is None else {"folder": str(source.folder), "frame": source.frame,
                                                         "axes": source.axes},
            "per_view": view_facts,
            "scan_from": scan_from}
    return Scene(views=scene_views, scale_mat=scale_mat, source=path, kind="dtu", scan=scan, meta=meta)
