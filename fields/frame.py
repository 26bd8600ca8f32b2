"""Per-view buffers: the renderer's frame outputs and its per-Gaussian projected records.

Several views' buffers exist at once: every field has a leading ``slot`` axis (slot 0 is the
reference view rendered with gradients, slot 1 the neighbour rendered without, by convention of
the training loop), so that one compiled kernel serves every slot.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

from dpgs_ti import arch
from fields.zeroing import zero_images, zero_slot_first


class FieldGroup:
    """Fields of one shape allocated together in one SNode tree, so that a group can be freed
    with ``destroy()`` when it is replaced by a larger one (Taichi allows at most 512 trees)."""

    def _allocate(self, *groups: tuple):
        """groups: (shape, specs) pairs; specs: name -> (n components or None for a scalar, dtype,
        needs_grad)."""
        builder = ti.FieldsBuilder()
        for shape, specs in groups:
            axes = (ti.i, ti.ij, ti.ijk)[len(shape) - 1]
            for name, (n, dtype, needs_grad) in specs.items():
                f = ti.field(dtype, needs_grad=needs_grad) if n is None else \
                    ti.Vector.field(n, dtype, needs_grad=needs_grad)
                builder.dense(axes, shape).place(f)
                if needs_grad:
                    builder.dense(axes, shape).place(f.grad)
                setattr(self, name, f)
        self._tree = builder.finalize()
        # Taichi checks new matrix fields at the next materialisation; one whose tree is destroyed
        # before that check crashes it (a group replaced before any kernel ran). Materialise now.
        ti.sync()

    def destroy(self):
        self._tree.destroy()

    @property
    def tree_id(self) -> int:
        return self._tree.id


class FrameBuffers(FieldGroup):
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
        self._allocate(((self.slots, self.height, self.width), {
            "color": (3, real, True), "alpha": (None, real, True), "normal": (3, real, True),
            "dist": (None, real, True), "depth": (None, real, True), "final_T": (None, real, False),
            "n_walked": (None, ti.i32, False)}))
        self.sizes = [(0, 0)] * self.slots  # (height, width) of the camera last rendered per slot

    def fits(self, height: int, width: int) -> bool:
        return height <= self.height and width <= self.width

    def gradients(self) -> tuple:
        """The gradient fields (dL/d colour, alpha, normal, dist, depth)."""
        return self.color.grad, self.alpha.grad, self.normal.grad, self.dist.grad, self.depth.grad

    def clear_gradients(self):
        """Zero every slot's gradients (loss kernels accumulate into them)."""
        zero_images(self.gradients(), self.slots, self.height, self.width)

    def blend_outputs(self) -> tuple:
        """The fields the blend writes, in the order of the blend kernels' parameters (color, alpha,
        normal, dist, final_T, n_walked): every call site takes them from here, so that no two can be
        swapped."""
        return self.color, self.alpha, self.normal, self.dist, self.final_T, self.n_walked

    def surface(self) -> tuple:
        """The rendered surface in the order of the two-view kernels' parameters (depth, normal, dist)."""
        return self.depth, self.normal, self.dist

    def to_numpy(self, slot: int) -> dict:
        """The slot's outputs cropped to its camera: color (H, W, 3), alpha (H, W), normal (H, W, 3),
        dist (H, W), depth (H, W), final_T (H, W)."""
        h, w = self.sizes[slot]
        names = ("color", "alpha", "normal", "dist", "depth", "final_T")
        return {k: getattr(self, k).to_numpy()[slot, :h, :w] for k in names}


