"""Shared by the loaders: one View from its files, and camera depth ranges from the scene sphere."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import NormalPriorConfig, SceneLoadConfig
from scenes import imageio
from scenes.normal_prior_files import NormalSource, find_prior_file, load_normal_prior
from scenes.scene import View


def resolve_normals(normals, scene_dir: Path) -> NormalSource | None:
    """``normals`` (None, a folder path or a NormalSource) -> a NormalSource with an existing folder."""
    if normals is None:
        return None
    source = normals if isinstance(normals, NormalSource) else NormalSource(Path(normals))
    folder = Path(source.folder)
    if not folder.is_absolute():
        folder = scene_dir / folder
    if not folder.is_dir():
        raise FileNotFoundError(f"normal prior folder {folder} does not exist")
    return replace(source, folder=folder)


def with_depth_range(camera: Camera, center: np.ndarray, radius: float,
                     config: SceneLoadConfig = SceneLoadConfig()) -> Camera:
    """``camera`` with near/far covering the sphere (center, radius) enlarged by the configured margin."""
    d = float(np.linalg.norm(camera.center - center))
    m = config.depth_range_margin * radius
    return replace(camera, near=max(d - m, 0.01 * radius), far=d + m)


def make_view(camera: Camera, image_path: Path, index: int, name: str, downscale: int = 1,
              mask_path: Path | None = None, depth_path: Path | None = None,
              normal_gt_path: Path | None = None, normals: NormalSource | None = None,
              prior_stems: list[str] | None = None,
              prior_config: NormalPriorConfig = NormalPriorConfig()) -> tuple[View, dict]:
    """Read one view's files at full size, check them against ``camera``, then downscale.

    camera: full-size camera (its width/height are checked against the image); downscale: integer
    factor applied to everything. Returns the View and the facts worth recording in Scene.meta.
    """
    image = imageio.read_image(image_path)
    h, w = image.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise ValueError(f"{image_path}: image is {w}x{h} but its camera says {camera.width}x{camera.height}")
    f = imageio.check_downscale(downscale, w, h, image_path)
    facts: dict = {}
    mask = None
    if mask_path is not None:
        mask = imageio.read_mask(mask_path)
        if mask.shape != (h, w):
            raise ValueError(f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]}, image {image_path} is {w}x{h}")
        mask = imageio.downscale_mask(mask, f)
    depth = None
    if depth_path is not None:
        depth = imageio.read_array(depth_path, (h, w), "ground-truth depth")
        if depth.min() < 0:
            raise ValueError(f"{depth_path}: negative ground-truth depth ({depth.min():g})")
        depth = imageio.downscale_depth(depth, f)
    normal_gt = None
    if normal_gt_path is not None:
        gt = load_normal_prior(normal_gt_path, camera, "camera", "opencv", prior_config)
        normal_gt, _ = imageio.downscale_normals(gt.normals, f, gt.confidence > 0)
        facts["normal_gt_flipped"] = gt.flipped_fraction  # should be 0: GT is stored facing the camera
    prior = confidence = None
    if normals is not None:
        loaded = load_normal_prior(find_prior_file(normals.folder, prior_stems or [name]), camera,
                                   normals.frame, normals.axes, prior_config)
        prior, valid = imageio.downscale_normals(loaded.normals, f, loaded.confidence > 0)
        confidence = loaded.confidence if f == 1 else imageio.downscale_image(loaded.confidence[..., None], f)[..., 0]
        confidence = np.where(valid, confidence, 0.0).astype(np.float32)
        facts.update(normal_prior_file=str(loaded.path), normal_prior_flipped=loaded.flipped_fraction)
    view = View(camera=camera.scaled(f) if f > 1 else camera, image=imageio.downscale_image(image, f),
                mask=mask, normal_prior=prior, normal_prior_confidence=confidence, depth_gt=depth,
                normal_gt=normal_gt, index=index, name=name)
    return view, facts
