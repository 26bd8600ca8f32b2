"""PGSR's multi-view losses L_geo and L_ncc, used directly as losses: the benchmark's PGSR-style
baseline ([method §2.5, §2.6]; issue 7). DP-GS computes the same two quantities as a confidence
with no gradient (``ConfidenceMap``) and supervises through propagation (L_dp) instead.

For the reference slot r and one source slot s of ``FrameBuffers`` (s rendered beforehand):

* L_geo = mean over the valid pixels of w * e, e = |p - p'| the forward-backward reprojection
  error (pixels) through the reference depth D_r and the bilinearly sampled source depth D_s,
  valid where e < 1 px, w = exp(-e) detached [method §2.5]. Gradient into ``frame.depth.grad``
  of slot r.
* L_ncc = mean over the valid pixels of w * cost, cost = clamp(1 - NCC^2, 0, 2) of the 7x7 grey
  patch around p against the source grey image sampled through the homography of the reference
  plane (rendered normal N, distance Dist: q = N / Dist), among the L_geo-valid pixels, valid where
  cost < 0.9 [method §2.6]. Gradient into ``frame.normal.grad`` and ``frame.dist.grad`` of slot r
  only (the grey values, the sampling pixels and the poses carry none, as in PGSR).

Differences from PGSR, by design:
* Named deviations, off by default (settings): e counted in reference pixels
  (ConfidenceConfig.error_unit_px, the resolution rule); both losses only where the reference's
  alpha exceeds GeometryLossConfig.pgsr_min_alpha (the unbiased depth's gradients grow as 1/alpha
  at faint pixels).
* The neighbour is rendered with the tape paused (the training loop's convention), so D_s is a
  constant here: PGSR also sends L_geo's gradient to D_s. (Taichi's adjoint of the bilinear
  sample writes that gradient into ``frame.depth.grad`` of slot s, which nothing reads.)
* Every valid pixel enters L_ncc: PGSR draws at most 102,400 of them at random; at our
  resolutions (120k pixels at 400x300) the full mean is the expectation of PGSR's subsample mean.
* A patch that leaves the reference or the source image, or whose warp passes behind the source
  camera, is not valid (PGSR's grid_sample reads zeros there); the grey images are at the training
  resolution (PGSR's ncc_scale 0.5 would read them at twice that).

Differentiation. ``prepare`` is one pass with no gradient of its own (under ``ti.ad.grad_replaced``):
it stores e, the validity, the per-pixel cost and its patch sums. L_geo is then a Taichi-
differentiated kernel (one top-level loop, no inner loop; it differentiates only the pixels whose
stored e is > 0, where the reprojection's validity tests pass exactly as they did in ``prepare``).
L_ncc sums the stored cost map with a Taichi-differentiated kernel, which gives dL/dcost per pixel;
``prepare``'s hand-written backward turns that into dL/dN and dL/dDist. By hand because the patch
loops are shared with the confidence map and PatchMatch (``geometry.patch_sums``), and Taichi
1.7.4's reverse mode of a kernel around ``geometry.patch_ncc`` failed to compile when those loops
had a runtime radius (an LLVM verifier assertion; tried; they unroll for the configured radius now,
not tried again). The derivative is short: with the patch sums,
cc = cross^2 / (var_r var_s + eps) and

    d cc / d s_k = 2 cross (r_k - mean r) / V - 2 cross^2 var_r (s_k - mean s) / V^2,
    d s_k / d q = -(grad S(u_k) . d u_k / d h) (K_s t_rs) (K_r^-1 p_k)^T,   q = N / Dist,

h = H p_k the homogeneous warp of patch pixel p_k and u_k = h_xy / h_z.
"""

from typing import NamedTuple

import taichi as ti

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import ConfidenceConfig, GeometryLossConfig
from dpgs_ti.mvs.geometry import (PairArgs, apply_homography, bilinear, bilinear_with_gradient, patch_inside,
                                  patch_sums, pixel_ray, plane_homography, reprojection_error, signed_ncc)
from dpgs_ti.mvs.view_priors import ViewPriors, check_view

GEO, NCC = 0, 1  # entries of the valid-pixel counter


