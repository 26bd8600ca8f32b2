"""Zeroing the live part of a field (the Trainer's gradient clearing; see Trainer.clear_gradients).
Kept apart from the layouts: Taichi kernels cannot live in a module with postponed annotations."""

import taichi as ti


@ti.kernel
def zero_first(f: ti.template(), n: ti.i32):
    """f[:n] = 0 for a field of shape (capacity,)."""
    for i in range(n):
        f[i] = ti.zero(f[i])


@ti.kernel
def zero_slot_first(f: ti.template(), slot: ti.i32, n: ti.i32):
    """f[slot, :n] = 0 for a field of shape (slots, capacity)."""
    for i in range(n):
        f[slot, i] = ti.zero(f[slot, i])
