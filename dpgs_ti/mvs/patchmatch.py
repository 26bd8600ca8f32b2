"""Plane PatchMatch multi-view stereo (Gipuma / ACMM-like) for a dense initialisation and a normal
prior from the photos themselves [data §3 item 2; issue 8].

Per reference view every pixel carries a plane of its own camera frame: a z-depth D (the pixel's
point is D * ray, ray the z = 1 ray) and a unit normal n facing the camera (n . ray < 0). Its
matching cost is 1 - NCC of the 7x7 grey patch around the pixel against each source view, sampled
through the plane-induced homography (``geometry.patch_ncc`` and ``geometry.plane_homography``, as the
confidence map), clamped to [0, ``max_cost``]; the aggregated cost is the mean of the
``top_k`` lowest source costs. A patch that leaves an image costs ``max_cost``.

1. Random initialisation: D uniform in the view's depth range, n uniform on the hemisphere facing
   the camera.
2. ``iterations`` sweeps; each updates the red pixels ((x + y) even), then the black ones, so that a
   pixel reads only neighbours of the other colour (no race). A pixel tries the planes of its 4
   neighbours at distance 1 and the 4 at ``far_offset`` (the neighbour's plane re-intersected with
   the pixel's ray), then refinement candidates: a random plane, the best plane with perturbed depth,
   with perturbed normal, and with both; the perturbation range halves every sweep.

Random numbers come from a PCG hash of (seed, view, sweep, pixel, candidate): runs are reproducible
on any backend and need no ti.init seed.
"""

import math

import numpy as np
import taichi as ti
import taichi.math as tm

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import PatchMatchConfig
from dpgs_ti.mvs.geometry import mat3, patch_ncc, pixel_ray, plane_homography, relative_pose, vec3
from dpgs_ti.mvs.view_priors import GREY_WEIGHTS

MAX_SOURCES = 4  # source views per reference view (the top-k insertion list is unrolled to this)
NEIGHBOUR_CANDIDATES = 8  # 4 directions x (distance 1, far_offset)
REFINE_CANDIDATES = 4  # random, perturbed depth, perturbed normal, both


@ti.func
def _pcg(v: ti.u32) -> ti.u32:
    state = v * ti.u32(747796405) + ti.u32(2891336453)
    word = ((state >> ((state >> ti.u32(28)) + ti.u32(4))) ^ state) * ti.u32(277803737)
    return (word >> ti.u32(22)) ^ word


@ti.func
def _uniform(salt: ti.u32, x: ti.i32, y: ti.i32, k: ti.i32) -> float:
    """A uniform number in [0, 1) from the hash of (salt, x, y, k)."""
    h = _pcg(ti.cast(k, ti.u32) + _pcg(ti.cast(y, ti.u32) + _pcg(ti.cast(x, ti.u32) + _pcg(salt))))
    return ti.cast(h >> ti.u32(8), float) / 16777216.0


@ti.func
def _random_direction(salt: ti.u32, x: ti.i32, y: ti.i32, k: ti.i32) -> tm.vec3:
    z = 2.0 * _uniform(salt, x, y, k) - 1.0
    phi = 2.0 * math.pi * _uniform(salt, x, y, k + 1)
    r = ti.sqrt(ti.max(1.0 - z * z, 0.0))
    return tm.vec3(r * ti.cos(phi), r * ti.sin(phi), z)


@ti.func
def _facing(n: tm.vec3, ray: tm.vec3) -> tm.vec3:
    """n turned to face the camera (n . ray <= 0)."""
    out = n
    if n.dot(ray) > 0.0:
        out = -n
    return out


