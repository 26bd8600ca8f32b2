"""The normal-prior degradation model: ground-truth normals -> a stand-in for a monocular network.

Applied in this order to camera-frame normals (H, W, 3) [data §3 "Offline alternatives" 1]:

1. Empty pixels get the normal that faces the camera along the pixel ray (a network predicts
   something everywhere; all outputs are unit and finite).
2. Over-smoothing across depth edges: within ``edge_band_px`` of a depth discontinuity the normal
   is blended (linearly in the distance) with a Gaussian blur of the normal map (``edge_blur_px``).
3. A rotation field (axis-angle vectors, summed) applied with Rodrigues' formula:
   * wrong patches: ``wrong_patches`` soft elliptical regions (radius about ``patch_radius_px``)
     rotated by 25-50 degrees about a random axis: smooth but wrong;
   * per-view low-frequency bias: a global rotation of ``bias_deg`` plus a smooth (bicubically
     upsampled random 3x3 grid) part of ``bias_deg / 2`` per component.
4. Angular noise: a correlated (Gaussian blur ``noise_correlation_px``) tangent perturbation whose
   components have a standard deviation of ``noise_deg``.
5. Normals that end up facing away from the camera are mirrored into the front half-space.

Steps 3-5 are one Taichi kernel (``perturb_normals``); the rest is numpy / OpenCV.

Pixel sizes are for an 800 px wide image and scale with the width. Levels are in
``dpgs_ti.config.NORMAL_DEGRADE_LEVELS``.
"""

from functools import lru_cache

import cv2
import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.config import NormalDegradeLevel

DEPTH_EDGE_RELATIVE_JUMP = 0.02  # neighbouring z-depths differing by 2% of the depth are an edge


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@lru_cache(maxsize=None)
def _perturb_kernel(real):
    @ti.kernel
    def perturb(normals: ti.types.ndarray(), rotvec: ti.types.ndarray(), noise: ti.types.ndarray(),
                rays: ti.types.ndarray(), out: ti.types.ndarray()):
        for j, i in ti.ndrange(normals.shape[0], normals.shape[1]):
            n = ti.Vector([normals[j, i, 0], normals[j, i, 1], normals[j, i, 2]], dt=real)
            w = ti.Vector([rotvec[j, i, 0], rotvec[j, i, 1], rotvec[j, i, 2]], dt=real)
            e = ti.Vector([noise[j, i, 0], noise[j, i, 1], noise[j, i, 2]], dt=real)
            r = ti.Vector([rays[j, i, 0], rays[j, i, 1], rays[j, i, 2]], dt=real).normalized()
            theta = w.norm()
            if theta > 0.0:  # Rodrigues
                k = w / theta
                n = n * ti.cos(theta) + k.cross(n) * ti.sin(theta) + k * k.dot(n) * (1.0 - ti.cos(theta))
            n = (n + e - e.dot(n) * n).normalized()  # tangent-plane noise
            facing = n.dot(r)
            if facing > 0.0:  # mirror into the half-space that faces the camera
                n = (n - 2.0 * facing * r).normalized()
            for c in ti.static(range(3)):
                out[j, i, c] = n[c]

    return perturb


def perturb_normals(normals: np.ndarray, rotvec: np.ndarray, noise: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Per pixel: rotate the unit normal by the axis-angle rotvec (Rodrigues), add the tangent part
    of noise, renormalise, and mirror it about the ray's normal plane if it faces away from the
    camera. All inputs (H, W, 3); returns (H, W, 3) float32."""
    real = arch.settings().np_real
    out = np.zeros(normals.shape, dtype=real)
    _perturb_kernel(arch.settings().real)(*(np.ascontiguousarray(a, dtype=real) for a in (normals, rotvec, noise, rays)),
                                          out)
    return out.astype(np.float32)


def depth_edges(depth: np.ndarray) -> np.ndarray:
    """(H, W) z-depth (0 = empty) -> (H, W) bool: pixels next to a depth discontinuity or a silhouette."""
    def jump(a, b):
        return ((a > 0) != (b > 0)) | (np.abs(a - b) > DEPTH_EDGE_RELATIVE_JUMP * np.maximum(a, b))

    edges = np.zeros(depth.shape, dtype=bool)
    rows = jump(depth[:-1], depth[1:])
    cols = jump(depth[:, :-1], depth[:, 1:])
    edges[:-1] |= rows
    edges[1:] |= rows
    edges[:, :-1] |= cols
    edges[:, 1:] |= cols
    return edges


def degrade_normals(normal_gt: np.ndarray, depth: np.ndarray, rays: np.ndarray, level: NormalDegradeLevel,
                    rng: np.random.Generator) -> np.ndarray:
    """Degrade one view's normals.

    normal_gt: (H, W, 3) camera-frame unit normals facing the camera (anything where depth is 0);
    depth: (H, W) z-depth, 0 = empty; rays: (H, W, 3) camera-frame pixel rays (Camera.pixel_rays).
    Returns (H, W, 3) float32 unit normals, n . ray <= 0 everywhere.
    """
    h, w = depth.shape
    scale = w / 800.0
    towards_camera = -_unit(rays.astype(np.float32))
    n = np.where((depth > 0)[..., None], normal_gt.astype(np.float32), towards_camera)

    if level.edge_band_px > 0 and level.edge_blur_px > 0:
        distance = cv2.distanceTransform((~depth_edges(depth)).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        weight = np.clip(1.0 - distance / (level.edge_band_px * scale), 0.0, 1.0)
        band = weight > 0
        blurred = cv2.GaussianBlur(n, (0, 0), level.edge_blur_px * scale)[band]
        mix = weight[band][:, None]
        n[band] = _unit((1.0 - mix) * n[band] + mix * blurred + 1e-6 * towards_camera[band])

    rotvec = np.zeros((h, w, 3), dtype=np.float32)
    filled = np.argwhere(depth > 0)
    for _ in range(level.wrong_patches if len(filled) else 0):
        cj, ci = filled[rng.integers(len(filled))]
        radii = level.patch_radius_px * scale * rng.uniform(0.6, 1.4, size=2)
        angle = rng.uniform(0, np.pi)
        axis = _unit(rng.normal(size=3)) * np.radians(rng.uniform(25.0, 50.0))
        reach = int(np.ceil(1.5 * radii.max()))
        rows = slice(max(0, cj - reach), min(h, cj + reach + 1))
        cols = slice(max(0, ci - reach), min(w, ci + reach + 1))
        dv, du = np.mgrid[rows, cols].astype(np.float64)
        du -= ci
        dv -= cj
        a = (np.cos(angle) * du + np.sin(angle) * dv) / radii[0]
        b = (-np.sin(angle) * du + np.cos(angle) * dv) / radii[1]
        rotvec[rows, cols] += np.clip(1.5 - np.hypot(a, b), 0.0, 1.0)[..., None] * axis  # soft border

    bias = np.radians(level.bias_deg)
    rotvec += _unit(rng.normal(size=3)) * bias
    rotvec += cv2.resize(rng.normal(size=(3, 3, 3)) * (bias / 2.0), (w, h), interpolation=cv2.INTER_CUBIC)

    noise = rng.standard_normal((h, w, 3), dtype=np.float32)
    if level.noise_correlation_px > 0:
        noise = cv2.GaussianBlur(noise, (0, 0), level.noise_correlation_px * scale)
    noise *= np.radians(level.noise_deg) / max(float(noise.std()), 1e-12)
    return perturb_normals(n, rotvec, noise, rays)