class ProjectedBuffers(FieldGroup):
    """Per-Gaussian projections for each slot, fields of shape (slots, capacity).

    mean2d (2) pixels; conic (3) inverse 2-D covariance (a, b, c) with power = -(a dx^2 + c dy^2)/2
    - b dx dy; opacity activated; depth camera z; color (3) RGB from SH; normal (3) camera-space
    normal facing the camera; dist plane distance -n . p_c; absgrad2d (2) the AbsGS statistic.
    radius (int pixels, 0 = culled) and the tile rectangle are computed with the projection;
    order holds the visible Gaussians' ids sorted by depth and rank each one's position in it (written
    by binning; rank on the host path only).
    """

    def __init__(self, capacity: int, slots: int = 2):
        real = arch.settings().real
        self.capacity, self.slots = int(capacity), int(slots)
        self._allocate(((self.slots, self.capacity), {
            "mean2d": (2, real, True), "conic": (3, real, True), "opacity": (None, real, True),
            "color": (3, real, True), "normal": (3, real, True), "dist": (None, real, True),
            "depth": (None, real, False), "absgrad2d": (2, real, False), "radius": (None, ti.i32, False),
            "rect": (4, ti.i32, False),  # tile x0, y0, x1, y1 (inclusive)
            "order": (None, ti.i32, False),  # Gaussian ids sorted front to back (binning)
            "rank": (None, ti.i32, False)}))  # each sorted Gaussian's position in order (host binning)

    def footprint_outputs(self) -> tuple:
        """What the projection's footprint kernel writes, in its parameters' order (mean2d, conic,
        opacity, depth, radius, rect)."""
        return self.mean2d, self.conic, self.opacity, self.depth, self.radius, self.rect

    def tile_footprints(self) -> tuple:
        """What binning reads to list a Gaussian's tiles, in the binning kernels' parameter order
        (rect, mean2d, conic, opacity)."""
        return self.rect, self.mean2d, self.conic, self.opacity

    def splats(self) -> tuple:
        """The blend's per-Gaussian inputs, in the blend kernels' parameter order (mean2d, conic,
        opacity, color, normal, dist); the backward's gradients go to their ``.grad``."""
        return self.mean2d, self.conic, self.opacity, self.color, self.normal, self.dist

    def clear_gradients(self, slot: int, n: int):
        """Zero the gradients of slot ``slot``'s first ``n`` Gaussians (the rest is never read)."""
        zero_slot_first(tuple(f.grad for f in self.splats()), slot, n)


class TileLists(FieldGroup):
    """Per-slot depth-sorted tile lists: for tile k of slot s, the Gaussian ids
    ``ids[s, ranges[s, k][0] : ranges[s, k][1]]`` in front-to-back order. ``cursor`` (slots,
    tiles) and ``chunk_cursor`` (chunks, tiles) are the binning's write positions (device and host
    path); ``row_masks`` (slots, capacity) the rows blend's rows of its tile that each listed
    Gaussian reaches (dpgs_ti.render.blend_rows)."""

    def __init__(self, n_tiles: int, capacity: int, slots: int = 2, chunks: int = 1):
        self.n_tiles, self.capacity, self.slots, self.chunks = int(n_tiles), int(capacity), int(slots), int(chunks)
        self._allocate(((self.slots, self.capacity),
                        {"ids": (None, ti.i32, False), "row_masks": (None, ti.i32, False)}),
                       ((self.slots, self.n_tiles), {"ranges": (2, ti.i32, False), "cursor": (None, ti.i32, False)}),
                       ((self.chunks, self.n_tiles), {"chunk_cursor": (None, ti.i32, False)}))
        self.counts = np.zeros(self.slots, dtype=np.int64)  # live entries per slot


class SortScratch(FieldGroup):
    """Scratch of the device depth sort (dpgs_ti.render.binning): ``keys`` (i64) and ``values`` (i32)
    of a bitonic sort, ``size`` a power of two; ``rank`` (i32) per Gaussian, ``counter`` (1,)."""

    def __init__(self, size: int, n_gaussians: int):
        self.size, self.n_gaussians = int(size), int(n_gaussians)
        self._allocate(((self.size,), {"keys": (None, ti.i64, False), "values": (None, ti.i32, False)}),
                       ((self.n_gaussians,), {"rank": (None, ti.i32, False)}),
                       ((1,), {"counter": (None, ti.i32, False)}))
