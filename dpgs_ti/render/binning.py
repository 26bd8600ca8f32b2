"""Tile binning and depth ordering (no gradients).

Every visible Gaussian (radius > 0) is listed in each 16x16 tile that its 3-sigma rectangle touches
and, by ``RasterConfig.tile_cull`` (CULL_RULES), that its ellipse {o G >= 1/255} may reach: "box"
cuts the rectangle to the ellipse's bounding box, "snug" then also tests each tile exactly (the
smallest Mahalanobis distance from the mean to the tile's box of pixel centres), "rect" keeps the
whole rectangle. A pair outside that ellipse fails the blend's cut-off alpha >= 1/255 at every
pixel, so the blended pairs and the images do not change; only the pairs the blend visits do
(Speedy-Splat's SnugBox and AccuTile, gsplat's opacity-aware radius). Each tile's list is front to
back (camera z, ties by Gaussian index).

Host ordering (``sort = "host"``, the CPU path):
1. the visible Gaussians are sorted by depth (numpy stable argsort of N depths);
2. the sorted list is cut into SCATTER_CHUNKS consecutive chunks; count_per_tile counts each
   chunk's entries per tile (by_chunk; parallel over the Gaussians in id order, integer atomics);
3. scan_chunk_counts: an exclusive scan over tiles, and within a tile over chunks, gives each
   tile's range and each chunk its first position in every tile's list;
4. scatter_in_depth_order: each chunk appends its Gaussians, in sorted order, to their tiles from
   its own positions (one task per chunk), so every list comes out front to back without a
   per-pair sort: chunk c's entries of a tile follow chunk c - 1's. O(K), parallel over chunks,
   and the same lists on any number of cores (one serial pass before session 15).
Device ordering (``sort = "device"``, the GPU path; nothing leaves the device): count_per_tile
(per tile) and scan_tile_counts give the ranges, then a bitonic sort of the visible Gaussians by (float32 depth, id) gives each its depth rank, every
intersection is emitted with the key (tile, rank), and a second bitonic sort of those keys lays the
lists out tile by tile, each front to back. Both sorts have unique keys, so the lists equal the
host path's wherever float32 separates the depths.
"""


import numpy as np
import taichi as ti

from dpgs_ti.balance import task_count, task_of

# The power tests (here and in blend_rows' row test) keep a pair when its largest power is within
# this margin below the blend's threshold: float rounding in the per-pixel power can never turn a
# skipped pair into a blended one.
CUTOFF_MARGIN = 1e-2

# chunks of the host path's scatter: a fixed number, not the thread count, so that the work split
# never depends on the machine; 16 keep 2-8 cores busy though the front (larger) Gaussians' chunks
# list more tiles
SCATTER_CHUNKS = 16

# pads a bitonic sort up to a power of two: above every real key (float32 depth bits of a finite
# positive depth stay below 0x7F800000, tile indices below 2^31 - 1)
SORT_PAD_HIGH = 0x7FFFFFFF


@ti.func
def sort_pad_key():
    return (ti.cast(SORT_PAD_HIGH, ti.i64) << 32) | ti.cast(SORT_PAD_HIGH, ti.i64)


@ti.func
def cutoff_power(opacity, log_alpha_min):
    """The power a pair needs to reach alpha = o G >= alpha_min, less the margin; +inf for o = 0."""
    return log_alpha_min - ti.log(opacity) - CUTOFF_MARGIN


@ti.func
def box_reached(mean, conic, floor, x_lo, x_hi, y_lo, y_hi):
    """Whether the power -Q/2, Q = a u^2 + 2 b u v + c v^2 (u, v: offsets from the mean), reaches
    ``floor`` somewhere in the box [x_lo, x_hi] x [y_lo, y_hi] (pixels). Exact: Q is convex, so
    outside the box around the mean its minimum lies on an edge, where it is a 1-D quadratic
    minimised at its clamped stationary point."""
    a, b, c = conic[0], conic[1], conic[2]
    u0, u1 = x_lo - mean[0], x_hi - mean[0]
    v0, v1 = y_lo - mean[1], y_hi - mean[1]
    q = 0.0
    if not (u0 <= 0.0 and u1 >= 0.0 and v0 <= 0.0 and v1 >= 0.0):
        q = ti.math.inf
        for side in ti.static(range(2)):
            u = ti.select(side == 0, u0, u1)
            v = ti.min(v1, ti.max(v0, -b * u / c))
            q = ti.min(q, a * u * u + 2.0 * b * u * v + c * v * v)
            v_edge = ti.select(side == 0, v0, v1)
            u_edge = ti.min(u1, ti.max(u0, -b * v_edge / a))
            q = ti.min(q, a * u_edge * u_edge + 2.0 * b * u_edge * v_edge + c * v_edge * v_edge)
    return -0.5 * q >= floor


