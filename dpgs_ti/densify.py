"""Densification statistics, clone / split / prune, opacity decay, and a store from a point cloud.

PGSR's adaptive density control ([method §2.8]) with Binocular3DGS's opacity decay ([method §3]):

* after every backward, ``accumulate_stats`` adds, for each Gaussian visible in the slot, the norm
  of its screen-space mean gradient and of its AbsGS absolute gradient, counts the view and keeps
  the largest screen radius;
* every ``interval`` iterations inside the densification window, ``densify_and_prune`` clones small
  Gaussians whose mean gradient reaches the threshold (the copy's centre drawn from N(0, S) in the
  parent's frame), splits large ones into 2 children (scale / 1.6, centres drawn from the parent,
  parent removed), adds the AbsGS split of large Gaussians with a large absolute gradient and a
  screen radius above 20 px (capped per step by quantile), and prunes by opacity (and optionally
  by size). New Gaussians start with zero Adam moments; all statistics are reset afterwards;
* ``decay_opacity`` multiplies every opacity by 0.995 (every iteration after iteration 500).

Gradients are compared with the thresholds in 3DGS's units: the renderer's dL/d(pixel) is scaled
by (W/2, H/2), the derivative of the pixel coordinate by the NDC one, as 3DGS and gsplat do.
The host-side steps use numpy and draw their random numbers from a numpy Generator, so a run is
deterministic given the Generator's state.
"""

import numpy as np
import taichi as ti
from scipy.spatial import cKDTree

from dpgs_ti.config import DensifyConfig, PointInitConfig

SH_C0 = 0.28209479177387814  # Y_0^0; colour = SH_C0 * sh_dc + 0.5 (3DGS RGB2SH / SH2RGB)


# ---- schedule -----------------------------------------------------------------------------------
def stats_due(iteration: int, cfg: DensifyConfig) -> bool:
    """Whether the statistics of ``iteration``'s render are accumulated (3DGS: it < until_iter)."""
    return iteration < cfg.until_iter


def densify_due(iteration: int, cfg: DensifyConfig) -> bool:
    """Whether ``densify_and_prune`` runs after ``iteration`` (from_iter < it < until_iter, every interval)."""
    return cfg.from_iter < iteration < cfg.until_iter and iteration % cfg.interval == 0


def decay_due(iteration: int, cfg: DensifyConfig) -> bool:
    """Whether ``decay_opacity`` runs at ``iteration`` (Binocular3DGS: it > from_iter, before the
    step; and it <= opacity_decay_until_iter, which is the end of the run as published)."""
    return cfg.opacity_decay and cfg.opacity_decay_from_iter < iteration <= cfg.opacity_decay_until_iter


def unseen_by_every_view(mean: np.ndarray, max_scale: np.ndarray, cameras, sigmas: float = 3.0) -> np.ndarray:
    """(N,) bool: Gaussians (centres ``mean`` (N, 3), largest scales ``max_scale`` (N,), the cameras'
    frame) that no camera of ``cameras`` can see: for every camera the centre is behind it (z <= its
    near) or its ``sigmas``-sigma disc projects wholly outside the image."""
    seen = np.zeros(len(mean), bool)
    for cam in cameras:
        X = mean @ cam.R.T + cam.t
        z = X[:, 2]
        front = z > cam.near
        zs = np.where(front, z, 1.0)
        u, v = cam.fx * X[:, 0] / zs + cam.cx, cam.fy * X[:, 1] / zs + cam.cy
        reach = sigmas * max_scale * max(cam.fx, cam.fy) / zs
        seen |= front & (u > -reach) & (u < cam.width + reach) & (v > -reach) & (v < cam.height + reach)
    return ~seen


