"""Front-to-back alpha blending over the tile lists, its hand-written backward, and the
unbiased depth.

Per pixel p and listed Gaussian i (front to back):
    power = -(a dx^2 + c dy^2)/2 - b dx dy,  d = mean2d_i - p
    alpha = min(alpha_max, o_i exp(power)), skipped when power > 0 or alpha < 1/255
    stop (without blending i) when T (1 - alpha) < 1e-4
    w_i = alpha T_i;  colour = sum w_i c_i + T_final bg;  normal = sum w_i n_i;  dist = sum w_i d_i;
    alpha_out = 1 - T_final.
The backward walks the same lists in the same order (taichi-splatting style) and uses the saved
totals to get the part of each channel that lies behind a Gaussian:
    dL/dalpha_i = sum_ch g_ch (T_i f_i - (behind_i + T_final bg) / (1 - alpha_i)) + g_A T_final/(1 - alpha_i).
The blend kernels use `break`, so Taichi never differentiates them; `Renderer` registers the
backward with ti.ad.grad_replaced.
"""


import functools
import math

import taichi as ti

from dpgs_ti import arch
from dpgs_ti.config import RasterConfig


@functools.cache
def blend_kernels(cfg: RasterConfig, geometry: bool, color: bool = True):
    """(forward, backward) for one config; ``geometry`` adds the normal and distance channels;
    ``color`` False leaves the colour buffer untouched (forward only: renders without gradients)."""
    tile = cfg.tile_size
    n_px = tile * tile
    log_alpha_min = math.log(cfg.alpha_min)

    @ti.func
    def pair_alpha(m2, con, opa, px, py):
        """(alpha, G, dx, dy, keep) of one pixel-Gaussian pair; early rejection before exp."""
        dx = m2[0] - px
        dy = m2[1] - py
        power = -0.5 * (con[0] * dx * dx + con[2] * dy * dy) - con[1] * dx * dy
        alpha = 0.0
        G = 0.0
        keep = False
        if power <= 0.0 and power >= log_alpha_min:
            G = ti.exp(power)
            alpha = ti.min(cfg.alpha_max, opa * G)
            keep = alpha >= cfg.alpha_min
        return alpha, G, dx, dy, keep

    @ti.kernel
    def forward(
        slot: ti.i32,
        width: ti.i32,
        height: ti.i32,
        background: ti.math.vec3,
        ids: ti.template(),
        ranges: ti.template(),
        p_mean2d: ti.template(),
        p_conic: ti.template(),
        p_opacity: ti.template(),
        p_color: ti.template(),
        p_normal: ti.template(),
        p_dist: ti.template(),
        out_color: ti.template(),
        out_alpha: ti.template(),
        out_normal: ti.template(),
        out_dist: ti.template(),
        out_final_T: ti.template(),
        out_walked: ti.template(),
    ):
        tiles_x = (width + tile - 1) // tile
        tiles_y = (height + tile - 1) // tile
        ti.loop_config(block_dim=n_px)
        for tid, lp in ti.ndrange(tiles_x * tiles_y, n_px):
            px = (tid % tiles_x) * tile + lp % tile
            py = (tid // tiles_x) * tile + lp // tile
            if px < width and py < height:
                rng = ranges[slot, tid]
                T = 1.0
                col = ti.Vector([0.0, 0.0, 0.0])
                nrm = ti.Vector([0.0, 0.0, 0.0])
                dst = 0.0
                walked = rng[1]
                for k in range(rng[0], rng[1]):
                    g = ids[slot, k]
                    alpha, G, dx, dy, keep = pair_alpha(p_mean2d[slot, g], p_conic[slot, g], p_opacity[slot, g],
                                                        px, py)
                    if keep:
                        next_T = T * (1.0 - alpha)
                        if next_T < cfg.transmittance_min:
                            walked = k
                            break
                        w = alpha * T
                        if ti.static(color):
                            col += w * p_color[slot, g]
                        if ti.static(geometry):
                            nrm += w * p_normal[slot, g]
                            dst += w * p_dist[slot, g]
                        T = next_T
                if ti.static(color):
                    out_color[slot, py, px] = col + T * background
                out_alpha[slot, py, px] = 1.0 - T
                out_final_T[slot, py, px] = T
                out_walked[slot, py, px] = walked
                if ti.static(geometry):
                    out_normal[slot, py, px] = nrm
                    out_dist[slot, py, px] = dst

    @ti.kernel
    def backward(
        slot: ti.i32,
        width: ti.i32,
        height: ti.i32,
        background: ti.math.vec3,
        ids: ti.template(),
        ranges: ti.template(),
        p_mean2d: ti.template(),
        p_conic: ti.template(),
        p_opacity: ti.template(),
        p_color: ti.template(),
        p_normal: ti.template(),
        p_dist: ti.template(),
        p_absgrad2d: ti.template(),
        out_color: ti.template(),
        out_alpha: ti.template(),
        out_normal: ti.template(),
        out_dist: ti.template(),
        out_final_T: ti.template(),
        out_walked: ti.template(),
    ):
        tiles_x = (width + tile - 1) // tile
        tiles_y = (height + tile - 1) // tile
        ti.loop_config(block_dim=n_px)
        for tid, lp in ti.ndrange(tiles_x * tiles_y, n_px):
            px = (tid % tiles_x) * tile + lp % tile
            py = (tid // tiles_x) * tile + lp // tile
            if px < width and py < height:
                rng = ranges[slot, tid]
                T_final = out_final_T[slot, py, px]
                g_col = out_color.grad[slot, py, px]
                g_alpha = out_alpha.grad[slot, py, px]
                # foreground totals: what the listed Gaussians contributed to each channel
                total_col = out_color[slot, py, px] - T_final * background
                bg_term = T_final * g_col.dot(background)
                g_nrm = ti.Vector([0.0, 0.0, 0.0])
                g_dst = 0.0
                total_nrm = ti.Vector([0.0, 0.0, 0.0])
                total_dst = 0.0
                if ti.static(geometry):
                    g_nrm = out_normal.grad[slot, py, px]
                    g_dst = out_dist.grad[slot, py, px]
                    total_nrm = out_normal[slot, py, px]
                    total_dst = out_dist[slot, py, px]
                T = 1.0
                front_col = ti.Vector([0.0, 0.0, 0.0])
                front_nrm = ti.Vector([0.0, 0.0, 0.0])
                front_dst = 0.0
                for k in range(rng[0], out_walked[slot, py, px]):
                    g = ids[slot, k]
                    m2 = p_mean2d[slot, g]
                    con = p_conic[slot, g]
                    opa = p_opacity[slot, g]
                    alpha, G, dx, dy, keep = pair_alpha(m2, con, opa, px, py)
                    if keep:
                        w = alpha * T
                        c = p_color[slot, g]
                        front_col += w * c
                        p_color.grad[slot, g] += w * g_col
                        inv = 1.0 / (1.0 - alpha)
                        d_alpha = g_col.dot(T * c - (total_col - front_col) * inv) - bg_term * inv
                        d_alpha += g_alpha * T_final * inv
                        if ti.static(geometry):
                            nv = p_normal[slot, g]
                            dv = p_dist[slot, g]
                            front_nrm += w * nv
                            front_dst += w * dv
                            p_normal.grad[slot, g] += w * g_nrm
                            p_dist.grad[slot, g] += w * g_dst
                            d_alpha += g_nrm.dot(T * nv - (total_nrm - front_nrm) * inv)
                            d_alpha += g_dst * (T * dv - (total_dst - front_dst) * inv)
                        T *= 1.0 - alpha
                        if ti.static(cfg.mask_clamp_gradient):
                            if opa * G > cfg.alpha_max:
                                d_alpha = 0.0
                        p_opacity.grad[slot, g] += G * d_alpha
                        d_power = opa * G * d_alpha
                        d_mx = -d_power * (con[0] * dx + con[1] * dy)
                        d_my = -d_power * (con[2] * dy + con[1] * dx)
                        p_mean2d.grad[slot, g] += ti.Vector([d_mx, d_my])
                        p_conic.grad[slot, g] += d_power * ti.Vector([-0.5 * dx * dx, -dx * dy, -0.5 * dy * dy])
                        p_absgrad2d[slot, g] += ti.Vector([ti.abs(d_mx), ti.abs(d_my)])

    return forward, backward


@ti.func
def _depth_ray(intrinsics, px, py):
    return ti.Vector([(px - intrinsics[2]) / intrinsics[0], (py - intrinsics[3]) / intrinsics[1], 1.0])


@ti.kernel
def _unbiased_depth(slot: ti.i32, width: ti.i32, height: ti.i32, intrinsics: ti.math.vec4, eps: float,
                    normal: ti.template(), dist: ti.template(), depth: ti.template()):
    """depth[slot] = D = Dist / -(N . r + eps) per pixel with r = ((x - cx)/fx, (y - cy)/fy, 1): a
    z-depth (PGSR); intrinsics (fx, fy, cx, cy)."""
    for py, px in ti.ndrange(height, width):
        depth[slot, py, px] = dist[slot, py, px] / -(normal[slot, py, px].dot(_depth_ray(intrinsics, px, py)) + eps)


@ti.kernel
def _unbiased_depth_backward(slot: ti.i32, width: ti.i32, height: ti.i32, intrinsics: ti.math.vec4, eps: float,
                             normal: ti.template(), dist: ti.template(), depth: ti.template()):
    """With s = N . r + eps and D = -Dist / s: dD/dDist = -1 / s, dD/dN = Dist r / s^2. One plain
    store per pixel and buffer: Taichi's adjoint adds with atomics (5.9 against 3.2 ms at 800x600,
    docs/benchmark/speed/README.md, session 17)."""
    for py, px in ti.ndrange(height, width):
        r = _depth_ray(intrinsics, px, py)
        g_over_s = depth.grad[slot, py, px] / (normal[slot, py, px].dot(r) + eps)
        dist.grad[slot, py, px] = dist.grad[slot, py, px] - g_over_s
        normal.grad[slot, py, px] = normal.grad[slot, py, px] - depth[slot, py, px] * g_over_s * r


# depth[slot] from the blended planes, differentiable inside ti.ad.Tape (its reverse pass by hand)
unbiased_depth = arch.with_reverse(_unbiased_depth, _unbiased_depth_backward)


@ti.kernel
def clear_absgrad(n: ti.i32, slot: ti.i32, absgrad: ti.template()):
    for i in range(n):
        absgrad[slot, i] = ti.Vector([0.0, 0.0])
