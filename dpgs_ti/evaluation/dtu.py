"""The official DTU Chamfer evaluation (jzhangbs/DTUeval-python ``eval.py``) in numpy/scipy [eval §1.1].

Steps, as in the reference: sample the mesh at 0.2 mm (per-triangle grid + the vertices), shuffle,
thin at radius 0.2 mm, crop to the ObsMask bounding box widened by the 60 mm patch (twice that on the
upper side, the reference's quirk), keep the points whose rounded grid cell is observed; accuracy =
mean NN distance of those to the GT points, completeness = mean NN distance of the GT points above the
table plane to the bbox-cropped points; distances >= 20 mm are dropped from both means.

Ground truth is read from a folder laid out like the official SampleSet:
``Points/stl/stl{N:03}_total.ply``, ``ObsMask/ObsMask{N}_10.mat`` (ObsMask, BB, Res) and
``ObsMask/Plane{N}.mat`` (P).
"""

import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import taichi as ti
import trimesh
from scipy.io import loadmat
from scipy.spatial import cKDTree

from dpgs_ti import arch
from dpgs_ti.config import CullConfig, DTUEvalConfig
from dpgs_ti.evaluation import culling
from dpgs_ti.io.ply import load_ply


@dataclass
class DTUGroundTruth:
    """One scan's ground truth: GT points (N, 3) mm, ObsMask (bool grid), BB (2, 3) mm, Res (mm),
    table plane P (4,) with P . [x, y, z, 1] > 0 above the table."""

    scan: int
    points: np.ndarray
    obs_mask: np.ndarray
    bb: np.ndarray
    res: float
    plane: np.ndarray


def gt_paths(gt_dir, scan: int, cfg: DTUEvalConfig = DTUEvalConfig()) -> dict:
    gt_dir = Path(gt_dir)
    return {"points": gt_dir / "Points" / "stl" / f"stl{scan:03}_total.ply",
            "obs_mask": gt_dir / "ObsMask" / f"ObsMask{scan}_{cfg.mask_margin}.mat",
            "plane": gt_dir / "ObsMask" / f"Plane{scan}.mat"}