# ---- kernels ------------------------------------------------------------------------------------
@ti.kernel
def _accumulate_stats(
    mean2d: ti.template(), absgrad2d: ti.template(), radius: ti.template(), slot: ti.i32, n: ti.i32,
    half_width: float, half_height: float, grad_accum: ti.template(), absgrad_accum: ti.template(),
    grad_count: ti.template(), max_radius: ti.template(),
):
    for i in range(n):
        r = radius[slot, i]
        if r > 0:
            to_ndc = ti.Vector([half_width, half_height])
            grad_accum[i] += (mean2d.grad[slot, i] * to_ndc).norm()
            absgrad_accum[i] += (absgrad2d[slot, i] * to_ndc).norm()
            grad_count[i] += 1
            max_radius[i] = ti.max(max_radius[i], ti.cast(r, max_radius.dtype))


@ti.kernel
def _decay_opacity(opacity: ti.template(), n: ti.i32, factor: float):
    # logit(f sigmoid(x)) = log f + x - log(1 + (1 - f) e^x), arranged so that e^x cannot overflow
    for i in range(n):
        x = opacity[i]
        if x > 0.0:
            opacity[i] = ti.log(factor) - ti.log((1.0 - factor) + ti.exp(-x))
        else:
            opacity[i] = ti.log(factor) + x - ti.log(1.0 + (1.0 - factor) * ti.exp(x))


def accumulate_stats(store, projected, slot: int, width: int, height: int):
    """Add the statistics of the view just back-propagated in ``slot`` (image ``width`` x ``height``
    pixels) to ``store.stats`` for the Gaussians with projected radius > 0 (PGSR also requires a
    pixel where the Gaussian contributes while T > 0.5 for the radius; our renderer has no such
    count, so every visible Gaussian updates its radius).

    Reads ``projected.mean2d.grad`` (dL/d pixel), ``projected.absgrad2d`` (sum over pixels of
    |dL/d pixel| per axis) and ``projected.radius`` (pixels)."""
    if projected.capacity < store.count:
        raise ValueError(f"projected buffers hold {projected.capacity} Gaussians, the store {store.count}")
    s = store.stats
    _accumulate_stats(projected.mean2d, projected.absgrad2d, projected.radius, slot, store.count,
                      0.5 * width, 0.5 * height, s["grad2d_accum"], s["absgrad2d_accum"], s["grad2d_count"],
                      s["max_radius2d"])


def decay_opacity(store, factor: float):
    """opacity <- opacity * factor for every live Gaussian (on the logit: logit(sigmoid(x) * factor))."""
    if not 0.0 < factor <= 1.0:
        raise ValueError(f"opacity decay factor must be in (0, 1], got {factor}")
    _decay_opacity(store.params["opacity"], store.count, factor)


# ---- host-side density control ------------------------------------------------------------------
def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z), any norm -> (N, 3, 3) rotation matrices."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def _sample_in_gaussians(params: dict, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One centre per entry of ``rows`` drawn from N(mean, R S^2 R^T) of that Gaussian."""
    std = np.exp(params["log_scale"][rows])
    local = rng.normal(size=std.shape) * std
    return np.einsum("nij,nj->ni", quaternion_to_matrix(params["quat"][rows]), local) + params["mean"][rows]


def _kept_state(state: dict, rows: np.ndarray, replaced: dict, keep: np.ndarray) -> dict:
    """``state`` (a store snapshot of n rows) followed by copies of ``rows`` with the parameters
    ``replaced`` ({name: (len(rows), ...)}: new centres and log scales), then only the rows where
    ``keep`` (n + len(rows),) is True; the copies' gradients and Adam moments, and every
    statistic, are zero. Each array is gathered once, without building the grown one (59K
    Gaussians, SH degree 3: 50 -> 21 ms, docs/benchmark/speed/README.md, session 16)."""
    n = len(keep) - len(rows)
    old, new = np.flatnonzero(keep[:n]), np.flatnonzero(keep[n:])
    kept = {}
    for key, a in state.items():
        kind, name = key
        if kind == "stat":
            kept[key] = np.zeros((len(old) + len(new),) + a.shape[1:], dtype=a.dtype)
            continue
        if kind == "param":
            extra = replaced[name][new] if name in replaced else a[rows[new]]
        else:
            extra = np.zeros((len(new),) + a.shape[1:], dtype=a.dtype)
        kept[key] = np.concatenate([a.take(old, axis=0), extra.astype(a.dtype)])
    return kept


