"""The colour loss L_rgb = 0.8 L1 + 0.2 (1 - SSIM), differentiated inside ``ti.ad.Tape``.

``PhotometricLoss.add`` adds its weighted term to a caller-owned 0-D loss field (``needs_grad=True``)
and is meant to run inside the training step's ``ti.ad.Tape(loss)``, whose backward then writes the
gradient into ``FrameBuffers.color.grad`` of slot 0 (the view rendered with gradients), whence the
renderer's backward takes it.

SSIM is 3DGS's: an 11x11 Gaussian window (sigma 1.5) applied with zero padding, C1 = 0.01^2,
C2 = 0.03^2, averaged over pixels and channels. The window is separable and applied as a row pass
and a column pass. The ground truth's own moments (mu_y and var_y = G * y^2 - mu_y^2) do not change
during a run: they are computed once per view when the loss is built, so that each iteration blurs
three quantities of the render (x, x^2, xy) instead of five. Both the SSIM map and the
L1-and-average term have hand-written backwards (``ti.ad.grad_replaced``), each pixel's gradient
one plain store. For the SSIM map Taichi's adjoint of a blur scatters every tap with an atomic add
and ran 20x slower than the forward, while the adjoint of a correlation with a symmetric window is
the same correlation, a gather:

    dL/dx = G * (g dS/dmu_x) + 2 x G * (g dS/dSxx) + y G * (g dS/dSxy),   g = dL/dS per pixel,

with mu_x = G * x, Sxx = G * x^2, Sxy = G * xy (* = correlation, zero padding). The Tape clears
all gradients when it starts, so every ``.grad`` starts at zero.
"""

import math

import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.config import LossConfig
from dpgs_ti.losses.l1 import l1_gradient


def gaussian_window(size: int, sigma: float) -> np.ndarray:
    """The normalised 1-D Gaussian taps (size,) centred on size // 2 (3DGS ``gaussian``)."""
    x = np.arange(size, dtype=np.float64) - size // 2
    w = np.exp(-(x**2) / (2.0 * sigma**2))
    return w / w.sum()


@ti.func
def _zero3():
    return ti.Vector([0.0, 0.0, 0.0])


# On the CPU the row pass of the blur works on segments of CPU_SEGMENT columns of one row, a real
# loop over the columns that LLVM's loop vectoriser packs, and checks its taps against the image's
# edges only in the segments that reach one, so that the other segments' loop has no branch:
# 1.3-1.9x faster than one pixel per thread (docs/benchmark/speed/README.md, session 14). A GPU
# keeps one pixel per thread (segments of 1), which neighbouring threads read coalesced. The other
# three SSIM kernels gained nothing or lost in the segment form and keep one pixel per thread.
CPU_SEGMENT = 16


@ti.func
def _blur_row_pixel(color, gt, view, r, c, width, taps: ti.template(), checked: ti.template()):
    """Row taps of x, x^2, xy at (r, c); ``checked``: skip the taps outside the row."""
    sx, sxx, sxy = _zero3(), _zero3(), _zero3()
    for k in ti.static(range(taps.shape[0])):
        cc = c + k - taps.shape[0] // 2
        inside = True
        if ti.static(checked):
            inside = 0 <= cc < width  # zero padding, as conv2d(padding=size // 2)
        if inside:
            w = taps[k]
            x = color[0, r, cc]
            sx += w * x
            sxx += w * x * x
            sxy += w * x * gt[view, r, cc]
    return sx, sxx, sxy


