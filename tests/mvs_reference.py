"""Float64 numpy twins of the dpgs_ti.mvs kernels and the analytic two-view scenes their tests
share. Written independently of the kernels (vectorised over pixels, scipy's bilinear
interpolation, mean-subtracted NCC), used only by tests."""

import math

import numpy as np
from scipy.ndimage import map_coordinates

from dpgs_ti.camera import Camera
from dpgs_ti.mvs.view_priors import ViewPriors
from dpgs_ti.testing.analytic import Plane, Sphere, fill_frame, render
from fields.frame import FrameBuffers

WIDTH, HEIGHT = 64, 48
TEXTURE_FREQUENCY = 12.0  # rad / scene unit: periods of 4-12 px at depth 3 with f = 70 px
INTRINSICS = dict(fx=70.0, fy=70.0, cx=31.3, cy=23.6, width=WIDTH, height=HEIGHT)
TILTED_PLANE = [Plane((0.0, 0.0, 0.0), (0.3, -0.2, -1.0))]
SPHERE = [Sphere((0.0, 0.05, 0.2), 0.9)]


def cameras(n=2):
    """Reference camera at (0, 0, -3) looking at the origin, then sources a small baseline away."""
    eyes = [(0.0, 0.0, -3.0), (0.4, 0.1, -2.95), (-0.35, -0.2, -2.97)]
    return [Camera.look_at(eye, (0, 0, 0), (0, -1, 0), name=f"cam{k}", **INTRINSICS) for k, eye in enumerate(eyes[:n])]


def grey_image(rendering):
    return np.repeat(rendering["grey"][..., None], 3, axis=-1)


class TwoViewScene:
    """Exact renderings of ``surfaces`` by ``cams``, loaded into FrameBuffers (slot k = camera k)
    and ViewPriors (prior = exact normal)."""

    def __init__(self, surfaces, n_views=2):
        self.cams = cameras(n_views)
        self.renders = [render(c, surfaces, TEXTURE_FREQUENCY) for c in self.cams]
        self.frame = FrameBuffers(HEIGHT, WIDTH, slots=n_views)
        for k, r in enumerate(self.renders):
            fill_frame(self.frame, k, r)
        self.priors = ViewPriors([grey_image(r) for r in self.renders], [r["normal"] for r in self.renders])


# -- twins ----------------------------------------------------------------------------------------


def bilinear(image, x, y):
    return map_coordinates(image, [y, x], order=1, mode="nearest")


def project(K, X):
    return np.stack([K[0, 0] * X[..., 0] / X[..., 2] + K[0, 2], K[1, 1] * X[..., 1] / X[..., 2] + K[1, 2]], -1)


def reprojection_error(depth_r, depth_s, ref: Camera, src: Camera, min_z):
    """(error, ok), each (H, W): the forward-backward reprojection error in pixels and where the
    reprojection is defined (positive depths, inside the source image)."""
    h, w = depth_r.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    R_rs = src.R @ ref.R.T
    t_rs = src.t - R_rs @ ref.t
    X_r = ref.pixel_rays() * depth_r[..., None]
    X_s = X_r @ R_rs.T + t_rs
    with np.errstate(divide="ignore", invalid="ignore"):
        p_s = project(src.K, X_s)
        inside = (p_s[..., 0] >= 0) & (p_s[..., 0] <= src.width - 1)
        inside &= (p_s[..., 1] >= 0) & (p_s[..., 1] <= src.height - 1)
        ok = (depth_r > min_z) & (X_s[..., 2] > min_z) & inside
        z_s = np.where(ok, bilinear(depth_s, np.where(ok, p_s[..., 0], 0), np.where(ok, p_s[..., 1], 0)), 0.0)
        ok &= z_s > min_z
        X_back = (X_s * (z_s / X_s[..., 2])[..., None] - t_rs) @ R_rs  # R_sr = R_rs^T
        ok &= X_back[..., 2] > min_z
        error = np.linalg.norm(project(ref.K, X_back) - np.stack([xs, ys], -1), axis=-1)
    return np.where(ok, error, 0.0), ok


