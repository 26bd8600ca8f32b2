"""The real Middlebury-2014 Motorcycle pair bundled with scikit-image, as a two-view Scene with GT depth.

``skimage.data.stereo_motorcycle()`` holds the rectified left/right images (500 x 741) and the
left image's ground-truth disparity (+inf where unknown). Its docstring gives the calibration of
the 4x area-downsampled images [data §2.1]; those numbers are the full-size calibration divided by
4 (full size: f = 3979.911, cx = 1244.772, cy = 1019.507, doffs = 124.343). We build the full-size
cameras and scale them with ``Camera.scaled(4)``, which also applies our pixel-centre convention
(x -> (x + 0.5) / 4 - 0.5). World frame = left camera, millimetres; the right camera sits at
x = +baseline with principal point cx + doffs. GT z-depth = f B / (disparity + doffs).
"""

from __future__ import annotations

import numpy as np
import skimage.data

from dpgs_ti.camera import Camera
from dpgs_ti.config import SceneLoadConfig
from scenes.assemble import with_depth_range
from scenes.scene import Scene, View

DOWNSAMPLE = 4  # skimage ships the 2014 images downsampled by 4 (downscale_local_mean)
FULL_FOCAL_PX = 994.978 * DOWNSAMPLE
FULL_CX_PX = 311.193 * DOWNSAMPLE
FULL_CY_PX = 254.877 * DOWNSAMPLE
FULL_DOFFS_PX = 31.086 * DOWNSAMPLE  # cx_right - cx_left
BASELINE_MM = 193.001


def motorcycle_cameras(width: int, height: int) -> tuple[Camera, Camera]:
    """Left and right cameras of the downsampled pair (world = left camera frame, mm)."""
    full = dict(fx=FULL_FOCAL_PX, fy=FULL_FOCAL_PX, cy=FULL_CY_PX, width=width * DOWNSAMPLE,
                height=height * DOWNSAMPLE, R=np.eye(3))
    left = Camera(cx=FULL_CX_PX, t=np.zeros(3), name="left", **full)
    right = Camera(cx=FULL_CX_PX + FULL_DOFFS_PX, t=np.array([-BASELINE_MM, 0.0, 0.0]), name="right", **full)
    return left.scaled(DOWNSAMPLE), right.scaled(DOWNSAMPLE)


def disparity_to_depth(disparity: np.ndarray) -> np.ndarray:
    """(H, W) disparity of the downsampled left image (px, +inf/NaN unknown) -> z-depth in mm, 0 unknown."""
    doffs = FULL_DOFFS_PX / DOWNSAMPLE
    f = FULL_FOCAL_PX / DOWNSAMPLE
    known = np.isfinite(disparity)
    safe = np.where(known, disparity, 0.0)
    return np.where(known, f * BASELINE_MM / (safe + doffs), 0.0).astype(np.float32)


def load_motorcycle(config: SceneLoadConfig = SceneLoadConfig()) -> Scene:
    """The Motorcycle pair: views [left (with depth_gt), right]; scale_mat = bounding sphere of the GT points."""
    left_img, right_img, disparity = skimage.data.stereo_motorcycle()
    h, w = left_img.shape[:2]
    left, right = motorcycle_cameras(w, h)
    depth = disparity_to_depth(disparity)
    points = left.backproject(depth)[depth > 0]
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2.0
    radius = float(np.linalg.norm(points - centre, axis=1).max())
    scale_mat = np.eye(4)
    scale_mat[:3, :3] *= radius
    scale_mat[:3, 3] = centre
    views = [View(camera=with_depth_range(cam, centre, radius, config), image=(img / 255.0).astype(np.float32),
                  depth_gt=gt, index=k, name=cam.name)
             for k, (cam, img, gt) in enumerate([(left, left_img, depth), (right, right_img, None)])]
    meta = {"dataset": "Middlebury 2014 Motorcycle (skimage.data.stereo_motorcycle)",
            "baseline_mm": BASELINE_MM, "gt_valid_fraction": float((depth > 0).mean()),
            "scale_mat_from": "bounding sphere of the GT depth points"}
    return Scene(views=views, scale_mat=scale_mat, source=None, kind="middlebury", scan=None, meta=meta)
