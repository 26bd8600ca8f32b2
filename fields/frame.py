"""Per-view buffers: the renderer's frame outputs and its per-Gaussian projected records.

Several views' buffers exist at once: every field has a leading ``slot`` axis (slot 0 is the
reference view rendered with gradients, slot 1 the neighbour rendered without, by convention of
the training loop), so that one compiled kernel serves every slot.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

from dpgs_ti import arch


class FrameBuffers:
    """Render outputs of ``slots`` views, fields of shape (slots, height, width).

    color  (3)  RGB including the background term T_final * bg
    alpha       accumulated opacity 1 - T_final
    normal (3)  alpha-blended camera-space normal (not unit length; |N| ~ alpha)
    dist        alpha-blended plane distance (scene units)
    depth       unbiased depth D = dist / -(N . r + eps), z-depth in scene units, 0 where empty
    final_T     transmittance after the last blended Gaussian (no gradient)
    n_walked    how many entries of the pixel's tile list the forward walked (no gradient)

    Float channels carry Taichi ``.grad`` fields: loss kernels write dL/d(channel) there and the
    renderer's backward reads them. ``height``/``width`` are capacities; each slot records the
    size of the camera last rendered into it.
    """

    def __init__(self, height: int, width: int, slots: int = 2):
        real = arch.settings().real
        self.height, self.width, self.slots = int(height), int(width), int(slots)
        shape = (self.slots, self.height, self.width)
        self.color = ti.Vector.field(3, real, shape=shape, needs_grad=True)
        self.alpha = ti.field(real, shape=shape, needs_grad=True)
        self.normal = ti.Vector.field(3, real, shape=shape, needs_grad=True)
        self.dist = ti.field(real, shape=shape, needs_grad=True)
        self.depth = ti.field(real, shape=shape, needs_grad=True)
        self.final_T = ti.field(real, shape=shape)
        self.n_walked = ti.field(ti.i32, shape=shape)
        self.sizes = [(0, 0)] * self.slots  # (height, width) of the camera last rendered per slot

    def fits(self, height: int, width: int) -> bool:
        return height <= self.height and width <= self.width

    def to_numpy(self, slot: int) -> dict:
        """The slot's outputs cropped to its camera: color (H, W, 3), alpha (H, W), normal (H, W, 3),
        dist (H, W), depth (H, W), final_T (H, W)."""
        h, w = self.sizes[slot]
        names = ("color", "alpha", "normal", "dist", "depth", "final_T")
        return {k: getattr(self, k).to_numpy()[slot, :h, :w] for k in names}


class ProjectedBuffers:
    """Per-Gaussian projections for each slot, fields of shape (slots, capacity).

    mean2d (2) pixels; conic (3) inverse 2-D covariance (a, b, c) with power = -(a dx^2 + c dy^2)/2
    - b dx dy; opacity activated; depth camera z; color (3) RGB from SH; normal (3) camera-space
    normal facing the camera; dist plane distance -n . p_c; absgrad2d (2) the AbsGS statistic.
    radius (int pixels, 0 = culled) and the tile rectangle are computed with the projection;
    order holds the visible Gaussians' ids sorted by depth (written by binning).
    """

    def __init__(self, capacity: int, slots: int = 2):
        real = arch.settings().real
        self.capacity, self.slots = int(capacity), int(slots)
        shape = (self.slots, self.capacity)
        self.mean2d = ti.Vector.field(2, real, shape=shape, needs_grad=True)
        self.conic = ti.Vector.field(3, real, shape=shape, needs_grad=True)
        self.opacity = ti.field(real, shape=shape, needs_grad=True)
        self.color = ti.Vector.field(3, real, shape=shape, needs_grad=True)
        self.normal = ti.Vector.field(3, real, shape=shape, needs_grad=True)
        self.dist = ti.field(real, shape=shape, needs_grad=True)
        self.depth = ti.field(real, shape=shape)
        self.absgrad2d = ti.Vector.field(2, real, shape=shape)
        self.radius = ti.field(ti.i32, shape=shape)
        self.rect = ti.Vector.field(4, ti.i32, shape=shape)  # tile x0, y0, x1, y1 (inclusive)
        self.order = ti.field(ti.i32, shape=shape)  # Gaussian ids sorted front to back (binning)


class TileLists:
    """Per-slot depth-sorted tile lists: for tile k of slot s, the Gaussian ids
    ``ids[s, ranges[s, k][0] : ranges[s, k][1]]`` in front-to-back order."""

    def __init__(self, n_tiles: int, capacity: int, slots: int = 2):
        self.n_tiles, self.capacity, self.slots = int(n_tiles), int(capacity), int(slots)
        self.ids = ti.field(ti.i32, shape=(self.slots, self.capacity))
        self.ranges = ti.Vector.field(2, ti.i32, shape=(self.slots, self.n_tiles))
        self.cursor = ti.field(ti.i32, shape=(self.slots, self.n_tiles))
        self.counts = np.zeros(self.slots, dtype=np.int64)  # live entries per slot
