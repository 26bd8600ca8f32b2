"""Geometric consistency filtering of PatchMatch depth maps across views, fusion into a coloured
point cloud with normals (the analogue of COLMAP's stereo_fusion), and the export of the per-view
normal maps in the normal-prior format of ``scenes.normal_prior_files`` [issue 8].

A reference pixel p with matching cost <= ``max_cost`` goes through its depth to the nearest pixel
p_s of each other view s that was run. The two agree when p_s also has cost <= ``max_cost`` and
* the forward-backward reprojection error |p - back(p_s)| <= ``max_reprojection_px``,
* the relative z-depth difference |z_s(p) - D_s(p_s)| / D_s(p_s) <= ``max_relative_depth``,
* the angle between the two normals (both in the reference frame) <= ``max_normal_deg``.
p is consistent when at least ``min_consistent_views`` views agree; its fused point and normal are
the means over p and the agreeing pixels (reference frame, then world), its colour p's pixel.
Every view contributes its consistent pixels (a point seen consistently by two views appears twice,
each time averaged), which is what the Gaussian initialisation wants: density follows the pixels.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import taichi as ti
import taichi.math as tm

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import FusionConfig, NeighbourConfig, PatchMatchConfig
from dpgs_ti.mvs.geometry import PairArgs, mat3, pixel_ray, project
from dpgs_ti.mvs.neighbours import select_neighbours
from dpgs_ti.mvs.patchmatch import MAX_SOURCES, PatchMatchStereo, run_patchmatch


@dataclass
class FusedCloud:
    """points (N, 3) world units, normals (N, 3) unit world frame, colours (N, 3) float [0, 1],
    view (N,) index of the view each point came from; per view: consistent (H, W) bool mask,
    confidence (H, W) float in [0, 1] (NCC of the winning plane where consistent, else 0),
    normal (H, W, 3) camera frame facing the camera (0 where not consistent)."""

    points: np.ndarray
    normals: np.ndarray
    colours: np.ndarray
    view: np.ndarray
    consistent: list
    confidence: list
    normal_maps: list


@ti.data_oriented
class ConsistencyFilter:
    """Per-view fields (n_views, H, W) of the consistency of a PatchMatchStereo's depth maps:
    agreeing (int32, number of agreeing views), point / normal (vec3, fused, reference frame)."""

    def __init__(self, stereo: PatchMatchStereo):
        real = arch.settings().real
        shape = (stereo.n_views, stereo.height, stereo.width)
        self.stereo = stereo
        self.agreeing = ti.field(ti.i32, shape=shape)
        self.point = ti.Vector.field(3, real, shape=shape)
        self.normal = ti.Vector.field(3, real, shape=shape)
        self.ran = []  # the views checked by the last run

    @ti.kernel
    def _check_view(self, rv: ti.i32, sv: ti.i32, first: ti.i32, K_r: tm.mat3, K_r_inv: tm.mat3, K_s: tm.mat3,
                    R_rs: tm.mat3, t_rs: tm.vec3, R_sr: tm.mat3, t_sr: tm.vec3, ref_h: ti.i32, ref_w: ti.i32,
                    src_h: ti.i32, src_w: ti.i32, K_s_inv: tm.mat3, max_cost: float, max_px: float, max_rel: float,
                    min_cos: float):
        for y, x in ti.ndrange(ref_h, ref_w):
            X_r = self.stereo.depth[rv, y, x] * pixel_ray(K_r_inv, x, y)
            n_r = self.stereo.normal[rv, y, x]
            if first != 0:
                self.agreeing[rv, y, x] = 0
                self.point[rv, y, x] = X_r
                self.normal[rv, y, x] = n_r
            X_s = R_rs @ X_r + t_rs
            if self.stereo.cost[rv, y, x] <= max_cost and X_s[2] > 0.0:
                p_s = project(K_s, X_s)
                sx = ti.cast(ti.round(p_s[0]), ti.i32)
                sy = ti.cast(ti.round(p_s[1]), ti.i32)
                if 0 <= sx < src_w and 0 <= sy < src_h and self.stereo.cost[sv, sy, sx] <= max_cost:
                    D_s = self.stereo.depth[sv, sy, sx]
                    back = R_sr @ (D_s * pixel_ray(K_s_inv, sx, sy)) + t_sr
                    n_back = R_sr @ self.stereo.normal[sv, sy, sx]
                    if back[2] > 0.0 and D_s > 0.0:
                        error = (project(K_r, back) - tm.vec2(x, y)).norm()
                        if error <= max_px and ti.abs(X_s[2] - D_s) <= max_rel * D_s and n_back.dot(n_r) >= min_cos:
                            self.agreeing[rv, y, x] += 1
                            self.point[rv, y, x] += back
                            self.normal[rv, y, x] += n_back

    def run(self, cameras: list[Camera], cfg: FusionConfig = FusionConfig()) -> "ConsistencyFilter":
        """Check every view that was run against every other view that was run. cameras: the
        stereo's views (world units). Returns self."""
        stereo = self.stereo
        if len(cameras) != stereo.n_views:
            raise ValueError(f"fusion: {len(cameras)} cameras for {stereo.n_views} PatchMatch views")
        ran = [v for v in range(stereo.n_views) if stereo.ran[v]]
        if len(ran) < 2:
            raise ValueError(f"fusion: needs PatchMatch depth of at least 2 views, have {len(ran)}")
        min_cos = float(np.cos(np.radians(cfg.max_normal_deg)))
        for r in ran:
            ref = cameras[r]
            others = [s for s in ran if s != r]
            for k, s in enumerate(others):
                src = cameras[s]
                self._check_view(r, s, int(k == 0), *PairArgs(ref, src).cameras(), mat3(np.linalg.inv(src.K)),
                                 cfg.max_cost, cfg.max_reprojection_px, cfg.max_relative_depth, min_cos)
        self.ran = ran
        return self


