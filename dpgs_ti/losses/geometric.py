"""The geometric losses L_dp, L_ds and L_normal ([paper §3.1.2, §3.2, §3.3], [method §4.3-§4.5]).

Each ``add_*`` adds ``weight * term`` to a 0-D loss field (needs_grad) through Taichi-
differentiable kernels (L_dp's and L_normal's with hand-written reverse passes), so that inside
one ``ti.ad.Tape`` the gradients land in ``FrameBuffers.depth.grad`` (L_dp, L_ds) and
``FrameBuffers.normal.grad`` (L_normal) for the renderer's backward. Targets, masks and pairs
come from the no-gradient stages run before the Tape (``DepthPropagation``, ``AbnormalEdges``).
Normalisers are counted by kernels marked ``ti.ad.no_grad``, so the functions are safe inside
the Tape.
"""

import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.losses.l1 import l1_gradient
from dpgs_ti.mvs.edges import AbnormalEdges
from dpgs_ti.mvs.geometry import mat3, pixel_ray
from dpgs_ti.mvs.view_priors import ViewPriors, check_view
from dpgs_ti.mvs.propagation import DepthPropagation


@ti.ad.no_grad
@ti.kernel
def _count_supervised(alpha: ti.template(), rs: ti.i32, mask: ti.template(), ts: ti.i32, min_alpha: float,
                      height: ti.i32, width: ti.i32, count: ti.template()):
    for y, x in ti.ndrange(height, width):
        if mask[ts, y, x] != 0 and alpha[rs, y, x] > min_alpha:
            count[None] += 1


@ti.kernel
def _depth_propagation_l1(depth: ti.template(), alpha: ti.template(), rs: ti.i32, target: ti.template(),
                          mask: ti.template(), ts: ti.i32, min_alpha: float, count: ti.template(), height: ti.i32,
                          width: ti.i32, weight: float, loss: ti.template()):
    for y, x in ti.ndrange(height, width):
        if mask[ts, y, x] != 0 and alpha[rs, y, x] > min_alpha:
            loss[None] += weight * ti.abs(depth[rs, y, x] - target[ts, y, x]) / ti.max(count[None], 1)


@ti.kernel
def _depth_propagation_l1_backward(depth: ti.template(), alpha: ti.template(), rs: ti.i32, target: ti.template(),
                                   mask: ti.template(), ts: ti.i32, min_alpha: float, count: ti.template(),
                                   height: ti.i32, width: ti.i32, weight: float, loss: ti.template()):
    """The reverse of _depth_propagation_l1, one plain store per pixel (as _normal_prior_l1_backward)."""
    g = loss.grad[None] * weight / ti.max(count[None], 1)
    for y, x in ti.ndrange(height, width):
        if mask[ts, y, x] != 0 and alpha[rs, y, x] > min_alpha:
            depth.grad[rs, y, x] = depth.grad[rs, y, x] + l1_gradient(depth[rs, y, x] - target[ts, y, x], g)


_depth_propagation_term = arch.with_reverse(_depth_propagation_l1, _depth_propagation_l1_backward)


def add_depth_propagation_loss(frame, prop: DepthPropagation, loss, weight: float = 1.0, ref_slot: int = 0,
                               min_alpha: float = 0.0):
    """loss += weight * L_dp, L_dp = sum_S |D - d_hat| / max(sum S, 1) (scene units) with D =
    frame.depth[ref_slot], (d_hat, M) the last ``prop.run`` and S = M and alpha > min_alpha (0: S =
    M, as published); gradient into frame.depth.grad."""
    h, w = prop.size
    prop.n_supervised[None] = 0
    _count_supervised(frame.alpha, ref_slot, prop.mask, prop.final, min_alpha, h, w, prop.n_supervised)
    _depth_propagation_term(frame.depth, frame.alpha, ref_slot, prop.depth, prop.mask, prop.final, min_alpha,
                            prop.n_supervised, h, w, weight, loss)


@ti.kernel
def _edge_smoothing_abs(depth: ti.template(), rs: ti.i32, prior: ti.template(), view: ti.i32,
                        pair_i: ti.template(), pair_j: ti.template(), pair_valid: ti.template(),
                        n_valid: ti.template(), n_pairs: ti.i32, K_inv: ti.math.mat3, weight: float,
                        loss: ti.template()):
    # serial (a few thousand pairs): a pixel shared by several pairs then gets its depth gradient
    # summed in pair order every run, not in thread order
    ti.loop_config(serialize=True)
    for k in range(n_pairs):
        if pair_valid[k] != 0:
            p = pair_i[k]
            q = pair_j[k]
            a_i = depth[rs, p[1], p[0]] * pixel_ray(K_inv, p[0], p[1])
            a_j = depth[rs, q[1], q[0]] * pixel_ray(K_inv, q[0], q[1])
            loss[None] += weight * ti.abs(prior[view, p[1], p[0]].dot(a_j - a_i)) / ti.max(n_valid[None], 1)


