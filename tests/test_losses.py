"""Colour losses and scale flattening against numpy float64 twins and central finite differences."""

import math

import numpy as np
import pytest
import scipy.ndimage
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.config import LossConfig
from dpgs_ti.losses import PhotometricLoss, ScaleFlattening
from dpgs_ti.losses.photometric import CPU_SEGMENT, _blur_rows
from fields.frame import FrameBuffers, ProjectedBuffers
from fields.gaussians import GaussianStore

CFG = LossConfig()
H, W = 12, 40  # the view; the frame buffers are larger, so cropping is exercised; 40 columns give the
# SSIM row pass (segments of 16) both its edge segments and one inside the image


# ---- numpy twins -------------------------------------------------------------------------------
def ssim_numpy(x, y, c1=0.01**2, c2=0.03**2, size=11, sigma=1.5):
    """Mean SSIM of (H, W, 3) images: direct 2-D correlation with the 11x11 Gaussian window, zero
    padding (3DGS's conv2d(padding=5))."""
    t = np.arange(size) - size // 2
    g = np.exp(-t**2 / (2 * sigma**2))
    window = np.outer(g, g) / np.outer(g, g).sum()

    def blur(a):
        return np.stack([scipy.ndimage.correlate(a[..., c], window, mode="constant", cval=0.0)
                         for c in range(3)], axis=-1)

    mx, my = blur(x), blur(y)
    vx, vy, cov = blur(x * x) - mx**2, blur(y * y) - my**2, blur(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * cov + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    return s.mean()


def rgb_loss_numpy(x, y):
    return 0.8 * np.abs(x - y).mean() + 0.2 * (1.0 - ssim_numpy(x, y))


def central_difference(f, x, index, eps=1e-6):
    xp, xm = x.copy(), x.copy()
    xp[index] += eps
    xm[index] -= eps
    return (f(xp) - f(xm)) / (2 * eps)


# ---- fixtures ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(3)
    images = [rng.uniform(size=(H, W, 3)) for _ in range(2)]
    frames = FrameBuffers(H + 2, W + 3, slots=2)
    loss = ti.field(arch.settings().real, shape=(), needs_grad=True)
    return rng, images, frames, PhotometricLoss(images, frames, CFG), loss


def render_into_slot0(frames, image):
    full = np.zeros(frames.color.shape + (3,))
    full[0, : image.shape[0], : image.shape[1]] = image
    full[1] = 0.5  # slot 1 must not take part
    frames.color.from_numpy(full)
    frames.sizes[0] = image.shape[:2]


def test_rgb_loss_value_and_gradient_match_numpy(setup):
    rng, images, frames, photometric, loss = setup
    gt = images[1]
    # a render correlated with the ground truth, as during training (SSIM far from 0 and from 1)
    x = np.clip(gt + 0.15 * rng.normal(size=gt.shape), 0, 1)
    render_into_slot0(frames, x)
    with ti.ad.Tape(loss):
        photometric.add_rgb(loss, view=1, weight=2.0)
    expected = 2.0 * rgb_loss_numpy(x, gt)
    assert loss[None] == pytest.approx(expected, rel=1e-12)
    terms = photometric.last_terms()
    assert terms["l1"] == pytest.approx(np.abs(x - gt).mean(), rel=1e-12)
    assert terms["ssim"] == pytest.approx(ssim_numpy(x, gt), rel=1e-12)
    assert 0.2 < terms["ssim"] < 0.95

    grad = frames.color.grad.to_numpy()
    assert np.all(grad[1] == 0) and np.all(grad[0, H:] == 0) and np.all(grad[0, :, W:] == 0)
    picks = [(0, 0, 0), (H - 1, W - 1, 2), (5, 0, 1), (0, 7, 2), (6, 8, 0)]
    picks += [tuple(int(rng.integers(s)) for s in (H, W, 3)) for _ in range(10)]
    for index in picks:
        fd = central_difference(lambda a: 2.0 * rgb_loss_numpy(a, gt), x, index)
        assert grad[0][index] == pytest.approx(fd, rel=1e-5, abs=1e-10), index


def test_ssim_term_gradient_alone(setup):
    """With the L1 weight at zero only the SSIM path produces gradients; checks it separately."""
    rng, images, frames, _, loss = setup
    photometric = PhotometricLoss(images, frames, LossConfig(l1_weight=0.0, dssim_weight=1.0))
    x = np.clip(images[0] + 0.1 * rng.normal(size=images[0].shape), 0, 1)
    render_into_slot0(frames, x)
    with ti.ad.Tape(loss):
        photometric.add_rgb(loss, view=0)
    assert loss[None] == pytest.approx(1.0 - ssim_numpy(x, images[0]), rel=1e-12)
    grad = frames.color.grad.to_numpy()[0]
    for index in [(0, 0, 0), (11, 3, 1), (4, 15, 2), (6, 6, 0)]:
        fd = central_difference(lambda a: 1.0 - ssim_numpy(a, images[0]), x, index)
        assert grad[index] == pytest.approx(fd, rel=1e-5, abs=1e-10), index


def test_blur_row_pass_is_the_same_one_pixel_or_one_segment_per_task(setup):
    """A GPU runs the blur's row pass one pixel per task, the CPU a segment of columns per task
    (the SSIM checks above): both give the same sums."""
    _, images, frames, photometric, _ = setup
    render_into_slot0(frames, images[0])
    height, width = images[0].shape[:2]
    full = frames.color.to_numpy()
    full[0, height:], full[0, :, width:] = 0.7, 0.7  # beyond the view: a tap reading there would show
    frames.color.from_numpy(full)
    blurred = []
    for segment in (1, CPU_SEGMENT):
        _blur_rows(frames.color, photometric.gt, 1, height, width, photometric.taps, *photometric.blurred, segment)
        blurred.append(np.stack([b.to_numpy()[:height, :width] for b in photometric.blurred]))
    assert np.abs(blurred[0]).max() > 0.1
    np.testing.assert_allclose(blurred[0], blurred[1], rtol=1e-13, atol=1e-15)


def test_identical_images_have_zero_loss_and_infinite_psnr(setup):
    _, images, frames, photometric, loss = setup
    render_into_slot0(frames, images[0])
    with ti.ad.Tape(loss):
        photometric.add_rgb(loss, view=0)
    assert abs(loss[None]) < 1e-14
    assert photometric.psnr(0) == math.inf


def test_psnr_matches_numpy_and_clamps(setup):
    rng, images, frames, photometric, _ = setup
    x = images[1] + 0.05 * rng.normal(size=images[1].shape)
    x[0, 0] = [1.7, -0.4, 0.5]  # out of range: PSNR is taken on the clamped render
    render_into_slot0(frames, x)
    mse = ((np.clip(x, 0, 1) - images[1]) ** 2).mean()
    assert photometric.psnr(1) == pytest.approx(-10 * math.log10(mse), rel=1e-12)


def test_bad_inputs_are_named(setup):
    _, images, frames, photometric, loss = setup
    with pytest.raises(ValueError, match="image 1"):
        PhotometricLoss([images[0], images[0][..., :2]], frames, CFG)
    with pytest.raises(ValueError, match="exceeds"):
        PhotometricLoss([np.zeros((H + 5, W, 3))], frames, CFG)
    frames.sizes[0] = (H - 1, W)
    with pytest.raises(ValueError, match="slot 0"):
        photometric.add_rgb(loss, view=0)
    with pytest.raises(ValueError, match="view 2"):
        photometric.psnr(2)


def test_scale_flattening_value_and_gradient():
    rng = np.random.default_rng(5)
    n = 9
    store = GaussianStore(capacity=12, sh_degree=0)
    log_scale = rng.normal(size=(n, 3)) - 2.0
    store.set_params(mean=rng.normal(size=(n, 3)), quat=np.tile([1.0, 0, 0, 0], (n, 1)), log_scale=log_scale,
                     opacity=np.zeros(n), sh=np.zeros((n, 1, 3)))
    projected = ProjectedBuffers(capacity=12, slots=2)
    radius = np.zeros((2, 12), dtype=np.int32)
    visible = np.array([1, 0, 1, 1, 0, 1, 1, 0, 1], dtype=bool)
    radius[1, :n] = np.where(visible, 3, 0)
    radius[0, :n] = 5  # another slot: must not be read
    radius[1, n:] = 4  # past the live count: must not be read
    projected.radius.from_numpy(radius)

    def twin(ls):
        return 0.5 * 100.0 * np.exp(ls[visible]).min(axis=1).mean()

    loss = ti.field(arch.settings().real, shape=(), needs_grad=True)
    flattening = ScaleFlattening(CFG)
    with ti.ad.Tape(loss):
        count = flattening.add(loss, store, projected, slot=1, weight=0.5)
    assert count == visible.sum()
    assert loss[None] == pytest.approx(twin(log_scale), rel=1e-12)
    grad = store.params["log_scale"].grad.to_numpy()[:n]
    for i in range(n):
        for a in range(3):
            fd = central_difference(twin, log_scale, (i, a))
            assert grad[i, a] == pytest.approx(fd, rel=1e-6, abs=1e-12), (i, a)
    assert np.count_nonzero(grad) == visible.sum()  # one (the smallest) axis per visible Gaussian

    radius[1] = 0
    projected.radius.from_numpy(radius)
    with ti.ad.Tape(loss):
        assert flattening.add(loss, store, projected, slot=1) == 0
    assert loss[None] == 0.0
