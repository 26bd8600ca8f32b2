"""Differentiable planar-Gaussian splatting.

    renderer = Renderer(height, width)                 # frame buffers for 2 views at once
    renderer.render(store, camera, slot=0)             # without gradients, outside any Tape
    with ti.ad.Tape(loss):
        renderer.render(store, camera, slot=0)         # projection (Taichi AD) + blend (hand-written)
        some_loss_kernel(renderer.frames, ...)         # writes loss[None]
    # store.mean.grad, quat.grad, log_scale.grad, opacity.grad, sh.grad now hold dL/dparam

Outputs land in ``renderer.frames`` (fields.frame.FrameBuffers) at the given slot: colour,
alpha, blended camera-space normal, plane distance and unbiased depth (see blend.py, project.py).
"""

from __future__ import annotations

import math

import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import RasterConfig
from dpgs_ti.render.binning import (CULL_RULES, SCATTER_CHUNKS, binning_kernels, bitonic_sort, clear_chunk_counts,
                                   clear_tile_counts, copy_sorted_ids, depth_keys, depth_order, pad_keys,
                                   ranks_from_sorted, read_depths, scan_chunk_counts, scan_tile_counts, write_order)
from dpgs_ti.render.blend import blend_kernels, clear_absgrad, unbiased_depth
from dpgs_ti.render.blend_rows import GRAD_SIZE, RECORD_SIZE, backward_bands, row_blend_kernels
from dpgs_ti.render.project import projection_kernel
from fields.frame import FrameBuffers, ProjectedBuffers, SortScratch, TileLists
from fields.gaussians import GaussianStore


