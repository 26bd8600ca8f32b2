"""Camera rigs: the 49-view DTU-like spherical cap and the 360-degree rings of the TNT-style scene."""

import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import SyntheticRigConfig, SyntheticTntConfig


def dtu_intrinsics(width: int, height: int, config: SyntheticRigConfig = SyntheticRigConfig()):
    """DTU's 1600x1200 intrinsics resized to width x height (pixel centres at integers:
    x -> (x + 0.5) s - 0.5). Returns fx, fy, cx, cy."""
    sx, sy = width / config.reference_width, height / config.reference_height
    return (config.fx * sx, config.fy * sy, (config.cx + 0.5) * sx - 0.5, (config.cy + 0.5) * sy - 0.5)


def dtu_grid_position(index: int, config: SyntheticRigConfig = SyntheticRigConfig()) -> tuple[int, int]:
    """(row, column) of DTU-numbered view ``index`` on the grid. Rows run serpentine (even rows
    left to right, odd rows right to left) so that 22, 25, 28 spread over the cap (small overlap)
    and 23, 24, 33 are neighbours (large overlap)."""
    row, k = divmod(index, config.columns)
    return row, (config.columns - 1 - k) if row % 2 else k


def _with_roll(camera: Camera, roll_deg: float) -> Camera:
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R = roll @ camera.R
    return Camera(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height, R,
                  -R @ camera.center, camera.near, camera.far, camera.name)


def dtu_cameras(centre, width: int, height: int, rng: np.random.Generator,
                config: SyntheticRigConfig = SyntheticRigConfig()) -> list[Camera]:
    """49 cameras (world mm) on a spherical cap around ``centre`` (3,), z up, numbered as DTU."""
    centre = np.asarray(centre, dtype=np.float64)
    fx, fy, cx, cy = dtu_intrinsics(width, height, config)
    cameras = []
    for index in range(config.rows * config.columns):
        row, col = dtu_grid_position(index, config)
        el = np.radians(np.interp(row, [0, config.rows - 1], config.elevation_deg))
        az = np.radians(config.azimuth_centre_deg + (col - (config.columns - 1) / 2) * config.azimuth_step_deg)
        distance = rng.uniform(*config.distance_mm)
        eye = centre + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        target = centre + rng.normal(scale=config.aim_jitter_mm, size=3)
        camera = Camera.look_at(eye, target, [0.0, 0.0, 1.0], fx, fy, cx, cy, width, height,
                                near=config.near_mm, far=config.far_mm, name=f"{index:06d}")
        cameras.append(_with_roll(camera, rng.normal(scale=config.roll_jitter_deg)))
    return cameras


def ring_cameras(width: int, height: int, rng: np.random.Generator,
                 config: SyntheticTntConfig = SyntheticTntConfig()) -> list[Camera]:
    """Cameras all around the origin (metres, z up) on the rings of ``config``, aimed at the statue."""
    f = config.focal_per_width * width
    cameras = []
    for ring, (height_m, radius_m, count) in enumerate(config.rings):
        for k in range(count):
            az = 2 * np.pi * (k + 0.5 * ring) / count + rng.normal(scale=0.01)
            eye = np.array([radius_m * np.cos(az), radius_m * np.sin(az), height_m])
            target = np.array([0.0, 0.0, config.aim_height_m]) + rng.normal(scale=0.02, size=3)
            cameras.append(Camera.look_at(eye, target, [0.0, 0.0, 1.0], f, f, (width - 1) / 2, (height - 1) / 2,
                                          width, height, near=config.near_m, far=config.far_m,
                                          name=f"{len(cameras) + 1:06d}"))
    return cameras
