"""Gaussian scenes for the rasterizer benchmark (tools/bench_render.py) and its tests.

random_screen_scene: Gaussians spread uniformly over the image, screen-space sigma 1-8 px,
opacity 0.05-0.95 (the peers' 2-D benchmark, reference renderer.md §4.2, lifted to 3-D).
surface_scene: flat Gaussians tiling a unit sphere seen by a DTU-like camera (the training load).
"""

from __future__ import annotations

import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.rotations import frame_with_axis, matrix_to_quat


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _logit(p):
    return np.log(p / (1 - p))


def random_screen_scene(n: int, width: int, height: int, seed: int = 0, sh_degree: int = 0):
    """(params, camera): n Gaussians at depth 4-6 whose screen sigmas are 1-8 px."""
    rng = np.random.default_rng(seed)
    f = float(width)
    cam = Camera(f, f, (width - 1) / 2, (height - 1) / 2, width, height, np.eye(3), np.zeros(3))
    z = rng.uniform(4.0, 6.0, n)
    u = rng.uniform(0, width - 1, n)
    v = rng.uniform(0, height - 1, n)
    mean = np.stack([(u - cam.cx) / f * z, (v - cam.cy) / f * z, z], axis=1)
    sigma_px = rng.uniform(1.0, 8.0, (n, 3))
    log_scale = np.log(sigma_px * z[:, None] / f)
    n_sh = (sh_degree + 1) ** 2
    sh = np.zeros((n, n_sh, 3))
    sh[:, 0] = (rng.uniform(0, 1, (n, 3)) - 0.5) / 0.28209479177387814
    params = dict(mean=mean, quat=_random_quats(rng, n), log_scale=log_scale,
                  opacity=_logit(rng.uniform(0.05, 0.95, n)), sh=sh)
    return params, cam


def surface_scene(n: int, width: int = 800, height: int = 600, seed: int = 0, sh_degree: int = 3):
    """(params, camera): n flat Gaussians on the unit sphere, camera 3 units away, fx = 1.807 width
    (DTU's 2892 px at 1600 px), principal point off centre as in DTU."""
    rng = np.random.default_rng(seed)
    fx = 2892.0 / 1600.0 * width
    cam = Camera.look_at([0.3, -0.4, -3.0], [0, 0, 0], [0, -1, 0], fx, fx, 0.514 * width, 0.493 * height,
                         width, height)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    spacing = np.sqrt(4 * np.pi / n)
    # rotation whose third axis is the sphere normal: the smallest scale goes along it
    quat = matrix_to_quat(frame_with_axis(p, rng))
    log_scale = np.log(np.stack([spacing * rng.uniform(0.6, 1.2, n), spacing * rng.uniform(0.6, 1.2, n),
                                 np.full(n, spacing * 0.05)], axis=1))
    n_sh = (sh_degree + 1) ** 2
    sh = rng.normal(scale=0.05, size=(n, n_sh, 3))
    sh[:, 0] = (rng.uniform(0.2, 0.8, (n, 3)) - 0.5) / 0.28209479177387814
    params = dict(mean=p, quat=quat, log_scale=log_scale, opacity=_logit(rng.uniform(0.3, 0.95, n)), sh=sh)
    return params, cam
