"""PGSR's scale-flattening term, differentiated inside ``ti.ad.Tape``: ``ScaleFlattening.add`` adds
its weighted term to a caller-owned 0-D loss field inside the training step's Tape, whose backward
writes the gradient into ``GaussianStore.log_scale.grad``."""

import taichi as ti

from dpgs_ti.config import LossConfig


@ti.kernel
def _count_visible(radius: ti.template(), slot: ti.i32, n: ti.i32, count: ti.template()):
    for i in range(n):
        if radius[slot, i] > 0:
            count[None] += 1


@ti.kernel
def _add_min_scale(log_scale: ti.template(), radius: ti.template(), slot: ti.i32, n: ti.i32,
                   count: ti.template(), weight: float, loss: ti.template()):
    for i in range(n):
        if radius[slot, i] > 0:
            s = ti.exp(log_scale[i])
            loss[None] += weight / count[None] * ti.min(s[0], s[1], s[2])


class ScaleFlattening:
    """PGSR's flattening term: weight * mean over the Gaussians visible in ``slot`` (projected
    radius > 0) of min(exp(log_scale)) (scene units of the training frame; default weight 100)."""

    def __init__(self, cfg: LossConfig):
        self.cfg = cfg
        self.visible = ti.field(ti.i32, shape=())

    def add(self, loss, store, projected, slot: int = 0, weight: float = 1.0) -> int:
        """loss += weight * scale_weight * mean min scale; returns the number of visible Gaussians
        (nothing is added when none is visible)."""
        if projected.capacity < store.count:
            raise ValueError(f"projected buffers hold {projected.capacity} Gaussians, the store {store.count}")
        ti.ad.no_grad(self._count)(projected, slot, store.count)
        visible = int(self.visible[None])
        if visible > 0:
            _add_min_scale(store.params["log_scale"], projected.radius, slot, store.count, self.visible,
                           weight * self.cfg.scale_weight, loss)
        return visible

    def _count(self, projected, slot, n):
        self.visible[None] = 0
        _count_visible(projected.radius, slot, n, self.visible)
