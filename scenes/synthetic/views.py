"""Rendering every view of a scene and writing the per-view maps shared by both on-disk layouts.

Per view: the colour image (exposure gain, Gaussian sensor noise, 8-bit), ``depth/<stem>.npy``
(z-depth, float32, 0 = empty), ``normal_gt/<stem>.npy`` (camera frame, facing the camera, 0 =
empty) and the degraded priors ``normal/`` (default level) and ``normal_<level>/`` (the others).
"""

import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import DEFAULT_NORMAL_LEVEL, NORMAL_DEGRADE_LEVELS, SyntheticRenderConfig
from scenes.synthetic.catalogue import SceneGeometry
from scenes.synthetic.degrade import degrade_normals
from scenes.synthetic.raster import MeshBuffers, camera_row, render_view


@dataclass
class RenderedViews:
    """renders: one ViewRender per camera (float32 depth and normal, face ids; colour and
    barycentrics dropped); images: (H, W, 3) uint8 RGB; camera_rows: (V, 17); exposures: (V,)
    gains; seconds: wall time of the rendering."""

    renders: list
    images: list
    camera_rows: np.ndarray
    exposures: np.ndarray
    seconds: float

    def depth_stack(self) -> np.ndarray:
        return np.stack([r.depth for r in self.renders])

    def seen_faces(self) -> np.ndarray:
        """Sorted ids of the faces that cover at least one pixel of some view."""
        ids = np.unique(np.concatenate([np.unique(r.face_id) for r in self.renders]))
        return ids[ids >= 0]


def lights_array(config: SyntheticRenderConfig) -> np.ndarray:
    directions = np.asarray(config.light_directions, dtype=np.float64)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return np.concatenate([directions, np.asarray(config.light_intensities, dtype=np.float64)[:, None]], axis=1)


def render_views(geometry: SceneGeometry, cameras: list[Camera], rng: np.random.Generator,
                 config: SyntheticRenderConfig = SyntheticRenderConfig()) -> RenderedViews:
    """Render all cameras (same size) of a scene: one compiled kernel set for every view.

    Depth, normals and face ids are those of the pixel centres; the colour is the box average of
    config.supersample^2 samples per pixel (a render of the camera scaled up by that factor).
    """
    if config.supersample < 1:
        raise ValueError(f"supersample must be at least 1, got {config.supersample}")
    start = time.perf_counter()
    mesh = MeshBuffers.create(geometry.vertices, geometry.faces, geometry.face_object, geometry.material_rows)
    rows = np.stack([camera_row(c) for c in cameras])
    fine = [c.scaled(1.0 / config.supersample) for c in cameras]
    fine_rows = np.stack([camera_row(c) for c in fine])
    exposures = rng.uniform(*config.exposure_range, size=len(cameras))
    lights = lights_array(config)
    renders, images = [], []
    for view, camera in enumerate(cameras):
        shade = (lights, config.ambient, float(exposures[view]), config.texture_octaves, config.background)
        r = render_view(mesh, rows, view, camera.width, camera.height, *shade)
        color = r.color
        if config.supersample > 1:
            color = render_view(mesh, fine_rows, view, fine[view].width, fine[view].height, *shade).color
            color = cv2.resize(color, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
        noise = rng.standard_normal(color.shape, dtype=np.float32) * np.float32(config.image_noise_sigma)
        images.append(np.clip((color + noise) * 255.0 + 0.5, 0, 255).astype(np.uint8))  # round to 8 bit
        # Keep what the writers need, in float32 (49 full views at 800x600 stay under 0.5 GB).
        renders.append(replace(r, color=None, barycentrics=None, depth=r.depth.astype(np.float32),
                               normal=r.normal.astype(np.float32)))
    return RenderedViews(renders, images, rows, exposures, time.perf_counter() - start)


def normal_folder(level: str) -> str:
    return "normal" if level == DEFAULT_NORMAL_LEVEL else f"normal_{level}"


def write_view_maps(folder: Path, stems: list[str], views: RenderedViews, cameras: list[Camera],
                    rng: np.random.Generator, depth_scale: float = 1.0, only=None) -> dict:
    """Write depth/, normal_gt/ and every prior level for each view (only: those view indices;
    the priors of the others are still drawn, so that a written map and everything later drawn
    from ``rng`` are those of the full scene); depth is divided by depth_scale.

    Returns {level: folder name}.
    """
    folders = {level: normal_folder(level) for level in NORMAL_DEGRADE_LEVELS}
    for sub in ["depth", "normal_gt", *folders.values()]:
        (folder / sub).mkdir(parents=True, exist_ok=True)
    keep = set(range(len(stems)) if only is None else only)
    for k, (stem, r, camera) in enumerate(zip(stems, views.renders, cameras)):
        if k in keep:
            np.save(folder / "depth" / f"{stem}.npy", (r.depth / depth_scale).astype(np.float32))
            np.save(folder / "normal_gt" / f"{stem}.npy", r.normal.astype(np.float32))
        rays = camera.pixel_rays()
        for level, sub in folders.items():
            prior = degrade_normals(r.normal, r.depth, rays, NORMAL_DEGRADE_LEVELS[level], rng)
            if k in keep:
                np.save(folder / sub / f"{stem}.npy", prior)
    return folders


def write_image(path: Path, rgb: np.ndarray) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if path.suffix == ".jpg" else []
    if not cv2.imwrite(str(path), rgb[..., ::-1], params):
        raise OSError(f"could not write {path}")


def write_points_ply(path: Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY of float32 x, y, z (and uchar red, green, blue)."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    data = np.empty(len(points), dtype=fields)
    data["x"], data["y"], data["z"] = np.asarray(points, dtype=np.float64).T
    if colors is not None:
        data["red"], data["green"], data["blue"] = np.asarray(colors, dtype=np.uint8).T
    names = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}",
              *[f"property {names[t]} {n}" for n, t in fields], "end_header"]
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(data.tobytes())
