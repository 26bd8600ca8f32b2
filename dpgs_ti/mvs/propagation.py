"""Normal-guided depth propagation from the confident anchors ([paper §3.1.2], [method §4.3]).

Each iteration re-estimates every non-anchor pixel i from its masked 8-neighbours j: j proposes
the depth where the ray of i meets the plane through j's point with j's prior normal n_j,
d_i = d_j (n_j . r_j) / (n_j . r_i) (z = 1 rays, so d is z-depth), and the accepted proposals are
averaged; i joins the mask when one is accepted. Anchors keep their rendered depth (cfg.anchors
"keep"), or are re-estimated like every other pixel ("reaverage"). A proposal is
rejected when the ray of i grazes the plane (|n_j . r_i| / |r_i| < grazing_cos) or when the priors
of i and j disagree (n_i . n_j < normal_agreement_cos). The region grows by one 8-connected ring
per iteration. No gradients: the output is the L_dp target.

What depends on the prior alone (which neighbours may propose, and the dot products of the
proposal) is computed once per view and kept (``_plane_factors``), so that a pass reads a
neighbour's mask, depth and three factors: 10 passes at 800x600 took 30 % less
(docs/benchmark/speed/README.md, session 17). The passes visit only the 8x8 pixel blocks that an
anchor can reach in t passes (``BLOCK``): on the paper run's views, with anchors on a quarter of
the pixels, 35-42 % of the blocks, and the 10 passes took 63 % less (session 19).
"""

import weakref

import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import PropagationConfig
from dpgs_ti.mvs.geometry import mat3, pixel_ray
from dpgs_ti.mvs.view_priors import ViewPriors, check_view


# Side of the square pixel blocks the passes skip: after t passes the mask lies within t pixels
# (Chebyshev) of an anchor, so a block farther than ceil(t / BLOCK) blocks from every block holding
# an anchor stays empty and is never visited. On a DTU-like view with the object on a dark
# background (anchors on a quarter of the pixels) most of the image is skipped.
BLOCK = 8


