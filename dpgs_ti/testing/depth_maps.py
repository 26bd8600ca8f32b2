"""Normals and views of a ground-truth depth map, for the tests and diagnostics of the MVS stages:
what a perfect renderer's normal and a second camera's depth would be, in float64 numpy."""

import numpy as np

from dpgs_ti.camera import Camera


def depth_normals(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """(H, W) z-depth -> (H, W, 3) unit camera-frame normals facing the camera, from central
    differences of the back-projected points; 0 where the pixel or one of its 4 neighbours has no
    depth (depth <= 0) or lies on the image border."""
    X = camera.pixel_rays() * depth[..., None]
    normal = np.zeros_like(X)
    normal[1:-1, 1:-1] = np.cross(X[1:-1, 2:] - X[1:-1, :-2], X[2:, 1:-1] - X[:-2, 1:-1])
    known = depth > 0
    ok = np.zeros_like(known)
    ok[1:-1, 1:-1] = known[1:-1, 1:-1] & known[1:-1, 2:] & known[1:-1, :-2] & known[2:, 1:-1] & known[:-2, 1:-1]
    length = np.linalg.norm(normal, axis=-1)
    ok &= length > 0
    normal = np.where(ok[..., None], normal / np.where(ok, length, 1.0)[..., None], 0.0)
    flip = np.where(np.einsum("hwk,hwk->hw", normal, X) > 0, -1.0, 1.0)
    return normal * flip[..., None]


def splat_depth(depth: np.ndarray, camera: Camera, target: Camera) -> np.ndarray:
    """(H, W) z-depth of ``camera`` -> z-depth map of ``target`` (target size): every point is
    written to the 4 pixels around its projection, the nearest point winning; 0 where none lands."""
    points = camera.backproject(depth)[depth > 0]
    uv, z = target.project(points)
    out = np.full(target.height * target.width, np.inf)
    for ox in (0, 1):
        for oy in (0, 1):
            x = np.floor(uv[:, 0]).astype(np.int64) + ox
            y = np.floor(uv[:, 1]).astype(np.int64) + oy
            ok = (z > 0) & (x >= 0) & (x < target.width) & (y >= 0) & (y < target.height)
            np.minimum.at(out, y[ok] * target.width + x[ok], z[ok])
    out = out.reshape(target.height, target.width)
    return np.where(np.isfinite(out), out, 0.0)
