"""Per-training-view inputs of the MVS stages that stay fixed for a run: grey images and normal
priors, uploaded once into (n_views, H, W) fields."""

from __future__ import annotations

import numpy as np
import taichi as ti

from dpgs_ti import arch

GREY_WEIGHTS = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601 luma, as PGSR's NCC images [method §2.6]


class ViewPriors:
    """grey   (n_views, H, W)      intensity in [0, 1] (ITU-R 601 luma of the RGB image)
    normal (n_views, H, W) vec3 unit normal prior in the camera frame, facing the camera
           (n . X_cam <= 0); a zero vector marks a pixel without a prior.
    ``sizes[v]`` is view v's (height, width); H, W are the largest of them.
    """

    def __init__(self, images: list[np.ndarray], normals: list[np.ndarray], names: list[str] | None = None):
        if len(images) == 0 or len(images) != len(normals):
            raise ValueError(f"ViewPriors: need one normal map per image, got {len(images)} images and "
                             f"{len(normals)} normal maps")
        names = names or [f"view {v}" for v in range(len(images))]
        self.sizes = []
        for image, normal, name in zip(images, normals, names):
            image, normal = np.asarray(image), np.asarray(normal)
            if image.ndim != 3 or image.shape[2] != 3:
                raise ValueError(f"{name}: image has shape {image.shape}, expected (H, W, 3)")
            if normal.shape != image.shape:
                raise ValueError(f"{name}: normal prior has shape {normal.shape}, image {image.shape}")
            if not (np.all(np.isfinite(image)) and np.all(np.isfinite(normal))):
                raise ValueError(f"{name}: image or normal prior contains NaN or inf")
            length = np.linalg.norm(normal, axis=-1)
            if np.any((length > 1e-6) & (np.abs(length - 1.0) > 1e-3)):
                raise ValueError(f"{name}: normal prior is neither unit length nor zero "
                                 f"(lengths {length.min():.4f}..{length.max():.4f})")
            self.sizes.append(image.shape[:2])
        self.n_views = len(images)
        self.height = max(h for h, _ in self.sizes)
        self.width = max(w for _, w in self.sizes)
        np_real = arch.settings().np_real
        grey = np.zeros((self.n_views, self.height, self.width), np_real)
        normal = np.zeros((self.n_views, self.height, self.width, 3), np_real)
        for v, (image, n) in enumerate(zip(images, normals)):
            h, w = self.sizes[v]
            grey[v, :h, :w] = np.asarray(image, np.float64) @ GREY_WEIGHTS
            normal[v, :h, :w] = n
        real = arch.settings().real
        shape = (self.n_views, self.height, self.width)
        self.grey = ti.field(real, shape=shape)
        self.normal = ti.Vector.field(3, real, shape=shape)
        self.grey.from_numpy(grey)
        self.normal.from_numpy(normal)

    @staticmethod
    def from_views(views) -> "ViewPriors":
        """From ``scenes.scene.View`` objects (image and normal_prior at the training resolution)."""
        missing = [v.name or str(v.index) for v in views if v.normal_prior is None]
        if missing:
            raise ValueError(f"views {', '.join(missing)} have no normal prior")
        # a pixel whose prior has confidence 0 has no prior (the zero vector marks that)
        normals = [v.normal_prior if v.normal_prior_confidence is None else
                   np.where(v.normal_prior_confidence[..., None] > 0, v.normal_prior, 0.0) for v in views]
        return ViewPriors([v.image for v in views], normals, [f"view {v.name or v.index}" for v in views])


def check_view(stage: str, camera, view: int, priors: ViewPriors, frame=None, slot: int | None = None):
    """Raise ValueError (naming ``stage``) unless view ``view`` of ``priors`` has ``camera``'s size
    and, when given, frame slot ``slot`` holds a rendering of that size."""
    size = (camera.height, camera.width)
    if not 0 <= view < priors.n_views:
        raise ValueError(f"{stage}: view {view} is not one of the {priors.n_views} views of the priors")
    if priors.sizes[view] != size:
        raise ValueError(f"{stage}: view {view} has priors of size {priors.sizes[view]} but its camera "
                         f"{camera.name!r} is {size}")
    if frame is not None and frame.sizes[slot] != size:
        raise ValueError(f"{stage}: frame slot {slot} holds a rendering of size {frame.sizes[slot]}, but view "
                         f"{view}'s camera {camera.name!r} is {size}")
