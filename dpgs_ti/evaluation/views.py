"""Image metrics of renders against photos, and their use on held-out views: PSNR and SSIM of the
views a run did not train on, rendered from the trained Gaussians at the training resolution.

    choose_heldout_views(n_views, trained, cfg) -> view indices
    image_metrics(render, photo, mask=None) -> {"psnr", "ssim", "psnr_masked"}
    heldout_metrics(render, [(view, camera), ...]) -> {"views", "psnr", "ssim", "psnr_masked", "per_view"}
"""

from __future__ import annotations

import math

import numpy as np
from skimage.metrics import structural_similarity

from dpgs_ti.config import HeldoutConfig


def choose_heldout_views(n_views: int, trained, cfg: HeldoutConfig = HeldoutConfig()) -> list[int]:
    """``cfg.count`` view indices evenly spaced through the candidates: the DTU sparse-view test views
    when the scene has DTU's 49, else every view; never one of ``trained``. [] when none is left."""
    pool = cfg.dtu_test_views if n_views == 49 else range(n_views)
    candidates = [v for v in pool if v not in set(trained) and v < n_views]
    if not candidates or cfg.count <= 0:
        return []
    picks = np.unique(np.round(np.linspace(0, len(candidates) - 1, min(cfg.count, len(candidates)))).astype(int))
    return [candidates[k] for k in picks]


def psnr(render: np.ndarray, photo: np.ndarray, where: np.ndarray | None = None) -> float:
    """10 log10(1 / MSE) in dB, MSE over the pixels (``where``: (H, W) bool, or all) and channels."""
    diff = np.clip(render, 0.0, 1.0).astype(np.float64) - photo.astype(np.float64)
    if where is not None:
        diff = diff[where]
    mse = float(np.mean(diff ** 2))
    return math.inf if mse == 0.0 else -10.0 * math.log10(mse)


def image_metrics(render: np.ndarray, photo: np.ndarray, mask: np.ndarray | None = None,
                  cfg: HeldoutConfig = HeldoutConfig()) -> dict:
    """render, photo: (H, W, 3) in [0, 1]; mask: optional (H, W) bool object mask. PSNR and SSIM
    (Gaussian window of sigma cfg.ssim_sigma, the mean over the image) of the whole image, and the
    PSNR inside the mask (None without one)."""
    render = np.clip(render, 0.0, 1.0).astype(np.float64)
    photo = photo.astype(np.float64)
    ssim = structural_similarity(photo, render, channel_axis=2, data_range=1.0, gaussian_weights=True,
                                 sigma=cfg.ssim_sigma, use_sample_covariance=False)
    return {"psnr": psnr(render, photo), "ssim": float(ssim),
            "psnr_masked": None if mask is None or not mask.any() else psnr(render, photo, mask)}


def heldout_metrics(render, views, cfg: HeldoutConfig = HeldoutConfig()) -> dict:
    """render(camera) -> (H, W, 3) colour of the trained model seen from ``camera``; views:
    (scenes.scene.View, its camera in the training frame) pairs of the held-out views. Returns the
    means over the views and the per-view figures."""
    per_view = []
    for view, camera in views:
        m = image_metrics(render(camera), view.image, view.mask, cfg)
        per_view.append({"view": view.index, **m})

    def mean(key):
        values = [r[key] for r in per_view if r[key] is not None]
        return float(np.mean(values)) if values else None

    return {"views": [r["view"] for r in per_view], "psnr": mean("psnr"), "ssim": mean("ssim"),
            "psnr_masked": mean("psnr_masked"), "per_view": per_view}
