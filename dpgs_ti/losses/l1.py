"""The derivative of an L1 term, for the losses' hand-written reverse passes."""

import taichi as ti


@ti.func
def l1_gradient(d, g):
    """g * sign(d), elementwise for a vector d (0 where d = 0, as Taichi's adjoint of ti.abs). By
    selects: ``ti.math.sign`` kept its loop scalar (an 800x600 colour pass 10.0 against 4.1 ms on
    the 2-core CPU, docs/benchmark/speed/README.md, session 17)."""
    return ti.select(d > 0.0, g, 0.0) - ti.select(d < 0.0, g, 0.0)
