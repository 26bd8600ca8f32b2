"""Float64 numpy twins of the PatchMatch cost and of the fusion's consistency check, written
independently of the kernels (vectorised over pixels, per-pixel homographies, scipy's bilinear
interpolation, mean-subtracted NCC). Used only by tests."""

import numpy as np
from scipy.ndimage import map_coordinates

from dpgs_ti.camera import Camera


def _pose(ref: Camera, src: Camera):
    R = src.R @ ref.R.T
    return R, src.t - R @ ref.t


def plane_cost(depth, normal, grey_r, ref: Camera, sources: list[tuple[np.ndarray, Camera]], cfg) -> np.ndarray:
    """(H, W) aggregated cost of the planes (depth, normal) of the reference view: mean of the
    ``top_k`` lowest per-source costs min(1 - NCC, max_cost); max_cost where a patch leaves an image
    or the plane is edge-on (``grazing_cos``) or behind the camera."""
    h, w = depth.shape
    r = cfg.patch_radius
    rays = ref.pixel_rays()
    dist = -depth * np.einsum("hwk,hwk->hw", normal, rays)
    plane_ok = dist > cfg.grazing_cos * depth * np.linalg.norm(rays, axis=-1)
    q = normal / np.where(plane_ok, dist, 1.0)[..., None]
    ys, xs = np.mgrid[0:h, 0:w]
    K_r_inv = np.linalg.inv(ref.K)
    offsets = [(dx, dy) for dy in range(-r, r + 1) for dx in range(-r, r + 1)]
    ref_inside = (xs >= r) & (xs < w - r) & (ys >= r) & (ys < h - r)
    a = np.stack([map_coordinates(grey_r, [np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)], order=1)
                  for dx, dy in offsets], axis=-1)
    a -= a.mean(axis=-1, keepdims=True)
    costs = []
    for grey_s, src in sources:
        R, t = _pose(ref, src)
        A = src.K @ R @ K_r_inv
        b = src.K @ t
        ok = plane_ok & ref_inside
        samples = []
        for dx, dy in offsets:
            u = np.stack([xs + dx, ys + dy, np.ones_like(xs)], axis=-1).astype(np.float64)
            hom = u @ A.T - b * np.einsum("hwk,hwk->hw", q, u @ K_r_inv.T)[..., None]
            ok &= hom[..., 2] > 0
            with np.errstate(divide="ignore", invalid="ignore"):
                px, py = hom[..., 0] / hom[..., 2], hom[..., 1] / hom[..., 2]
            ok &= (px >= 0) & (px <= src.width - 1) & (py >= 0) & (py <= src.height - 1)
            px, py = np.where(ok, px, 0.0), np.where(ok, py, 0.0)
            samples.append(map_coordinates(grey_s, [py, px], order=1))
        s = np.stack(samples, axis=-1)
        s -= s.mean(axis=-1, keepdims=True)
        ncc = (a * s).sum(-1) / np.sqrt((a * a).sum(-1) * (s * s).sum(-1) + cfg.ncc_eps)
        costs.append(np.where(ok, np.minimum(1.0 - ncc, cfg.max_cost), cfg.max_cost))
    k = min(cfg.top_k, len(sources))
    return np.sort(np.stack(costs, axis=-1), axis=-1)[..., :k].mean(axis=-1)


def agreeing_views(maps: list[dict], cameras: list[Camera], view: int, cfg) -> np.ndarray:
    """(H, W) number of other views whose PatchMatch plane agrees with ``view``'s (see dpgs_ti.mvs.fusion)."""
    ref = cameras[view]
    depth, normal, cost = maps[view]["depth"], maps[view]["normal"], maps[view]["cost"]
    ys, xs = np.mgrid[0:ref.height, 0:ref.width]
    X_r = ref.pixel_rays() * depth[..., None]
    count = np.zeros(depth.shape, int)
    for s, src in enumerate(cameras):
        if s == view:
            continue
        R, t = _pose(ref, src)
        X_s = X_r @ R.T + t
        ok = (cost <= cfg.max_cost) & (X_s[..., 2] > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = src.K[0, 0] * X_s[..., 0] / X_s[..., 2] + src.K[0, 2], src.K[1, 1] * X_s[..., 1] / X_s[..., 2] + src.K[1, 2]
        sx, sy = np.round(np.where(ok, u, -1)).astype(int), np.round(np.where(ok, v, -1)).astype(int)
        ok &= (sx >= 0) & (sx < src.width) & (sy >= 0) & (sy < src.height)
        sx, sy = np.where(ok, sx, 0), np.where(ok, sy, 0)
        D_s = maps[s]["depth"][sy, sx]
        ok &= (maps[s]["cost"][sy, sx] <= cfg.max_cost) & (D_s > 0)
        back = (src.pixel_rays()[sy, sx] * D_s[..., None] - t) @ R  # into the reference frame
        n_back = maps[s]["normal"][sy, sx] @ R
        ok &= back[..., 2] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            pu = ref.K[0, 0] * back[..., 0] / back[..., 2] + ref.K[0, 2]
            pv = ref.K[1, 1] * back[..., 1] / back[..., 2] + ref.K[1, 2]
        ok &= np.hypot(pu - xs, pv - ys) <= cfg.max_reprojection_px
        ok &= np.abs(X_s[..., 2] - D_s) <= cfg.max_relative_depth * D_s
        ok &= np.einsum("hwk,hwk->hw", n_back, normal) >= np.cos(np.radians(cfg.max_normal_deg))
        count += ok
    return count
