"""The one scene object the rest of the pipeline sees.

Loaders (DTU/IDR layout, COLMAP models, the synthetic generator's output) all produce a ``Scene``;
nothing downstream reads scene files itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dpgs_ti.camera import Camera


@dataclass
class View:
    """One calibrated photo.

    camera: the view's Camera (world frame of the scene, see Scene.scale_mat).
    image: (H, W, 3) float32 RGB in [0, 1].
    mask: (H, W) bool foreground mask, or None.
    normal_prior: (H, W, 3) float32 unit normals in the camera frame, facing the camera, or None.
    normal_prior_confidence: (H, W) float32 in [0, 1], or None.
    depth_gt: (H, W) float32 ground-truth z-depth in world units (0 where empty), or None.
    normal_gt: (H, W, 3) float32 ground-truth camera-frame normals facing the camera, or None.
    index: the view's index in the full scene (DTU numbering), name: a label (file stem).
    """

    camera: Camera
    image: np.ndarray
    mask: np.ndarray | None = None
    normal_prior: np.ndarray | None = None
    normal_prior_confidence: np.ndarray | None = None
    depth_gt: np.ndarray | None = None
    normal_gt: np.ndarray | None = None
    index: int = 0
    name: str = ""

    def __post_init__(self):
        h, w = self.camera.height, self.camera.width
        expect = {"image": (h, w, 3), "mask": (h, w), "normal_prior": (h, w, 3),
                  "normal_prior_confidence": (h, w), "depth_gt": (h, w), "normal_gt": (h, w, 3)}
        for key, shape in expect.items():
            value = getattr(self, key)
            if value is not None and tuple(value.shape) != shape:
                raise ValueError(f"view {self.name or self.index}: {key} has shape {tuple(value.shape)}, "
                                 f"expected {shape} from the camera")


@dataclass
class Scene:
    """A set of views in one world frame.

    views: the selected views, in the order given by the user.
    scale_mat: (4, 4) maps the unit sphere around the object to world units
        (x_world = scale_mat @ x_unit), as the IDR/NeuS DTU release defines it; training runs in the
        unit-sphere frame. For scenes without one it is built from the cameras' bounding sphere.
    source: where the scene came from (a folder), kind: "dtu" | "colmap" | "synthetic".
    scan: DTU scan number when known (selects the evaluation ground truth), else None.
    meta: free-form facts a loader recorded (which prior was used, downscale factor, ...).
    """

    views: list[View]
    scale_mat: np.ndarray
    source: Path | None = None
    kind: str = "dtu"
    scan: int | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if len(self.views) == 0:
            raise ValueError(f"scene {self.source}: no views")
        self.scale_mat = np.asarray(self.scale_mat, dtype=np.float64)
        if self.scale_mat.shape != (4, 4):
            raise ValueError(f"scene {self.source}: scale_mat has shape {self.scale_mat.shape}")

    @property
    def cameras(self) -> list[Camera]:
        return [v.camera for v in self.views]

    @property
    def unit_scale(self) -> float:
        """World units per unit-sphere unit (scale_mat[0, 0] for the uniform DTU scale_mat)."""
        return float(self.scale_mat[0, 0])

    @property
    def unit_center(self) -> np.ndarray:
        return self.scale_mat[:3, 3].copy()

    def to_unit(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> unit-sphere frame."""
        return (np.asarray(points_world, dtype=np.float64) - self.unit_center) / self.unit_scale

    def to_world(self, points_unit: np.ndarray) -> np.ndarray:
        """(N, 3) unit-sphere points -> world frame."""
        return np.asarray(points_unit, dtype=np.float64) * self.unit_scale + self.unit_center

    def unit_cameras(self) -> list[Camera]:
        """The views' cameras in the unit-sphere frame (the training frame)."""
        return [c.transformed(self.unit_scale, self.unit_center) for c in self.cameras]