def patch_ncc(grey_r, grey_s, xs, ys, planes, ref: Camera, src: Camera, radius, eps):
    """(n,) signed NCC of the (2 radius + 1)^2 patches around reference pixels (xs, ys) (n,) against
    the source sampled through the homographies of the planes q . X = -1 (planes (n, 3), q = n / d,
    reference frame); NaN where a patch leaves an image or its warp passes behind the source."""
    h, w = grey_r.shape
    xs, ys = np.asarray(xs), np.asarray(ys)
    R_rs = src.R @ ref.R.T
    t_rs = src.t - R_rs @ ref.t
    Hm = src.K @ (R_rs[None] - t_rs[None, :, None] * np.asarray(planes)[:, None, :]) @ np.linalg.inv(ref.K)
    dy, dx = np.mgrid[-radius:radius + 1, -radius:radius + 1].reshape(2, -1)
    px, py = xs[:, None] + dx, ys[:, None] + dy  # (n, k)
    pts = np.einsum("nij,nkj->nki", Hm, np.stack([px, py, np.ones_like(px)], -1).astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = pts[..., 0] / pts[..., 2], pts[..., 1] / pts[..., 2]
    ok = (xs >= radius) & (xs < w - radius) & (ys >= radius) & (ys < h - radius) & np.all(pts[..., 2] > 0, 1)
    ok &= np.all((u >= 0) & (u <= src.width - 1) & (v >= 0) & (v <= src.height - 1), 1)
    a = grey_r[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)]
    b = bilinear(grey_s, np.where(ok[:, None], u, 0), np.where(ok[:, None], v, 0))
    a, b = a - a.mean(1, keepdims=True), b - b.mean(1, keepdims=True)
    ncc = (a * b).sum(1) / np.sqrt((a * a).sum(1) * (b * b).sum(1) + eps)
    return np.where(ok, ncc, np.nan)


def confidence(depth_r, normal_r, dist_r, grey_r, depth_s, grey_s, ref: Camera, src: Camera, cfg):
    """(c_geo, c_pho, conf), each (H, W), of the reference rendering against one source."""
    error, ok = reprojection_error(depth_r, depth_s, ref, src, cfg.min_source_depth)
    error = error / cfg.error_unit_px  # e counted in units of error_unit_px training pixels
    ok &= error <= cfg.max_reprojection_px
    c_geo = np.where(ok, np.exp(-error), 0.0)
    c_pho = np.zeros(depth_r.shape)
    ys, xs = np.nonzero((c_geo > 0) & (dist_r > 0))
    ncc = patch_ncc(grey_r, grey_s, xs, ys, normal_r[ys, xs] / dist_r[ys, xs, None], ref, src, cfg.patch_radius,
                    cfg.ncc_eps)
    c_pho[ys, xs] = np.clip(np.nan_to_num(ncc, nan=0.0), 0.0, 1.0)
    return c_geo, c_pho, c_geo * c_pho