class _Pair(NamedTuple):
    """The inputs of one ``prepare``: what its backward and the add_* kernels read again."""

    frame: object  # FrameBuffers
    priors: ViewPriors
    args: PairArgs
    ref: Camera
    src: Camera
    ref_view: int
    src_view: int
    ref_slot: int
    src_slot: int


@ti.kernel
def _prepare(depth: ti.template(), normal: ti.template(), dist: ti.template(), grey: ti.template(),
             rs: ti.i32, ss: ti.i32, rv: ti.i32, sv: ti.i32,
             K_r: ti.math.mat3, K_r_inv: ti.math.mat3, K_s: ti.math.mat3, R_rs: ti.math.mat3,
             t_rs: ti.math.vec3, R_sr: ti.math.mat3, t_sr: ti.math.vec3,
             ref_h: ti.i32, ref_w: ti.i32, src_h: ti.i32, src_w: ti.i32, min_z: float, radius: ti.template(),
             eps: float, max_error: float, error_unit: float, alpha: ti.template(), min_alpha: float,
             max_cost: float, error: ti.template(), cost: ti.template(),
             ncc_valid: ti.template(), sums: ti.template(), count: ti.template()):
    for y, x in ti.ndrange(ref_h, ref_w):
        e = reprojection_error(depth, rs, ss, x, y, K_r, K_r_inv, K_s, R_rs, t_rs, R_sr, t_sr, src_h, src_w,
                               min_z) / error_unit
        c = 2.0
        valid = 0
        if e >= 0.0 and e < max_error and alpha[rs, y, x] > min_alpha:
            count[GEO] += 1
            plane_d = dist[rs, y, x]
            if plane_d > 0.0:
                H = plane_homography(K_s, R_rs, t_rs, normal[rs, y, x] / plane_d, K_r_inv)
                if patch_inside(H, x, y, ref_h, ref_w, src_h, src_w, radius):  # = geometry.patch_ncc, sums kept
                    s = patch_sums(grey, rv, sv, x, y, H, src_h, src_w, radius)
                    ncc = signed_ncc(s[0], s[1], s[2], s[3], s[4], (2 * radius + 1) ** 2, eps)
                    c = ti.min(ti.max(1.0 - ncc * ncc, 0.0), 2.0)
                    if c < max_cost:
                        valid = 1
                        count[NCC] += 1
                        sums[y, x] = s
        else:
            e = -1.0
        error[y, x] = e
        cost[y, x] = c
        ncc_valid[y, x] = valid


@ti.kernel
def _geo_loss(depth: ti.template(), rs: ti.i32, ss: ti.i32,
              K_r: ti.math.mat3, K_r_inv: ti.math.mat3, K_s: ti.math.mat3, R_rs: ti.math.mat3,
              t_rs: ti.math.vec3, R_sr: ti.math.mat3, t_sr: ti.math.vec3,
              ref_h: ti.i32, ref_w: ti.i32, src_h: ti.i32, src_w: ti.i32, min_z: float, error_unit: float,
              error: ti.template(), count: ti.template(), weight: float, loss: ti.template()):
    for y, x in ti.ndrange(ref_h, ref_w):
        e0 = error[y, x]  # prepare's e: the detached weight exp(-e0) and the validity (a valid
        if e0 > 0.0:  # pixel with e = 0 adds 0, and |p - p'| has no derivative there)
            e = reprojection_error(depth, rs, ss, x, y, K_r, K_r_inv, K_s, R_rs, t_rs, R_sr, t_sr, src_h, src_w,
                                   min_z) / error_unit
            loss[None] += weight * ti.exp(-e0) * e / count[GEO]


@ti.kernel
def _ncc_loss(error: ti.template(), cost: ti.template(), ncc_valid: ti.template(), count: ti.template(),
              ref_h: ti.i32, ref_w: ti.i32, weight: float, loss: ti.template()):
    for y, x in ti.ndrange(ref_h, ref_w):
        if ncc_valid[y, x] != 0:
            loss[None] += weight * ti.exp(-error[y, x]) * cost[y, x] / count[NCC]


