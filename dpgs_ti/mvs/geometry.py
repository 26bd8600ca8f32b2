"""Two-view geometry building blocks shared by the confidence map, propagation, L_ds, PatchMatch
stereo and PGSR's multi-view losses: Taichi functions on the project's conventions
(``dpgs_ti.camera``), and the numpy helpers that turn ``Camera`` objects into kernel arguments.

Image fields are indexed ``[slot_or_view, row, column]`` = ``[s, y, x]``; pixel (x, y) has its
centre at image coordinates (x, y); rays are the z = 1 rays K^-1 (x, y, 1) of the z-depth
convention, so a pixel at depth D lies at D * ray.
"""

import numpy as np
import taichi as ti
import taichi.math as tm

from dpgs_ti.camera import Camera


# -- host side: cameras to kernel arguments -------------------------------------------------------


def mat3(a) -> ti.Matrix:
    return ti.Matrix(np.asarray(a, dtype=np.float64).reshape(3, 3).tolist())


def vec3(a) -> ti.Matrix:
    return ti.Vector(np.asarray(a, dtype=np.float64).reshape(3).tolist())


def relative_pose(ref: Camera, src: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) mapping reference-camera points to source-camera points: X_s = R X_r + t."""
    R = src.R @ ref.R.T
    return R, src.t - R @ ref.t


class PairArgs:
    """The kernel arguments of a (reference, source) camera pair, built once per pair."""

    def __init__(self, ref: Camera, src: Camera):
        R_rs, t_rs = relative_pose(ref, src)
        R_sr, t_sr = relative_pose(src, ref)
        self.K_r, self.K_r_inv = mat3(ref.K), mat3(np.linalg.inv(ref.K))
        self.K_s = mat3(src.K)
        self.R_rs, self.t_rs = mat3(R_rs), vec3(t_rs)
        self.R_sr, self.t_sr = mat3(R_sr), vec3(t_sr)
        self.ref_size, self.src_size = (ref.height, ref.width), (src.height, src.width)

    def cameras(self) -> tuple:
        """The pair in the order of every two-view kernel's parameters: K_r, K_r_inv, K_s, R_rs, t_rs,
        R_sr, t_sr, ref_h, ref_w, src_h, src_w (one place, so that no call site can swap two)."""
        return (self.K_r, self.K_r_inv, self.K_s, self.R_rs, self.t_rs, self.R_sr, self.t_sr, *self.ref_size,
                *self.src_size)


# -- Taichi functions -----------------------------------------------------------------------------


@ti.func
def pixel_ray(K_inv: tm.mat3, x, y) -> tm.vec3:
    """The z = 1 camera-frame ray through image point (x, y), K_inv = K^-1 of a camera without
    skew (``Camera`` refuses skew), written out so that reverse-mode kernels carry no matrix
    product of constants."""
    return tm.vec3(K_inv[0, 0] * x + K_inv[0, 2], K_inv[1, 1] * y + K_inv[1, 2], 1.0)


@ti.func
def project(K: tm.mat3, X: tm.vec3) -> tm.vec2:
    """Image coordinates of camera-frame point X (X.z > 0 is the caller's check)."""
    h = K @ X
    return tm.vec2(h[0] / h[2], h[1] / h[2])


@ti.func
def inside(p: tm.vec2, height: ti.i32, width: ti.i32) -> bool:
    """Whether bilinear sampling at p reads only pixels of a height x width image."""
    return (p[0] >= 0.0) & (p[0] <= width - 1.0) & (p[1] >= 0.0) & (p[1] <= height - 1.0)


@ti.func
def _bilinear_cell(p: tm.vec2, height: ti.i32, width: ti.i32):
    """(x0, y0, fx, fy): the top-left pixel of the cell that bilinear sampling at p interpolates
    in (clamped so that the cell lies in the image) and p's offsets from it."""
    x0 = ti.max(ti.min(ti.cast(ti.floor(p[0]), ti.i32), width - 2), 0)
    y0 = ti.max(ti.min(ti.cast(ti.floor(p[1]), ti.i32), height - 2), 0)
    return x0, y0, p[0] - x0, p[1] - y0


@ti.func
def bilinear(image: ti.template(), s: ti.i32, p: tm.vec2, height: ti.i32, width: ti.i32):
    """Bilinear sample of scalar field image[s, :height, :width] at image coordinates p (inside)."""
    x0, y0, fx, fy = _bilinear_cell(p, height, width)
    top = (1.0 - fx) * image[s, y0, x0] + fx * image[s, y0, x0 + 1]
    bottom = (1.0 - fx) * image[s, y0 + 1, x0] + fx * image[s, y0 + 1, x0 + 1]
    return (1.0 - fy) * top + fy * bottom


@ti.func
def plane_homography(K_s: tm.mat3, R_rs: tm.mat3, t_rs: tm.vec3, plane: tm.vec3, K_r_inv: tm.mat3) -> tm.mat3:
    """H = K_s (R_rs - t_rs q^T) K_r^-1: reference pixels to source pixels for the plane q . X = -1
    (reference camera frame; a plane n . X = -d has q = n / d)."""
    return K_s @ (R_rs - t_rs.outer_product(plane)) @ K_r_inv


@ti.func
def apply_homography(H: tm.mat3, x, y) -> tm.vec3:
    """H (x, y, 1): the source point in homogeneous coordinates (third entry > 0 when in front)."""
    return H @ tm.vec3(x, y, 1.0)


@ti.func
def signed_ncc(sum_r, sum_s, sum_rr, sum_ss, sum_rs, n, eps):
    """Signed normalised cross-correlation of two n-sample patches from their sums, in [-1, 1]."""
    cross = sum_rs - sum_r * sum_s / n
    var_r = sum_rr - sum_r * sum_r / n
    var_s = sum_ss - sum_s * sum_s / n
    return cross / ti.sqrt(ti.max(var_r, 0.0) * ti.max(var_s, 0.0) + eps)


@ti.func
def bilinear_with_gradient(image: ti.template(), s: ti.i32, p: tm.vec2, height: ti.i32, width: ti.i32) -> tm.vec3:
    """(value, d/dx, d/dy) of ``bilinear(image, s, p, height, width)``; the derivative is that
    inside the cell ``bilinear`` interpolates in (on a cell border, that cell's one-sided one)."""
    x0, y0, fx, fy = _bilinear_cell(p, height, width)
    i00, i01 = image[s, y0, x0], image[s, y0, x0 + 1]
    i10, i11 = image[s, y0 + 1, x0], image[s, y0 + 1, x0 + 1]
    top = (1.0 - fx) * i00 + fx * i01
    bottom = (1.0 - fx) * i10 + fx * i11
    return tm.vec3((1.0 - fy) * top + fy * bottom, (1.0 - fy) * (i01 - i00) + fy * (i11 - i10), bottom - top)


@ti.func
def reprojection_error(depth: ti.template(), rs: ti.i32, ss: ti.i32, x: ti.i32, y: ti.i32,
                       K_r: tm.mat3, K_r_inv: tm.mat3, K_s: tm.mat3, R_rs: tm.mat3,
                       t_rs: tm.vec3, R_sr: tm.mat3, t_sr: tm.vec3,
                       src_h: ti.i32, src_w: ti.i32, min_z: float):
    """Forward-backward reprojection error |p - p'| (pixels) of reference pixel p = (x, y):
    p goes through its depth depth[rs, y, x] into the source camera, picks up the bilinearly
    sampled source depth depth[ss] there, moves along the source ray to it and projects back to
    p' [method §2.5]. -1 when invalid: a depth <= min_z (a point behind or at a camera) or a
    projection outside the source image."""
    error = -1.0
    d = depth[rs, y, x]
    if d > min_z:
        X_s = R_rs @ (d * pixel_ray(K_r_inv, x, y)) + t_rs
        if X_s[2] > min_z:
            p_s = project(K_s, X_s)
            if inside(p_s, src_h, src_w):
                z_s = bilinear(depth, ss, p_s, src_h, src_w)
                if z_s > min_z:
                    X_r = R_sr @ (X_s * (z_s / X_s[2])) + t_sr
                    if X_r[2] > min_z:
                        error = (project(K_r, X_r) - tm.vec2(x, y)).norm()
    return error


@ti.func
def _warp_inside(H: tm.mat3, x, y, src_h: ti.i32, src_w: ti.i32) -> bool:
    h = apply_homography(H, x, y)
    return h[2] > 0.0 and inside(tm.vec2(h[0], h[1]) / h[2], src_h, src_w)


@ti.func
def patch_inside(H: tm.mat3, x: ti.i32, y: ti.i32, ref_h: ti.i32, ref_w: ti.i32, src_h: ti.i32, src_w: ti.i32,
                 radius: ti.template()) -> bool:
    """Whether the (2 radius + 1)^2 patch around reference pixel (x, y) lies in the reference image
    and its homography warp in front of the source camera and inside the source image.

    Only the 4 corners are tested: the homogeneous scale is affine in (x, y), so it is positive
    over the patch when it is at the corners, and then the warp maps the square into the convex
    hull of the warped corners, inside the (convex) image when they are."""
    lo_x, hi_x, lo_y, hi_y = x - radius, x + radius, y - radius, y + radius
    return lo_x >= 0 and hi_x < ref_w and lo_y >= 0 and hi_y < ref_h \
        and _warp_inside(H, lo_x, lo_y, src_h, src_w) and _warp_inside(H, hi_x, lo_y, src_h, src_w) \
        and _warp_inside(H, lo_x, hi_y, src_h, src_w) and _warp_inside(H, hi_x, hi_y, src_h, src_w)


@ti.func
def patch_sums(grey: ti.template(), rv: ti.i32, sv: ti.i32, x: ti.i32, y: ti.i32, H: tm.mat3,
               src_h: ti.i32, src_w: ti.i32, radius: ti.template()):
    """(sum r, sum s, sum r^2, sum s^2, sum r s) over the (2 radius + 1)^2 patch around reference
    pixel (x, y) (a ``patch_inside`` patch), r = grey[rv] - grey[rv, y, x] and s = the bilinear
    sample of grey[sv] at the warped pixel minus that at the warped centre: sums of values
    relative to the patch centres, since variances are shift-invariant and in float32 raw sums
    would cancel to noise on a flat (textureless) patch. ``radius`` is a compile-time constant (a
    ``ti.template()`` argument of every kernel that reaches here): the unrolled 7x7 loops made the
    confidence pass 1.5x faster on the CPU (docs/benchmark/speed/README.md, session 13)."""
    centre = apply_homography(H, x, y)
    r_c = grey[rv, y, x]
    s_c = bilinear(grey, sv, tm.vec2(centre[0], centre[1]) / centre[2], src_h, src_w)
    sums = ti.Vector([0.0, 0.0, 0.0, 0.0, 0.0])
    step_x = tm.vec3(H[0, 0], H[1, 0], H[2, 0])  # the warp is linear in homogeneous coordinates
    step_y = tm.vec3(H[0, 1], H[1, 1], H[2, 1])
    row_start = apply_homography(H, x - radius, y - radius)
    for dy in ti.static(range(-radius, radius + 1)):
        h = row_start
        for dx in ti.static(range(-radius, radius + 1)):
            r = grey[rv, y + dy, x + dx] - r_c
            s = bilinear(grey, sv, tm.vec2(h[0], h[1]) / h[2], src_h, src_w) - s_c
            sums += ti.Vector([r, s, r * r, s * s, r * s])
            h += step_x
        row_start += step_y
    return sums


@ti.func
def patch_ncc(grey: ti.template(), rv: ti.i32, sv: ti.i32, x: ti.i32, y: ti.i32, H: tm.mat3,
              ref_h: ti.i32, ref_w: ti.i32, src_h: ti.i32, src_w: ti.i32, radius: ti.template(), eps: float):
    """Signed NCC of the (2 radius + 1)^2 grey patch around reference pixel (x, y) (view rv)
    against its homography warp into view sv; -2 when the patch fails ``patch_inside``."""
    ncc = -2.0
    if patch_inside(H, x, y, ref_h, ref_w, src_h, src_w, radius):
        s = patch_sums(grey, rv, sv, x, y, H, src_h, src_w, radius)
        ncc = signed_ncc(s[0], s[1], s[2], s[3], s[4], (2 * radius + 1) ** 2, eps)
    return ncc
