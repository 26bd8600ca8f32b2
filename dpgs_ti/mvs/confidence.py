"""Depth confidence C = C_geo * C_pho of a rendered reference depth against source views, and the
anchor mask M = [C > tau] ([paper §3.1.1], [method §2.5, §2.6, §4.2]). No gradients: the maps are
targets computed before the differentiated pass.

* C_geo: the reference pixel p goes through its rendered depth into the source view, picks up the
  bilinearly sampled source depth there, and comes back to p'; e = |p - p'| in pixels and
  C_geo = exp(-e) for e <= 1 px, else 0 (also 0 outside the source image or behind a camera).
* C_pho: signed NCC, clamped to [0, 1], of the 7x7 reference grey patch around p against the
  source grey image sampled through the plane-induced homography of the rendered plane
  (normal N, distance Dist of the reference frame). It is evaluated only where C_geo > 0 (where
  C_geo = 0, C = 0 whatever C_pho is) and stored as 0 elsewhere; a patch that leaves either image
  has C_pho = 0.
* With several source views, C is the maximum over them (C_geo, C_pho of the winning view kept).
"""

import taichi as ti

from dpgs_ti import arch
from dpgs_ti.balance import spread_count, spread_pixel
from dpgs_ti.camera import Camera
from dpgs_ti.config import ConfidenceConfig
from dpgs_ti.mvs.geometry import PairArgs, patch_ncc, plane_homography, reprojection_error
from dpgs_ti.mvs.view_priors import ViewPriors, check_view


@ti.kernel
def _confidence_pass(depth: ti.template(), normal: ti.template(), dist: ti.template(), grey: ti.template(),
                     rs: ti.i32, ss: ti.i32, rv: ti.i32, sv: ti.i32,
                     K_r: ti.math.mat3, K_r_inv: ti.math.mat3, K_s: ti.math.mat3, R_rs: ti.math.mat3,
                     t_rs: ti.math.vec3, R_sr: ti.math.mat3, t_sr: ti.math.vec3,
                     ref_h: ti.i32, ref_w: ti.i32, src_h: ti.i32, src_w: ti.i32,
                     max_error: float, error_unit: float, min_z: float, radius: ti.template(), eps: float, first: ti.i32,
                     c_geo: ti.template(), c_pho: ti.template(), conf: ti.template()):
    for i in range(spread_count(ref_h) * ref_w):  # rows round-robin: the NCC runs where C_geo > 0
        y, x = spread_pixel(i, ref_h, ref_w)
        if y < ref_h:
            geo = 0.0
            pho = 0.0
            # e in units of error_unit training pixels (negative: invalid, and stays negative)
            error = reprojection_error(depth, rs, ss, x, y, K_r, K_r_inv, K_s, R_rs, t_rs, R_sr, t_sr,
                                       src_h, src_w, min_z) / error_unit
            if error >= 0.0 and error <= max_error:
                geo = ti.exp(-error)
                plane_d = dist[rs, y, x]
                if plane_d > 0.0:
                    H = plane_homography(K_s, R_rs, t_rs, normal[rs, y, x] / plane_d, K_r_inv)
                    ncc = patch_ncc(grey, rv, sv, x, y, H, ref_h, ref_w, src_h, src_w, radius, eps)
                    pho = ti.min(ti.max(ncc, 0.0), 1.0)
            c = geo * pho
            if first != 0 or c > conf[y, x]:
                conf[y, x] = c
                c_geo[y, x] = geo
                c_pho[y, x] = pho


@ti.kernel
def _threshold(conf: ti.template(), tau: float, height: ti.i32, width: ti.i32, mask: ti.template()):
    for y, x in ti.ndrange(height, width):
        mask[y, x] = ti.cast(conf[y, x] > tau, ti.i32)


class ConfidenceMap:
    """Work fields of the confidence of one reference view, (H, W) each:

    c_geo, c_pho, conf  float, in [0, 1]
    mask                int32, 1 where conf > tau (the propagation anchors)
    """

    def __init__(self, height: int, width: int, cfg: ConfidenceConfig = ConfidenceConfig()):
        real = arch.settings().real
        self.cfg = cfg
        self.height, self.width = int(height), int(width)
        self.c_geo = ti.field(real, shape=(self.height, self.width))
        self.c_pho = ti.field(real, shape=(self.height, self.width))
        self.conf = ti.field(real, shape=(self.height, self.width))
        self.mask = ti.field(ti.i32, shape=(self.height, self.width))
        self.size = (0, 0)

    def compute(self, frame, priors: ViewPriors, ref: Camera, ref_view: int, sources: list[tuple[Camera, int, int]],
                ref_slot: int = 0, keep_previous: bool = False):
        """Confidence of the reference depth in ``frame`` slot ``ref_slot`` (view ``ref_view`` of
        ``priors``) against each source ``(camera, view index, frame slot)``, max-combined; then the
        mask. Reads frame.depth, frame.normal, frame.dist of the reference slot and frame.depth of the
        source slots, all (slots, H, W), depth in scene units. ``keep_previous`` max-combines with
        the maps of the previous call (same reference) instead of starting afresh, for a loop that
        renders one source at a time into the same slot. Returns self."""
        if not sources:
            raise ValueError(f"confidence of view {ref_view}: no source view given")
        if ref.height > self.height or ref.width > self.width:
            raise ValueError(f"confidence: camera {ref.width}x{ref.height} exceeds the work fields "
                             f"{self.width}x{self.height}")
        for cam, view, slot in [(ref, ref_view, ref_slot)] + list(sources):
            check_view("confidence", cam, view, priors, frame, slot)
        cfg = self.cfg
        for k, (src, src_view, src_slot) in enumerate(sources):
            overwrite = int(k == 0 and not keep_previous)
            _confidence_pass(*frame.surface(), priors.grey, ref_slot, src_slot, ref_view, src_view,
                             *PairArgs(ref, src).cameras(), cfg.max_reprojection_px, cfg.error_unit_px,
                             cfg.min_source_depth, cfg.patch_radius, cfg.ncc_eps, overwrite, self.c_geo, self.c_pho,
                             self.conf)
        _threshold(self.conf, cfg.tau, ref.height, ref.width, self.mask)
        self.size = (ref.height, ref.width)
        return self

    def to_numpy(self) -> dict:
        """c_geo, c_pho, conf (H, W) float and mask (H, W) bool, cropped to the last reference camera."""
        h, w = self.size
        out = {k: getattr(self, k).to_numpy()[:h, :w] for k in ("c_geo", "c_pho", "conf")}
        out["mask"] = self.mask.to_numpy()[:h, :w].astype(bool)
        return out
