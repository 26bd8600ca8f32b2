"""The renderer's constants and the Gaussian state ([renderer §3.6, §3.7], [method §2.7])."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RasterConfig:
    """Tile rasterizer constants (Inria 3DGS values, [renderer §3.6, §3.7])."""

    tile_size: int = 16  # BLOCK_X = BLOCK_Y = 16 [renderer §3.6]
    alpha_max: float = 0.99  # alpha = min(0.99, o * G) (Inria; gsplat uses 0.999) [renderer §3.7]
    alpha_min: float = 1.0 / 255.0  # skip a pair whose alpha < 1/255 [renderer §3.6]
    transmittance_min: float = 1e-4  # stop before the Gaussian that would push T below 1e-4 [renderer §3.6]
    low_pass: float = 0.3  # added to the diagonal of the 2-D covariance (EWA dilation) [renderer §3.6]
    fov_clamp: float = 1.3  # clamp x/z, y/z to +-1.3 tan(fov/2) in the EWA Jacobian [renderer §3.6]
    radius_sigmas: float = 3.0  # screen radius = ceil(3 sqrt(lambda_max)) [renderer §3.6]
    eigen_clamp: float = 0.1  # lambda = mid +- sqrt(max(0.1, mid^2 - det)) (Inria; gsplat 0.01) [renderer §3.7]
    mask_clamp_gradient: bool = True  # zero d alpha/d(o G) where the 0.99 clamp is active (gsplat) [renderer §3.7]
    depth_eps: float = 1e-8  # D = Dist / -(N . r + 1e-8) (PGSR) [method §2.2]
    # blend kernels: "rows" = a tile row of 16 pixels as SIMD lanes, inline exp, row skipping and
    # per-intersection gradient sums (CPU-tuned); "pixels" = a thread per pixel (any arch);
    # "auto" = rows on the CPU, pixels elsewhere [renderer §2.10, §6.2]
    blend_variant: str = "auto"
    # tile lists: "snug" keeps a tile of a Gaussian's 3-sigma rectangle only if the ellipse
    # {o G >= 1/255} reaches one of its pixel centres, tested exactly per tile (Speedy-Splat's
    # SnugBox + AccuTile, gsplat's opacity-aware radius): the same pairs are blended, fewer are
    # visited; "box" only cuts the rectangle to that ellipse's bounding box (SnugBox); "rect" lists
    # every tile of the rectangle (Inria 3DGS) [renderer §3.6]. "auto": box for the rows blend,
    # whose row masks skip the rows (a fortiori the tiles) an ellipse misses, so that the exact
    # tile test cost the binning more than it saved the blend (docs/benchmark/speed/README.md,
    # session 18); snug for the pixels blend, which has no row masks.
    tile_cull: str = "auto"
    # depth ordering of the tile lists: "host" = numpy stable argsort of the depths (CPU), "device"
    # = two bitonic sorts on the device, by (float32 depth, id) and by (tile, depth rank), as
    # gsplat's (tile | depth) keys; "auto" = host on the CPU, device elsewhere
    sort: str = "auto"
    # rows backward: a tile's rows in this many bands, one task and one gradient-sum buffer each,
    # added in band order (so the sums do not depend on the thread count); must divide tile_size.
    # 0 = the fewest bands that give a frame at least backward_min_tasks tasks (tiles x bands).
    # Measured on the 2-core CPU (docs/benchmark/speed/README.md): one task per tile kept about one
    # core busy on a 400x300 frame (475 tiles), where 2 bands cut the backward stage of a quick
    # iteration by a quarter and 4 or 8 were no faster; on an 800x600 frame (1900 tiles) 2 bands
    # were no faster and the paper iteration slower (each band adds 15 floats per intersection).
    # Our choice, from those two frame sizes.
    backward_row_bands: int = 0
    backward_min_tasks: int = 800


@dataclass(frozen=True)
class GaussianConfig:
    """Gaussian state."""

    sh_degree: int = 3  # maximum SH degree; PGSR uses 3 [method §2.7]
    # Store capacity at the start of training (our choice). Growing past it reallocates by doubling,
    # which destroys the old field tree and so makes Taichi recompile every kernel once (about a
    # minute on a cold compile cache): start large enough that densification rarely outgrows it.
    initial_capacity: int = 1 << 18
