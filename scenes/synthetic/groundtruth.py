"""Evaluation ground truth: dense surface points, their visibility, and the observation mask.

* ``sample_surface_grid``: points on every triangle on the lattice of the DTU evaluator's mesh
  sampler (edge lattice with step ``spacing * sqrt(l1 l2 / a2)``, [eval §1.1]), vectorised by
  grouping triangles with the same lattice size. Density: about one point per spacing^2, and at
  least one point per triangle.
* ``count_views_seeing``: how many views see each point (its z is within a few pixel footprints
  of the rendered z-depth at its nearest pixel) -- the stand-in for the structured-light scanner:
  only seen points go into stl*_total.ply.
* ``observed_voxels``: the ObsMask grid. A voxel (centre BB_min + index * Res, the evaluator's
  ``round((p - BB_min) / Res)`` indexing [eval §1.1]) is observed when, in some view, its centre
  projects into the image onto a non-empty pixel and lies within ``margin`` (plus the visibility
  slack) of that pixel's depth along z; the grid is then dilated by one voxel so that the voxel
  of every seen point is in.
"""

from functools import lru_cache

import numpy as np
import taichi as ti
from scipy import ndimage

from dpgs_ti import arch
from scenes.synthetic.raster import CAMERA_WIDTH, to_camera_frame