@ti.data_oriented
class PatchMatchStereo:
    """Work fields of PatchMatch over the views of one scene, all (n_views, H, W):

    grey    float   ITU-R 601 luma of the images, [0, 1]
    depth   float   z-depth of the winning plane, world units (0 where a view was not run)
    normal  vec3    its unit camera-frame normal, facing the camera
    cost    float   its aggregated matching cost, in [0, max_cost]

    H, W are the largest image sizes; ``run`` fills one reference view at a time.
    """

    def __init__(self, images: list[np.ndarray], cfg: PatchMatchConfig = PatchMatchConfig()):
        if len(images) < 2:
            raise ValueError(f"PatchMatch needs at least 2 images, got {len(images)}")
        if not 1 <= cfg.top_k <= MAX_SOURCES:
            raise ValueError(f"PatchMatchConfig.top_k must be in 1..{MAX_SOURCES}, got {cfg.top_k}")
        if cfg.far_offset < 1 or cfg.far_offset % 2 == 0:
            raise ValueError(f"PatchMatchConfig.far_offset must be odd and >= 1 (a neighbour of the other "
                             f"colour), got {cfg.far_offset}")
        for k, image in enumerate(images):
            if image.ndim != 3 or image.shape[2] != 3 or not np.all(np.isfinite(image)):
                raise ValueError(f"PatchMatch image {k}: expected finite (H, W, 3), got shape {image.shape}")
        self.cfg = cfg
        self.sizes = [tuple(im.shape[:2]) for im in images]
        self.n_views = len(images)
        self.height = max(h for h, _ in self.sizes)
        self.width = max(w for _, w in self.sizes)
        real = arch.settings().real
        shape = (self.n_views, self.height, self.width)
        self.grey = ti.field(real, shape=shape)
        self.depth = ti.field(real, shape=shape)
        self.normal = ti.Vector.field(3, real, shape=shape)
        self.cost = ti.field(real, shape=shape)
        grey = np.zeros(shape, arch.settings().np_real)
        for v, image in enumerate(images):
            h, w = self.sizes[v]
            grey[v, :h, :w] = np.asarray(image, np.float64) @ GREY_WEIGHTS
        self.grey.from_numpy(grey)
        self.src_K = ti.Matrix.field(3, 3, real, shape=MAX_SOURCES)
        self.src_R = ti.Matrix.field(3, 3, real, shape=MAX_SOURCES)  # reference -> source rotation
        self.src_t = ti.Vector.field(3, real, shape=MAX_SOURCES)
        self.src_view = ti.field(ti.i32, shape=MAX_SOURCES)
        self.src_size = ti.Vector.field(2, ti.i32, shape=MAX_SOURCES)  # (height, width)
        self.ran = [False] * self.n_views

    # -- kernels ----------------------------------------------------------------------------------

    @ti.func
    def _plane_cost(self, rv: ti.i32, x: ti.i32, y: ti.i32, depth, n: tm.vec3, K_r_inv: tm.mat3,
                    ref_h: ti.i32, ref_w: ti.i32, n_src: ti.i32, top_k: ti.i32, radius: ti.template(), eps: float,
                    max_cost: float, grazing_cos: float):
        """Aggregated cost of the plane (depth, n) at reference pixel (x, y)."""
        ray = pixel_ray(K_r_inv, x, y)
        cost = max_cost
        dist = -depth * n.dot(ray)  # plane n . X = -dist through X = depth * ray
        if dist > grazing_cos * depth * ray.norm():
            best = ti.Vector([max_cost] * MAX_SOURCES)
            for s in range(n_src):
                H = plane_homography(self.src_K[s], self.src_R[s], self.src_t[s], n / dist, K_r_inv)
                size = self.src_size[s]
                ncc = patch_ncc(self.grey, rv, self.src_view[s], x, y, H, ref_h, ref_w, size[0], size[1],
                                radius, eps)
                c = max_cost
                if ncc >= -1.0:
                    c = ti.min(1.0 - ncc, max_cost)
                for j in ti.static(range(MAX_SOURCES)):  # insert into the ascending list
                    if c < best[j]:
                        best[j], c = c, best[j]
            k = ti.min(top_k, n_src)
            total = 0.0
            for j in ti.static(range(MAX_SOURCES)):
                if j < k:
                    total += best[j]
            cost = total / k
        return cost

    @ti.kernel
    def _random_planes(self, rv: ti.i32, K_r_inv: tm.mat3, ref_h: ti.i32, ref_w: ti.i32, near: float, far: float,
                       salt: ti.u32):
        for y, x in ti.ndrange(ref_h, ref_w):
            self.depth[rv, y, x] = near + (far - near) * _uniform(salt, x, y, 0)
            self.normal[rv, y, x] = _facing(_random_direction(salt, x, y, 1), pixel_ray(K_r_inv, x, y))

    @ti.kernel
    def _score(self, rv: ti.i32, K_r_inv: tm.mat3, ref_h: ti.i32, ref_w: ti.i32, n_src: ti.i32, top_k: ti.i32,
               radius: ti.template(), eps: float, max_cost: float, grazing_cos: float):
        for y, x in ti.ndrange(ref_h, ref_w):
            self.cost[rv, y, x] = self._plane_cost(rv, x, y, self.depth[rv, y, x], self.normal[rv, y, x], K_r_inv,
                                                   ref_h, ref_w, n_src, top_k, radius, eps, max_cost, grazing_cos)

    @ti.kernel
    def _sweep(self, rv: ti.i32, colour: ti.i32, K_r_inv: tm.mat3, ref_h: ti.i32, ref_w: ti.i32, near: float,
               far: float, salt: ti.u32, scale: float, far_offset: ti.i32, n_src: ti.i32, top_k: ti.i32,
               radius: ti.template(), eps: float, max_cost: float, grazing_cos: float):
        for y, x in ti.ndrange(ref_h, ref_w):
            if (x + y) % 2 == colour:
                ray = pixel_ray(K_r_inv, x, y)
                best_d = self.depth[rv, y, x]
                best_n = self.normal[rv, y, x]
                best_c = self.cost[rv, y, x]
                for k in range(NEIGHBOUR_CANDIDATES + REFINE_CANDIDATES):
                    d = 0.0
                    n = best_n
                    if k < NEIGHBOUR_CANDIDATES:
                        step = 1 if k < 4 else far_offset
                        direction = k % 4
                        qx = x + step * (1 if direction == 0 else (-1 if direction == 1 else 0))
                        qy = y + step * (1 if direction == 2 else (-1 if direction == 3 else 0))
                        if 0 <= qx < ref_w and 0 <= qy < ref_h:
                            n = self.normal[rv, qy, qx]
                            point = self.depth[rv, qy, qx] * pixel_ray(K_r_inv, qx, qy)
                            facing = n.dot(ray)
                            if facing < 0.0:
                                d = n.dot(point) / facing  # the neighbour's plane on this pixel's ray
                    else:
                        r = k - NEIGHBOUR_CANDIDATES
                        if r == 0:
                            d = near + (far - near) * _uniform(salt, x, y, 10)
                            n = _facing(_random_direction(salt, x, y, 11), ray)
                        else:
                            d = best_d
                            if r != 2:
                                d += scale * (far - near) * (2.0 * _uniform(salt, x, y, 20 + r) - 1.0)
                            if r != 1:
                                n = _facing((best_n + scale * _random_direction(salt, x, y, 30 + 2 * r)).normalized(),
                                            ray)
                    # a neighbour on the same plane proposes the plane already held: its cost is known
                    if near <= d <= far and (d != best_d or (n - best_n).norm_sqr() > 0.0):
                        c = self._plane_cost(rv, x, y, d, n, K_r_inv, ref_h, ref_w, n_src, top_k, radius, eps,
                                             max_cost, grazing_cos)
                        if c < best_c:
                            best_d, best_n, best_c = d, n, c
                self.depth[rv, y, x] = best_d
                self.normal[rv, y, x] = best_n
                self.cost[rv, y, x] = best_c

    # -- host -------------------------------------------------------------------------------------

    def run(self, view: int, camera: Camera, sources: list[tuple[Camera, int]],
            depth_range: tuple[float, float] | None = None) -> "PatchMatchStereo":
        """PatchMatch of reference ``view`` (its camera ``camera``) against ``sources``, a list of
        (camera, view index) of at most MAX_SOURCES other views. depth_range: (near, far) z-depth in
        world units, default the camera's near/far. Fills depth/normal/cost of ``view``; returns self."""
        cfg = self.cfg
        near, far = depth_range if depth_range is not None else (camera.near, camera.far)
        if not 0.0 < near < far or not np.isfinite(far):
            raise ValueError(f"PatchMatch of view {view}: bad depth range ({near}, {far})")
        K_r_inv, common = self._set_sources(view, camera, sources)
        h, w = camera.height, camera.width
        self._random_planes(view, K_r_inv, h, w, near, far, self._salt(view, 0))
        self._score(view, K_r_inv, h, w, *common)
        for sweep in range(cfg.iterations):
            scale = cfg.perturbation * 0.5 ** sweep
            for colour in (0, 1):
                self._sweep(view, colour, K_r_inv, h, w, near, far, self._salt(view, 1 + 2 * sweep + colour), scale,
                            cfg.far_offset, *common)
        self.ran[view] = True
        return self

    def score(self, view: int, camera: Camera, sources: list[tuple[Camera, int]], depth: np.ndarray,
              normal: np.ndarray) -> np.ndarray:
        """Store the given planes, (H, W) z-depth (world units) and (H, W, 3) unit camera-frame
        normals facing the camera, as ``view``'s and return their aggregated cost (H, W) against
        ``sources`` (as in ``run``)."""
        h, w = camera.height, camera.width
        if depth.shape != (h, w) or normal.shape != (h, w, 3):
            raise ValueError(f"PatchMatch score of view {view}: depth {depth.shape} and normal {normal.shape} "
                             f"do not match the camera's {w}x{h}")
        K_r_inv, common = self._set_sources(view, camera, sources)
        for field, value in ((self.depth, depth), (self.normal, normal)):
            full = field.to_numpy()
            full[view, :h, :w] = value
            field.from_numpy(full)
        self._score(view, K_r_inv, h, w, *common)
        self.ran[view] = True
        return self.result(view)["cost"]

    def _set_sources(self, view: int, camera: Camera, sources: list[tuple[Camera, int]]):
        """Check the views, upload the source poses; the kernel arguments K_r^-1 and the cost settings."""
        cfg = self.cfg
        if not 0 <= view < self.n_views:
            raise ValueError(f"PatchMatch: view {view} is not one of the {self.n_views} views")
        if not 1 <= len(sources) <= MAX_SOURCES:
            raise ValueError(f"PatchMatch of view {view}: need 1..{MAX_SOURCES} source views, got {len(sources)}")
        for cam, v in [(camera, view)] + list(sources):
            if not 0 <= v < self.n_views or self.sizes[v] != (cam.height, cam.width):
                raise ValueError(f"PatchMatch: camera {cam.name!r} ({cam.width}x{cam.height}) does not match "
                                 f"view {v} of the {self.n_views} images")
        if any(v == view for _, v in sources):
            raise ValueError(f"PatchMatch of view {view}: the reference view is listed as a source")
        for s, (src, v) in enumerate(sources):
            R, t = relative_pose(camera, src)
            self.src_K[s] = mat3(src.K)
            self.src_R[s] = mat3(R)
            self.src_t[s] = vec3(t)
            self.src_view[s] = v
            self.src_size[s] = ti.Vector([src.height, src.width])
        common = (len(sources), min(cfg.top_k, len(sources)), cfg.patch_radius, cfg.ncc_eps, cfg.max_cost,
                  cfg.grazing_cos)
        return mat3(np.linalg.inv(camera.K)), common

    def _salt(self, view: int, step: int) -> int:
        return (self.cfg.seed * 1_000_003 + view * 7919 + step) % (1 << 32)

    def result(self, view: int) -> dict:
        """depth (H, W), normal (H, W, 3), cost (H, W) of ``view``, float64, cropped to its size."""
        if not self.ran[view]:
            raise ValueError(f"PatchMatch: view {view} has not been run")
        h, w = self.sizes[view]
        return {"depth": self.depth.to_numpy()[view, :h, :w].astype(np.float64),
                "normal": self.normal.to_numpy()[view, :h, :w].astype(np.float64),
                "cost": self.cost.to_numpy()[view, :h, :w].astype(np.float64)}


