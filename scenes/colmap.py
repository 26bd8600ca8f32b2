"""A COLMAP model (text or binary, read by pycolmap) with its images -> Scene.

Layout: ``<scene>/images/<name>`` and the model in ``<scene>/sparse/0``, ``<scene>/sparse`` or
``<scene>`` itself (cameras.bin|txt, images.bin|txt, ...); optional ``<scene>/masks/<stem>.png``,
``depth/<stem>.npy`` and ``normal_gt/<stem>.npy`` (ground truth, as the synthetic TNT-style scene has).
The cameras must be undistorted (PINHOLE, SIMPLE_PINHOLE, or a distortion model whose distortion
parameters are all zero). COLMAP puts the centre of the top-left pixel at (0.5, 0.5); ours is at
(0, 0), so cx, cy lose 0.5 here. The world frame is COLMAP's; the unit sphere (scale_mat) is the
bounding sphere of all registered camera centres, enlarged by ``SceneLoadConfig.camera_sphere_enlarge``
(getNerfppNorm, as 3DGS/2DGS do for such scenes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from dpgs_ti.camera import Camera
from dpgs_ti.config import NormalPriorConfig, SceneLoadConfig
from scenes.assemble import make_view, resolve_normals, with_depth_range
from scenes.scene import Scene

MODEL_DIRS = ("sparse/0", "sparse", ".")
COLMAP_PIXEL_OFFSET = 0.5  # COLMAP's pixel-centre offset relative to ours
# Camera models that are a pinhole when their distortion parameters are zero (fisheye ones are not).
PINHOLE_WHEN_UNDISTORTED = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")


def find_model_dir(path: Path) -> Path | None:
    """The folder holding the COLMAP model under ``path`` (see MODEL_DIRS), or None."""
    for sub in MODEL_DIRS:
        d = Path(path) / sub
        if any((d / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            return d
    return None


def is_colmap_folder(path: Path) -> bool:
    return find_model_dir(path) is not None


def uniform_view_indices(total: int, n_views: int) -> list[int]:
    """n_views indices spread with constant spacing over 0..total-1, first and last included."""
    if not 1 <= n_views <= total:
        raise ValueError(f"n_views={n_views} must be between 1 and the number of images ({total})")
    if n_views == 1:
        return [0]
    return [int(i) for i in np.round(np.linspace(0, total - 1, n_views))]


def camera_from_colmap(cam: pycolmap.Camera, cam_from_world: pycolmap.Rigid3d, name: str) -> Camera:
    """A pycolmap camera + pose -> our Camera (half-pixel offset removed). Distortion must be zero."""
    if cam.model_name not in PINHOLE_WHEN_UNDISTORTED:
        raise ValueError(f"image {name}: camera model {cam.model_name} is not a pinhole; "
                         f"undistort the images first (colmap image_undistorter)")
    extra = np.asarray(cam.params)[list(cam.extra_params_idxs())]
    if np.any(extra != 0.0):
        raise ValueError(f"image {name}: camera {cam.camera_id} is {cam.model_name} with distortion "
                         f"{extra.tolist()}; undistort the images first (colmap image_undistorter)")
    return Camera(cam.focal_length_x, cam.focal_length_y,
                  cam.principal_point_x - COLMAP_PIXEL_OFFSET, cam.principal_point_y - COLMAP_PIXEL_OFFSET,
                  cam.width, cam.height, cam_from_world.rotation.matrix(), cam_from_world.translation, name=name)


def camera_sphere(centres: np.ndarray, enlarge: float, where) -> np.ndarray:
    """(4, 4) scale_mat of the bounding sphere of the camera centres (N, 3): centre = their mean."""
    centre = centres.mean(axis=0)
    radius = enlarge * np.linalg.norm(centres - centre, axis=1).max()
    if not radius > 0:
        raise ValueError(f"{where}: the camera centres coincide; cannot build the unit sphere")
    scale_mat = np.eye(4)
    scale_mat[:3, :3] *= radius
    scale_mat[:3, 3] = centre
    return scale_mat


def load_colmap(path, views=None, n_views=None, downscale=1, normals=None, image_dir=None,
                config: SceneLoadConfig = SceneLoadConfig(),
                prior_config: NormalPriorConfig = NormalPriorConfig()) -> Scene:
    """Load a COLMAP model with its images as a Scene (COLMAP's world frame and units).

    views: indices into the registered images sorted by name; n_views: instead, that many views
    sampled uniformly (``uniform_view_indices``, the TNT-style protocol); None/None = all.
    downscale: integer factor; normals: None, a prior folder or a priors.NormalSource;
    image_dir: the images (default ``<path>/images``).
    """
    path = Path(path)
    model_dir = find_model_dir(path)
    if model_dir is None:
        raise FileNotFoundError(f"{path}: no COLMAP model (cameras.bin|txt in {', '.join(MODEL_DIRS)})")
    image_dir = Path(image_dir) if image_dir is not None else path / "images"
    if not image_dir.is_dir():
        raise FileNotFoundError(f"{path}: image folder {image_dir} does not exist")
    rec = pycolmap.Reconstruction(str(model_dir))
    images = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    if not images:
        raise ValueError(f"{model_dir}: the model has no registered images")
    if views is not None and n_views is not None:
        raise ValueError("give either views= or n_views=, not both")
    if n_views is not None:
        selected = uniform_view_indices(len(images), int(n_views))
    elif views is not None:
        selected = [int(v) for v in views]
        for v in selected:
            if not 0 <= v < len(images):
                raise IndexError(f"view index {v} out of range: {model_dir} has {len(images)} registered images")
    else:
        selected = list(range(len(images)))
    cameras = [camera_from_colmap(im.camera, im.cam_from_world(), im.name) for im in images]
    scale_mat = camera_sphere(np.array([c.center for c in cameras]), config.camera_sphere_enlarge, model_dir)
    centre, radius = scale_mat[:3, 3], scale_mat[0, 0]
    source = resolve_normals(normals, path)
    mask_dir = path / "masks"
    has = {d: (path / d).is_dir() for d in ("depth", "normal_gt")}
    scene_views, view_facts = [], []
    for v in selected:
        im, stem = images[v], Path(images[v].name).stem
        mask_path = None
        if mask_dir.is_dir():
            mask_path = mask_dir / f"{stem}.png"
            if not mask_path.is_file():
                raise FileNotFoundError(f"missing mask {mask_path} for image {im.name}")
        view, facts = make_view(with_depth_range(cameras[v], centre, radius, config), image_dir / im.name, v,
                                stem, downscale, mask_path=mask_path,
                                depth_path=path / "depth" / f"{stem}.npy" if has["depth"] else None,
                                normal_gt_path=path / "normal_gt" / f"{stem}.npy" if has["normal_gt"] else None,
                                normals=source, prior_stems=[stem], prior_config=prior_config)
        scene_views.append(view)
        view_facts.append(facts)
    meta = {"model_dir": str(model_dir), "image_dir": str(image_dir), "views": selected,
            "view_names": [images[v].name for v in selected], "registered_images": len(images),
            "downscale": int(downscale), "masks": mask_dir.is_dir(), **{f"has_{k}": val for k, val in has.items()},
            "scale_mat_from": "camera bounding sphere",
            "normal_prior": None if source is None else {"folder": str(source.folder), "frame": source.frame,
                                                         "axes": source.axes},
            "per_view": view_facts}
    return Scene(views=scene_views, scale_mat=scale_mat, source=path, kind="colmap", scan=None, meta=meta)