def load_ground_truth(gt_dir, scan: int, cfg: DTUEvalConfig = DTUEvalConfig()) -> DTUGroundTruth:
    """Read a scan's ground truth from a SampleSet-layout folder (errors name the missing file/field)."""
    paths = gt_paths(gt_dir, scan, cfg)
    for what, path in paths.items():
        if not path.is_file():
            raise FileNotFoundError(f"DTU ground truth for scan {scan}: missing {what} file {path}")
    cloud = load_ply(paths["points"])
    points = np.asarray(cloud.vertices, dtype=np.float64)
    if points.ndim != 2 or len(points) == 0:
        raise ValueError(f"{paths['points']}: no points")
    obs = loadmat(paths["obs_mask"])
    for key in ("ObsMask", "BB", "Res"):
        if key not in obs:
            raise ValueError(f"{paths['obs_mask']}: no field {key!r}")
    plane = loadmat(paths["plane"])
    if "P" not in plane:
        raise ValueError(f"{paths['plane']}: no field 'P'")
    return DTUGroundTruth(scan=scan, points=points, obs_mask=np.asarray(obs["ObsMask"]).astype(bool),
                          bb=np.asarray(obs["BB"], dtype=np.float64).reshape(2, 3),
                          res=float(np.asarray(obs["Res"]).reshape(-1)[0]),
                          plane=np.asarray(plane["P"], dtype=np.float64).reshape(4))


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, density: float) -> np.ndarray:
    """The reference's mesh up-sampling: per triangle with edges v1 = B - A, v2 = C - A, the grid
    ((i + 0.5)/n1, (j + 0.5)/n2), i <= n1, j <= n2, with n = floor(l / (density sqrt(l1 l2 / |v1 x v2|)))
    and barycentric sum < 1, then the original vertices. (N, 3) float64, mesh units (mm)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    tri = vertices[np.asarray(faces)]
    v1, v2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    l1, l2 = np.linalg.norm(v1, axis=-1), np.linalg.norm(v2, axis=-1)
    area2 = np.linalg.norm(np.cross(v1, v2), axis=-1)
    keep = area2 > 0
    v1, v2, l1, l2, area2, corner = v1[keep], v2[keep], l1[keep], l2[keep], area2[keep], tri[keep, 0]
    thr = density * np.sqrt(l1 * l2 / area2)
    n1, n2 = np.floor(l1 / thr), np.floor(l2 / thr)
    samples = [vertices]
    pairs, group = np.unique(np.stack([n1, n2], axis=1), axis=0, return_inverse=True)
    group = group.reshape(-1)
    order = np.argsort(group, kind="stable")
    bounds = np.searchsorted(group[order], np.arange(len(pairs) + 1))
    for g, (a, b) in enumerate(pairs):
        c = np.mgrid[: a + 1, : b + 1].astype(np.float64) + 0.5
        c[0] /= max(a, 1e-7)
        c[1] /= max(b, 1e-7)
        k = c.transpose(1, 2, 0)[c.sum(axis=0) < 1]  # (m, 2)
        if len(k) == 0:
            continue
        idx = order[bounds[g]: bounds[g + 1]]
        q = v1[idx, None] * k[None, :, :1] + v2[idx, None] * k[None, :, 1:] + corner[idx, None]
        samples.append(q.reshape(-1, 3))
    return np.concatenate(samples, axis=0)


@functools.lru_cache(maxsize=None)
def _greedy_thin_kernel():
    arch.settings()  # starts Taichi with the defaults if nothing started it yet

    @ti.kernel
    def greedy_thin(points: ti.types.ndarray(dtype=ti.f64, ndim=2), cell_of: ti.types.ndarray(dtype=ti.i32, ndim=1),
                    neighbour_cells: ti.types.ndarray(dtype=ti.i32, ndim=2),
                    cell_start: ti.types.ndarray(dtype=ti.i32, ndim=1), by_cell: ti.types.ndarray(dtype=ti.i32, ndim=1),
                    kept: ti.types.ndarray(dtype=ti.i32, ndim=1), radius2: ti.f64):
        # Serial on purpose: point p survives iff no earlier survivor lies within the radius, which is
        # what the reference's "an alive point kills its neighbours" walk computes.
        ti.loop_config(serialize=True)
        for p in range(points.shape[0]):
            alive = 1
            for k in range(27):
                cell = neighbour_cells[cell_of[p], k]
                if alive == 1 and cell >= 0:
                    for s in range(cell_start[cell], cell_start[cell + 1]):
                        q = by_cell[s]
                        if kept[q] == 1:
                            d2 = ti.f64(0.0)
                            for a in ti.static(range(3)):
                                d2 += (points[p, a] - points[q, a]) ** 2
                            if d2 <= radius2:
                                alive = 0
            kept[p] = alive

    return greedy_thin


def thin_points(points: np.ndarray, radius: float) -> np.ndarray:
    """Greedy radius thinning in the given order (the reference's step 3). (N, 3) -> bool keep mask."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    cells = np.floor((points - points.min(axis=0)) / radius).astype(np.int64)
    dims = cells.max(axis=0) + 3
    key = ((cells[:, 0] + 1) * dims[1] + cells[:, 1] + 1) * dims[2] + cells[:, 2] + 1
    unique_keys, cell_of = np.unique(key, return_inverse=True)
    cell_of = cell_of.reshape(-1)
    offsets = np.array([(dx * dims[1] + dy) * dims[2] + dz for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)])
    wanted = unique_keys[:, None] + offsets[None, :]
    found = np.searchsorted(unique_keys, wanted)
    found_clipped = np.minimum(found, len(unique_keys) - 1)
    neighbour_cells = np.where(unique_keys[found_clipped] == wanted, found_clipped, -1).astype(np.int32)
    by_cell = np.argsort(cell_of, kind="stable").astype(np.int32)
    cell_start = np.searchsorted(cell_of[by_cell], np.arange(len(unique_keys) + 1)).astype(np.int32)
    kept = np.zeros(len(points), dtype=np.int32)
    _greedy_thin_kernel()(points, cell_of.astype(np.int32), neighbour_cells, cell_start, by_cell, kept, radius * radius)
    return kept.astype(bool)


