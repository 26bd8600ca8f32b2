"""Tiny DTU ground-truth folders in the official SampleSet layout, written by the tests themselves."""

from pathlib import Path

import numpy as np
import trimesh
from scipy.io import savemat


def sphere_points(radius: float, spacing: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Fibonacci points on a sphere, about ``spacing`` apart."""
    n = int(np.ceil(4 * np.pi * radius**2 / spacing**2))
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1) * radius + np.asarray(centre)


def write_gt(root: Path, scan: int, points: np.ndarray, obs_mask: np.ndarray, bb_min, res: float, plane) -> Path:
    """Write Points/stl/stl{scan:03}_total.ply, ObsMask/ObsMask{scan}_10.mat and ObsMask/Plane{scan}.mat."""
    root = Path(root)
    (root / "Points" / "stl").mkdir(parents=True, exist_ok=True)
    (root / "ObsMask").mkdir(parents=True, exist_ok=True)
    trimesh.PointCloud(points).export(root / "Points" / "stl" / f"stl{scan:03}_total.ply")
    bb_min = np.asarray(bb_min, dtype=np.float64)
    bb = np.stack([bb_min, bb_min + (np.array(obs_mask.shape) - 1) * res])
    savemat(root / "ObsMask" / f"ObsMask{scan}_10.mat", {"ObsMask": obs_mask.astype(np.uint8), "BB": bb,
                                                        "Res": np.array([[res]])})
    savemat(root / "ObsMask" / f"Plane{scan}.mat", {"P": np.asarray(plane, dtype=np.float64).reshape(4, 1)})
    return root