@ti.func
def chunk_start(c, n_visible):
    """First sorted position of chunk ``c`` (of SCATTER_CHUNKS) of ``n_visible`` Gaussians."""
    return ti.cast(ti.cast(c, ti.i64) * n_visible // SCATTER_CHUNKS, ti.i32)


@ti.func
def chunk_of(k, n_visible):
    """The chunk holding sorted position ``k``: the largest c with chunk_start(c) <= k."""
    return ti.cast(((ti.cast(k, ti.i64) + 1) * SCATTER_CHUNKS - 1) // n_visible, ti.i32)


@ti.func
def listed_tiles(rect, mean, conic, opacity, cull: ti.template(), tile: ti.template(), log_alpha_min):
    """(rect, floor): the tile rectangle to walk and the power a tile must reach. ``cull`` "box"
    or "snug": the 3-sigma rectangle cut to the bounding box of the ellipse Q <= -2 floor (half
    widths sqrt(-2 floor Sigma_xx), sqrt(-2 floor Sigma_yy), Sigma the inverse conic)."""
    floor = -ti.math.inf
    out = rect
    if ti.static(cull != "rect"):
        floor = cutoff_power(opacity, log_alpha_min)
        q_max = -2.0 * floor
        if q_max > 0.0:
            a, b, c = conic[0], conic[1], conic[2]
            det = a * c - b * b
            hx = ti.sqrt(q_max * c / det)
            hy = ti.sqrt(q_max * a / det)
            out = ti.Vector([ti.max(rect[0], ti.cast(ti.floor((mean[0] - hx) / tile), ti.i32)),
                             ti.max(rect[1], ti.cast(ti.floor((mean[1] - hy) / tile), ti.i32)),
                             ti.min(rect[2], ti.cast(ti.floor((mean[0] + hx) / tile), ti.i32)),
                             ti.min(rect[3], ti.cast(ti.floor((mean[1] + hy) / tile), ti.i32))])
        else:
            out = ti.Vector([0, 0, -1, -1])
    return out, floor


@ti.func
def tile_listed(tx, ty, mean, conic, floor, cull: ti.template(), tile: ti.template(), width, height):
    """Whether tile (tx, ty) of a Gaussian's walked rectangle goes into its list: ``cull`` "snug"
    tests it exactly, the others keep every tile of the rectangle."""
    keep = True
    if ti.static(cull == "snug"):
        x_lo, y_lo = tx * tile, ty * tile
        keep = box_reached(mean, conic, floor, ti.cast(x_lo, float), ti.cast(ti.min(x_lo + tile, width) - 1, float),
                           ti.cast(y_lo, float), ti.cast(ti.min(y_lo + tile, height) - 1, float))
    return keep


CULL_RULES = ("rect", "box", "snug")


def binning_kernels(tile: int, cull: str, log_alpha_min: float):
    """(count_per_tile, scatter_in_depth_order, emit_tile_keys) for one tile size and culling rule
    (RasterConfig.tile_cull: one of CULL_RULES)."""
    if cull not in CULL_RULES:
        raise ValueError(f"tile culling {cull!r}; expected one of {', '.join(CULL_RULES)}")
    return _binning_kernels(int(tile), str(cull), float(log_alpha_min))


_KERNELS = {}


def _binning_kernels(tile, cull, log_alpha_min):
    key = (tile, cull, log_alpha_min)
    if key in _KERNELS:
        return _KERNELS[key]

    @ti.kernel
    def count_per_tile(n: ti.i32, slot: ti.i32, width: ti.i32, height: ti.i32, radius: ti.template(),
                       rect: ti.template(), mean2d: ti.template(), conic: ti.template(), opacity: ti.template(),
                       rank: ti.template(), n_visible: ti.i32, cursor: ti.template(), by_chunk: ti.template()):
        """Entries per tile, cursor[slot, t] (device path); with ``by_chunk``, per chunk of the depth
        order and tile, cursor[c, t] with c the chunk of rank[slot, i] among ``n_visible`` (host
        path). Integer atomic adds: exact in any order. Zero ``cursor`` first."""
        tiles_x = (width + tile - 1) // tile
        for i in range(n):
            if radius[slot, i] > 0:
                m, con = mean2d[slot, i], conic[slot, i]
                r, floor = listed_tiles(rect[slot, i], m, con, opacity[slot, i], cull, tile, log_alpha_min)
                for ty in range(r[1], r[3] + 1):
                    for tx in range(r[0], r[2] + 1):
                        if tile_listed(tx, ty, m, con, floor, cull, tile, width, height):
                            t = ty * tiles_x + tx
                            if ti.static(by_chunk):
                                ti.atomic_add(cursor[chunk_of(rank[slot, i], n_visible), t], 1)
                            else:
                                ti.atomic_add(cursor[slot, t], 1)

    @ti.kernel
    def scatter_in_depth_order(n_visible: ti.i32, slot: ti.i32, width: ti.i32, height: ti.i32,
                               order: ti.template(), rect: ti.template(), mean2d: ti.template(),
                               conic: ti.template(), opacity: ti.template(), chunk_cursor: ti.template(),
                               ids: ti.template()):
        """Each chunk's Gaussians, in sorted order, into their tiles' lists at the chunk's positions
        (scan_chunk_counts), advancing them."""
        tiles_x = (width + tile - 1) // tile
        for i in range(task_count(SCATTER_CHUNKS)):  # one chunk per task, in parallel (dpgs_ti.balance)
            c = task_of(i, SCATTER_CHUNKS)
            if c >= 0:
                for k in range(chunk_start(c, n_visible), chunk_start(c + 1, n_visible)):
                    g = order[slot, k]
                    m, con = mean2d[slot, g], conic[slot, g]
                    r, floor = listed_tiles(rect[slot, g], m, con, opacity[slot, g], cull, tile, log_alpha_min)
                    for ty in range(r[1], r[3] + 1):
                        for tx in range(r[0], r[2] + 1):
                            if tile_listed(tx, ty, m, con, floor, cull, tile, width, height):
                                t = ty * tiles_x + tx
                                ids[slot, chunk_cursor[c, t]] = g
                                chunk_cursor[c, t] += 1

    @ti.kernel
    def emit_tile_keys(n: ti.i32, slot: ti.i32, width: ti.i32, height: ti.i32, radius: ti.template(),
                       rect: ti.template(), mean2d: ti.template(), conic: ti.template(), opacity: ti.template(),
                       rank: ti.template(), keys: ti.template(), values: ti.template(), emitted: ti.template()):
        """Every intersection as key (tile << 32 | depth rank), value Gaussian id, in any order;
        emitted[0] counts them (zero it first)."""
        tiles_x = (width + tile - 1) // tile
        for i in range(n):
            if radius[slot, i] > 0:
                m, con = mean2d[slot, i], conic[slot, i]
                r, floor = listed_tiles(rect[slot, i], m, con, opacity[slot, i], cull, tile, log_alpha_min)
                for ty in range(r[1], r[3] + 1):
                    for tx in range(r[0], r[2] + 1):
                        if tile_listed(tx, ty, m, con, floor, cull, tile, width, height):
                            k = ti.atomic_add(emitted[0], 1)
                            keys[k] = (ti.cast(ty * tiles_x + tx, ti.i64) << 32) | ti.cast(rank[i], ti.i64)
                            values[k] = i

    _KERNELS[key] = (count_per_tile, scatter_in_depth_order, emit_tile_keys)
    return _KERNELS[key]


@ti.kernel
def clear_tile_counts(slot: ti.i32, n_tiles: ti.i32, cursor: ti.template()):
    for k in range(n_tiles):
        cursor[slot, k] = 0


@ti.kernel
def scan_tile_counts(slot: ti.i32, n_tiles: ti.i32, cursor: ti.template(), ranges: ti.template()) -> ti.i32:
    """Turn per-tile counts (in ``cursor``) into [start, end) ranges; cursor becomes the start."""
    total = 0
    ti.loop_config(serialize=True)
    for k in range(n_tiles):
        count = cursor[slot, k]
        ranges[slot, k] = ti.Vector([total, total + count])
        cursor[slot, k] = total
        total += count
    return total


@ti.kernel
def clear_chunk_counts(n_tiles: ti.i32, chunk_cursor: ti.template()):
    for c, k in ti.ndrange(SCATTER_CHUNKS, n_tiles):
        chunk_cursor[c, k] = 0


@ti.kernel
def scan_chunk_counts(slot: ti.i32, n_tiles: ti.i32, chunk_cursor: ti.template(), ranges: ti.template()) -> ti.i32:
    """Turn per-chunk, per-tile counts into each tile's [start, end) range and each chunk's first
    position in the tile's list (chunks in order within a tile); returns the total."""
    total = 0
    ti.loop_config(serialize=True)
    for k in range(n_tiles):
        start = total
        for c in range(SCATTER_CHUNKS):
            count = chunk_cursor[c, k]
            chunk_cursor[c, k] = total
            total += count
        ranges[slot, k] = ti.Vector([start, total])
    return total


@ti.kernel
def read_depths(n: ti.i32, slot: ti.i32, radius: ti.template(), depth: ti.template(), out: ti.types.ndarray()):
    """Depth of each Gaussian, +inf where it is culled, into a host array (N,)."""
    for i in range(n):
        out[i] = depth[slot, i] if radius[slot, i] > 0 else ti.math.inf


@ti.kernel
def write_order(n_visible: ti.i32, slot: ti.i32, ids: ti.types.ndarray(), order: ti.template(), rank: ti.template()):
    """order[slot, :n_visible] = ids and each listed Gaussian's position there, rank[slot, ids[k]] = k."""
    for k in range(n_visible):
        order[slot, k] = ids[k]
        rank[slot, ids[k]] = k


def depth_order(depth_or_inf: np.ndarray) -> np.ndarray:
    """Ids of the visible Gaussians (finite depth) sorted front to back, ties by id. (N,) -> (V,)."""
    visible = np.flatnonzero(np.isfinite(depth_or_inf))
    return visible[np.argsort(depth_or_inf[visible], kind="stable")].astype(np.int32)


# -- device ordering ------------------------------------------------------------------------------
@ti.kernel
def depth_keys(n: ti.i32, size: ti.i32, slot: ti.i32, radius: ti.template(), depth: ti.template(),
               keys: ti.template(), values: ti.template()) -> ti.i32:
    """keys[i] = float32 depth bits << 32 | i for the visible Gaussians (positive floats order as
    their bits do), the pad key for the rest and the padding up to ``size``; returns the count
    of visible Gaussians."""
    visible = 0
    for i in range(size):
        key = sort_pad_key()
        if i < n:
            if radius[slot, i] > 0:
                bits = ti.bit_cast(ti.cast(depth[slot, i], ti.f32), ti.i32)
                key = (ti.cast(bits, ti.i64) << 32) | ti.cast(i, ti.i64)
                visible += 1
        keys[i] = key
        values[i] = i
    return visible


@ti.kernel
def ranks_from_sorted(n_visible: ti.i32, slot: ti.i32, values: ti.template(), rank: ti.template(),
                      order: ti.template()):
    for k in range(n_visible):
        g = values[k]
        rank[g] = k
        order[slot, k] = g


@ti.kernel
def pad_keys(start: ti.i32, size: ti.i32, keys: ti.template()):
    for k in range(start, size):
        keys[k] = sort_pad_key()


@ti.kernel
def bitonic_stage(size: ti.i32, block: ti.i32, stride: ti.i32, keys: ti.template(), values: ti.template()):
    """One compare-exchange stage of a bitonic sort of keys[:size] (size a power of two)."""
    for i in range(size):
        partner = i ^ stride
        if partner > i:
            ascending = (i & block) == 0
            ka, kb = keys[i], keys[partner]
            if (ka > kb) == ascending:
                keys[i] = kb
                keys[partner] = ka
                va = values[i]
                values[i] = values[partner]
                values[partner] = va


def bitonic_sort(keys, values, size: int):
    """Sort keys[:size] ascending with values alongside; size a power of two (padded with the pad key)."""
    block = 2
    while block <= size:
        stride = block // 2
        while stride >= 1:
            bitonic_stage(size, block, stride, keys, values)
            stride //= 2
        block *= 2


@ti.kernel
def copy_sorted_ids(n_isect: ti.i32, slot: ti.i32, values: ti.template(), ids: ti.template()):
    for k in range(n_isect):
        ids[slot, k] = values[k]
