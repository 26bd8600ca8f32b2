"""Float64 numpy twin of the renderer, used only by tests and by the benchmark's pair counts.

Brute force: every Gaussian, front to back, against every pixel that lists it (the pixels of the
tiles its 3-sigma rectangle touches), with the renderer's cut-off semantics (power <= 0,
alpha >= 1/255, alpha <= alpha_max, stop before T < 1e-4). Written independently of the Taichi
kernels (matrix algebra in numpy).
"""

from __future__ import annotations

import math

import numpy as np

from dpgs_ti.config import RasterConfig

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = np.array([1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396])
SH_C3 = np.array([-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
                  -0.4570457994644658, 1.445305721320277, -0.5900435899266435])


def sh_basis(d: np.ndarray) -> np.ndarray:
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    xx, yy, zz = x * x, y * y, z * z
    return np.stack([
        np.full_like(x, SH_C0), -SH_C1 * y, SH_C1 * z, -SH_C1 * x,
        SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2 * zz - xx - yy), SH_C2[3] * x * z, SH_C2[4] * (xx - yy),
        SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * x * y * z, SH_C3[2] * y * (4 * zz - xx - yy),
        SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy), SH_C3[5] * z * (xx - yy),
        SH_C3[6] * x * (xx - 3 * yy),
    ], axis=1)


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def project_ref(params: dict, cam, cfg: RasterConfig = RasterConfig(), sh_degree: int | None = None) -> dict:
    """Per-Gaussian projection, float64. params as GaussianStore.get_params()."""
    mean = params["mean"].astype(np.float64)
    n = len(mean)
    pc = mean @ cam.R.T + cam.t
    z = pc[:, 2]
    valid = (z > cam.near) & (z < cam.far)
    Rg = quat_to_rotmat(params["quat"].astype(np.float64))
    ls = params["log_scale"].astype(np.float64)
    s = np.exp(ls)
    cov3 = np.einsum("nij,nj,nkj->nik", Rg, s * s, Rg)
    covc = np.einsum("ij,njk,lk->nil", cam.R, cov3, cam.R)
    zs = np.where(valid, z, 1.0)
    lim_x = cfg.fov_clamp * cam.width / (2 * cam.fx)
    lim_y = cfg.fov_clamp * cam.height / (2 * cam.fy)
    tx = np.clip(pc[:, 0] / zs, -lim_x, lim_x) * zs
    ty = np.clip(pc[:, 1] / zs, -lim_y, lim_y) * zs
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = cam.fx / zs
    J[:, 0, 2] = -cam.fx * tx / zs**2
    J[:, 1, 1] = cam.fy / zs
    J[:, 1, 2] = -cam.fy * ty / zs**2
    cov2 = np.einsum("nij,njk,nlk->nil", J, covc, J) + cfg.low_pass * np.eye(2)
    a, b, c = cov2[:, 0, 0], cov2[:, 0, 1], cov2[:, 1, 1]
    det = a * c - b * b
    mean2d = np.stack([cam.fx * pc[:, 0] / zs + cam.cx, cam.fy * pc[:, 1] / zs + cam.cy], 1)
    mid = 0.5 * (a + c)
    lam = mid + np.sqrt(np.maximum(cfg.eigen_clamp, mid * mid - det))
    radius = np.ceil(cfg.radius_sigmas * np.sqrt(lam))
    t = cfg.tile_size
    tiles_x, tiles_y = -(-cam.width // t), -(-cam.height // t)
    x0 = np.maximum(0, np.floor((mean2d[:, 0] - radius) / t))
    x1 = np.minimum(tiles_x - 1, np.floor((mean2d[:, 0] + radius) / t))
    y0 = np.maximum(0, np.floor((mean2d[:, 1] - radius) / t))
    y1 = np.minimum(tiles_y - 1, np.floor((mean2d[:, 1] + radius) / t))
    visible = valid & (x0 <= x1) & (y0 <= y1) & (det > 0)
    conic = np.stack([c / det, -b / det, a / det], 1)
    opacity = 1 / (1 + np.exp(-params["opacity"].astype(np.float64)))
    deg = int(round(math.sqrt(params["sh"].shape[1]))) - 1 if sh_degree is None else sh_degree
    d = mean - cam.center
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k = (deg + 1) ** 2
    color = np.maximum(np.einsum("nk,nkc->nc", sh_basis(d)[:, :k], params["sh"][:, :k].astype(np.float64)) + 0.5, 0)
    axis = np.argmin(ls, axis=1)
    nw = Rg[np.arange(n), :, axis]
    nc = nw @ cam.R.T
    flip = np.einsum("ni,ni->n", nc, pc) > 0
    nc[flip] *= -1
    dist = -np.einsum("ni,ni->n", nc, pc)
    return dict(mean2d=mean2d, conic=conic, opacity=opacity, color=color, normal=nc, dist=dist, depth=z,
                visible=visible, rect=np.stack([x0, y0, x1, y1], 1).astype(int), radius=np.where(visible, radius, 0))


def render_ref(params: dict, cam, cfg: RasterConfig = RasterConfig(), background=(0.0, 0.0, 0.0),
               sh_degree: int | None = None, count_pairs: bool = False) -> dict:
    """Brute-force render; returns color (H,W,3), alpha, normal (H,W,3), dist, depth, and with
    count_pairs the pairs visited (listed pairs walked until termination) and blended."""
    g = project_ref(params, cam, cfg, sh_degree)
    H, W, t = cam.height, cam.width, cfg.tile_size
    order = np.argsort(np.where(g["visible"], g["depth"], np.inf), kind="stable")[: int(g["visible"].sum())]
    T = np.ones((H, W))
    done = np.zeros((H, W), bool)
    col = np.zeros((H, W, 3))
    nrm = np.zeros((H, W, 3))
    dst = np.zeros((H, W))
    visited = blended = 0
    for i in order:
        # the pixels of the Gaussian's tile rectangle: no other pixel lists it
        x0, y0, x1, y1 = g["rect"][i]
        ys = slice(y0 * t, min(H, (y1 + 1) * t))
        xs = slice(x0 * t, min(W, (x1 + 1) * t))
        py, px = np.mgrid[ys, xs].astype(np.float64)
        listed = ~done[ys, xs]
        dx, dy = g["mean2d"][i, 0] - px, g["mean2d"][i, 1] - py
        a, b, c = g["conic"][i]
        power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
        alpha = np.minimum(cfg.alpha_max, g["opacity"][i] * np.exp(np.minimum(power, 0.0)))
        keep = listed & (power <= 0) & (alpha >= cfg.alpha_min)
        Tv = T[ys, xs]
        next_T = Tv * (1 - alpha)
        stop = keep & (next_T < cfg.transmittance_min)
        blend = keep & ~stop
        visited += int(listed.sum())
        blended += int(blend.sum())
        w = np.where(blend, alpha * Tv, 0.0)
        col[ys, xs] += w[..., None] * g["color"][i]
        nrm[ys, xs] += w[..., None] * g["normal"][i]
        dst[ys, xs] += w * g["dist"][i]
        T[ys, xs] = np.where(blend, next_T, Tv)
        done[ys, xs] |= stop
    rays = cam.pixel_rays()
    depth = dst / -(np.einsum("hwi,hwi->hw", nrm, rays) + cfg.depth_eps)
    out = dict(color=col + T[..., None] * np.asarray(background), alpha=1 - T, normal=nrm, dist=dst, depth=depth,
               final_T=T)
    if count_pairs:
        out.update(pairs_visited=visited, pairs_blended=blended, intersections=int(
            ((g["rect"][:, 2] - g["rect"][:, 0] + 1) * (g["rect"][:, 3] - g["rect"][:, 1] + 1))[g["visible"]].sum()))
    return out