@ti.kernel
def _seed(depth: ti.template(), rs: ti.i32, anchors: ti.template(), height: ti.i32, width: ti.i32,
          out_depth: ti.template(), out_mask: ti.template(), seeded: ti.template()):
    """Both ping-pong slots = the anchors and their depth (the blocks no pass visits keep these
    zeros); seeded[by, bx] = 1 where block (by, bx) holds an anchor."""
    for by, bx in ti.ndrange((height + BLOCK - 1) // BLOCK, (width + BLOCK - 1) // BLOCK):
        any_anchor = 0
        for dy, dx in ti.ndrange(BLOCK, BLOCK):
            y, x = by * BLOCK + dy, bx * BLOCK + dx
            if y < height and x < width:
                a = anchors[y, x]
                any_anchor |= a
                for slot in ti.static(range(2)):
                    out_mask[slot, y, x] = a
                    out_depth[slot, y, x] = depth[rs, y, x] * a
        seeded[by, bx] = ti.cast(any_anchor != 0, ti.i32)


@ti.kernel
def _reached_blocks(seeded: ti.template(), rows: ti.i32, cols: ti.i32, reach: ti.i32, active: ti.template()):
    """active[by, bx] = 1 where a seeded block lies within ``reach`` blocks (Chebyshev)."""
    for by, bx in ti.ndrange(rows, cols):
        hit = 0
        for v in range(ti.max(by - reach, 0), ti.min(by + reach + 1, rows)):
            for u in range(ti.max(bx - reach, 0), ti.min(bx + reach + 1, cols)):
                hit |= seeded[v, u]
        active[by, bx] = hit


# the 8 neighbours (du, dv) of a pixel, bit k of a pixel's ``allowed`` mask for neighbour k
NEIGHBOURS = tuple((k % 3 - 1, k // 3 - 1) for k in range(9) if k != 4)


@ti.kernel
def _plane_factors(prior: ti.template(), view: ti.i32, K_inv: ti.math.mat3, height: ti.i32, width: ti.i32,
                   grazing_cos: float, agreement_cos: float, factors: ti.template(), allowed: ti.template()):
    """What the passes need of the prior, fixed for a view: per pixel j as a proposer,
    factors = (n_j . r_j, n_j.x / fx, n_j.y / fy), so that for the pixel i = j - (du, dv)
    n_j . r_i = f0 - du f1 - dv f2 (z = 1 rays are affine in the pixel); per pixel i, bit k of
    ``allowed`` when neighbour k may propose (inside the image, not grazing, priors agreeing)."""
    for y, x in ti.ndrange(height, width):
        r_i = pixel_ray(K_inv, x, y)
        n_i = prior[view, y, x]
        factors[view, y, x] = ti.Vector([n_i.dot(r_i), n_i[0] * K_inv[0, 0], n_i[1] * K_inv[1, 1]])
        bits = 0
        for k in ti.static(range(8)):
            u = x + NEIGHBOURS[k][0]
            v = y + NEIGHBOURS[k][1]
            if u >= 0 and u < width and v >= 0 and v < height:  # nested: Taichi's `and` evaluates all
                n_j = prior[view, v, u]
                if ti.abs(n_j.dot(r_i)) >= grazing_cos * r_i.norm() and n_i.dot(n_j) >= agreement_cos:
                    bits |= 1 << k
        allowed[view, y, x] = bits


@ti.kernel
def _propagate_once(factors: ti.template(), allowed: ti.template(), view: ti.i32, anchors: ti.template(),
                    src: ti.i32, dst: ti.i32, height: ti.i32, width: ti.i32, reaverage: ti.i32,
                    active: ti.template(), out_depth: ti.template(), out_mask: ti.template()):
    for by, bx in ti.ndrange((height + BLOCK - 1) // BLOCK, (width + BLOCK - 1) // BLOCK):
        if active[by, bx] != 0:
            for dy, dx in ti.ndrange(BLOCK, BLOCK):
                y, x = by * BLOCK + dy, bx * BLOCK + dx
                if y < height and x < width:
                    _propagate_pixel(factors, allowed, view, anchors, src, dst, y, x, reaverage, out_depth, out_mask)


@ti.func
def _propagate_pixel(factors: ti.template(), allowed: ti.template(), view: ti.i32, anchors: ti.template(),
                     src: ti.i32, dst: ti.i32, y: ti.i32, x: ti.i32, reaverage: ti.i32,
                     out_depth: ti.template(), out_mask: ti.template()):
    if anchors[y, x] != 0 and reaverage == 0:
        out_depth[dst, y, x] = out_depth[src, y, x]
        out_mask[dst, y, x] = 1
    else:
        bits = allowed[view, y, x]
        total = 0.0
        count = 0
        for k in ti.static(range(8)):
            du, dv = ti.static(NEIGHBOURS[k])
            if (bits >> k) & 1:
                u, v = x + du, y + dv
                if out_mask[src, v, u] != 0:
                    f = factors[view, v, u]
                    # d_i = d_j (n_j . r_j) / (n_j . r_i)
                    proposal = out_depth[src, v, u] * f[0] / (f[0] - du * f[1] - dv * f[2])
                    if proposal > 0.0:
                        total += proposal
                        count += 1
        if count > 0:
            out_depth[dst, y, x] = total / count
            out_mask[dst, y, x] = 1
        elif anchors[y, x] != 0:  # "reaverage": an anchor without a proposal keeps its depth
            out_depth[dst, y, x] = out_depth[src, y, x]
            out_mask[dst, y, x] = 1
        else:
            out_depth[dst, y, x] = 0.0
            out_mask[dst, y, x] = 0


@ti.kernel
def _count_masked(mask: ti.template(), slot: ti.i32, height: ti.i32, width: ti.i32, count: ti.template()):
    for y, x in ti.ndrange(height, width):
        count[None] += mask[slot, y, x]


class DepthPropagation:
    """Ping-pong work fields: depth (2, H, W) float z-depth, mask (2, H, W) int32; after
    ``run`` the result is in slot ``final`` and ``n_masked[None]`` counts its mask."""

    def __init__(self, height: int, width: int, cfg: PropagationConfig = PropagationConfig()):
        real = arch.settings().real
        self.cfg = cfg
        self.height, self.width = int(height), int(width)
        self.depth = ti.field(real, shape=(2, self.height, self.width))
        self.mask = ti.field(ti.i32, shape=(2, self.height, self.width))
        self.n_masked = ti.field(ti.i32, shape=())
        self.n_supervised = ti.field(ti.i32, shape=())  # L_dp's normaliser (masked pixels with enough alpha)
        blocks = (-(-self.height // BLOCK), -(-self.width // BLOCK))
        self.seeded = ti.field(ti.i32, shape=blocks)  # blocks holding an anchor
        self.active = ti.field(ti.i32, shape=blocks)  # blocks the passes visit
        self.final = 0
        self.size = (0, 0)
        # _plane_factors of each view, computed at the view's first run and kept: the priors do not
        # change during a run, and recomputing them cost as much as four passes
        # (docs/benchmark/speed/README.md, session 17); 16 bytes per pixel and view in float32
        self._factors = self._allowed = None
        self._factors_of = {}  # view -> (height, width, K) of the camera its factors were computed for
        self._priors = lambda: None  # a weak reference to the ViewPriors they come from

    def run(self, frame, anchors, priors: ViewPriors, camera: Camera, view: int, ref_slot: int = 0,
            iterations: int | None = None):
        """Propagate the rendered depth frame.depth[ref_slot] (scene units) from ``anchors`` ((H, W)
        int32 field, 1 = confident, e.g. ``ConfidenceMap.mask``) along the normal prior of ``view``.
        Returns self."""
        iterations = self.cfg.iterations if iterations is None else int(iterations)
        if iterations < 0:
            raise ValueError(f"propagation iterations must be >= 0, got {iterations}")
        check_view("propagation", camera, view, priors, frame, ref_slot)
        for name, (fh, fw) in (("work fields", (self.height, self.width)), ("anchor field", anchors.shape)):
            if camera.height > fh or camera.width > fw:
                raise ValueError(f"propagation: camera {camera.width}x{camera.height} exceeds the {name} {fw}x{fh}")
        h, w = camera.height, camera.width
        K_inv = mat3(np.linalg.inv(camera.K))
        cfg = self.cfg
        if cfg.anchors not in ("keep", "reaverage"):
            raise ValueError(f"propagation.anchors must be 'keep' or 'reaverage', got {cfg.anchors!r}")
        _seed(frame.depth, ref_slot, anchors, h, w, self.depth, self.mask, self.seeded)
        _reached_blocks(self.seeded, -(-h // BLOCK), -(-w // BLOCK), -(-iterations // BLOCK), self.active)
        self._prepare_factors(priors, view, camera, K_inv)
        for t in range(iterations):
            _propagate_once(self._factors, self._allowed, view, anchors, t % 2, (t + 1) % 2, h, w,
                            int(cfg.anchors == "reaverage"), self.active, self.depth, self.mask)
        self.final = iterations % 2
        self.n_masked[None] = 0
        _count_masked(self.mask, self.final, h, w, self.n_masked)
        self.size = (h, w)
        return self

    def _prepare_factors(self, priors: ViewPriors, view: int, camera: Camera, K_inv):
        """Compute view ``view``'s _plane_factors unless they are those of these priors and camera."""
        if self._priors() is not priors:
            shape = (priors.n_views, self.height, self.width)
            if self._factors is None or self._factors.shape != shape:
                self._factors = ti.Vector.field(3, arch.settings().real, shape=shape)
                self._allowed = ti.field(ti.i32, shape=shape)
            self._priors = weakref.ref(priors)
            self._factors_of = {}
        key = (camera.height, camera.width, camera.K.tobytes())
        if self._factors_of.get(view) != key:
            _plane_factors(priors.normal, view, K_inv, camera.height, camera.width, self.cfg.grazing_cos,
                           self.cfg.normal_agreement_cos, self._factors, self._allowed)
            self._factors_of[view] = key

    def to_numpy(self) -> dict:
        """depth (H, W) float and mask (H, W) bool of the last run, cropped to its camera."""
        h, w = self.size
        return {"depth": self.depth.to_numpy()[self.final, :h, :w],
                "mask": self.mask.to_numpy()[self.final, :h, :w].astype(bool)}
