"""Held-out views: which views are chosen, and PSNR / SSIM against hand-written float64 references."""

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from dpgs_ti.config import HeldoutConfig
from dpgs_ti.evaluation.views import choose_heldout_views, image_metrics


def test_dtu_scenes_use_the_sparse_view_test_split_and_never_a_trained_view():
    assert choose_heldout_views(49, [22, 25, 28]) == [1, 11, 23, 29, 33, 42, 47]
    picked = choose_heldout_views(49, [23, 24, 33])
    assert len(picked) == 7 and not {23, 24, 33} & set(picked) and set(picked) <= set(HeldoutConfig().dtu_test_views)
    # another view count: evenly spaced through the views not trained on
    # 8 candidates 1 2 3 4 6 7 8 9, 7 at round(linspace(0, 7, 7)) = 0 1 2 4 5 6 7: view 4 is left out
    assert choose_heldout_views(10, [0, 5]) == [1, 2, 3, 6, 7, 8, 9]
    assert choose_heldout_views(3, [0, 1, 2]) == []


def reference_ssim(a, b, sigma=1.5):
    """Wang et al. SSIM with a Gaussian window (truncated at 3.5 sigma: 11x11 for sigma 1.5), per
    channel, population statistics, mean over the pixels at least 5 px from the border, then the
    channels; C1 = (0.01)^2, C2 = (0.03)^2 for data in [0, 1]."""
    c1, c2, pad = 0.01 ** 2, 0.03 ** 2, 5
    values = []
    for k in range(a.shape[2]):
        x, y = a[..., k], b[..., k]
        blur = lambda img: gaussian_filter(img, sigma, truncate=3.5)  # noqa: E731
        mx, my = blur(x), blur(y)
        vx, vy, cxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
        s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
        values.append(s[pad:-pad, pad:-pad].mean())
    return float(np.mean(values))


def test_psnr_and_ssim_equal_the_float64_references():
    rng = np.random.default_rng(3)
    photo = rng.uniform(0, 1, size=(40, 56, 3))
    photo = gaussian_filter(photo, (2, 2, 0))  # some structure, so that SSIM is neither 0 nor 1
    render = np.clip(photo + rng.normal(scale=0.05, size=photo.shape), -0.2, 1.2)  # out of [0, 1]: clamped
    mask = np.zeros(photo.shape[:2], bool)
    mask[10:30, 5:40] = True
    got = image_metrics(render, photo, mask)
    clamped = np.clip(render, 0, 1)
    assert got["psnr"] == pytest.approx(-10 * math.log10(np.mean((clamped - photo) ** 2)), rel=1e-12)
    assert got["psnr_masked"] == pytest.approx(-10 * math.log10(np.mean((clamped - photo)[mask] ** 2)), rel=1e-12)
    assert got["ssim"] == pytest.approx(reference_ssim(clamped, photo), abs=1e-9)
    assert 0.2 < got["ssim"] < 0.99
    same = image_metrics(photo, photo, None)
    assert same["psnr"] == math.inf and same["ssim"] == pytest.approx(1.0) and same["psnr_masked"] is None