class Renderer:
    """Owns the per-view buffers of up to ``slots`` views of at most ``height`` x ``width`` pixels."""

    def __init__(self, height: int, width: int, slots: int = 2, cfg: RasterConfig = RasterConfig(),
                 capacity: int = 1024):
        settings = arch.settings()
        for name, value, allowed in (("blend_variant", cfg.blend_variant, ("auto", "rows", "pixels")),
                                     ("tile_cull", cfg.tile_cull, ("auto",) + CULL_RULES),
                                     ("sort", cfg.sort, ("auto", "host", "device"))):
            if value not in allowed:
                raise ValueError(f"RasterConfig.{name} is {value!r}; expected {', '.join(allowed)}")
        if cfg.backward_row_bands < 0 or (cfg.backward_row_bands and cfg.tile_size % cfg.backward_row_bands):
            raise ValueError(f"RasterConfig.backward_row_bands is {cfg.backward_row_bands}; expected 0 (auto) or a "
                             f"divisor of tile_size {cfg.tile_size}")
        self.cfg = cfg
        on_cpu = settings.arch == "cpu"
        self.blend_variant = cfg.blend_variant if cfg.blend_variant != "auto" else ("rows" if on_cpu else "pixels")
        self.sort = cfg.sort if cfg.sort != "auto" else ("host" if on_cpu else "device")
        self.tile_cull = cfg.tile_cull if cfg.tile_cull != "auto" else (
            "box" if self.blend_variant == "rows" else "snug")
        self._count, self._scatter, self._emit_keys = binning_kernels(cfg.tile_size, self.tile_cull,
                                                                      math.log(cfg.alpha_min))
        self._sort_scratch = None  # device sort: grown on demand
        self.frames = FrameBuffers(height, width, slots)
        self.proj = ProjectedBuffers(capacity, slots)
        self._records_tree = None
        self._allocate_records(capacity, slots)
        t = cfg.tile_size
        self.max_tiles = ((width + t - 1) // t) * ((height + t - 1) // t)
        self.tiles = TileLists(self.max_tiles, max(4 * capacity, 1 << 16), slots, SCATTER_CHUNKS)
        self.backward_bands = backward_bands(cfg, self.max_tiles)
        self._isect_sums = None  # rows backward: per-intersection gradient sums, grown on demand
        self.last_counts = [dict() for _ in range(slots)]  # intersections / visible per slot

        @ti.ad.grad_replaced
        def blend(slot, geometry, width, height, background, n_gaussians):
            self._blend_forward(slot, geometry, True, width, height, background, n_gaussians)

        @ti.ad.grad_for(blend)
        def blend_grad(slot, geometry, width, height, background, n_gaussians):
            p = self.proj
            if self.blend_variant == "rows":
                *_, backward, scatter = row_blend_kernels(self.cfg, geometry, True, self.backward_bands)
                n_isect = self.last_counts[slot]["intersections"]
                sums = self._isect_sum_buffer(n_isect)
                backward(slot, width, height, self.tiles.ids, self.tiles.ranges, self._records, self.tiles.row_masks,
                         *self.frames.blend_outputs(), sums)
                scatter(n_isect, slot, self.tiles.ids, sums, *p.splats(), p.absgrad2d)
            else:
                _, backward = blend_kernels(self.cfg, geometry)
                backward(slot, width, height, background, self.tiles.ids, self.tiles.ranges, *p.splats(),
                         p.absgrad2d, *self.frames.blend_outputs())

        self._blend = blend

    def _blend_forward(self, slot, geometry, color, width, height, background, n_gaussians):
        if self.blend_variant == "rows":
            pack, row_masks, forward, _, _ = row_blend_kernels(self.cfg, geometry, color, self.backward_bands)
            pack(n_gaussians, slot, *self.proj.splats(), self._records)
            t = self.tiles
            row_masks(slot, width, height, t.ids, t.ranges, self._records, t.row_masks)
            forward(slot, width, height, background, t.ids, t.ranges, self._records, t.row_masks,
                    *self.frames.blend_outputs())
        else:
            forward, _ = blend_kernels(self.cfg, geometry, color)
            forward(slot, width, height, background, self.tiles.ids, self.tiles.ranges, *self.proj.splats(),
                    *self.frames.blend_outputs())

    def _allocate_records(self, capacity: int, slots: int):
        """Packed per-Gaussian inputs of the rows blend (blend_rows.pack_records), (slots, capacity),
        in a tree of their own that growth frees."""
        if self._records_tree is not None:
            self._records_tree.destroy()
        builder = ti.FieldsBuilder()
        self._records = ti.Vector.field(RECORD_SIZE, arch.settings().real)
        builder.dense(ti.ij, (slots, capacity)).place(self._records)
        self._records_tree = builder.finalize()
        ti.sync()  # materialise now: see fields.frame.FieldGroup._allocate

    def _isect_sum_buffer(self, n_isect: int):
        """(bands, intersections) gradient sums of the rows backward, grown by doubling."""
        old = self._isect_sums
        if old is None or old.shape[0] != self.backward_bands or old.shape[1] < n_isect:
            size = max(n_isect, 1 << 16) if old is None else max(n_isect, 2 * old.shape[1])
            self._isect_sums = ti.Vector.ndarray(GRAD_SIZE, arch.settings().real,
                                                 shape=(self.backward_bands, size))
        return self._isect_sums

    # -- buffer growth --------------------------------------------------------------------------
    def _ensure_gaussian_capacity(self, n: int):
        if n > self.proj.capacity:
            cap = self.proj.capacity
            while cap < n:
                cap *= 2
            self.proj.destroy()
            self.proj = ProjectedBuffers(cap, self.frames.slots)
            self._allocate_records(cap, self.frames.slots)

    def _ensure_list_capacity(self, k: int):
        if k > self.tiles.capacity:
            cap = self.tiles.capacity
            while cap < k:
                cap *= 2
            old = self.tiles
            self.tiles = TileLists(self.max_tiles, cap, self.frames.slots, SCATTER_CHUNKS)
            # keep the other slots' lists (a reference view's backward may still need them)
            for name in ("ids", "row_masks"):  # (slots, capacity) per list entry
                entries = np.zeros((old.slots, cap), dtype=np.int32)
                entries[:, : old.capacity] = getattr(old, name).to_numpy()
                getattr(self.tiles, name).from_numpy(entries)
            self.tiles.ranges.from_numpy(old.ranges.to_numpy())
            self.tiles.cursor.from_numpy(old.cursor.to_numpy())
            self.tiles.chunk_cursor.from_numpy(old.chunk_cursor.to_numpy())  # the host path's positions
            old.destroy()

    # -- stages ---------------------------------------------------------------------------------
    def _project(self, store: GaussianStore, camera: Camera, slot: int, sh_degree: int, color: bool = True):
        projection_kernel(self.cfg, store.n_sh, color)(store, self.proj, slot, camera, sh_degree)

    def _scratch(self, size: int) -> SortScratch:
        """Device-sort scratch for ``size`` keys (rounded up to a power of two) and the store."""
        size = 1 << max(size - 1, 1).bit_length()
        s = self._sort_scratch
        if s is None or s.size < size or s.n_gaussians < self.proj.capacity:
            if s is not None:
                s.destroy()
            s = self._sort_scratch = SortScratch(max(size, 1 << 16), self.proj.capacity)
        return s

    def _order_on_host(self, n: int, slot: int, width: int, height: int, n_tiles: int) -> tuple[int, int]:
        """Sort on the host, then count, scan and scatter by chunks (binning); (visible, entries)."""
        p = self.proj
        depths = np.empty(n, dtype=arch.settings().np_real)
        read_depths(n, slot, p.radius, p.depth, depths)
        order = depth_order(depths)
        visible = len(order)
        write_order(visible, slot, order, p.order, p.rank)
        clear_chunk_counts(n_tiles, self.tiles.chunk_cursor)
        self._count(n, slot, width, height, p.radius, *p.tile_footprints(), p.rank, visible, self.tiles.chunk_cursor,
                    True)
        total = scan_chunk_counts(slot, n_tiles, self.tiles.chunk_cursor, self.tiles.ranges)
        self._ensure_list_capacity(total)
        self._scatter(visible, slot, width, height, p.order, *p.tile_footprints(), self.tiles.chunk_cursor,
                      self.tiles.ids)
        return visible, total

    def _order_on_device(self, n: int, slot: int, width: int, height: int, n_tiles: int) -> tuple[int, int]:
        """Count and scan per tile, then two bitonic sorts (binning); (visible, entries)."""
        p = self.proj
        clear_tile_counts(slot, n_tiles, self.tiles.cursor)
        self._count(n, slot, width, height, p.radius, *p.tile_footprints(), p.rank, 0, self.tiles.cursor, False)
        total = scan_tile_counts(slot, n_tiles, self.tiles.cursor, self.tiles.ranges)
        self._ensure_list_capacity(total)
        s = self._scratch(max(n, total))
        size = 1 << max(n - 1, 1).bit_length()
        visible = depth_keys(n, size, slot, p.radius, p.depth, s.keys, s.values)
        bitonic_sort(s.keys, s.values, size)
        ranks_from_sorted(visible, slot, s.values, s.rank, p.order)
        s.counter[0] = 0
        self._emit_keys(n, slot, width, height, p.radius, *p.tile_footprints(), s.rank, s.keys, s.values,
                        s.counter)
        size = 1 << max(total - 1, 1).bit_length()
        pad_keys(total, size, s.keys)
        bitonic_sort(s.keys, s.values, size)
        copy_sorted_ids(total, slot, s.values, self.tiles.ids)
        return visible, total

    @ti.ad.no_grad
    def _bin(self, n: int, slot: int, width: int, height: int):
        t = self.cfg.tile_size
        n_tiles = ((width + t - 1) // t) * ((height + t - 1) // t)
        order = self._order_on_host if self.sort == "host" else self._order_on_device
        visible, total = order(n, slot, width, height, n_tiles)
        self.last_counts[slot] = {"intersections": total, "visible": visible}
        clear_absgrad(n, slot, self.proj.absgrad2d)

    def render(self, store: GaussianStore, camera: Camera, slot: int = 0, background=(0.0, 0.0, 0.0),
               geometry: bool = True, sh_degree: int | None = None, color: bool = True):
        """Render ``store`` seen by ``camera`` into frame slot ``slot``.

        geometry: also blend normal and distance and compute the unbiased depth (False: colour and
        alpha only, faster). color: False skips the SH colour and leaves the slot's colour buffer as
        it was (a depth-only render; it has no backward, so no active tape may record it).
        sh_degree: active SH degree (default: all the store has).
        Under a ti.ad.Tape the call is recorded and the backward reaches the store's parameters.
        """
        if not (color or geometry):
            raise ValueError("render: nothing to render (color and geometry both off)")
        if not color and ti.lang.impl.get_runtime().target_tape is not None:
            raise ValueError("render(color=False) has no backward: pause the tape around it "
                             "(dpgs_ti.train.tape_paused)")
        if not self.frames.fits(camera.height, camera.width):
            raise ValueError(f"camera {camera.name!r} is {camera.width}x{camera.height}, larger than the "
                             f"renderer's {self.frames.width}x{self.frames.height} buffers")
        if not 0 <= slot < self.frames.slots:
            raise ValueError(f"slot {slot} outside 0..{self.frames.slots - 1}")
        degree = store.sh_degree if sh_degree is None else min(int(sh_degree), store.sh_degree)
        self._ensure_gaussian_capacity(store.capacity)
        self._project(store, camera, slot, degree, color)
        self._bin(store.count, slot, camera.width, camera.height)
        self.frames.sizes[slot] = (camera.height, camera.width)
        if color:
            self._blend(slot, geometry, camera.width, camera.height, ti.math.vec3(*background), store.count)
        else:
            self._blend_forward(slot, geometry, False, camera.width, camera.height, ti.math.vec3(*background),
                                store.count)
        if geometry:
            unbiased_depth(slot, camera.width, camera.height,
                           ti.math.vec4(camera.fx, camera.fy, camera.cx, camera.cy), self.cfg.depth_eps,
                           self.frames.normal, self.frames.dist, self.frames.depth)