@ti.kernel
def _blur_rows(
    color: ti.template(), gt: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32, taps: ti.template(),
    bx: ti.template(), bxx: ti.template(), bxy: ti.template(), segment: ti.template(),
):
    """Row pass over x, x^2, xy (x = render of slot 0, y = ground truth of ``view``), one task per
    ``segment`` columns of a row."""
    half = taps.shape[0] // 2
    for r, s in ti.ndrange(height, (width + segment - 1) // segment):
        c0 = s * segment
        c1 = ti.min(c0 + segment, width)
        if c0 >= half and c1 + half <= width:
            for c in range(c0, c1):
                bx[r, c], bxx[r, c], bxy[r, c] = _blur_row_pixel(color, gt, view, r, c, width, taps, False)
        else:
            for c in range(c0, c1):
                bx[r, c], bxx[r, c], bxy[r, c] = _blur_row_pixel(color, gt, view, r, c, width, taps, True)


@ti.kernel
def _target_moments(gt: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32, taps: ti.template(),
                    by: ti.template(), byy: ti.template(), mu_y: ti.template(), var_y: ti.template()):
    """mu_y = G * y and var_y = G * y^2 - mu_y^2 of the ground truth of ``view`` into
    mu_y[view], var_y[view], by the same row and column passes as the render's (once per view)."""
    for r, c in ti.ndrange(height, width):
        sy, syy = _zero3(), _zero3()
        for k in ti.static(range(taps.shape[0])):
            cc = c + k - taps.shape[0] // 2
            if 0 <= cc < width:
                y = gt[view, r, cc]
                sy += taps[k] * y
                syy += taps[k] * y * y
        by[r, c], byy[r, c] = sy, syy
    for r, c in ti.ndrange(height, width):
        my, myy = _zero3(), _zero3()
        for k in ti.static(range(taps.shape[0])):
            rr = r + k - taps.shape[0] // 2
            if 0 <= rr < height:
                my += taps[k] * by[rr, c]
                myy += taps[k] * byy[rr, c]
        mu_y[view, r, c], var_y[view, r, c] = my, myy - my * my


@ti.kernel
def _ssim_columns(
    view: ti.i32, height: ti.i32, width: ti.i32, taps: ti.template(), bx: ti.template(), bxx: ti.template(),
    bxy: ti.template(), mu_y: ti.template(), var_y: ti.template(), c1: float, c2: float, ssim: ti.template(),
    d_mu: ti.template(), d_sxx: ti.template(), d_sxy: ti.template(),
):
    """Column pass, then per pixel the SSIM summed over channels and, per channel, its partial
    derivatives with respect to mu_x, Sxx = G * x^2 and Sxy = G * xy."""
    for r, c in ti.ndrange(height, width):
        mx, mxx, mxy = _zero3(), _zero3(), _zero3()
        for k in ti.static(range(taps.shape[0])):
            rr = r + k - taps.shape[0] // 2
            if 0 <= rr < height:
                w = taps[k]
                mx += w * bx[rr, c]
                mxx += w * bxx[rr, c]
                mxy += w * bxy[rr, c]
        my = mu_y[view, r, c]
        a1 = 2.0 * mx * my + c1
        a2 = 2.0 * (mxy - mx * my) + c2
        b1 = mx * mx + my * my + c1
        b2 = (mxx - mx * mx) + var_y[view, r, c] + c2
        s = a1 * a2 / (b1 * b2)
        ssim[r, c] = s.sum()
        # quotient rule on a1 a2 / (b1 b2); var_x = Sxx - mu_x^2 and cov = Sxy - mu_x mu_y
        d_mu[r, c] = (2.0 * my * a2 - 2.0 * my * a1 - s * (2.0 * mx * b2 - 2.0 * mx * b1)) / (b1 * b2)
        d_sxx[r, c] = -s / b2
        d_sxy[r, c] = 2.0 * a1 / (b1 * b2)


@ti.kernel
def _ssim_backward_rows(
    height: ti.i32, width: ti.i32, taps: ti.template(), ssim: ti.template(), d_mu: ti.template(),
    d_sxx: ti.template(), d_sxy: ti.template(), g_mu: ti.template(), g_sxx: ti.template(), g_sxy: ti.template(),
):
    """Row pass of the gather: G_rows * (dL/dS dS/d(mu_x, Sxx, Sxy))."""
    for r, c in ti.ndrange(height, width):
        a, b, e = _zero3(), _zero3(), _zero3()
        for k in ti.static(range(taps.shape[0])):
            cc = c + k - taps.shape[0] // 2
            if 0 <= cc < width:
                wg = taps[k] * ssim.grad[r, cc]
                a += wg * d_mu[r, cc]
                b += wg * d_sxx[r, cc]
                e += wg * d_sxy[r, cc]
        g_mu[r, c], g_sxx[r, c], g_sxy[r, c] = a, b, e


@ti.kernel
def _ssim_backward_columns(
    color: ti.template(), gt: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32, taps: ti.template(),
    g_mu: ti.template(), g_sxx: ti.template(), g_sxy: ti.template(),
):
    """Column pass of the gather, then dL/dx = A + 2 x B + y C into the colour gradient (a plain
    store: each pixel owns its element, and Taichi's ``+=`` on a field is an atomic add, 17.1
    against 14.2 ms at 800x600, docs/benchmark/speed/README.md, session 17)."""
    for r, c in ti.ndrange(height, width):
        a, b, e = _zero3(), _zero3(), _zero3()
        for k in ti.static(range(taps.shape[0])):
            rr = r + k - taps.shape[0] // 2
            if 0 <= rr < height:
                w = taps[k]
                a += w * g_mu[rr, c]
                b += w * g_sxx[rr, c]
                e += w * g_sxy[rr, c]
        color.grad[0, r, c] = color.grad[0, r, c] + a + 2.0 * color[0, r, c] * b + gt[view, r, c] * e


@ti.kernel
def _add_rgb(
    color: ti.template(), gt: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32, ssim: ti.template(),
    l1_weight: float, dssim_weight: float, inv_n: float, loss: ti.template(),
):
    """loss += l1_weight * mean |x - y| + dssim_weight * (1 - mean SSIM), inv_n = 1 / (3 H W)."""
    for r, c in ti.ndrange(height, width):
        l1 = ti.abs(color[0, r, c] - gt[view, r, c]).sum()
        loss[None] += inv_n * (l1_weight * l1 + dssim_weight * (3.0 - ssim[r, c]))


@ti.kernel
def _add_rgb_backward(
    color: ti.template(), gt: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32, ssim: ti.template(),
    l1_weight: float, dssim_weight: float, inv_n: float, loss: ti.template(),
):
    """The reverse of _add_rgb, one plain store per pixel and gradient (each pixel owns its
    elements). Taichi's adjoint added with atomics and took the sign through ti.math.sign: 13.9
    against 2.8 ms at 800x600 (docs/benchmark/speed/README.md, session 17)."""
    g = loss.grad[None] * inv_n
    for r, c in ti.ndrange(height, width):
        color.grad[0, r, c] = color.grad[0, r, c] + l1_gradient(color[0, r, c] - gt[view, r, c], g * l1_weight)
        ssim.grad[r, c] = ssim.grad[r, c] - g * dssim_weight


_add_rgb_term = arch.with_reverse(_add_rgb, _add_rgb_backward)


# Reporting kernels are separate from the differentiated ones: the adjoint of a kernel replays its
# forward statements, so an accumulation into a field without gradient would be counted twice.
# They sum each image row into a local first: an atomic add per pixel into an element of ``sums``
# (Taichi makes a reduction thread-local for 0-D fields only) took 14 ms at 800x600 on the 2-core
# CPU against 0.9 ms row by row (Taichi's kernel profiler, one process after the other).
@ti.kernel
def _rgb_terms(color: ti.template(), gt: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32,
               ssim: ti.template(), inv_n: float, sums: ti.template()):
    for r in range(height):
        l1, s = 0.0, 0.0
        for c in range(width):
            l1 += ti.abs(color[0, r, c] - gt[view, r, c]).sum()
            s += ssim[r, c]
        sums[0] += inv_n * l1
        sums[1] += inv_n * s


@ti.kernel
def _squared_error_sum(color: ti.template(), gt: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32,
                       sums: ti.template()):
    for r in range(height):
        row = 0.0
        for c in range(width):
            d = ti.math.clamp(color[0, r, c], 0.0, 1.0) - gt[view, r, c]
            row += (d * d).sum()
        sums[2] += row


@ti.kernel
def _zero(sums: ti.template()):
    for k in range(sums.shape[0]):
        sums[k] = 0.0


class PhotometricLoss:
    """L_rgb and PSNR of ``frames`` slot 0 against the ground truth of one training view.

    images: list of (H, W, 3) arrays in [0, 1], one per training view, at the training
    resolution (fixed for the run; copied once into a (n_views, H, W) Vector(3) field ``gt``).
    frames: the FrameBuffers the renderer writes; each image must fit its capacity.
    """

    def __init__(self, images, frames, cfg: LossConfig):
        real = arch.settings().real
        if len(images) == 0:
            raise ValueError("PhotometricLoss needs at least one ground-truth image")
        self.sizes = []
        for k, image in enumerate(images):
            image = np.asarray(image)
            if image.ndim != 3 or image.shape[2] != 3:
                raise ValueError(f"ground-truth image {k} has shape {image.shape}, expected (H, W, 3)")
            if not frames.fits(image.shape[0], image.shape[1]):
                raise ValueError(f"ground-truth image {k} ({image.shape[0]}x{image.shape[1]}) exceeds the "
                                 f"frame buffers ({frames.height}x{frames.width})")
            if not np.all(np.isfinite(image)):
                raise ValueError(f"ground-truth image {k} contains NaN or inf")
            self.sizes.append(image.shape[:2])
        self.cfg, self.frames = cfg, frames
        height, width = frames.height, frames.width
        gt = np.zeros((len(images), height, width, 3), dtype=arch.settings().np_real)
        for k, image in enumerate(images):
            gt[k, : image.shape[0], : image.shape[1]] = image
        self.gt = ti.Vector.field(3, real, shape=gt.shape[:3])
        self.gt.from_numpy(gt)
        self.taps = ti.field(real, shape=cfg.ssim_window)
        self.taps.from_numpy(gaussian_window(cfg.ssim_window, cfg.ssim_sigma).astype(gt.dtype))

        def image_fields(count):
            return [ti.Vector.field(3, real, shape=(height, width)) for _ in range(count)]

        self.blurred = image_fields(3)  # row pass of x, x^2, xy
        # the ground truth's mu_y and var_y per view, computed once (2 x 12 bytes per pixel and view in float32)
        self.mu_y, self.var_y = (ti.Vector.field(3, real, shape=gt.shape[:3]) for _ in range(2))
        for k, (h, w) in enumerate(self.sizes):
            _target_moments(self.gt, k, h, w, self.taps, self.blurred[0], self.blurred[1], self.mu_y, self.var_y)
        self.ssim_partials = image_fields(3)  # dS/dmu_x, dS/dSxx, dS/dSxy per channel
        self.gathered = image_fields(3)  # row pass of the backward gather
        self.ssim = ti.field(real, shape=(height, width), needs_grad=True)  # SSIM summed over channels

        segment = CPU_SEGMENT if arch.settings().arch == "cpu" else 1

        @ti.ad.grad_replaced
        def ssim_map(view, height, width):
            _blur_rows(self.frames.color, self.gt, view, height, width, self.taps, *self.blurred, segment)
            _ssim_columns(view, height, width, self.taps, *self.blurred, self.mu_y, self.var_y, cfg.ssim_c1,
                          cfg.ssim_c2, self.ssim, *self.ssim_partials)

        @ti.ad.grad_for(ssim_map)
        def ssim_map_grad(view, height, width):
            _ssim_backward_rows(height, width, self.taps, self.ssim, *self.ssim_partials, *self.gathered)
            _ssim_backward_columns(self.frames.color, self.gt, view, height, width, self.taps, *self.gathered)

        self._ssim_map = ssim_map
        self.sums = ti.field(real, shape=3)  # mean L1, mean SSIM, sum of squared errors (no grad)
        self._last_view = None

    def _view_size(self, view: int):
        if not 0 <= view < len(self.sizes):
            raise ValueError(f"view {view} is not a training view (0..{len(self.sizes) - 1})")
        if tuple(self.frames.sizes[0]) != tuple(self.sizes[view]):
            raise ValueError(f"slot 0 holds a {self.frames.sizes[0]} render but view {view} is {self.sizes[view]}")
        return self.sizes[view]

    def add_rgb(self, loss, view: int, weight: float = 1.0):
        """loss += weight * (0.8 L1 + 0.2 (1 - SSIM)) of slot 0 against view ``view``. At most one
        call per Tape: the SSIM intermediates of a second call would replace the first's."""
        height, width = self._view_size(view)
        self._last_view = view
        self._ssim_map(view, height, width)
        _add_rgb_term(self.frames.color, self.gt, view, height, width, self.ssim,
                      weight * self.cfg.l1_weight, weight * self.cfg.dssim_weight, 1.0 / (3.0 * height * width),
                      loss)

    def last_terms(self) -> dict:
        """{"l1": mean |x - y|, "ssim": mean SSIM} (floats) of the last ``add_rgb``'s view and the
        render still in slot 0. No gradient; call it outside the Tape, before the next render."""
        if self._last_view is None:
            raise RuntimeError("last_terms() before any add_rgb()")
        height, width = self._view_size(self._last_view)
        _zero(self.sums)
        _rgb_terms(self.frames.color, self.gt, self._last_view, height, width, self.ssim,
                   1.0 / (3.0 * height * width), self.sums)
        l1, ssim, _ = self.sums.to_numpy()
        return {"l1": float(l1), "ssim": float(ssim)}

    def psnr(self, view: int) -> float:
        """PSNR in dB of slot 0 (clamped to [0, 1]) against view ``view``: 10 log10(1 / MSE),
        MSE over pixels and channels. No gradient; not for use inside a Tape."""
        height, width = self._view_size(view)
        _zero(self.sums)
        _squared_error_sum(self.frames.color, self.gt, view, height, width, self.sums)
        mse = float(self.sums[2]) / (3.0 * height * width)
        return math.inf if mse == 0.0 else -10.0 * math.log10(mse)