def add_edge_smoothing_loss(frame, edges: AbnormalEdges, priors: ViewPriors, camera: Camera, view: int, loss,
                        weight: float = 1.0, ref_slot: int = 0):
    """loss += weight * L_ds, L_ds = mean over the valid pairs (i, j) of |n_i . (a_j - a_i)| (scene
    units), a = D K^-1 (x, y, 1) the camera-frame points of frame.depth[ref_slot], n_i the prior
    normal of ``view``; pairs from the last ``edges.sample_pairs``; gradient into frame.depth.grad."""
    _edge_smoothing_abs(frame.depth, ref_slot, priors.normal, view, *edges.pair_fields(), edges.n_pairs,
                        mat3(np.linalg.inv(camera.K)), weight, loss)


@ti.func
def _normal_is_supported(normal: ti.template(), alpha: ti.template(), s: ti.i32, prior: ti.template(),
                         view: ti.i32, y: ti.i32, x: ti.i32, min_alpha) -> bool:
    # a zero prior vector means "no prior here" (ViewPriors): such a pixel carries no L_normal
    return (alpha[s, y, x] > min_alpha) & (normal[s, y, x].norm_sqr() > 1e-20) & (prior[view, y, x].norm_sqr() > 0.25)


@ti.ad.no_grad
@ti.kernel
def _count_supported(normal: ti.template(), alpha: ti.template(), rs: ti.i32, prior: ti.template(), view: ti.i32,
                     height: ti.i32, width: ti.i32, min_alpha: float, count: ti.template()):
    for y, x in ti.ndrange(height, width):
        count[None] += ti.cast(_normal_is_supported(normal, alpha, rs, prior, view, y, x, min_alpha), ti.i32)


@ti.kernel
def _normal_prior_l1(normal: ti.template(), alpha: ti.template(), rs: ti.i32, prior: ti.template(), view: ti.i32,
                     height: ti.i32, width: ti.i32, min_alpha: float, count: ti.template(), weight: float,
                     loss: ti.template()):
    for y, x in ti.ndrange(height, width):
        if _normal_is_supported(normal, alpha, rs, prior, view, y, x, min_alpha):
            n = normal[rs, y, x]
            diff = n / n.norm() - prior[view, y, x]
            loss[None] += weight * (ti.abs(diff[0]) + ti.abs(diff[1]) + ti.abs(diff[2])) / (3 * ti.max(count[None], 1))


@ti.kernel
def _normal_prior_l1_backward(normal: ti.template(), alpha: ti.template(), rs: ti.i32, prior: ti.template(),
                              view: ti.i32, height: ti.i32, width: ti.i32, min_alpha: float, count: ti.template(),
                              weight: float, loss: ti.template()):
    """The reverse of _normal_prior_l1 through u = N / |N| (dL/dN = (g - u (u . g)) / |N|), one
    plain store per pixel: Taichi's adjoint added with atomics and took the sign through
    ti.math.sign, 25.8 against 5.9 ms at 800x600 (docs/benchmark/speed/README.md, session 17)."""
    g = loss.grad[None] * weight / (3 * ti.max(count[None], 1))
    for y, x in ti.ndrange(height, width):
        if _normal_is_supported(normal, alpha, rs, prior, view, y, x, min_alpha):
            n = normal[rs, y, x]
            inv_norm = 1.0 / n.norm()
            u = n * inv_norm
            g_u = l1_gradient(u - prior[view, y, x], g)
            normal.grad[rs, y, x] = normal.grad[rs, y, x] + (g_u - u * u.dot(g_u)) * inv_norm


_normal_prior_term = arch.with_reverse(_normal_prior_l1, _normal_prior_l1_backward)


class NormalPriorLoss:
    """loss += weight * L_normal, L_normal = mean over pixels with alpha > min_alpha and a prior (a
    zero prior vector marks a pixel without one) and over the 3 channels of |N/|N| - n_prior|, N = frame.normal[ref_slot] (camera frame); gradient into
    frame.normal.grad. Owns the 0-D pixel counter; ``add`` runs inside the Tape after the render."""

    def __init__(self, min_alpha: float):
        self.min_alpha = float(min_alpha)
        self.count = ti.field(ti.i32, shape=())

    def add(self, frame, priors: ViewPriors, camera: Camera, view: int, loss, weight: float = 1.0,
            ref_slot: int = 0):
        check_view("L_normal", camera, view, priors, frame, ref_slot)
        h, w = camera.height, camera.width
        self.count[None] = 0
        _count_supported(frame.normal, frame.alpha, ref_slot, priors.normal, view, h, w, self.min_alpha, self.count)
        _normal_prior_term(frame.normal, frame.alpha, ref_slot, priors.normal, view, h, w, self.min_alpha,
                           self.count, weight, loss)