def fuse(stereo: PatchMatchStereo, cameras: list[Camera], images: list[np.ndarray],
         cfg: FusionConfig = FusionConfig()) -> FusedCloud:
    """Consistency-filter the depth maps of ``stereo`` (views in the order of ``cameras``, world
    units; ``images`` (H, W, 3) [0, 1] for the colours) and fuse them (see the module docstring)."""
    check = ConsistencyFilter(stereo).run(cameras, cfg)
    agreeing, point, normal = check.agreeing.to_numpy(), check.point.to_numpy(), check.normal.to_numpy()
    out = {"points": [], "normals": [], "colours": [], "view": []}
    consistent_maps, confidence_maps, normal_maps = [], [], []
    for v, cam in enumerate(cameras):
        h, w = stereo.sizes[v]
        if v not in check.ran:
            consistent_maps.append(np.zeros((h, w), bool))
            confidence_maps.append(np.zeros((h, w)))
            normal_maps.append(np.zeros((h, w, 3)))
            continue
        res = stereo.result(v)
        count = agreeing[v, :h, :w]
        ok = (count >= cfg.min_consistent_views) & (res["cost"] <= cfg.max_cost)
        X = point[v, :h, :w][ok] / (count[ok, None] + 1.0)
        n = normal[v, :h, :w][ok]
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        out["points"].append((X - cam.t) @ cam.R)
        out["normals"].append(n @ cam.R)
        out["colours"].append(np.asarray(images[v], np.float64)[ok])
        out["view"].append(np.full(int(ok.sum()), v))
        consistent_maps.append(ok)
        confidence_maps.append(np.where(ok, np.clip(1.0 - res["cost"], 0.0, 1.0), 0.0))
        normal_maps.append(np.where(ok[..., None], res["normal"], 0.0))
    return FusedCloud(np.concatenate(out["points"]), np.concatenate(out["normals"]), np.concatenate(out["colours"]),
                      np.concatenate(out["view"]), consistent_maps, confidence_maps, normal_maps)


