"""Abnormal depth edges and the random pairs of the depth-edge smoothing loss ([paper §3.2],
[method §4.4]). No gradients: the pairs are drawn before the differentiated pass, so that its
backward sees the same pairs.

* Prior-normal edge (fixed per view, computed once): the normals one pixel either side of i (left
  and right, above and below) differ by more than ``normal_edge_deg``, or one is missing; then
  dilated by ``normal_edge_dilation`` px.
* Depth edge (per rendering): i and a 4-neighbour j both have depth (alpha > min_alpha, D > 0)
  and |D_j - D_i| > depth_relative_step * D_i.
* Abnormal edge = depth edge AND NOT prior-normal edge.
* Pairs: up to ``sample_count`` abnormal pixels i (all of them when there are fewer, else a uniform
  draw without replacement) and for each a partner j uniform in the (2r+1)^2 window, j != i; a
  pair whose partner leaves the image or has no depth is marked invalid.

The abnormal pixels are listed in row-major order (per-row counts, then a prefix sum), so that a
seeded draw picks the same pixels on every backend.
"""

import math

import numpy as np
import taichi as ti

from dpgs_ti.camera import Camera
from dpgs_ti.config import EdgeConfig
from dpgs_ti.mvs.view_priors import ViewPriors, check_view


@ti.kernel
def _normal_turns(prior: ti.template(), view: ti.i32, height: ti.i32, width: ti.i32, min_cos: float,
                  raw: ti.template()):
    for y, x in ti.ndrange(height, width):
        left = prior[view, y, ti.max(x - 1, 0)]
        right = prior[view, y, ti.min(x + 1, width - 1)]
        up = prior[view, ti.max(y - 1, 0), x]
        down = prior[view, ti.min(y + 1, height - 1), x]
        raw[y, x] = ti.cast((left.dot(right) < min_cos) | (up.dot(down) < min_cos), ti.i32)