def pgsr_multiview(depth_r, normal_r, dist_r, grey_r, depth_s, grey_s, ref: Camera, src: Camera, cfg, geo_cfg,
                   masks=None):
    """PGSR's (L_geo, L_ncc), unweighted [method §2.5, §2.6], and the masks {"geo_valid",
    "weight", "ncc_valid"} ((H, W) bool, float, bool). Given ``masks`` (from an earlier call),
    those are held fixed: then the result is the function whose gradient the losses compute
    (detached weights, validity decided in the forward pass)."""
    error, ok = reprojection_error(depth_r, depth_s, ref, src, cfg.min_source_depth)
    if masks is None:
        geo_valid = ok & (error < geo_cfg.geo_max_error_px)
        masks = {"geo_valid": geo_valid, "weight": np.where(geo_valid, np.exp(-error), 0.0)}
    geo_valid, weight = masks["geo_valid"], masks["weight"]
    l_geo = (weight * error)[geo_valid].sum() / max(geo_valid.sum(), 1)
    cost = np.full(depth_r.shape, np.nan)
    ys, xs = np.nonzero(masks["ncc_valid"] if "ncc_valid" in masks else geo_valid & (dist_r > 0))
    ncc = patch_ncc(grey_r, grey_s, xs, ys, normal_r[ys, xs] / dist_r[ys, xs, None], ref, src, cfg.patch_radius,
                    cfg.ncc_eps)
    cost[ys, xs] = np.clip(1.0 - ncc * ncc, 0.0, 2.0)  # NaN stays NaN
    if "ncc_valid" not in masks:
        masks["ncc_valid"] = np.nan_to_num(cost, nan=2.0) < geo_cfg.ncc_max_cost
    ncc_valid = masks["ncc_valid"]
    l_ncc = (weight * np.nan_to_num(cost))[ncc_valid].sum() / max(ncc_valid.sum(), 1)
    return l_geo, l_ncc, masks


def propagate(depth, anchors, prior, camera: Camera, iterations, cfg):
    """(depth, mask) after ``iterations`` of normal-guided propagation from ``anchors``."""
    h, w = depth.shape
    K_inv = np.linalg.inv(camera.K)
    ys, xs = np.mgrid[0:h, 0:w]
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ K_inv.T
    d = np.where(anchors, depth, 0.0)
    m = anchors.copy()
    for _ in range(iterations):
        total = np.zeros((h, w))
        count = np.zeros((h, w), int)
        for dy, dx in [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dx, dy) != (0, 0)]:
            u, v = xs + dx, ys + dy
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            uc, vc = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
            n_j = prior[vc, uc]
            facing = np.einsum("hwk,hwk->hw", n_j, rays)
            ray_j = np.stack([u, v, np.ones_like(u)], -1) @ K_inv.T
            accept = inside & m[vc, uc]
            accept &= np.abs(facing) >= cfg.grazing_cos * np.linalg.norm(rays, axis=-1)
            accept &= np.einsum("hwk,hwk->hw", prior, n_j) >= cfg.normal_agreement_cos
            with np.errstate(divide="ignore", invalid="ignore"):
                proposal = d[vc, uc] * np.einsum("hwk,hwk->hw", n_j, ray_j) / facing
            accept &= proposal > 0
            total += np.where(accept, proposal, 0.0)
            count += accept
        averaged = np.where(count > 0, total / np.maximum(count, 1), 0.0)
        if cfg.anchors == "keep":
            d = np.where(anchors, d, averaged)
        else:  # "reaverage": anchors too, keeping their depth only without an accepted proposal
            d = np.where(count > 0, averaged, np.where(anchors, d, 0.0))
        m = anchors | (count > 0)
    return d, m


def depth_propagation_loss(depth, target, mask, alpha=None, min_alpha=0.0):
    if alpha is not None:
        mask = mask & (alpha > min_alpha)
    return np.abs(depth - target)[mask].sum() / max(mask.sum(), 1)


def normal_edges(prior, cfg):
    padded = np.pad(prior, ((1, 1), (1, 1), (0, 0)), mode="edge")
    across_x = np.einsum("hwk,hwk->hw", padded[1:-1, :-2], padded[1:-1, 2:])
    across_y = np.einsum("hwk,hwk->hw", padded[:-2, 1:-1], padded[2:, 1:-1])
    raw = (np.minimum(across_x, across_y) < math.cos(math.radians(cfg.normal_edge_deg)))
    r = cfg.normal_edge_dilation
    padded = np.pad(raw, r, mode="edge")
    h, w = raw.shape
    out = np.zeros_like(raw)
    for dy in range(2 * r + 1):
        for dx in range(2 * r + 1):
            out |= padded[dy:dy + h, dx:dx + w]
    return out


