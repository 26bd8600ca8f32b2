"""Source views for every reference view, from the camera poses alone ([method §2.5])."""

from __future__ import annotations

import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import NeighbourConfig


def viewing_angle_deg(a: Camera, b: Camera) -> float:
    """Angle between the optical axes (camera +z in world) of two cameras, degrees."""
    cos = float(np.clip(a.R[2] @ b.R[2], -1.0, 1.0))
    return float(np.degrees(np.arccos(cos)))


def select_neighbours(cameras: list[Camera], cfg: NeighbourConfig = NeighbourConfig()) -> list[list[int]]:
    """For each camera, the indices of its ``cfg.count`` source cameras (fewer only when fewer
    other cameras exist), closest first.

    Cameras whose optical axis is within ``max_angle_deg`` and whose centre lies between
    ``min_distance`` and ``max_distance`` (scene units) come first, ordered by centre distance,
    then angle (PGSR's lexsort); the others follow in the same order, so that no view is left
    without a neighbour when a sparse rig misses PGSR's thresholds.
    """
    if len(cameras) < 2:
        raise ValueError(f"select_neighbours: need at least 2 cameras for two-view confidence, got {len(cameras)}")
    if cfg.count < 1:
        raise ValueError(f"NeighbourConfig.count must be >= 1, got {cfg.count}")
    centres = np.stack([c.center for c in cameras])
    result = []
    for i, cam in enumerate(cameras):
        keys = []
        for j, other in enumerate(cameras):
            if j == i:
                continue
            distance = float(np.linalg.norm(centres[j] - centres[i]))
            angle = viewing_angle_deg(cam, other)
            preferred = angle < cfg.max_angle_deg and cfg.min_distance < distance < cfg.max_distance
            keys.append((not preferred, distance, angle, j))
        keys.sort()
        result.append([j for *_, j in keys[: cfg.count]])
    return result
