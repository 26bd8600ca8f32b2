"""Pair counts of a renderer's last forward, from its tile lists and outputs (tools/bench_render.py).

A pair is a (pixel, listed Gaussian) of the pixel's tile list. ``pairs_visited``: the listed pairs
each pixel walks; ``pairs_evaluated``: those at which the rows blend did per-pixel work (a pair
whose Gaussian misses the pixel's row costs the row one bit test, blend_rows.row_masks). Pairs
blended come from the float64 reference (reference_render.render_ref with count_pairs).
"""

import numpy as np


def pairs_visited(renderer, cam, slot: int = 0) -> int:
    """Listed pairs the last forward walked, summed over pixels: each pixel walks its tile's list up
    to n_walked, plus the pair at which it stopped (n_walked < the list's end)."""
    t = renderer.cfg.tile_size
    tiles_x = (cam.width + t - 1) // t
    ranges = renderer.tiles.ranges.to_numpy()[slot]
    walked = renderer.frames.n_walked.to_numpy()[slot, : cam.height, : cam.width].astype(np.int64)
    py, px = np.mgrid[: cam.height, : cam.width]
    tile_range = ranges[(py // t) * tiles_x + px // t]
    return int((walked - tile_range[..., 0] + (walked < tile_range[..., 1])).sum())


def pairs_evaluated(renderer, cam, slot: int = 0) -> int | None:
    """Pairs at which the rows blend's last forward did per-pixel work: a row of a tile runs its
    lanes on the listed Gaussians whose row-mask bit is set, from the list's start to the row's
    end (the pair at which its last pixel stopped, else the list's end), every in-image lane of
    the row each time; a pair whose bit is clear costs one bit test. None for the pixels blend,
    which has no row masks."""
    if renderer.blend_variant != "rows":
        return None
    t = renderer.cfg.tile_size
    tiles_x = (cam.width + t - 1) // t
    ranges = renderer.tiles.ranges.to_numpy()[slot].astype(np.int64)
    n_isect = renderer.last_counts[slot]["intersections"]
    masks = renderer.tiles.row_masks.to_numpy()[slot, :n_isect].astype(np.int64)
    walked = np.full((cam.height, tiles_x * t), -1, np.int64)
    walked[:, : cam.width] = renderer.frames.n_walked.to_numpy()[slot, : cam.height, : cam.width]
    walked = walked.reshape(cam.height, tiles_x, t)
    lanes = (walked >= 0).sum(axis=2)  # (H, tiles_x) in-image lanes per tile row
    py = np.arange(cam.height)
    start, end = (ranges[(py // t)[:, None] * tiles_x + np.arange(tiles_x)][..., i] for i in (0, 1))
    # a pixel stopped at its n_walked when that is before the end; the row runs to its last pixel's stop
    stopped_at = np.where(walked < end[..., None], walked, end[..., None] - 1)
    row_last = np.where(walked >= 0, stopped_at, -1).max(axis=2)
    total = 0
    for row in range(t):
        reached = np.concatenate([[0], np.cumsum((masks >> row) & 1)])
        on_row = py % t == row
        last = np.maximum(row_last[on_row], start[on_row] - 1)
        total += int(((reached[last + 1] - reached[start[on_row]]) * lanes[on_row]).sum())
    return total