def sample_surface_grid(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices, (F, 3) faces, spacing (scene units) -> points (N, 3) float64, face index (N,)."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    v1, v2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    l1, l2 = np.linalg.norm(v1, axis=1), np.linalg.norm(v2, axis=1)
    a2 = np.linalg.norm(np.cross(v1, v2), axis=1)
    keep = a2 > 0
    step = np.full(len(tri), np.inf)
    step[keep] = spacing * np.sqrt(l1[keep] * l2[keep] / a2[keep])
    # At least 2 lattice steps per edge, so that every triangle gets a sample ((0.25, 0.25)).
    n1 = np.where(keep, np.maximum(2, np.ceil(l1 / step)), 0).astype(np.int64)
    n2 = np.where(keep, np.maximum(2, np.ceil(l2 / step)), 0).astype(np.int64)
    points, owners = [], []
    pairs, group = np.unique(np.stack([n1, n2], axis=1), axis=0, return_inverse=True)
    for g, (a, b) in enumerate(pairs):
        if a == 0 or b == 0:
            continue
        s, t = np.meshgrid((np.arange(a) + 0.5) / a, (np.arange(b) + 0.5) / b, indexing="ij")
        inside = s + t < 1.0
        s, t = s[inside], t[inside]
        if len(s) == 0:
            continue
        members = np.nonzero(group.reshape(-1) == g)[0]
        p = tri[members, 0, None] + s[None, :, None] * v1[members, None] + t[None, :, None] * v2[members, None]
        points.append(p.reshape(-1, 3))
        owners.append(np.repeat(members, len(s)))
    if not points:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(points), np.concatenate(owners)


@lru_cache(maxsize=None)
def _kernels(real):
    @ti.func
    def load_camera(cams: ti.types.ndarray(), view: ti.i32):
        cam = ti.Vector([0.0] * CAMERA_WIDTH, dt=real)
        for k in ti.static(range(CAMERA_WIDTH)):
            cam[k] = cams[view, k]
        return cam

    @ti.func
    def depth_gap(p, cams: ti.types.ndarray(), view: ti.i32, depths: ti.types.ndarray()):
        """(z - D at p's nearest pixel, z, whether that pixel is in the image and not empty)."""
        cam = load_camera(cams, view)
        pc = to_camera_frame(p, cam)
        gap, hit = 0.0 * pc[2], 0
        if pc[2] > cam[16]:
            i = ti.cast(ti.round(cam[12] * pc[0] / pc[2] + cam[14]), ti.i32)
            j = ti.cast(ti.round(cam[13] * pc[1] / pc[2] + cam[15]), ti.i32)
            if 0 <= i < depths.shape[2] and 0 <= j < depths.shape[1]:
                d = depths[view, j, i]
                if d > 0.0:
                    gap, hit = pc[2] - d, 1
        return gap, pc[2], hit

    @ti.kernel
    def seen_by_view(points: ti.types.ndarray(), cams: ti.types.ndarray(), depths: ti.types.ndarray(),
                     tolerance_px: real, seen: ti.types.ndarray()):
        for n in range(points.shape[0]):
            p = ti.Vector([points[n, 0], points[n, 1], points[n, 2]])
            for view in range(cams.shape[0]):
                gap, z, hit = depth_gap(p, cams, view, depths)
                seen[n, view] = ti.cast(hit == 1 and ti.abs(gap) < tolerance_px * z / cams[view, 12], ti.u8)

    @ti.kernel
    def observe(bb_min: ti.types.ndarray(), res: real, cams: ti.types.ndarray(), depths: ti.types.ndarray(),
                margin: real, tolerance_px: real, mask: ti.types.ndarray()):
        for a, b, c in mask:
            p = ti.Vector([bb_min[0] + a * res, bb_min[1] + b * res, bb_min[2] + c * res])
            observed = 0
            for view in range(cams.shape[0]):
                gap, z, hit = depth_gap(p, cams, view, depths)
                if hit == 1 and ti.abs(gap) <= margin + tolerance_px * z / cams[view, 12]:
                    observed = 1
            mask[a, b, c] = observed

    return seen_by_view, observe


POINT_CHUNK = 1 << 19  # bounds the (points, views) visibility matrix to ~30 MB at 60 views


def views_seeing(points: np.ndarray, cameras: np.ndarray, depths: np.ndarray, tolerance_px: float,
                 reduce=None) -> np.ndarray:
    """(N, 3) points, (V, 17) camera rows, (V, H, W) z-depths (0 = empty) -> (N, V) bool: view v sees
    point n when |z - D| < tolerance_px * z / fx at the point's nearest pixel in v.

    reduce: an optional function applied to each chunk's (n, V) matrix (e.g. a row count), so that
    the full matrix never exists; the chunks' results are concatenated.
    """
    real = arch.settings().np_real
    seen_by_view, _ = _kernels(arch.settings().real)
    cameras = np.ascontiguousarray(cameras, dtype=real)
    depths = np.ascontiguousarray(depths, dtype=real)
    parts = []
    for lo in range(0, max(len(points), 1), POINT_CHUNK):
        chunk = np.ascontiguousarray(points[lo:lo + POINT_CHUNK], dtype=real)
        seen = np.zeros((len(chunk), len(cameras)), dtype=np.uint8)
        if len(chunk):
            seen_by_view(chunk, cameras, depths, tolerance_px, seen)
        seen = seen.astype(bool)
        parts.append(seen if reduce is None else reduce(seen))
    return np.concatenate(parts)


def count_views_seeing(points: np.ndarray, cameras: np.ndarray, depths: np.ndarray, tolerance_px: float) -> np.ndarray:
    """(N,) int how many views see each point (see ``views_seeing``)."""
    return views_seeing(points, cameras, depths, tolerance_px, reduce=lambda seen: seen.sum(axis=1))


def observed_voxels(seen_points: np.ndarray, cameras: np.ndarray, depths: np.ndarray, res: float,
                    margin: float, tolerance_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The ObsMask: seen_points (N, 3) fix the box BB = their bounds +- margin, rounded to res.
    A voxel is observed if |z - D| <= margin + tolerance_px * z / fx in some view (the slack of
    the point visibility test, so that every seen point's voxel qualifies), then dilated by one.

    Returns ObsMask (nx, ny, nz) bool and BB (2, 3) float64 (min and max corners).
    """
    if len(seen_points) == 0:
        raise ValueError("no ground-truth point is seen by any view; cannot build the ObsMask")
    real = arch.settings().np_real
    _, observe = _kernels(arch.settings().real)
    reach = margin + 2 * res
    bb_min = np.floor((seen_points.min(axis=0) - reach) / res) * res
    shape = np.ceil((seen_points.max(axis=0) + reach - bb_min) / res).astype(int) + 1
    bb = np.stack([bb_min, bb_min + (shape - 1) * res])
    mask = np.zeros(tuple(shape), dtype=np.int32)
    observe(np.ascontiguousarray(bb_min, dtype=real), res, np.ascontiguousarray(cameras, dtype=real),
            np.ascontiguousarray(depths, dtype=real), margin, tolerance_px, mask)
    return ndimage.binary_dilation(mask.astype(bool), structure=np.ones((3, 3, 3), dtype=bool)), bb
