"""Tile binning and depth ordering (no gradients).

Every visible Gaussian (radius > 0) is listed in each 16x16 tile its 3-sigma rectangle touches;
each tile's list is front to back (camera z, ties broken by Gaussian index). Steps:
1. count_per_tile: atomic per-tile counts from the rectangles;
2. an exclusive scan of the counts gives each tile's range (host side, n_tiles values);
3. the visible Gaussians are sorted by depth (numpy stable argsort of N depths);
4. scatter_in_depth_order: one serial pass over the sorted Gaussians appends each to its tiles,
   so every list comes out ordered without a per-pair sort. O(K) and deterministic.
"""


import numpy as np
import taichi as ti


@ti.kernel
def clear_tile_counts(slot: ti.i32, n_tiles: ti.i32, cursor: ti.template()):
    for k in range(n_tiles):
        cursor[slot, k] = 0


@ti.kernel
def count_per_tile(n: ti.i32, slot: ti.i32, tiles_x: ti.i32, radius: ti.template(), rect: ti.template(),
                   cursor: ti.template()):
    for i in range(n):
        if radius[slot, i] > 0:
            r = rect[slot, i]
            for ty in range(r[1], r[3] + 1):
                for tx in range(r[0], r[2] + 1):
                    ti.atomic_add(cursor[slot, ty * tiles_x + tx], 1)


@ti.kernel
def scatter_in_depth_order(n_visible: ti.i32, slot: ti.i32, tiles_x: ti.i32, order: ti.template(),
                           rect: ti.template(), cursor: ti.template(), ids: ti.template()):
    ti.loop_config(serialize=True)
    for k in range(n_visible):
        g = order[slot, k]
        r = rect[slot, g]
        for ty in range(r[1], r[3] + 1):
            for tx in range(r[0], r[2] + 1):
                tile = ty * tiles_x + tx
                ids[slot, cursor[slot, tile]] = g
                cursor[slot, tile] += 1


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
def read_depths(n: ti.i32, slot: ti.i32, radius: ti.template(), depth: ti.template(), out: ti.types.ndarray()):
    """Depth of each Gaussian, +inf where it is culled, into a host array (N,)."""
    for i in range(n):
        out[i] = depth[slot, i] if radius[slot, i] > 0 else ti.math.inf


@ti.kernel
def write_order(n_visible: ti.i32, slot: ti.i32, ids: ti.types.ndarray(), order: ti.template()):
    for k in range(n_visible):
        order[slot, k] = ids[k]


def depth_order(depth_or_inf: np.ndarray) -> np.ndarray:
    """Ids of the visible Gaussians (finite depth) sorted front to back, ties by id. (N,) -> (V,)."""
    visible = np.flatnonzero(np.isfinite(depth_or_inf))
    return visible[np.argsort(depth_or_inf[visible], kind="stable")].astype(np.int32)