def _mean_gradients(stats: dict):
    count = stats["grad2d_count"].astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        grads = np.where(count > 0, stats["grad2d_accum"] / count, 0.0)
        abs_grads = np.where(count > 0, stats["absgrad2d_accum"] / count, 0.0)
    return grads, abs_grads


def _largest(rows: np.ndarray, scores: np.ndarray, room: int) -> np.ndarray:
    """``rows`` (ascending) cut to the ``room`` (at least 0) of highest ``scores``, ties to the lower row,
    still ascending."""
    room = max(int(room), 0)
    if len(rows) <= room:
        return rows
    return np.sort(rows[np.argsort(-scores[rows], kind="stable")[:room]])


def _split_selection(grads, abs_grads, max_scale, max_radius, n_total, cfg: DensifyConfig, extent: float):
    """PGSR densify_and_split's selection over the Gaussians after cloning (clones have zero
    statistics): (split mask, how many of them only the AbsGS criterion selected)."""
    large = max_scale > cfg.percent_dense * extent
    selected = (grads >= cfg.grad_threshold) & large
    if selected.sum() + n_total > cfg.max_gaussians:
        limited = cfg.max_gaussians - n_total
        capped = np.where(selected, grads, 0.0)
        threshold = np.quantile(capped, 1.0 - max(limited, 0) / n_total)
        return capped > threshold, 0
    candidates = np.where(~selected & large & (max_radius > cfg.abs_split_min_radius_px), abs_grads, 0.0)
    selected_abs = candidates >= cfg.abs_grad_threshold
    limited = min(cfg.max_gaussians - n_total - int(selected.sum()), cfg.max_abs_split_points)
    if selected_abs.sum() > limited:
        threshold = np.quantile(candidates, 1.0 - max(limited, 0) / n_total)
        selected_abs = candidates > threshold
    return selected | selected_abs, int((selected_abs & ~selected).sum())