@ti.kernel
def _dilate(raw: ti.template(), radius: ti.i32, height: ti.i32, width: ti.i32, view: ti.i32, out: ti.template()):
    for y, x in ti.ndrange(height, width):
        hit = 0
        for k in range((2 * radius + 1) ** 2):
            u = ti.min(ti.max(x + k % (2 * radius + 1) - radius, 0), width - 1)
            v = ti.min(ti.max(y + k // (2 * radius + 1) - radius, 0), height - 1)
            hit |= raw[v, u]
        out[view, y, x] = hit


@ti.func
def _has_depth(depth: ti.template(), alpha: ti.template(), s: ti.i32, y: ti.i32, x: ti.i32, min_alpha) -> bool:
    return (alpha[s, y, x] > min_alpha) & (depth[s, y, x] > 0.0)


@ti.kernel
def _abnormal_edges(depth: ti.template(), alpha: ti.template(), rs: ti.i32, normal_edge: ti.template(),
                    view: ti.i32, height: ti.i32, width: ti.i32, min_alpha: float, relative_step: float,
                    depth_edge: ti.template(), abnormal: ti.template()):
    for y, x in ti.ndrange(height, width):
        edge = 0
        if _has_depth(depth, alpha, rs, y, x, min_alpha):
            d = depth[rs, y, x]
            for k in ti.static(range(4)):
                u = ti.min(ti.max(x + ti.static((1, -1, 0, 0)[k]), 0), width - 1)
                v = ti.min(ti.max(y + ti.static((0, 0, 1, -1)[k]), 0), height - 1)
                if _has_depth(depth, alpha, rs, v, u, min_alpha):
                    if ti.abs(depth[rs, v, u] - d) > relative_step * d:
                        edge = 1
        depth_edge[y, x] = edge
        abnormal[y, x] = edge * (1 - normal_edge[view, y, x])


@ti.kernel
def _count_rows(abnormal: ti.template(), height: ti.i32, width: ti.i32, row_count: ti.template()):
    for y in range(height):
        n = 0
        for x in range(width):
            n += abnormal[y, x]
        row_count[y] = n


@ti.kernel
def _row_offsets(row_count: ti.template(), height: ti.i32, row_offset: ti.template(), total: ti.template()):
    ti.loop_config(serialize=True)
    for y in range(height):
        row_offset[y] = total[None]
        total[None] += row_count[y]


@ti.kernel
def _list_edges(abnormal: ti.template(), row_offset: ti.template(), height: ti.i32, width: ti.i32,
                edge_list: ti.template()):
    for y in range(height):
        k = row_offset[y]
        for x in range(width):
            if abnormal[y, x] != 0:
                edge_list[k] = ti.math.ivec2(x, y)
                k += 1


@ti.kernel
def _make_pairs(edge_list: ti.template(), picks: ti.template(), offsets: ti.template(), n_pairs: ti.i32,
                radius: ti.i32, depth: ti.template(), alpha: ti.template(), rs: ti.i32, height: ti.i32,
                width: ti.i32, min_alpha: float, pair_i: ti.template(), pair_j: ti.template(),
                pair_valid: ti.template(), n_valid: ti.template()):
    for k in range(n_pairs):
        p = edge_list[picks[k]]
        side = 2 * radius + 1
        o = offsets[k]
        o += ti.cast(o >= side * side // 2, ti.i32)  # skip the centre: j != i
        q = p + ti.math.ivec2(o % side - radius, o // side - radius)
        valid = 0
        if q[0] >= 0 and q[0] < width and q[1] >= 0 and q[1] < height:
            valid = ti.cast(_has_depth(depth, alpha, rs, q[1], q[0], min_alpha), ti.i32)
        pair_i[k] = p
        pair_j[k] = ti.math.ivec2(ti.min(ti.max(q[0], 0), width - 1), ti.min(ti.max(q[1], 0), height - 1))
        pair_valid[k] = valid
        n_valid[None] += valid


class AbnormalEdges:
    """normal_edge (n_views, H, W) int32, fixed; depth_edge, abnormal (H, W) int32 of the last
    ``detect``; pair_i, pair_j (sample_count,) ivec2 pixel (x, y), pair_valid (sample_count,) int32,
    ``n_pairs`` (host int) pairs drawn, ``n_valid[None]`` of them valid."""

    def __init__(self, priors: ViewPriors, cfg: EdgeConfig = EdgeConfig()):
        if cfg.sample_count < 1 or cfg.partner_radius < 1:
            raise ValueError(f"EdgeConfig: sample_count and partner_radius must be >= 1, got "
                             f"{cfg.sample_count}, {cfg.partner_radius}")
        self.cfg = cfg
        self.priors = priors
        h, w = priors.height, priors.width
        self.normal_edge = ti.field(ti.i32, shape=(priors.n_views, h, w))
        self.depth_edge = ti.field(ti.i32, shape=(h, w))
        self.abnormal = ti.field(ti.i32, shape=(h, w))
        self.row_count = ti.field(ti.i32, shape=h)
        self.row_offset = ti.field(ti.i32, shape=h)
        self.n_edges = ti.field(ti.i32, shape=())
        self.edge_list = ti.Vector.field(2, ti.i32, shape=h * w)
        k = cfg.sample_count
        self.picks = ti.field(ti.i32, shape=k)
        self.offsets = ti.field(ti.i32, shape=k)
        self.pair_i = ti.Vector.field(2, ti.i32, shape=k)
        self.pair_j = ti.Vector.field(2, ti.i32, shape=k)
        self.pair_valid = ti.field(ti.i32, shape=k)
        self.n_valid = ti.field(ti.i32, shape=())
        self.n_pairs = 0
        self.size = (0, 0)
        self.slot = 0
        self._prior_normal_edges()

    def _prior_normal_edges(self):
        min_cos = math.cos(math.radians(self.cfg.normal_edge_deg))
        for view, (h, w) in enumerate(self.priors.sizes):
            _normal_turns(self.priors.normal, view, h, w, min_cos, self.abnormal)  # abnormal as scratch
            _dilate(self.abnormal, self.cfg.normal_edge_dilation, h, w, view, self.normal_edge)
        self.abnormal.fill(0)

    def detect(self, frame, camera: Camera, view: int, ref_slot: int = 0):
        """Abnormal edges of the rendered depth frame.depth[ref_slot] (alpha from frame.alpha) of
        ``view``; lists them for ``sample_pairs``. Returns self."""
        h, w = camera.height, camera.width
        check_view("edges", camera, view, self.priors, frame, ref_slot)
        cfg = self.cfg
        _abnormal_edges(frame.depth, frame.alpha, ref_slot, self.normal_edge, view, h, w, cfg.min_alpha,
                        cfg.depth_relative_step, self.depth_edge, self.abnormal)
        _count_rows(self.abnormal, h, w, self.row_count)
        self.n_edges[None] = 0
        _row_offsets(self.row_count, h, self.row_offset, self.n_edges)
        _list_edges(self.abnormal, self.row_offset, h, w, self.edge_list)
        self.size, self.slot = (h, w), ref_slot
        return self

    def sample_pairs(self, frame, rng: np.random.Generator):
        """Draw the L_ds pairs among the pixels of the last ``detect`` (same frame and slot).
        Returns self."""
        n_edges = int(self.n_edges[None])
        k = min(n_edges, self.cfg.sample_count)
        picks = np.zeros(self.cfg.sample_count, np.int32)
        offsets = np.zeros(self.cfg.sample_count, np.int32)
        if k:
            picks[:k] = np.arange(k) if n_edges <= k else np.sort(rng.choice(n_edges, size=k, replace=False))
            side = 2 * self.cfg.partner_radius + 1
            offsets[:k] = rng.integers(0, side * side - 1, size=k)
        self.picks.from_numpy(picks)
        self.offsets.from_numpy(offsets)
        self.n_valid[None] = 0
        h, w = self.size
        _make_pairs(self.edge_list, self.picks, self.offsets, k, self.cfg.partner_radius, frame.depth, frame.alpha,
                    self.slot, h, w, self.cfg.min_alpha, *self.pair_fields())
        self.n_pairs = k
        return self

    def pair_fields(self) -> tuple:
        """The drawn pairs in the order of the kernels that write and read them (pair_i, pair_j,
        pair_valid, n_valid)."""
        return self.pair_i, self.pair_j, self.pair_valid, self.n_valid

    def to_numpy(self) -> dict:
        """depth_edge, abnormal (H, W) bool of the last ``detect``; pair_i, pair_j (n_pairs, 2) int
        pixel (x, y) and pair_valid (n_pairs,) bool of the last ``sample_pairs``."""
        h, w = self.size
        n = self.n_pairs
        return {"depth_edge": self.depth_edge.to_numpy()[:h, :w].astype(bool),
                "abnormal": self.abnormal.to_numpy()[:h, :w].astype(bool),
                "pair_i": self.pair_i.to_numpy()[:n], "pair_j": self.pair_j.to_numpy()[:n],
                "pair_valid": self.pair_valid.to_numpy()[:n].astype(bool)}
