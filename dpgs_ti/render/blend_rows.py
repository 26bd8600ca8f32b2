"""CPU-tuned blend: each tile row of 16 pixels is a vector of lanes.

Same semantics as blend.py (cut-offs, the pair that would push T below 1e-4 is not blended, the
alpha clamp and its gradient mask), organised for the CPU [renderer §2.10, §6.2]:

* one task per tile row (forward) or band of rows (backward), the row's Gaussians in turn; a row
  keeps the state of its 16 pixels in local vectors, and for each Gaussian loops over its lanes
  branch-free (``ti.select``) with a real, not unrolled, loop, which LLVM's loop vectoriser packs
  into 8-wide float32 code. Unrolled with ``ti.static`` the lanes were left to LLVM's SLP
  vectoriser, which packed the forward but left the backward scalar: it paired the channels of a
  lane's dot product instead of the lanes (docs/benchmark/speed/README.md, session 14);
* the exponential is an inline polynomial (``fast_exp``): ``ti.exp`` is a scalar libm call that
  blocks vectorisation;
* a row skips a Gaussian whose ellipse {alpha >= 1/255} misses the row's 16 pixels before any
  per-pixel work, by one bit of the intersection's row mask (``row_masks``: the row test of all 16
  rows at once, before the blend), so that a row reads the Gaussian's record only for the third or
  so of its tile's list that reaches it; a row stops when all its pixels have saturated;
* the backward accumulates each Gaussian's gradient over a row's lanes in registers and adds it to
  a per-intersection buffer with plain stores. A tile's rows are split into bands
  (``backward_bands``: enough for several hundred tasks per frame), one task each, each band with
  its own buffer (the task owns its part of it), so that a small frame keeps both cores busy;
  ``scatter_gradients`` then adds every intersection's band sums, in band order, to its Gaussian:
  one add per intersection and parameter instead of one per blended pixel, in an order that does
  not depend on the threads.

The per-Gaussian inputs are packed into one record per Gaussian (``pack_records``) so that a row
reads one contiguous vector per listed Gaussian.
"""


import functools
import math

import taichi as ti

from dpgs_ti import arch
from dpgs_ti.balance import spread, spread_count
from dpgs_ti.config import RasterConfig
from dpgs_ti.render.binning import cutoff_power

# e^r on |r| <= ln(2)/2: polynomial interpolating e^r at the 7 Chebyshev nodes of that interval
# (numpy polyfit in float64), relative error 2.5e-9 -- below float32 rounding, and small enough
# in float64 that the renderer still matches the float64 reference to 1e-5 and finite
# differences to 1e-4 (tests/test_render_rows.py checks the bound).
EXP_COEFFS = (0.9999999999999997, 1.0000000377162146, 0.5000000047117752, 0.16666415514648764,
              0.0416663528964736, 0.00837512639865325, 0.001394110846129596)
LN2_HI = 0.693145751953125  # ln 2 split so that n * LN2_HI is exact for |n| < 2^11 (Cody-Waite)
LN2_LO = 1.4286068203094172e-06
LOG2E = 1.4426950408889634

# record layout (pack_records): mean2d, conic (a, b, c), opacity, the row test's constants
# (row_reached), colour, normal, distance: 16 values, one 64-byte cache line in float32
R_MX, R_MY, R_A, R_B, R_C, R_OPA = 0, 1, 2, 3, 4, 5
R_DY2_MAX, R_SLOPE, R_SPREAD, R_COL, R_NRM, R_DST = 6, 7, 8, 9, 12, 15
RECORD_SIZE = 16
# per-intersection gradient sums: colour, opacity, mean2d, conic, |d mean2d| (AbsGS), normal, distance
G_COL, G_OPA, G_MEAN, G_CONIC, G_ABS, G_NRM, G_DST = 0, 3, 4, 6, 9, 11, 14
GRAD_SIZE = 15
MASK_BITS = 32  # row masks are i32: bit r for row r of the tile


@functools.cache
def fast_exp_func():
    """A ti.func e^x for x <= 0, exact to 2.5e-9 relative for x >= -16.

    Inputs below -16 are clamped there: the blend only needs e^x for x >= ln(1/255)."""
    real = arch.settings().real
    int_type, mantissa_bits, bias = (ti.i64, 52, 1023) if real == ti.f64 else (ti.i32, 23, 127)

    @ti.func
    def exp2_int(n):
        """2^n for an integer-valued float n in the normal range, by writing the exponent bits."""
        return ti.bit_cast((ti.cast(n, int_type) + bias) << mantissa_bits, real)

    @ti.func
    def fast_exp(x):
        x = ti.max(x, -16.0)
        n = ti.floor(x * LOG2E + 0.5)
        r = x - n * LN2_HI - n * LN2_LO
        p = EXP_COEFFS[6]
        for i in ti.static(range(5, -1, -1)):
            p = p * r + EXP_COEFFS[i]
        return p * exp2_int(n)

    return fast_exp


