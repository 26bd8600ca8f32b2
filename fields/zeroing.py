"""Zeroing the live part of fields (the Trainer's gradient clearing; see Trainer.clear_gradients).
Kept apart from the layouts: Taichi kernels cannot live in a module with postponed annotations.

Each kernel zeroes a tuple of fields of one shape in one launch (a launch costs about 0.1 ms on the
CPU backend, more than zeroing a few hundred kilobytes), with the innermost axis as a serial loop
in each task: on the CPU about 4x faster than Taichi's own clearing (a struct-for over every
element), measured in docs/benchmark/speed/README.md (session 15).
"""

import taichi as ti


@ti.kernel
def zero_first(fields: ti.template(), n: ti.i32):
    """f[:n] = 0 for every field f of ``fields`` (shape (capacity,))."""
    for i in range(n):
        for f in ti.static(fields):
            f[i] = ti.zero(f[i])


@ti.kernel
def zero_slot_first(fields: ti.template(), slot: ti.i32, n: ti.i32):
    """f[slot, :n] = 0 for every field f of ``fields`` (shape (slots, capacity))."""
    for i in range(n):
        for f in ti.static(fields):
            f[slot, i] = ti.zero(f[slot, i])


@ti.kernel
def zero_images(fields: ti.template(), slots: ti.i32, height: ti.i32, width: ti.i32):
    """f[:slots, :height, :width] = 0 for every field f of ``fields`` (shape (slots, H, W)); one
    row per task."""
    for s, y in ti.ndrange(slots, height):
        for x in range(width):
            for f in ti.static(fields):
                f[s, y, x] = ti.zero(f[s, y, x])