def densify_and_prune(store, cfg: DensifyConfig, extent: float, rng: np.random.Generator, iteration: int,
                      cameras=None) -> dict:
    """Clone, split (plus the AbsGS split) and prune ``store`` in place from its statistics, then
    reset the statistics. ``extent`` is the cameras' extent in training units; ``cameras`` (the
    training cameras, training frame) are needed with cfg.prune_unseen.

    Returns the counts {"cloned", "split", "abs_split", "pruned", "count"} ("split" counts the
    parents replaced by children, "abs_split" those among them chosen by the absolute gradient
    only, "pruned" the Gaussians removed by the opacity/size rule)."""
    state = store.snapshot()
    params = {k: state[("param", k)] for k in store.params}
    stats = {k: state[("stat", k)] for k in store.stats}
    grads, abs_grads = _mean_gradients(stats)
    max_scale = np.exp(params["log_scale"]).max(axis=1)
    n_before = store.count

    clone = (grads >= cfg.grad_threshold) & (max_scale <= cfg.percent_dense * extent)
    # PGSR caps only the split; the Gaussian budget (max_gaussians) caps the clones too, or a burst of
    # clones overruns it (seen at `small`: 15 000 -> 25 584 in seven steps)
    clone_rows = _largest(np.flatnonzero(clone), grads, cfg.max_gaussians - n_before)
    clone_mean = _sample_in_gaussians(params, clone_rows, rng)

    # The split decision sees the clones with zero statistics, as PGSR pads its arrays.
    n_total = n_before + len(clone_rows)
    pad = np.zeros(len(clone_rows))
    split, abs_only = _split_selection(
        np.concatenate([grads, pad]), np.concatenate([abs_grads, pad]),
        np.concatenate([max_scale, max_scale[clone_rows]]), np.concatenate([stats["max_radius2d"], pad]),
        n_total, cfg, extent)
    split_rows = np.flatnonzero(split)  # all originals: clones are small and have no gradient
    children = np.tile(split_rows, cfg.split_children)  # child k of every parent, then child k + 1
    child_mean = _sample_in_gaussians(params, children, rng)
    child_log_scale = params["log_scale"][children] - np.log(cfg.split_scale_divisor)

    # One snapshot in, one restore out. The prune rule needs three of the grown parameters only.
    new_rows = np.concatenate([clone_rows, children])
    replaced = {"mean": np.concatenate([clone_mean, child_mean]),
                "log_scale": np.concatenate([params["log_scale"][clone_rows], child_log_scale])}
    grown = {name: np.concatenate([params[name], replaced.get(name, params[name][new_rows]).astype(params[name].dtype)])
             for name in ("mean", "log_scale", "opacity")}
    n_grown = n_total + len(children)
    opacity = 1.0 / (1.0 + np.exp(-grown["opacity"]))
    prune = opacity < cfg.min_opacity
    if cfg.size_prune and iteration > cfg.size_prune_from_iter:
        all_scale = np.exp(grown["log_scale"]).max(axis=1)
        # radii of this densification window (PGSR reads them after resetting them, i.e. never prunes
        # on screen size; we use the values it meant to use; new Gaussians have none yet)
        radius = np.concatenate([stats["max_radius2d"], np.zeros(n_grown - n_before)])
        prune |= (radius > cfg.max_screen_radius_px) | (all_scale > cfg.max_world_scale * extent)
    if cfg.prune_unseen:  # what no training view needs
        if cameras is None:
            raise ValueError("densify_and_prune: prune_unseen needs the training cameras")
        prune |= unseen_by_every_view(grown["mean"], np.exp(grown["log_scale"]).max(axis=1), cameras,
                                      cfg.unseen_sigmas)
    parents = np.concatenate([split, np.zeros(n_grown - n_total, dtype=bool)])
    keep = ~(parents | prune)
    store.restore(_kept_state(state, new_rows, replaced, keep), int(keep.sum()))
    return {"cloned": len(clone_rows), "split": len(split_rows), "abs_split": abs_only,
            "pruned": int((prune & ~parents).sum()), "count": store.count}


# ---- initialisation -----------------------------------------------------------------------------
def init_from_points(store, points: np.ndarray, colors: np.ndarray, cfg: PointInitConfig):
    """Replace ``store``'s Gaussians by one per point (3DGS create_from_pcd):
    centre = the point (N, 3) in training units; SH DC = (colour - 0.5) / SH_C0 from ``colors``
    (N, 3) in [0, 1], higher bands zero; isotropic scale sqrt(mean squared distance to the
    ``cfg.neighbours`` nearest other points) (clamped below by cfg.min_squared_distance); identity
    rotation; opacity cfg.opacity."""
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points have shape {points.shape}, expected (N, 3)")
    if colors.shape != points.shape:
        raise ValueError(f"colors have shape {colors.shape}, expected {points.shape}")
    if len(points) <= cfg.neighbours:
        raise ValueError(f"{len(points)} points: need more than {cfg.neighbours} to measure neighbour distances")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(colors))):
        raise ValueError("points or colors contain NaN or inf")
    if colors.min() < 0.0 or colors.max() > 1.0:
        raise ValueError(f"colors must lie in [0, 1], got [{colors.min()}, {colors.max()}]")
    distances, _ = cKDTree(points).query(points, k=cfg.neighbours + 1)  # the first hit is the point itself
    mean_sq = np.maximum((distances[:, 1:] ** 2).mean(axis=1), cfg.min_squared_distance)
    n = len(points)
    sh = np.zeros((n, store.n_sh, 3))
    sh[:, 0] = (colors - 0.5) / SH_C0
    store.set_params(
        mean=points,
        quat=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        log_scale=np.repeat(0.5 * np.log(mean_sq)[:, None], 3, axis=1),
        opacity=np.full(n, np.log(cfg.opacity / (1.0 - cfg.opacity))),
        sh=sh,
    )