def colours_8bit(colours: np.ndarray) -> np.ndarray:
    """(N, 3) float colours in [0, 1] -> (N, 3) uint8, as fused.ply stores them."""
    return np.clip(np.round(colours * 255.0), 0, 255).astype(np.uint8)


def write_fused_ply(path, cloud: FusedCloud) -> Path:
    """Binary little-endian PLY with float32 x y z nx ny nz and uint8 red green blue (world units)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    layout = [(a, "<f4") for a in ("x", "y", "z", "nx", "ny", "nz")] + [(a, "u1") for a in ("red", "green", "blue")]
    rows = np.empty(len(cloud.points), dtype=layout)
    for k, a in enumerate("xyz"):
        rows[a] = cloud.points[:, k]
        rows["n" + a] = cloud.normals[:, k]
    rgb8 = colours_8bit(cloud.colours)
    for k, a in enumerate(("red", "green", "blue")):
        rows[a] = rgb8[:, k]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(rows)}"]
    header += [f"property float {a}" for a in ("x", "y", "z", "nx", "ny", "nz")]
    header += [f"property uchar {a}" for a in ("red", "green", "blue")] + ["end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(rows.tobytes())
    return path


def export_normal_priors(cloud: FusedCloud, names: list[str], folder) -> list[Path]:
    """Write each view's fused normal map as ``folder/<name>.npy``, (H, W, 4) float32: camera-frame
    unit normal facing the camera and its confidence (0 and a zero normal where not consistent), the
    format ``scenes.normal_prior_files.load_normal_prior`` reads with frame="camera", axes="opencv"."""
    if len(names) != len(cloud.normal_maps):
        raise ValueError(f"export_normal_priors: {len(names)} names for {len(cloud.normal_maps)} views")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, normal, confidence in zip(names, cloud.normal_maps, cloud.confidence):
        if not name:
            raise ValueError("export_normal_priors: a view has no name (the prior file is named after its image)")
        keep = confidence > 0.0
        stored = np.concatenate([np.where(keep[..., None], normal, 0.0), confidence[..., None]], axis=2)
        paths.append(folder / f"{name}.npy")
        np.save(paths[-1], stored.astype(np.float32))
    return paths


def dense_reconstruction(scene, out_dir, points: np.ndarray | None = None,
                         patchmatch_cfg: PatchMatchConfig = PatchMatchConfig(),
                         fusion_cfg: FusionConfig = FusionConfig()) -> dict:
    """PatchMatch every view of ``scene`` (a scenes.scene.Scene, world units) against its closest
    views (``select_neighbours`` on the unit-sphere cameras, up to MAX_SOURCES), fuse, and write
    ``out_dir/fused.ply`` (world frame) and the normal priors ``out_dir/normal_patchmatch/<view>.npy``.
    points: optional (N, 3) world points (sparse SIFT) that set the depth ranges. Returns the
    paths, the cloud and per-view statistics (for metrics.json)."""
    out_dir = Path(out_dir)
    cameras, images = scene.cameras, [v.image for v in scene.views]
    count = min(MAX_SOURCES, len(cameras) - 1)
    neighbours = select_neighbours(scene.unit_cameras(), NeighbourConfig(count=count))
    stereo = run_patchmatch(cameras, images, neighbours, patchmatch_cfg, points)
    cloud = fuse(stereo, cameras, images, fusion_cfg)
    ply = write_fused_ply(out_dir / "fused.ply", cloud)
    priors = export_normal_priors(cloud, [v.name for v in scene.views], out_dir / "normal_patchmatch")
    stats = {"points": int(len(cloud.points)), "neighbours": neighbours,
             "consistent_fraction": [float(m.mean()) for m in cloud.consistent],
             "depth_range": "sparse points" if points is not None and len(points) else "camera near/far"}
    return {"ply": ply, "normal_folder": priors[0].parent, "cloud": cloud, "stats": stats}
