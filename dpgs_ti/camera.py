"""Pinhole cameras and the project's numerical conventions (written once, tested in test_camera.py).

* Camera axes are OpenCV's: x right, y down, z forward (the camera looks along +z).
* Poses are world-to-camera: ``X_cam = R @ X_world + t``.
* Pixel (i, j) -- column i, row j -- has its centre at image coordinates (x, y) = (i, j), as in
  OpenCV and the DTU tools; the pixel covers [i - 0.5, i + 0.5]. COLMAP's half-pixel offset is
  removed when loading COLMAP models.
* Depth is z-depth (the camera-frame z of the point) in scene units.
* Camera-space normals face the camera: ``n . X_cam <= 0`` for a surface point ``X_cam``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A pinhole camera. All arrays are float64.

    fx, fy, cx, cy: intrinsics in pixels (a real principal point, not forced to the centre).
    width, height: image size in pixels.
    R: (3, 3) world-to-camera rotation; t: (3,) world-to-camera translation (scene units).
    near, far: z-range in scene units used for culling.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    R: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)
    near: float = 0.01
    far: float = 100.0
    name: str = ""

    def __post_init__(self):
        R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        t = np.asarray(self.t, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError(f"camera {self.name!r}: pose contains NaN or inf")
        if abs(np.linalg.det(R) - 1.0) > 1e-4 or np.abs(R @ R.T - np.eye(3)).max() > 1e-4:
            raise ValueError(f"camera {self.name!r}: R is not a rotation (det {np.linalg.det(R):.6f})")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name!r}: image size {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"camera {self.name!r}: focal lengths must be positive ({self.fx}, {self.fy})")
        if not (0 < self.near < self.far):
            raise ValueError(f"camera {self.name!r}: need 0 < near < far, got {self.near}, {self.far}")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- constructors -------------------------------------------------------------------------
    @staticmethod
    def from_K_Rt(K, R, t, width, height, **kw) -> "Camera":
        K = np.asarray(K, dtype=np.float64)
        if abs(K[0, 1]) > 1e-6 * abs(K[0, 0]):
            raise ValueError(f"camera {kw.get('name', '')!r}: skewed intrinsics are not supported (K[0,1]={K[0, 1]})")
        return Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height, R, t, **kw)

    @staticmethod
    def look_at(eye, target, up, fx, fy, cx, cy, width, height, **kw) -> "Camera":
        """A camera at ``eye`` looking at ``target``; ``up`` is roughly the image's -y direction."""
        eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("look_at: up is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])  # rows: camera axes in world coordinates
        return Camera(fx, fy, cx, cy, width, height, R, -R @ eye, **kw)

    # -- derived quantities ---------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, (3,)."""
        return -self.R.T @ self.t

    @property
    def w2c(self) -> np.ndarray:
        """(4, 4) world-to-camera matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix K [R | t] mapping world points to homogeneous pixels."""
        return self.K @ self.w2c[:3]

    @property
    def tan_half_fov(self) -> tuple[float, float]:
        """tan of the half field of view in x and y (used by the EWA clamp)."""
        return self.width / (2.0 * self.fx), self.height / (2.0 * self.fy)

    def to_camera(self, X_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) camera-frame points."""
        return np.asarray(X_world, dtype=np.float64) @ self.R.T + self.t

    def project(self, X_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> pixel coordinates (N, 2) and z-depth (N,)."""
        Xc = self.to_camera(X_world)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * Xc[:, 0] / z + self.cx, self.fy * Xc[:, 1] / z + self.cy], axis=1)
        return uv, z

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) camera-frame rays r = ((i - cx)/fx, (j - cy)/fy, 1) through the pixel centres.

        A point at z-depth D on the ray of pixel (i, j) is D * r.
        """
        i = np.arange(self.width, dtype=np.float64)
        j = np.arange(self.height, dtype=np.float64)
        ii, jj = np.meshgrid(i, j)
        return np.stack([(ii - self.cx) / self.fx, (jj - self.cy) / self.fy, np.ones_like(ii)], axis=-1)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) z-depth -> (H, W, 3) world points."""
        Xc = self.pixel_rays() * np.asarray(depth, dtype=np.float64)[..., None]
        return (Xc - self.t) @ self.R

    def scaled(self, factor: float) -> "Camera":
        """The camera of the image resized by 1/factor (factor 2 halves width and height).

        With pixel centres at integers, old coordinate x maps to (x + 0.5) / factor - 0.5.
        """
        w = int(round(self.width / factor))
        h = int(round(self.height / factor))
        sx, sy = self.width / w, self.height / h
        return replace(
            self,
            fx=self.fx / sx,
            fy=self.fy / sy,
            cx=(self.cx + 0.5) / sx - 0.5,
            cy=(self.cy + 0.5) / sy - 0.5,
            width=w,
            height=h,
        )

    def transformed(self, scale: float, offset: np.ndarray) -> "Camera":
        """The same camera in a frame where x_new = (x_old - offset) / scale (near/far scaled too)."""
        offset = np.asarray(offset, dtype=np.float64)
        t_new = (self.t + self.R @ offset) / scale
        return replace(self, t=t_new, near=self.near / scale, far=self.far / scale)