def view_depth_range(camera: Camera, points: np.ndarray | None = None, margin: float = 0.1) -> tuple[float, float]:
    """(near, far) z-depth search range of a view: the camera's near/far, or, with (N, 3) world
    ``points`` (e.g. the sparse SIFT points), the range of their depths in front of the camera
    widened by ``margin`` of itself on each side (clipped to the camera's near/far)."""
    if points is None or len(points) == 0:
        return float(camera.near), float(camera.far)
    z = (np.asarray(points, np.float64) @ camera.R.T + camera.t)[:, 2]
    z = z[z > 0]
    if len(z) < 2:
        raise ValueError(f"view_depth_range: fewer than 2 of the {len(points)} points lie in front of camera "
                         f"{camera.name!r}")
    lo, hi = float(z.min()), float(z.max())
    pad = margin * (hi - lo)
    return max(lo - pad, float(camera.near)), min(hi + pad, float(camera.far))


def run_patchmatch(cameras: list[Camera], images: list[np.ndarray], neighbours: list[list[int]],
                   cfg: PatchMatchConfig = PatchMatchConfig(), points: np.ndarray | None = None) -> PatchMatchStereo:
    """PatchMatch of every view: view i against the views ``neighbours[i]`` (at most MAX_SOURCES),
    depth range from ``points`` or the cameras (``view_depth_range``). cameras/images: the scene's
    views in world units, images (H, W, 3) in [0, 1]. Returns the filled PatchMatchStereo."""
    if len(neighbours) != len(cameras) or len(images) != len(cameras):
        raise ValueError(f"run_patchmatch: {len(cameras)} cameras, {len(images)} images, "
                         f"{len(neighbours)} neighbour lists")
    stereo = PatchMatchStereo(images, cfg)
    for i, cam in enumerate(cameras):
        sources = [(cameras[j], j) for j in neighbours[i][:MAX_SOURCES]]
        stereo.run(i, cam, sources, view_depth_range(cam, points))
    return stereo
