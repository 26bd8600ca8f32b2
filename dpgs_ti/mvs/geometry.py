"""Two-view geometry building blocks shared by the confidence map, propagation, L_ds and (later)
PatchMatch stereo: Taichi functions on the project's conventions (``dpgs_ti.camera``), and the
numpy helpers that turn ``Camera`` objects into kernel arguments.

Image fields are indexed ``[slot_or_view, row, column]`` = ``[s, y, x]``; pixel (x, y) has its
centre at image coordinates (x, y); rays are the z = 1 rays K^-1 (x, y, 1) of the z-depth
convention, so a pixel at depth D lies at D * ray.
"""

import numpy as np
import taichi as ti
import taichi.math as tm

from dpgs_ti.camera import Camera


# -- host side: cameras to kernel arguments -------------------------------------------------------


def mat3(a) -> ti.Matrix:
    return ti.Matrix(np.asarray(a, dtype=np.float64).reshape(3, 3).tolist())


def vec3(a) -> ti.Matrix:
    return ti.Vector(np.asarray(a, dtype=np.float64).reshape(3).tolist())


def relative_pose(ref: Camera, src: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) mapping reference-camera points to source-camera points: X_s = R X_r + t."""
    R = src.R @ ref.R.T
    return R, src.t - R @ ref.t


class PairArgs:
    """The kernel arguments of a (reference, source) camera pair, built once per pair."""

    def __init__(self, ref: Camera, src: Camera):
        R_rs, t_rs = relative_pose(ref, src)
        R_sr, t_sr = relative_pose(src, ref)
        self.K_r, self.K_r_inv = mat3(ref.K), mat3(np.linalg.inv(ref.K))
        self.K_s = mat3(src.K)
        self.R_rs, self.t_rs = mat3(R_rs), vec3(t_rs)
        self.R_sr, self.t_sr = mat3(R_sr), vec3(t_sr)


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


# -- Taichi functions -----------------------------------------------------------------------------


@ti.func
def pixel_ray(K_inv: tm.mat3, x, y) -> tm.vec3:
    """The z = 1 camera-frame ray through image point (x, y), K_inv = K^-1 of a camera without
    skew (``Camera`` refuses skew), written out so that reverse-mode kernels carry no matrix
    product of constants."""
    return tm.vec3(K_inv[0, 0] * x + K_inv[0, 2], K_inv[1, 1] * y + K_inv[1, 2], 1.0)


@ti.func
def project(K: tm.mat3, X: tm.vec3) -> tm.vec2:
    """Image coordinates of camera-frame point X (X.z > 0 is the caller's check)."""
    h = K @ X
    return tm.vec2(h[0] / h[2], h[1] / h[2])


@ti.func
def inside(p: tm.vec2, height: ti.i32, width: ti.i32) -> bool:
    """Whether bilinear sampling at p reads only pixels of a height x width image."""
    return (p[0] >= 0.0) & (p[0] <= width - 1.0) & (p[1] >= 0.0) & (p[1] <= height - 1.0)


@ti.func
def bilinear(image: ti.template(), s: ti.i32, p: tm.vec2, height: ti.i32, width: ti.i32):
    """Bilinear sample of scalar field image[s, :height, :width] at image coordinates p (inside)."""
    x0 = ti.max(ti.min(ti.cast(ti.floor(p[0]), ti.i32), width - 2), 0)
    y0 = ti.max(ti.min(ti.cast(ti.floor(p[1]), ti.i32), height - 2), 0)
    fx = p[0] - x0
    fy = p[1] - y0
    top = (1.0 - fx) * image[s, y0, x0] + fx * image[s, y0, x0 + 1]
    bottom = (1.0 - fx) * image[s, y0 + 1, x0] + fx * image[s, y0 + 1, x0 + 1]
    return (1.0 - fy) * top + fy * bottom


@ti.func
def plane_homography(K_s: tm.mat3, R_rs: tm.mat3, t_rs: tm.vec3, plane: tm.vec3, K_r_inv: tm.mat3) -> tm.mat3:
    """H = K_s (R_rs - t_rs q^T) K_r^-1: reference pixels to source pixels for the plane q . X = -1
    (reference camera frame; a plane n . X = -d has q = n / d)."""
    return K_s @ (R_rs - t_rs.outer_product(plane)) @ K_r_inv


@ti.func
def apply_homography(H: tm.mat3, x, y) -> tm.vec3:
    """H (x, y, 1): the source point in homogeneous coordinates (third entry > 0 when in front)."""
    return H @ tm.vec3(x, y, 1.0)


@ti.func
def signed_ncc(sum_r, sum_s, sum_rr, sum_ss, sum_rs, n, eps):
    """Signed normalised cross-correlation of two n-sample patches from their sums, in [-1, 1]."""
    cross = sum_rs - sum_r * sum_s / n
    var_r = sum_rr - sum_r * sum_r / n
    var_s = sum_ss - sum_s * sum_s / n
    return cross / ti.sqrt(ti.max(var_r, 0.0) * ti.max(var_s, 0.0) + eps)
