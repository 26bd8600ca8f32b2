"""How close initial points lie to the ground truth, for the tests and the benchmark of the
initialisation (tools/bench_init.py)."""

import numpy as np
from scipy.spatial import cKDTree


def relative_depth_errors(xyz: np.ndarray, view) -> np.ndarray:
    """|z - D| / D for the points (N, 3, world) that project onto a pixel of ``view`` with GT depth D.

    z is the point's z-depth in the view; the pixel is the nearest one. Returns (M,) float64, M <= N.
    """
    if view.depth_gt is None:
        raise ValueError(f"view {view.name}: no ground-truth depth to compare with")
    cam = view.camera
    uv, z = cam.project(xyz)
    with np.errstate(invalid="ignore"):
        i, j = np.round(uv[:, 0]), np.round(uv[:, 1])
        inside = (z > 0) & (i >= 0) & (i <= cam.width - 1) & (j >= 0) & (j <= cam.height - 1)
    d = view.depth_gt[j[inside].astype(np.int64), i[inside].astype(np.int64)].astype(np.float64)
    return np.abs(z[inside][d > 0] - d[d > 0]) / d[d > 0]


def surface_distances(xyz: np.ndarray, surface_points: np.ndarray) -> np.ndarray:
    """(N,) distance from each point to the nearest of the dense surface samples (M, 3)."""
    return cKDTree(surface_points).query(xyz)[0]