def abnormal_edges(depth, alpha, normal_edge, cfg):
    """(depth_edge, abnormal), (H, W) bool."""
    valid = (alpha > cfg.min_alpha) & (depth > 0)
    edge = np.zeros_like(valid)
    h, w = depth.shape
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        ys = np.clip(np.arange(h) + dy, 0, h - 1)
        xs = np.clip(np.arange(w) + dx, 0, w - 1)
        d_n, v_n = depth[ys][:, xs], valid[ys][:, xs]
        edge |= valid & v_n & (np.abs(d_n - depth) > cfg.depth_relative_step * depth)
    return edge, edge & ~normal_edge


def sample_pairs(abnormal, depth, alpha, rng, cfg):
    """(pair_i, pair_j, valid): (n, 2) pixel (x, y) and (n,) bool, drawing from ``rng`` exactly as
    AbnormalEdges.sample_pairs does."""
    listed = np.argwhere(abnormal)[:, ::-1]  # row-major (y, x) -> (x, y)
    n = len(listed)
    k = min(n, cfg.sample_count)
    if k == 0:
        return np.zeros((0, 2), int), np.zeros((0, 2), int), np.zeros(0, bool)
    picks = np.arange(k) if n <= k else np.sort(rng.choice(n, size=k, replace=False))
    side = 2 * cfg.partner_radius + 1
    window = [(dx, dy) for dy in range(-cfg.partner_radius, cfg.partner_radius + 1)
              for dx in range(-cfg.partner_radius, cfg.partner_radius + 1) if (dx, dy) != (0, 0)]
    offsets = np.array(window)[rng.integers(0, side * side - 1, size=k)]
    pi = listed[picks]
    pj = pi + offsets
    h, w = depth.shape
    inside = (pj[:, 0] >= 0) & (pj[:, 0] < w) & (pj[:, 1] >= 0) & (pj[:, 1] < h)
    pj = np.stack([np.clip(pj[:, 0], 0, w - 1), np.clip(pj[:, 1], 0, h - 1)], 1)
    valid = inside & (alpha[pj[:, 1], pj[:, 0]] > cfg.min_alpha) & (depth[pj[:, 1], pj[:, 0]] > 0)
    return pi, pj, valid


def edge_smoothing_loss(depth, prior, camera: Camera, pair_i, pair_j, valid):
    rays = camera.pixel_rays()
    pi, pj = pair_i[valid], pair_j[valid]
    a_i = rays[pi[:, 1], pi[:, 0]] * depth[pi[:, 1], pi[:, 0], None]
    a_j = rays[pj[:, 1], pj[:, 0]] * depth[pj[:, 1], pj[:, 0], None]
    terms = np.abs(np.einsum("nk,nk->n", prior[pi[:, 1], pi[:, 0]], a_j - a_i))
    return terms.sum() / max(len(terms), 1)


def normal_prior_loss(normal, alpha, prior, min_alpha):
    length = np.linalg.norm(normal, axis=-1)
    ok = (alpha > min_alpha) & (length > 1e-10) & (np.linalg.norm(prior, axis=-1) > 0.5)  # zero prior: none
    diff = normal[ok] / length[ok, None] - prior[ok]
    return np.abs(diff).sum() / (3 * max(ok.sum(), 1))


def central_difference(evaluate, field, index, step):
    """(f(x + h) - f(x - h)) / 2h for the field entry at ``index`` (a tuple; vector fields take a
    trailing component)."""
    *cell, comp = index if len(index) == 4 else (*index, None)
    cell = tuple(cell)

    def put(delta):
        if comp is None:
            field[cell] = base + delta
        else:
            vec = field[cell]
            vec[comp] = base + delta
            field[cell] = vec

    base = field[cell] if comp is None else field[cell][comp]
    put(step)
    up = evaluate()
    put(-step)
    down = evaluate()
    put(0.0)
    return (up - down) / (2 * step)