def _mean_below(d: np.ndarray, max_dist: float) -> tuple[float, int]:
    used = d[d < max_dist]
    return (float(used.mean()) if len(used) else float("nan")), int(len(used))


def chamfer(points: np.ndarray, gt: DTUGroundTruth, cfg: DTUEvalConfig = DTUEvalConfig()) -> dict:
    """Steps 4-7 of the reference on already thinned points (N, 3) mm. Returns the metrics plus the
    arrays needed for the visualisations (keys starting with '_')."""
    bb = gt.bb.astype(np.float32)  # the reference casts BB to float32 before the comparisons
    patch = cfg.patch_size
    inbound = ((points >= bb[:1] - patch) & (points < bb[1:] + patch * 2)).sum(axis=-1) == 3
    data_in = points[inbound]
    grid = np.around((data_in - bb[:1]) / gt.res).astype(np.int32)
    grid_inbound = ((grid >= 0) & (grid < np.expand_dims(gt.obs_mask.shape, 0))).sum(axis=-1) == 3
    grid_in = grid[grid_inbound]
    in_obs = gt.obs_mask[grid_in[:, 0], grid_in[:, 1], grid_in[:, 2]].astype(bool)
    data_in_obs = data_in[grid_inbound][in_obs]

    dist_d2s = cKDTree(gt.points).query(data_in_obs, k=1, workers=cfg.workers)[0] if len(data_in_obs) else np.zeros(0)
    above = np.concatenate([gt.points, np.ones_like(gt.points[:, :1])], axis=-1) @ gt.plane > 0
    stl_above = gt.points[above]
    dist_s2d = cKDTree(data_in).query(stl_above, k=1, workers=cfg.workers)[0] if len(data_in) else np.full(len(stl_above), np.inf)
    acc, n_acc = _mean_below(dist_d2s, cfg.max_dist)
    comp, n_comp = _mean_below(dist_s2d, cfg.max_dist)
    return {"accuracy": acc, "completeness": comp, "overall": (acc + comp) / 2,
            "n_in_bbox": int(len(data_in)), "n_in_obs": int(len(data_in_obs)), "n_gt": int(len(gt.points)),
            "n_gt_above": int(len(stl_above)), "n_accuracy_used": n_acc, "n_completeness_used": n_comp,
            "_in_obs_index": np.flatnonzero(inbound)[grid_inbound][in_obs], "_dist_d2s": dist_d2s,
            "_above": above, "_dist_s2d": dist_s2d}