def backward_bands(cfg: RasterConfig, tiles: int) -> int:
    """The backward's bands per tile for frames of ``tiles`` tiles: cfg.backward_row_bands, or for
    0 the fewest divisors of the tile size giving at least cfg.backward_min_tasks tasks."""
    if cfg.backward_row_bands:
        return cfg.backward_row_bands
    divisors = [b for b in range(1, cfg.tile_size + 1) if cfg.tile_size % b == 0]
    return next((b for b in divisors if tiles * b >= cfg.backward_min_tasks), divisors[-1])


@functools.cache
def row_blend_kernels(cfg: RasterConfig, geometry: bool, color: bool = True, bands: int = 1):
    """(pack_records, row_masks, forward, backward, scatter_gradients) for one config; ``geometry`` adds the
    normal and distance channels; ``color`` False leaves the colour buffer untouched (forward only:
    renders without gradients); ``bands``: the backward's bands of rows per tile
    (``backward_bands``)."""
    tile = cfg.tile_size
    if tile > MASK_BITS:
        raise ValueError(f"the rows blend's row masks hold {MASK_BITS} rows; tile_size is {tile}")
    band_rows = tile // bands
    log_alpha_min = math.log(cfg.alpha_min)
    fast_exp = fast_exp_func()
    lanes = ti.static(range(tile))

    @ti.func
    def lane_vector(value):
        return ti.Vector([value for _ in lanes])

    @ti.func
    def row_reached(rec, dy, x_first):
        """Whether any pixel of the row (pixel x in [x_first, x_first + tile), offset dy = my - y)
        can pass the pair test alpha >= 1/255. Along the row the power peaks at dx = -b dy / a with
        -dy^2 k / 2, k = c - b^2/a, and must reach the floor ln(1/255) - ln(opacity) - margin: so
        dy^2 <= -2 floor / k, and where it does the ellipse spans centre +- sqrt((that - dy^2) k / a)
        around centre = mx + b dy / a (pack_records stores -2 floor / k, b / a and k / a).
        Branch-free, so that row_masks tests a tile's rows as vector lanes."""
        dy2 = dy * dy
        half_width = ti.sqrt(ti.max(rec[R_DY2_MAX] - dy2, 0.0) * rec[R_SPREAD])
        centre = rec[R_MX] + rec[R_SLOPE] * dy
        return (dy2 <= rec[R_DY2_MAX]) & (centre + half_width >= x_first) & (centre - half_width <= x_first + tile - 1)

    @ti.func
    def lane_alpha(rec, dx, dy):
        """(alpha, G, keep) of a pixel at offsets dx, dy from the Gaussian; keep: the pair passes the
        3DGS cut-offs (power <= 0, power >= ln(1/255), alpha >= 1/255)."""
        power = -0.5 * (rec[R_A] * dx * dx + rec[R_C] * dy * dy) - rec[R_B] * dx * dy
        G = fast_exp(ti.min(power, 0.0))
        alpha = ti.min(cfg.alpha_max, rec[R_OPA] * G)
        keep = (power <= 0.0) & (power >= log_alpha_min) & (alpha >= cfg.alpha_min)
        return alpha, G, keep

    @ti.kernel
    def pack_records(n: ti.i32, slot: ti.i32, p_mean2d: ti.template(), p_conic: ti.template(),
                     p_opacity: ti.template(), p_color: ti.template(), p_normal: ti.template(),
                     p_dist: ti.template(), records: ti.template()):
        for i in range(n):
            m, con, opa, col = p_mean2d[slot, i], p_conic[slot, i], p_opacity[slot, i], p_color[slot, i]
            # alpha = opa G >= 1/255 needs power >= ln(1/255) - ln(opa), less binning's margin
            floor = cutoff_power(opa, log_alpha_min)
            a, b, c = con[0], con[1], con[2]
            k = c - b * b / a  # det / a > 0: the conic is positive definite
            nrm = ti.Vector([0.0, 0.0, 0.0])
            dst = 0.0
            if ti.static(geometry):
                nrm = p_normal[slot, i]
                dst = p_dist[slot, i]
            records[slot, i] = ti.Vector([m[0], m[1], a, b, c, opa, -2.0 * floor / k, b / a, k / a,
                                          col[0], col[1], col[2],
                                          nrm[0], nrm[1], nrm[2], dst])

    @ti.kernel
    def row_masks(slot: ti.i32, width: ti.i32, height: ti.i32, ids: ti.template(), ranges: ti.template(),
                  records: ti.template(), masks: ti.template()):
        """masks[slot, k]: bit r set when the Gaussian of intersection k reaches row r of its tile
        (row_reached; rows below the image stay clear)."""
        tiles_x = (width + tile - 1) // tile
        n_tiles = tiles_x * ((height + tile - 1) // tile)
        for i in range(spread_count(n_tiles)):  # tiles dealt round-robin: their lists differ in length
            tid = spread(i, n_tiles)
            if tid < n_tiles:
                x0 = (tid % tiles_x) * tile
                y0 = (tid // tiles_x) * tile
                for k in range(ranges[slot, tid][0], ranges[slot, tid][1]):
                    rec = records[slot, ids[slot, k]]
                    mask = 0
                    for row in range(tile):  # a loop for LLVM's loop vectoriser
                        reached = row_reached(rec, rec[R_MY] - (y0 + row), x0) & (y0 + row < height)
                        mask |= ti.select(reached, 1 << row, 0)
                    masks[slot, k] = mask

    @ti.kernel
    def forward(
        slot: ti.i32,
        width: ti.i32,
        height: ti.i32,
        background: ti.math.vec3,
        ids: ti.template(),
        ranges: ti.template(),
        records: ti.template(),
        masks: ti.template(),
        out_color: ti.template(),
        out_alpha: ti.template(),
        out_normal: ti.template(),
        out_dist: ti.template(),
        out_final_T: ti.template(),
        out_walked: ti.template(),
    ):
        tiles_x = (width + tile - 1) // tile
        tiles_y = (height + tile - 1) // tile
        # one task per tile row, rows dealt round-robin to the CPU's threads (dpgs_ti.balance):
        # rows are independent here, and a frame of a few hundred tiles split by tile alone kept
        # only one of two CPU threads busy (400x300)
        n_cells = tiles_x * tiles_y * tile
        for i in range(spread_count(n_cells)):
            cell = spread(i, n_cells)
            if cell < n_cells:
                tid, row = cell // tile, cell % tile
                x0 = (tid % tiles_x) * tile
                y0 = (tid // tiles_x) * tile
                start, end = ranges[slot, tid][0], ranges[slot, tid][1]
                in_image = ti.Vector([ti.select(x0 + lane < width, 1, 0) for lane in lanes])
                py = y0 + row
                if py < height:
                    T = lane_vector(1.0)
                    col = ti.Matrix([[0.0 for _ in lanes] for _ in ti.static(range(3))])
                    nrm = ti.Matrix([[0.0 for _ in lanes] for _ in ti.static(range(3))])
                    dst = lane_vector(0.0)
                    live = in_image
                    walked = lane_vector(end)
                    for k in range(start, end):
                        if (masks[slot, k] >> row) & 1:
                            rec = records[slot, ids[slot, k]]
                            dy = rec[R_MY] - py
                            n_live = 0
                            for lane in range(tile):  # a loop for LLVM's loop vectoriser (module docstring)
                                alpha, G, keep = lane_alpha(rec, rec[R_MX] - (x0 + lane), dy)
                                keep = keep & (live[lane] != 0)
                                T_l = T[lane]
                                next_T = T_l * (1.0 - alpha)
                                stop = keep & (next_T < cfg.transmittance_min)
                                blend = keep & (next_T >= cfg.transmittance_min)
                                w = ti.select(blend, alpha * T_l, 0.0)
                                for ch in ti.static(range(3)):
                                    if ti.static(color):
                                        col[ch, lane] += rec[R_COL + ch] * w
                                    if ti.static(geometry):
                                        nrm[ch, lane] += rec[R_NRM + ch] * w
                                if ti.static(geometry):
                                    dst[lane] += w * rec[R_DST]
                                T[lane] = ti.select(blend, next_T, T_l)
                                walked[lane] = ti.select(stop, k, walked[lane])
                                live[lane] = ti.select(stop, 0, live[lane])
                                n_live += live[lane]
                            if n_live == 0:
                                break
                    for lane in ti.static(range(tile)):
                        if x0 + lane < width:
                            px = x0 + lane
                            if ti.static(color):
                                out_color[slot, py, px] = ti.Vector([col[0, lane], col[1, lane], col[2, lane]]) \
                                    + T[lane] * background
                            out_alpha[slot, py, px] = 1.0 - T[lane]
                            out_final_T[slot, py, px] = T[lane]
                            out_walked[slot, py, px] = walked[lane]
                            if ti.static(geometry):
                                out_normal[slot, py, px] = ti.Vector([nrm[0, lane], nrm[1, lane], nrm[2, lane]])
                                out_dist[slot, py, px] = dst[lane]

    @ti.kernel
    def backward(
        slot: ti.i32,
        width: ti.i32,
        height: ti.i32,
        ids: ti.template(),
        ranges: ti.template(),
        records: ti.template(),
        masks: ti.template(),
        out_color: ti.template(),
        out_alpha: ti.template(),
        out_normal: ti.template(),
        out_dist: ti.template(),
        out_final_T: ti.template(),
        out_walked: ti.template(),
        sums: ti.types.ndarray(dtype=ti.types.vector(GRAD_SIZE, arch.settings().real), ndim=2),
    ):
        """Per intersection k and band b of its tile's rows, the gradient sums over the band's
        pixels, into sums[b, k].

        Front to back as the forward. With q = g . f (the output gradient dotted with the
        Gaussian's features, all channels) and S = g . out - g_alpha T_final per pixel, the part
        behind Gaussian i is S - F_i where F_i = sum_{j <= i} w_j q_j, so
            dL/dalpha_i = T_i q_i - (S - F_i) / (1 - alpha_i)
        (blend.py's formula, the background and alpha terms folded into S)."""
        tiles_x = (width + tile - 1) // tile
        tiles_y = (height + tile - 1) // tile
        n_cells = tiles_x * tiles_y * bands
        for i in range(spread_count(n_cells)):  # bands dealt round-robin to the threads
            cell = spread(i, n_cells)
            if cell < n_cells:
                tid, band = cell // bands, cell % bands
                x0 = (tid % tiles_x) * tile
                y0 = (tid // tiles_x) * tile
                start, end = ranges[slot, tid][0], ranges[slot, tid][1]
                for k in range(start, end):
                    sums[band, k] = ti.Vector([0.0 for _ in ti.static(range(GRAD_SIZE))])
                for band_row in range(band_rows):
                    row = band * band_rows + band_row
                    py = y0 + row
                    if py < height:
                        g_col = ti.Matrix([[0.0 for _ in lanes] for _ in ti.static(range(3))])
                        g_nrm = ti.Matrix([[0.0 for _ in lanes] for _ in ti.static(range(3))])
                        g_dst = lane_vector(0.0)
                        S = lane_vector(0.0)
                        walked = lane_vector(start)
                        row_end = start
                        for lane in ti.static(range(tile)):
                            if x0 + lane < width:
                                px = x0 + lane
                                gc = out_color.grad[slot, py, px]
                                s = gc.dot(out_color[slot, py, px]) - out_alpha.grad[slot, py, px] * out_final_T[slot, py, px]
                                for ch in ti.static(range(3)):
                                    g_col[ch, lane] = gc[ch]
                                if ti.static(geometry):
                                    gn = out_normal.grad[slot, py, px]
                                    g_dst[lane] = out_dist.grad[slot, py, px]
                                    s += gn.dot(out_normal[slot, py, px]) + g_dst[lane] * out_dist[slot, py, px]
                                    for ch in ti.static(range(3)):
                                        g_nrm[ch, lane] = gn[ch]
                                S[lane] = s
                                walked[lane] = out_walked[slot, py, px]
                                row_end = ti.max(row_end, walked[lane])
                        T = lane_vector(1.0)
                        F = lane_vector(0.0)
                        for k in range(start, row_end):
                            if (masks[slot, k] >> row) & 1:
                                rec = records[slot, ids[slot, k]]
                                dy = rec[R_MY] - py
                                a, b, c, opa = rec[R_A], rec[R_B], rec[R_C], rec[R_OPA]
                                # the pair's sums over the row's lanes
                                sum_dp, sum_dp_dx, sum_dp_dx2, abs_x, abs_y, s_dst = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                                s_col = ti.Vector([0.0, 0.0, 0.0])
                                s_nrm = ti.Vector([0.0, 0.0, 0.0])
                                for lane in range(tile):  # a loop for LLVM's loop vectoriser (module docstring)
                                    dx = rec[R_MX] - (x0 + lane)
                                    alpha, G, keep = lane_alpha(rec, dx, dy)
                                    keep = keep & (k < walked[lane])
                                    T_l = T[lane]
                                    w = ti.select(keep, alpha * T_l, 0.0)
                                    q = 0.0
                                    for ch in ti.static(range(3)):
                                        q += g_col[ch, lane] * rec[R_COL + ch]
                                        if ti.static(geometry):
                                            q += g_nrm[ch, lane] * rec[R_NRM + ch]
                                    if ti.static(geometry):
                                        q += g_dst[lane] * rec[R_DST]
                                    F_l = F[lane] + w * q
                                    F[lane] = F_l
                                    d_alpha = T_l * q - (S[lane] - F_l) / (1.0 - alpha)
                                    T[lane] = ti.select(keep, T_l * (1.0 - alpha), T_l)
                                    opa_G = opa * G
                                    has_grad = keep
                                    if ti.static(cfg.mask_clamp_gradient):
                                        has_grad = keep & (opa_G <= cfg.alpha_max)
                                    d_power = ti.select(has_grad, opa_G * d_alpha, 0.0)
                                    d_power_dx = d_power * dx
                                    sum_dp += d_power
                                    sum_dp_dx += d_power_dx
                                    sum_dp_dx2 += d_power_dx * dx
                                    abs_x += ti.abs(a * d_power_dx + (b * dy) * d_power)
                                    abs_y += ti.abs((c * dy) * d_power + b * d_power_dx)
                                    for ch in ti.static(range(3)):
                                        s_col[ch] += g_col[ch, lane] * w
                                    if ti.static(geometry):
                                        for ch in ti.static(range(3)):
                                            s_nrm[ch] += g_nrm[ch, lane] * w
                                        s_dst += w * g_dst[lane]
                                out = ti.Vector([0.0 for _ in ti.static(range(GRAD_SIZE))])
                                for ch in ti.static(range(3)):
                                    out[G_COL + ch] = s_col[ch]
                                # d_power = opa G d_alpha; opa >= e^-margin / 255 wherever the row test passes
                                out[G_OPA] = sum_dp / opa
                                out[G_MEAN] = -(a * sum_dp_dx + b * dy * sum_dp)
                                out[G_MEAN + 1] = -(c * dy * sum_dp + b * sum_dp_dx)
                                out[G_CONIC] = -0.5 * sum_dp_dx2
                                out[G_CONIC + 1] = -dy * sum_dp_dx
                                out[G_CONIC + 2] = -0.5 * dy * dy * sum_dp
                                out[G_ABS] = abs_x
                                out[G_ABS + 1] = abs_y
                                if ti.static(geometry):
                                    for ch in ti.static(range(3)):
                                        out[G_NRM + ch] = s_nrm[ch]
                                    out[G_DST] = s_dst
                                sums[band, k] = sums[band, k] + out  # this task owns sums[band, start:end]

    @ti.kernel
    def scatter_gradients(
        n_isect: ti.i32,
        slot: ti.i32,
        ids: ti.template(),
        sums: ti.types.ndarray(dtype=ti.types.vector(GRAD_SIZE, arch.settings().real), ndim=2),
        p_mean2d: ti.template(),
        p_conic: ti.template(),
        p_opacity: ti.template(),
        p_color: ti.template(),
        p_normal: ti.template(),
        p_dist: ti.template(),
        p_absgrad2d: ti.template(),
    ):
        """Add each intersection's band sums to its Gaussian's gradients, in intersection and band
        order: one serial pass, so that a Gaussian's float sum is the same every run (parallel
        atomic adds sum in thread order and made same-seed runs differ by ~1e-8 relative per
        iteration)."""
        ti.loop_config(serialize=True)
        for k in range(n_isect):
            g = ids[slot, k]
            s = sums[0, k]
            for band in ti.static(range(1, bands)):
                s += sums[band, k]
            p_color.grad[slot, g] += ti.Vector([s[G_COL], s[G_COL + 1], s[G_COL + 2]])
            p_opacity.grad[slot, g] += s[G_OPA]
            p_mean2d.grad[slot, g] += ti.Vector([s[G_MEAN], s[G_MEAN + 1]])
            p_conic.grad[slot, g] += ti.Vector([s[G_CONIC], s[G_CONIC + 1], s[G_CONIC + 2]])
            p_absgrad2d[slot, g] += ti.Vector([s[G_ABS], s[G_ABS + 1]])
            if ti.static(geometry):
                p_normal.grad[slot, g] += ti.Vector([s[G_NRM], s[G_NRM + 1], s[G_NRM + 2]])
                p_dist.grad[slot, g] += s[G_DST]

    return pack_records, row_masks, forward, backward, scatter_gradients
