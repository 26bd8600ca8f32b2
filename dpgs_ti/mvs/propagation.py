"""Normal-guided depth propagation from the confident anchors ([paper §3.1.2], [method §4.3]).

Each iteration re-estimates every non-anchor pixel i from its masked 8-neighbours j: j proposes
the depth where the ray of i meets the plane through j's point with j's prior normal n_j,
d_i = d_j (n_j . r_j) / (n_j . r_i) (z = 1 rays, so d is z-depth), and the accepted proposals are
averaged; i joins the mask when one is accepted. Anchors keep their rendered depth (cfg.anchors
"keep"), or are re-estimated like every other pixel ("reaverage"). A proposal is
rejected when the ray of i grazes the plane (|n_j . r_i| / |r_i| < grazing_cos) or when the priors
of i and j disagree (n_i . n_j < normal_agreement_cos). The region grows by one 8-connected ring
per iteration. No gradients: the output is the L_dp target.
"""

import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import PropagationConfig
from dpgs_ti.mvs.geometry import mat3, pixel_ray
from dpgs_ti.mvs.view_priors import ViewPriors, check_view


@ti.kernel
def _seed(depth: ti.template(), rs: ti.i32, anchors: ti.template(), height: ti.i32, width: ti.i32,
          out_depth: ti.template(), out_mask: ti.template()):
    for y, x in ti.ndrange(height, width):
        out_mask[0, y, x] = anchors[y, x]
        out_depth[0, y, x] = depth[rs, y, x] * anchors[y, x]


@ti.kernel
def _propagate_once(prior: ti.template(), view: ti.i32, anchors: ti.template(), src: ti.i32, dst: ti.i32,
                    K_inv: ti.math.mat3, height: ti.i32, width: ti.i32, grazing_cos: float, agreement_cos: float,
                    reaverage: ti.i32, out_depth: ti.template(), out_mask: ti.template()):
    for y, x in ti.ndrange(height, width):
        if anchors[y, x] != 0 and reaverage == 0:
            out_depth[dst, y, x] = out_depth[src, y, x]
            out_mask[dst, y, x] = 1
        else:
            r_i = pixel_ray(K_inv, x, y)
            n_i = prior[view, y, x]
            total = 0.0
            count = 0
            for k in ti.static(range(9)):
                if ti.static(k != 4):
                    u = x + k % 3 - 1
                    v = y + k // 3 - 1
                    if u >= 0 and u < width and v >= 0 and v < height:  # nested: Taichi's `and` evaluates all
                        n_j = prior[view, v, u]
                        facing = n_j.dot(r_i)
                        if out_mask[src, v, u] != 0 and ti.abs(facing) >= grazing_cos * r_i.norm() \
                                and n_i.dot(n_j) >= agreement_cos:
                            proposal = out_depth[src, v, u] * n_j.dot(pixel_ray(K_inv, u, v)) / facing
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
        self.final = 0
        self.size = (0, 0)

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
        _seed(frame.depth, ref_slot, anchors, h, w, self.depth, self.mask)
        cfg = self.cfg
        if cfg.anchors not in ("keep", "reaverage"):
            raise ValueError(f"propagation.anchors must be 'keep' or 'reaverage', got {cfg.anchors!r}")
        for t in range(iterations):
            _propagate_once(priors.normal, view, anchors, t % 2, (t + 1) % 2, K_inv, h, w, cfg.grazing_cos,
                            cfg.normal_agreement_cos, int(cfg.anchors == "reaverage"), self.depth, self.mask)
        self.final = iterations % 2
        self.n_masked[None] = 0
        _count_masked(self.mask, self.final, h, w, self.n_masked)
        self.size = (h, w)
        return self

    def to_numpy(self) -> dict:
        """depth (H, W) float and mask (H, W) bool of the last run, cropped to its camera."""
        h, w = self.size
        return {"depth": self.depth.to_numpy()[self.final, :h, :w],
                "mask": self.mask.to_numpy()[self.final, :h, :w].astype(bool)}