@ti.kernel
def _ncc_backward(normal: ti.template(), dist: ti.template(), grey: ti.template(), rs: ti.i32, rv: ti.i32,
                  sv: ti.i32, K_r: ti.math.mat3, K_r_inv: ti.math.mat3, K_s: ti.math.mat3, R_rs: ti.math.mat3,
                  t_rs: ti.math.vec3, R_sr: ti.math.mat3, t_sr: ti.math.vec3,
                  ref_h: ti.i32, ref_w: ti.i32, src_h: ti.i32, src_w: ti.i32, radius: ti.template(), eps: float,
                  cost: ti.template(), ncc_valid: ti.template(), sums: ti.template()):
    """dL/dcost (cost.grad) -> dL/dN, dL/dDist of slot rs at the L_ncc-valid pixels (patch sums
    from ``_prepare``). It takes the whole of ``PairArgs.cameras`` (K_r, R_sr, t_sr unused), the one
    argument order of every two-view kernel."""
    for y, x in ti.ndrange(ref_h, ref_w):
        # cost = 0: the clamp at 0 is active; no dL/dcost: add_ncc was not called
        if ncc_valid[y, x] != 0 and cost[y, x] > 0.0 and cost.grad[y, x] != 0.0:
            n = normal[rs, y, x]
            plane_d = dist[rs, y, x]
            H = plane_homography(K_s, R_rs, t_rs, n / plane_d, K_r_inv)
            s = sums[y, x]
            n_samples = (2 * radius + 1) ** 2
            mean_r, mean_s = s[0] / n_samples, s[1] / n_samples
            cross = s[4] - s[0] * mean_s
            var_r = s[2] - s[0] * mean_r
            var_s = s[3] - s[1] * mean_s
            v = ti.max(var_r, 0.0) * ti.max(var_s, 0.0) + eps
            # d cost / d s_k = -(d cc / d s_k) = -(alpha (r_k - mean r) + beta (s_k - mean s))
            alpha = -2.0 * cross / v
            beta = 2.0 * cross * cross * var_r / (v * v)
            a = K_s @ t_rs  # d h / d q = -a ray_k^T
            centre = apply_homography(H, x, y)
            r_c = grey[rv, y, x]
            s_c = bilinear(grey, sv, ti.math.vec2(centre[0], centre[1]) / centre[2], src_h, src_w)
            d_q = ti.math.vec3(0.0)
            for dy in range(-radius, radius + 1):
                for dx in range(-radius, radius + 1):
                    h = apply_homography(H, x + dx, y + dy)
                    u = ti.math.vec2(h[0], h[1]) / h[2]
                    r = grey[rv, y + dy, x + dx] - r_c
                    g = bilinear_with_gradient(grey, sv, u, src_h, src_w)  # S(u_k), d S / d u
                    d_h = ti.math.vec3(g[1], g[2], -(g[1] * u[0] + g[2] * u[1])) / h[2]  # d S / d h
                    d_s = alpha * (r - mean_r) + beta * (g[0] - s_c - mean_s)  # d cost / d s_k
                    d_q -= d_s * d_h.dot(a) * pixel_ray(K_r_inv, x + dx, y + dy)
            d_q *= cost.grad[y, x]
            normal.grad[rs, y, x] += d_q / plane_d
            dist.grad[rs, y, x] -= d_q.dot(n) / (plane_d * plane_d)


