"""Exact renderings of planes and spheres by pinhole cameras (depth, normal, plane distance, alpha,
grey texture), for the tests and benchmarks of the MVS stages: what a perfect renderer would put
into ``FrameBuffers``, computed in float64 numpy by ray casting."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpgs_ti.camera import Camera

# Three fixed directions of the sinusoidal texture (not axis-aligned, so no surface sees it flat).
_TEXTURE_DIRECTIONS = np.array([[0.80, 0.36, 0.48], [-0.28, 0.96, 0.0], [0.48, -0.36, 0.80]])


def texture(points: np.ndarray, frequency: float) -> np.ndarray:
    """(..., 3) world points -> (...) grey in [0.05, 0.95]: three sinusoids of ``frequency``
    radians per scene unit (and 1.7x, 2.9x that) along fixed directions."""
    phase = points @ _TEXTURE_DIRECTIONS.T * frequency * np.array([1.0, 1.7, 2.9])
    return 0.5 + 0.2 * np.sin(phase[..., 0]) + 0.15 * np.sin(phase[..., 1] + 1.0) + 0.1 * np.sin(phase[..., 2] + 2.0)


@dataclass(frozen=True)
class Plane:
    point: tuple
    normal: tuple


@dataclass(frozen=True)
class Sphere:
    centre: tuple
    radius: float


def _hit(ray_origin, ray_dirs, surface):
    """Ray parameter s (point = origin + s dir) of the first hit with s > 0, inf when none, and
    the world normal there (unoriented)."""
    if isinstance(surface, Plane):
        n = np.asarray(surface.normal, np.float64)
        n = n / np.linalg.norm(n)
        denom = ray_dirs @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((np.asarray(surface.point, np.float64) - ray_origin) @ n) / denom
        s = np.where((np.abs(denom) > 1e-12) & (s > 0), s, np.inf)
        return s, np.broadcast_to(n, ray_dirs.shape)
    c = np.asarray(surface.centre, np.float64)
    oc = ray_origin - c
    a = np.einsum("...k,...k", ray_dirs, ray_dirs)
    b = 2.0 * ray_dirs @ oc
    disc = b * b - 4.0 * a * (oc @ oc - surface.radius ** 2)
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = (-b - root) / (2 * a), (-b + root) / (2 * a)
    s = np.where(near > 0, near, far)
    s = np.where((disc >= 0) & (s > 0), s, np.inf)
    points = ray_origin + s[..., None] * ray_dirs
    return s, (points - c) / surface.radius


def render(camera: Camera, surfaces: list, frequency: float) -> dict:
    """Nearest hit of each pixel's ray among ``surfaces``; (H, W) float64 arrays:
    depth z-depth (0 where empty), alpha 1/0, dist = -n . X_cam (0 where empty), grey texture
    (0 where empty), and (H, W, 3) normal (camera frame, unit, facing the camera; 0 where empty)."""
    rays_cam = camera.pixel_rays()  # z = 1 rays: the ray parameter is the z-depth
    dirs = rays_cam @ camera.R  # world directions R^T r
    origin = camera.center
    depth = np.full(rays_cam.shape[:2], np.inf)
    normal_world = np.zeros(rays_cam.shape)
    for surface in surfaces:
        s, n = _hit(origin, dirs, surface)
        closer = s < depth
        depth = np.where(closer, s, depth)
        normal_world = np.where(closer[..., None], n, normal_world)
    hit = np.isfinite(depth)
    depth = np.where(hit, depth, 0.0)
    X_cam = rays_cam * depth[..., None]
    normal = normal_world @ camera.R.T
    facing = np.where(np.einsum("...k,...k", normal, X_cam) > 0, -1.0, 1.0)
    normal = normal * facing[..., None] * hit[..., None]
    points = origin + dirs * depth[..., None]
    return {"depth": depth, "alpha": hit.astype(np.float64), "normal": normal,
            "dist": -np.einsum("...k,...k", normal, X_cam),
            "grey": np.where(hit, texture(points, frequency), 0.0)}


def fill_frame(frame, slot: int, rendering: dict):
    """Write the (H, W[, 3]) arrays of a ``render``-like dict (depth, alpha, normal, dist, and grey
    for the colour when present) into slot ``slot`` of ``FrameBuffers``, zeroing the rest of it."""
    h, w = rendering["depth"].shape
    frame.sizes[slot] = (h, w)
    values = {k: rendering[k] for k in ("depth", "alpha", "normal", "dist")}
    if "grey" in rendering:
        values["color"] = np.repeat(rendering["grey"][..., None], 3, axis=-1)
    for name, value in values.items():
        field = getattr(frame, name)
        array = field.to_numpy()
        array[slot] = 0
        array[slot, :h, :w] = value
        field.from_numpy(array)