def write_visualisations(out_dir, scan: int, points: np.ndarray, gt: DTUGroundTruth, result: dict,
                         cfg: DTUEvalConfig = DTUEvalConfig()) -> list[Path]:
    """The reference's error-coloured clouds (blue = not evaluated, white->red up to the visualise
    threshold, green = beyond max_dist) and a histogram plot of both distance sets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    red, green, blue, white = (np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]), np.array([[0, 0, 1.0]]),
                               np.ones((1, 3)))
    written = []
    for name, cloud, where, dist in (("d2s", points, result["_in_obs_index"], result["_dist_d2s"]),
                                     ("s2d", gt.points, np.flatnonzero(result["_above"]), result["_dist_s2d"])):
        rgb = np.tile(blue, (len(cloud), 1))
        alpha = (np.clip(dist, None, cfg.visualize_threshold) / cfg.visualize_threshold)[:, None]
        rgb[where] = red * alpha + white * (1 - alpha)
        rgb[where[dist >= cfg.max_dist]] = green
        path = out_dir / f"vis_{scan:03}_{name}.ply"
        trimesh.PointCloud(cloud, colors=np.round(rgb * 255).astype(np.uint8)).export(path)
        written.append(path)
    fig, ax = plt.subplots(figsize=(6, 4))
    bins = np.linspace(0, cfg.visualize_threshold, 101)
    ax.hist(np.clip(result["_dist_d2s"], 0, cfg.visualize_threshold), bins=bins, alpha=0.6, label="accuracy (data to stl)")
    ax.hist(np.clip(result["_dist_s2d"], 0, cfg.visualize_threshold), bins=bins, alpha=0.6, label="completeness (stl to data)")
    ax.set_xlabel("distance (mm)")
    ax.set_ylabel("points")
    ax.set_title(f"DTU scan {scan}: acc {result['accuracy']:.3f}, comp {result['completeness']:.3f} mm")
    ax.legend()
    path = out_dir / f"hist_{scan:03}.png"
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    written.append(path)
    return written


def evaluate_dtu(mesh_world_mm: trimesh.Trimesh, gt_dir, scan: int, cull: str = CullConfig.default_protocol,
                 cameras=None, masks=None, cfg: DTUEvalConfig = DTUEvalConfig(),
                 cull_cfg: CullConfig = CullConfig(), vis_dir=None, gt: DTUGroundTruth | None = None,
                 details: bool = False) -> dict:
    """The DTU Chamfer distance of a mesh in world millimetres.

    gt_dir: SampleSet-layout folder; scan: DTU scan number. cull: 'none' | 'fatesgs' | 'sparserecon'
    (see culling.py), which needs the input views' cameras (world mm) and (H, W) bool masks.
    vis_dir: when given, error-coloured PLYs and a histogram are written there. gt: an already loaded
    DTUGroundTruth (skips reading gt_dir). details: also return the arrays behind the means:
    "_points" (M, 3) mm, the culled and thinned mesh samples, and chamfer's "_in_obs_index" (which of
    them were evaluated), "_dist_d2s" (their distances to the GT points), "_above" (the GT points
    above the table) and "_dist_s2d" (those points' distances to the samples), all in mm.
    Returns {"accuracy", "completeness", "overall" (mm), "protocol", point counts, "seconds"}.
    """
    start = time.perf_counter()
    gt = gt if gt is not None else load_ground_truth(gt_dir, scan, cfg)
    culled = culling.cull(mesh_world_mm, cull, cameras=cameras, masks=masks, scan=scan, cfg=cull_cfg)
    if len(culled.vertices) == 0:
        raise ValueError(f"evaluate_dtu: the mesh has no vertices left after culling ({cull!r})")
    sampled = sample_mesh(culled.vertices, culled.faces, cfg.downsample_density)
    np.random.default_rng(cfg.seed).shuffle(sampled, axis=0)
    thinned = sampled[thin_points(sampled, cfg.downsample_density)]
    result = chamfer(thinned, gt, cfg)
    if vis_dir is not None:
        write_visualisations(vis_dir, scan, thinned, gt, result, cfg)
    metrics = {k: v for k, v in result.items() if details or not k.startswith("_")}
    if details:
        metrics["_points"] = thinned
    metrics.update({"protocol": cull, "scan": int(scan), "n_mesh_vertices": int(len(culled.vertices)),
                    "n_mesh_faces": int(len(culled.faces)), "n_sampled": int(len(sampled)),
                    "n_thinned": int(len(thinned)), "seconds": time.perf_counter() - start})
    return metrics


def metrics_json(metrics: dict) -> str:
    """One JSON line of a metrics dict (top-level floats rounded to 6 decimals); ValueError on a
    NaN or infinite value, which JSON cannot hold."""
    return json.dumps({k: (round(v, 6) if isinstance(v, float) else v) for k, v in metrics.items()}, allow_nan=False)