class MultiViewLosses:
    """Work fields of L_geo and L_ncc for one reference view, (H, W) each:

    error      float  reprojection error e (pixels) where L_geo-valid, else -1
    cost       float  clamp(1 - NCC^2, 0, 2) where computed (else 2), needs_grad (dL/dcost)
    ncc_valid  int32  1 where the pixel enters L_ncc
    sums       vec5   its patch sums (geometry.patch_sums), for the backward
    count      int32  (2,): the number of L_geo- and L_ncc-valid pixels

    Use, inside the training step's ``ti.ad.Tape(loss)`` and after both renders: ``prepare``
    (once per Tape: its backward reads these fields), then ``add_geo`` and/or ``add_ncc`` (each at
    most once).
    """

    def __init__(self, height: int, width: int, confidence: ConfidenceConfig = ConfidenceConfig(),
                 cfg: GeometryLossConfig = GeometryLossConfig()):
        real = arch.settings().real
        self.confidence, self.cfg = confidence, cfg
        self.height, self.width = int(height), int(width)
        self.error = ti.field(real, shape=(self.height, self.width))
        self.cost = ti.field(real, shape=(self.height, self.width), needs_grad=True)
        self.ncc_valid = ti.field(ti.i32, shape=(self.height, self.width))
        self.sums = ti.Vector.field(5, real, shape=(self.height, self.width))  # patch sums where ncc_valid
        self.count = ti.field(ti.i32, shape=2)
        self._pair = None  # the last prepare's _Pair

        @ti.ad.grad_replaced
        def prepare_pass(pair: _Pair):
            c, g, f = self.confidence, self.cfg, pair.frame
            self.count.fill(0)
            _prepare(*f.surface(), pair.priors.grey, pair.ref_slot, pair.src_slot, pair.ref_view, pair.src_view,
                     *pair.args.cameras(), c.min_source_depth, c.patch_radius, c.ncc_eps, g.geo_max_error_px,
                     c.error_unit_px, f.alpha, g.pgsr_min_alpha, g.ncc_max_cost, self.error, self.cost,
                     self.ncc_valid, self.sums, self.count)

        @ti.ad.grad_for(prepare_pass)
        def prepare_pass_grad(pair: _Pair):
            c, f = self.confidence, pair.frame
            _ncc_backward(f.normal, f.dist, pair.priors.grey, pair.ref_slot, pair.ref_view, pair.src_view,
                          *pair.args.cameras(), c.patch_radius, c.ncc_eps, self.cost, self.ncc_valid, self.sums)

        self._prepare_pass = prepare_pass

    def prepare(self, frame, priors: ViewPriors, ref: Camera, ref_view: int, src: Camera, src_view: int,
                src_slot: int, ref_slot: int = 0):
        """The reprojection errors, validity and NCC costs of the reference rendering in ``frame``
        slot ``ref_slot`` (view ``ref_view`` of ``priors``: depth, normal, dist) against the source
        in slot ``src_slot`` (view ``src_view``: depth), depths in scene units. Returns
        {"geo": L_geo-valid pixels, "ncc": L_ncc-valid pixels}."""
        if ref.height > self.height or ref.width > self.width:
            raise ValueError(f"PGSR multi-view losses: camera {ref.width}x{ref.height} exceeds the work fields "
                             f"{self.width}x{self.height}")
        for cam, view, slot in ((ref, ref_view, ref_slot), (src, src_view, src_slot)):
            check_view("PGSR multi-view losses", cam, view, priors, frame, slot)
        self._pair = _Pair(frame, priors, PairArgs(ref, src), ref, src, ref_view, src_view, ref_slot, src_slot)
        self._prepare_pass(self._pair)
        return {"geo": int(self.count[GEO]), "ncc": int(self.count[NCC])}

    def _prepared(self) -> _Pair:
        if self._pair is None:
            raise RuntimeError("PGSR multi-view losses: add_geo/add_ncc before prepare()")
        return self._pair

    def add_geo(self, loss, weight: float = 1.0):
        """loss += weight * L_geo of the last ``prepare`` (pixels); gradient into frame.depth.grad of
        the reference slot. Adds nothing when no pixel is valid."""
        pair = self._prepared()
        _geo_loss(pair.frame.depth, pair.ref_slot, pair.src_slot, *pair.args.cameras(),
                  self.confidence.min_source_depth, self.confidence.error_unit_px, self.error, self.count, weight,
                  loss)

    def add_ncc(self, loss, weight: float = 1.0):
        """loss += weight * L_ncc of the last ``prepare`` (dimensionless); gradient into
        frame.normal.grad and frame.dist.grad of the reference slot (through ``prepare``'s
        backward, so ``prepare`` must have run inside the same Tape). Adds nothing when no pixel
        is valid."""
        ref = self._prepared().ref
        _ncc_loss(self.error, self.cost, self.ncc_valid, self.count, ref.height, ref.width, weight, loss)
