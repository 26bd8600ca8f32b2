"""Every constant that the paper or the references fix, with its source, and the presets.

One dataclass per stage. A preset is data: a mapping of overrides applied to the defaults
(see ``PRESETS`` and ``resolve``), never a code fork.

Sources are abbreviated: [paper] = ../shared/paper/DP-GS.tex; [method §x] / [renderer §x] /
[eval §x] / [data §x] = the sections of ../shared/reference/{method,renderer,evaluation,data}.md.
"""

from __future__ import annotations

import json
import numbers
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace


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
    # visited; "rect" lists every tile of the rectangle (Inria 3DGS) [renderer §3.6]
    tile_cull: str = "snug"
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


def as_dict(cfg) -> dict:
    """A config dataclass (possibly nested) as plain data, for metrics.json and checkpoints."""
    return asdict(cfg)


def override(cfg, changes: dict, where: str = ""):
    """Apply a nested mapping of overrides to a (nested, frozen) config dataclass.

    Unknown keys raise ValueError naming the key, so that a typo in a preset cannot pass silently;
    each value is checked against its setting's declared type (``typed_value``), so that a bad
    ``--set`` value fails before any work. ``where`` is the dotted prefix used in the messages.
    """
    known = {f.name: f for f in fields(cfg)}
    updates = {}
    for key, value in changes.items():
        if key not in known:
            raise ValueError(f"{type(cfg).__name__} has no setting {key!r} (known: {', '.join(sorted(known))})")
        current = getattr(cfg, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise ValueError(f"setting {where}{key} is a group of settings, not a value (got {value!r})")
            updates[key] = override(current, value, f"{where}{key}.")
        else:
            updates[key] = typed_value(f"{where}{key}", known[key].type, value)
    return replace(cfg, **updates)


_SCALAR_TYPES = {"bool": bool, "int": int, "float": float, "str": str, "tuple": tuple}


def _as_tuple(value):
    return tuple(_as_tuple(v) if isinstance(v, (list, tuple)) else v for v in value)


def typed_value(name: str, annotation: str, value):
    """``value`` for the setting ``name`` declared as ``annotation`` ("float", "tuple | None", ...):
    an int is accepted for a float (as float), a list for a tuple (as a tuple, nested lists too);
    booleans only from true/false, integers only from integers. Anything else raises ValueError
    naming the setting, the value and the type wanted."""
    options = [part.strip() for part in str(annotation).split("|")]
    if value is None and "None" in options:
        return None
    wanted = [_SCALAR_TYPES[o] for o in options if o in _SCALAR_TYPES]
    if not wanted:  # a type this check does not know: left to the code that uses it
        return value
    kind = wanted[0]
    if kind is bool and isinstance(value, bool):
        return value
    if kind is int and isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    if kind is float and isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    if kind is str and isinstance(value, str):
        return value
    if kind is tuple and isinstance(value, (list, tuple)):
        return _as_tuple(value)
    hint = {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            tuple: "a list such as [1, 2]"}[kind]
    raise ValueError(f"setting {name} = {value!r}: expected {hint} ({annotation})")


# ---------------------------------------------------------------------------------------------
# Scenes: loaders, normal priors from files and the initial point cloud (scenes/) [data §2, §3]
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneLoadConfig:
    """How the DTU/COLMAP loaders build cameras (scenes/dtu.py, scenes/colmap.py)."""

    # near = max(d - m r, 0.01 r), far = d + m r for a camera at distance d from the centre of the
    # scene's bounding sphere of radius r; m > 1 keeps the DTU table, which pokes out of the unit
    # sphere, inside the depth range (our choice, not from a reference).
    depth_range_margin: float = 2.0
    # |K[0,1]| / fx below which the skew of a decomposed world_mat is dropped (recorded in
    # Scene.meta["max_dropped_skew"]); cv2.decomposeProjectionMatrix leaves ~1e-12 of round-off.
    max_dropped_skew: float = 1e-4
    # COLMAP scenes: the unit sphere is the cameras' bounding sphere enlarged by this factor
    # (getNerfppNorm of Inria 3DGS / 2DGS uses 1.1 [eval §1.5]).
    camera_sphere_enlarge: float = 1.1


@dataclass(frozen=True)
class NormalPriorConfig:
    """How normal-prior files are read and checked (scenes/priors.py) [data §3]."""

    frame: str = "camera"  # "camera" or "world": the frame the stored vectors are expressed in
    # Axes of the stored vectors in terms of ours (OpenCV: x right, y down, z forward):
    # "opencv" = "+x+y+z"; "opengl" = "+x-y-z" (x right, y up, z towards the viewer, as most
    # normal-map PNGs store them; Omnidata's own axes differ, see NORMAL_MODEL_PRESETS); or any
    # signed permutation such as "+x-y-z".
    axes: str = "opencv"
    # Allowed | |n| - 1 | per pixel. Float files: float16 storage rounds to ~5e-4. 8-bit PNG: each
    # channel is off by up to 1/255 after mapping to [-1, 1], so |n| is off by up to sqrt(3)/255.
    unit_tolerance_float: float = 1e-3
    unit_tolerance_8bit: float = 0.02
    unit_tolerance_16bit: float = 1e-3


@dataclass(frozen=True)
class ColmapInitConfig:
    """pycolmap known-pose triangulation (scenes/init_points.py), calls as in [data §2.2]."""

    max_num_features: int = 8192  # SIFT features per image [data §2.2]
    num_threads: int = 2  # CPU threads for SIFT extraction and matching [data §2.2]
    # Keep two-view tracks: with 3 views about 70% of the points are lost otherwise [data §2.2].
    ignore_two_view_tracks: bool = False
    # init="auto" falls back (loudly) to random points when COLMAP gives fewer points (our choice).
    min_points: int = 100


@dataclass(frozen=True)
class RandomInitConfig:
    """Random points in the visual hull (scenes/init_points.py)."""

    num_points: int = 100_000  # Inria 3DGS's random init of synthetic scenes uses 100k points
    seed: int = 0
    batch: int = 200_000  # candidates drawn per rejection-sampling round
    max_rounds: int = 200  # give up (with an error) when the hull is this hard to hit


# ---- depth confidence, normal-guided propagation, abnormal depth-edge smoothing (issue 4) -----------


@dataclass(frozen=True)
class NeighbourConfig:
    """Which training cameras serve as source views for a reference view ([method §2.5])."""

    count: int = 1  # source views per reference; confidence is max-combined over them [method §4; issue 4]
    max_angle_deg: float = 30.0  # preferred: optical axes within 30 deg (PGSR scene/__init__.py) [method §2.5]
    min_distance: float = 0.01  # preferred: centres 0.01 < d < 1.5 apart, scene units (PGSR) [method §2.5]
    max_distance: float = 1.5  # cameras outside these bounds are used only when no camera passes [method §2.5]


@dataclass(frozen=True)
class ConfidenceConfig:
    """Depth confidence C = C_geo * C_pho and its mask ([paper §3.1.1], [method §2.5, §2.6, §4.2])."""

    tau: float = 0.6  # mask M = [C > tau] [paper, Implementation Details]
    max_reprojection_px: float = 1.0  # C_geo = exp(-e) for e <= 1 px, else 0 [paper eq. C_geo; method §2.5]
    # Training pixels per pixel of e (here and in PGSR's L_geo): 1 = e in training pixels, as
    # published; the resolution rule (PixelRuleConfig) sets it so that e counts reference pixels.
    error_unit_px: float = 1.0
    min_source_depth: float = 1e-6  # z <= this: behind a camera, reprojection invalid (our choice; PGSR 0.1) [method §2.5]
    patch_radius: int = 3  # 7x7 NCC patch (PGSR multi_view_patch_size = 3) [method §2.6]
    # C_pho = clamp(signed NCC, 0, 1): anti-correlated patches count as 0 (PGSR's NCC^2 would call
    # them consistent); the paper does not say which -- flagged in [method §2.6, §4.2].
    ncc_eps: float = 1e-8  # added to var_r * var_s (PGSR lncc); a flat patch has NCC 0 [method §2.6]


@dataclass(frozen=True)
class PropagationConfig:
    """Normal-guided depth propagation from the confident anchors ([paper §3.1.2], [method §4.3])."""

    # t = 10 [paper, Implementation Details; ablation table in method §0]; a count per training
    # iteration, not a schedule, so scale_iterations leaves it alone ("scale": None)
    iterations: int = field(default=10, metadata={"scale": None})
    # Rays are the z = 1 rays of the depth convention; |n . r_hat| below this cosine (ray within
    # ~3 deg of the plane) makes d_i = d_j (n.r_j)/(n.r_i) unstable, so that proposal is rejected.
    grazing_cos: float = 0.05  # [method §4.3: "reject grazing, |n.r| tiny"; IronDepth clamps 1e-8]
    normal_agreement_cos: float = 0.9  # neighbour j proposes only if n_i . n_j >= 0.9 (~26 deg) [method §4.3]
    # The anchors' own targets [method §4.3 A]: "keep" = an anchor keeps its rendered depth (its L_dp
    # term is 0, it still counts in the normaliser); "reaverage" = every pixel, anchors included, is
    # re-estimated from its masked neighbours each iteration (the paper's d_i^{t+1} <- sum_j d_j^t
    # read literally; an anchor without an accepted proposal keeps its depth).
    anchors: str = "keep"


@dataclass(frozen=True)
class EdgeConfig:
    """Abnormal depth edges (depth edge AND NOT prior-normal edge) and the L_ds pairs ([paper §3.2],
    [method §4.4]). The paper gives neither detectors nor thresholds; these are our choices."""

    # Depth edge: max over the 4-neighbours j of |D_j - D_i| / D_i. A plane seen 80 deg off-axis
    # changes depth by tan(80)/f ~ 0.4 % per pixel at f ~ 1450 px (DTU at 800x600), so 1 % per
    # pixel flags steps, not slanted surfaces.
    depth_relative_step: float = 0.01
    # Prior-normal edge: angle between the normals one pixel left/right (above/below) of i. A
    # crease blurred by the network over a few pixels still turns by > 10 deg across 2 px.
    normal_edge_deg: float = 10.0
    normal_edge_dilation: int = 2  # px; tolerates a depth edge a pixel or two off the prior's edge
    min_alpha: float = 0.5  # pixels with accumulated opacity below this have no depth to test
    sample_count: int = 4096  # L_ds pairs per iteration at most ("all or up to a few thousand") [method §4.4]
    partner_radius: int = 3  # partner j uniform in the (2r+1)^2 window around i, j != i [method §4.4]


@dataclass(frozen=True)
class GeometryLossConfig:
    """Weights of the geometric losses in L = L_rgb + 0.5 L_dp + 0.03 L_ds + 0.1 L_normal [paper eq. 12]."""

    lambda_dp: float = 0.5  # [paper, Implementation Details]
    lambda_ds: float = 0.03  # [paper, Implementation Details]
    lambda_normal: float = 0.1  # [paper, Implementation Details]
    # L_normal compares N/|N| with the prior where the rendered alpha exceeds this (a normal needs
    # some opacity behind it) and averages over pixels and the 3 channels (torch l1_loss) [method §4.5].
    normal_min_alpha: float = 0.5
    # PGSR's multi-view losses, the benchmark's baseline (LossConfig.use_pgsr_multiview; DP-GS does
    # not use them as losses [method §4.5]). Patch size, NCC eps and the behind-camera depth are
    # ConfidenceConfig's patch_radius, ncc_eps and min_source_depth.
    lambda_geo: float = 0.03  # multi_view_geo_weight [method §2.5]
    lambda_ncc: float = 0.15  # multi_view_ncc_weight [method §2.6]
    geo_max_error_px: float = 1.0  # L_geo pixels valid where e < 1 px (multi_view_pixel_noise_th) [method §2.5]
    ncc_max_cost: float = 0.9  # L_ncc pixels valid where clamp(1 - NCC^2, 0, 2) < 0.9 (lncc mask) [method §2.6]
    # Alpha masks (named deviations, off = as published): L_dp and PGSR's L_geo / L_ncc only where
    # the reference's accumulated alpha exceeds this. The unbiased depth D = Dist / -(N . r) blends
    # N and Dist with the same weights, so D is finite at faint pixels but dD/dN and dD/dDist grow
    # as 1/alpha there: without a mask a few faint pixels dominate the depth gradients.
    dp_min_alpha: float = 0.0
    pgsr_min_alpha: float = 0.0


# ---- training building blocks: colour losses, Adam, densification, presets (issue 5) ------------
# An iteration-valued setting (a start iteration, a window end, an interval, a decay length) is
# declared with iteration_valued(...); scale_iterations rescales every such setting of a nested config,
# so that a shorter run keeps every schedule. Per-iteration rates (the opacity decay) are not rescaled
# (the reduced presets' policy for short runs is SHORT_RUN, near PRESETS).


def iteration_valued(default: int):
    """A setting counted in training iterations: scaled by the iteration ratio."""
    return field(default=default, metadata={"scale": "iterations"})


@dataclass(frozen=True)
class LossConfig:
    """L = L_rgb + 0.5 L_dp + 0.03 L_ds + 0.1 L_normal + 100 L_scale, and when each term starts
    ([paper eq. 12], [method §2.7, §4.5]). The geometric weights live in ``geometry``."""

    l1_weight: float = 0.8  # L_rgb = 0.8 L1 + 0.2 (1 - SSIM) (lambda_dssim 0.2) [method §2.7, §4.5]
    dssim_weight: float = 0.2  # [method §2.7]
    ssim_window: int = 11  # 11x11 Gaussian window (3DGS/PGSR ssim) [method §2.7]
    ssim_sigma: float = 1.5  # [method §2.7]
    ssim_c1: float = 0.01**2  # [method §2.7]
    ssim_c2: float = 0.03**2  # [method §2.7]
    # PGSR scale flattening: 100 * mean over visible Gaussians of the smallest activated scale, in
    # the unit-sphere frame (scale_loss_weight); not in the DP-GS loss but kept [method §2.7, §4.5].
    scale_weight: float = 100.0
    geometry: GeometryLossConfig = field(default_factory=GeometryLossConfig)
    # Ablation switches of the paper's Table 4 (opacity decay is DensifyConfig.opacity_decay).
    use_normal_prior: bool = True
    use_dp: bool = True
    use_ds: bool = True
    # The benchmark's PGSR-style baseline: PGSR's L_geo and L_ncc as losses (run it with use_dp off)
    # [method §2.5, §2.6; issue 7].
    use_pgsr_multiview: bool = False
    # Start iterations. The paper gives none; PGSR starts its multi-view terms at 7000 of 30000,
    # i.e. ~2300 of 10000 [method §2.8, §4]. The normal prior needs no rendered geometry to be
    # trusted, so it supervises from the start (our choice, [method §4.5]).
    scale_from_iter: int = iteration_valued(0)
    normal_from_iter: int = iteration_valued(0)
    dp_from_iter: int = iteration_valued(2300)
    ds_from_iter: int = iteration_valued(2300)
    pgsr_from_iter: int = iteration_valued(2300)  # as L_dp: PGSR's multi-view terms from 7000 of 30000 [method §2.8]


@dataclass(frozen=True)
class OptimConfig:
    """Adam with per-attribute learning rates (PGSR arguments/__init__.py) [method §2.8]."""

    # Position: log-linear from 1.6e-4 to 1.6e-6, both times the cameras' extent, over
    # position_lr_max_steps (PGSR: no delay phase); 10000 for the 10K schedule [method §2.8].
    position_lr_init: float = 1.6e-4
    position_lr_final: float = 1.6e-6
    position_lr_max_steps: int = iteration_valued(10_000)
    feature_lr: float = 2.5e-3  # SH DC (f_dc) [method §2.8]
    feature_rest_divisor: float = 20.0  # f_rest lr = feature_lr / 20 [method §2.8]
    opacity_lr: float = 0.05  # on the opacity logit [method §2.8]
    scaling_lr: float = 5e-3  # on the log scale [method §2.8]
    rotation_lr: float = 1e-3  # on the quaternion [method §2.8]
    beta1: float = 0.9  # torch Adam default used by 3DGS/PGSR
    beta2: float = 0.999  # torch Adam default used by 3DGS/PGSR
    eps: float = 1e-15  # PGSR [method §2.8]
    sh_degree_interval: int = iteration_valued(1000)  # one more SH band every 1000 iterations [method §2.7]


@dataclass(frozen=True)
class DensifyConfig:
    """Clone / split / AbsGS split / prune (PGSR) and opacity decay (Binocular3DGS) [method §2.8, §3, §4.7]."""

    from_iter: int = iteration_valued(500)  # densify when from_iter < it < until_iter [method §2.8]
    # With opacity decay Binocular3DGS densifies to the end of training [method §3, §4.7].
    until_iter: int = iteration_valued(10_000)
    interval: int = iteration_valued(100)  # every 100 iterations [method §2.8]
    grad_threshold: float = 2e-4  # mean |dL/dmean2d| (NDC units) for clone/split [method §2.8]
    abs_grad_threshold: float = 8e-4  # AbsGS split, densify_abs_grad_threshold (DTU) [method §2.8]
    percent_dense: float = 0.001  # small/large boundary = 0.001 * extent on the max scale [method §2.8]
    abs_split_min_radius_px: float = 20.0  # AbsGS split needs max_radius2d > 20 px [method §2.8]
    max_abs_split_points: int = 50_000  # AbsGS split cap per step, enforced by quantile [method §2.8]
    max_gaussians: int = 6_000_000  # total cap (PGSR max_all_points) [method §2.8]
    split_children: int = 2  # N = 2 [method §2.8]
    split_scale_divisor: float = 1.6  # child scale = s / (0.8 N) [method §2.8]
    min_opacity: float = 0.005  # prune opacity < 0.005 (opacity_cull_threshold, DTU) [method §2.8, §3]
    # Size pruning (max_radius2d > 20 px or max scale > 0.1 extent, after it 3000): PGSR prunes by
    # size, Binocular3DGS with opacity decay does not (size_threshold None) [method §2.8, §3].
    size_prune: bool = False
    size_prune_from_iter: int = iteration_valued(3000)
    max_screen_radius_px: float = 20.0
    max_world_scale: float = 0.1  # times the extent
    opacity_decay: bool = True  # ablation switch (paper Table 4, "O.D.") [paper §4]
    # opacity *= 0.995 every iteration [method §3]. A rate, not a schedule: it is kept as published
    # when a preset shortens the run (its half-life is 138 iterations at any length); the reduced
    # presets end the decay earlier instead (SHORT_RUN).
    opacity_decay_factor: float = 0.995
    opacity_decay_from_iter: int = iteration_valued(500)  # every iteration with it > 500 [method §3]
    opacity_decay_until_iter: int = iteration_valued(10_000)  # to the end of the run [method §3]; see SHORT_RUN
    # percent_dense: PGSR's 0.001 above; 3DGS and Binocular3DGS use 0.01 [method §2.8, §3] (a setting
    # for the dev suite). Floaters: also prune, at every densification step, the Gaussians that no
    # training view can see (centre behind every camera, or the 3-sigma disc outside every image);
    # a 360-degree scene keeps everything some view sees (our rule; 3DGS-family methods prune by
    # opacity and size only, PGSR's multi-view trim by the number of views observing [method §2.7]).
    prune_unseen: bool = False
    unseen_sigmas: float = 3.0  # the renderer's radius_sigmas


@dataclass(frozen=True)
class PixelRuleConfig:
    """How pixel- and voxel-denominated constants follow the training cameras (dpgs_ti/resolution.py).

    "none": every constant is used as written: in training pixels and unit-sphere units, where the
    paper and PGSR set them (DTU at 800x600) -- the ``paper`` preset. "focal": the pixel constants
    are read as pixels of the reference camera (DTU's, fx = 1446 px at 800x600) and converted with
    s = fx / reference_focal_px, so that each keeps its angular size, i.e. its size in mm at the
    object's depth; the TSDF lengths are read as lengths at the reference pixel footprint and scale
    with the run's footprint (object depth / fx). The table of what scales how is in resolution.py.
    """

    rule: str = "none"  # "none" | "focal"
    reference_focal_px: float = 1446.0  # DTU fx at 800x600: 2892 at 1600x1200 / 2 (MVSNet cams) [eval §1.2]
    # Unit-sphere size of one reference pixel at the object's depth: the small-overlap views of the
    # DTU-like rig at 800x600 (textured_object: camera-centre distances 3.89-4.24 units / 1446 px).
    # PGSR's TSDF voxel 0.002 / sdf_trunc 0.008 [eval §4.1] are 0.74 / 3.0 of these footprints.
    reference_footprint: float = 0.0027
    # The TSDF truncation as a multiple of PGSR's 4 voxels, for the disagreement between views'
    # depths, which exceeds one footprint on a short run: 2, chosen on the dev suite by its written
    # procedure (k in 1, 2, 4: mean overall Chamfer 1.269 / 1.222 / 1.715 mm; docs/benchmark/small).
    trunc_factor: float = 2.0
    # Set by dpgs_ti.resolution.apply_pixel_rule (None until then): the conversion it applied.
    pixel_scale: float | None = None
    footprint: float | None = None


@dataclass(frozen=True)
class PointInitConfig:
    """A store from a point cloud (3DGS create_from_pcd, as PGSR) [method §2.8]."""

    opacity: float = 0.1  # inverse_sigmoid(0.1) [method §2.8]
    neighbours: int = 3  # scale = sqrt(mean squared distance to the 3 nearest points) [method §2.8]
    min_squared_distance: float = 1e-7  # 3DGS clamp_min(distCUDA2, 1e-7) for duplicate points
    # The dense (PatchMatch) cloud is averaged on a voxel grid whose edge is this many training pixels
    # at the cloud's median depth (scenes.init_points.thin_to_training_pixels; 0 = keep every point).
    # A fusion holds ~1 point per consistent pixel per view (125K at 400x300, 3 views, 1.4-1.7 s/it);
    # one point per 2x2 pixels of surface, however many views saw it, is about the density of the
    # demo's sparse SIFT cloud (15-17K) and leaves the rest to densification [issue 15].
    dense_voxel_px: float = 2.0


@dataclass(frozen=True)
class TrainConfig:
    """One training run. Defaults are the published 10K configuration (``PRESETS['paper']``)."""

    iterations: int = iteration_valued(10_000)  # [paper, Implementation Details]
    resolution: tuple = (800, 600)  # (width, height) at which views are trained: DTU at -r 2 [method §1.2]
    seed: int = 22  # PGSR [method §2.7]
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    init: PointInitConfig = field(default_factory=PointInitConfig)
    gaussians: GaussianConfig = field(default_factory=GaussianConfig)
    raster: RasterConfig = field(default_factory=RasterConfig)
    neighbours: NeighbourConfig = field(default_factory=NeighbourConfig)
    confidence: ConfidenceConfig = field(default_factory=ConfidenceConfig)
    propagation: PropagationConfig = field(default_factory=PropagationConfig)
    edges: EdgeConfig = field(default_factory=EdgeConfig)
    pixel_rule: PixelRuleConfig = field(default_factory=PixelRuleConfig)
    # the mesh and its evaluation (classes defined further down this file)
    tsdf: "TSDFConfig" = field(default_factory=lambda: TSDFConfig())
    cull: "CullConfig" = field(default_factory=lambda: CullConfig())
    dtu_eval: "DTUEvalConfig" = field(default_factory=lambda: DTUEvalConfig())
    checkpoint_interval: int = iteration_valued(1000)  # iterations between checkpoints (our choice)
    preview_interval: int = iteration_valued(0)  # >0: also write previews every so many iterations


# The short-run policy of the reduced presets, stated once, as fractions of the run (our choices):
# * densification (clone / split / prune) and opacity decay end at half the run, 3DGS's and PGSR's
#   densify_until_iter ratio (15000 of 30000) [method §2.8]: at 0.995 per iteration the opacity
#   cap under decay is the same at any length, but its cleaning needs the iterations (0.995^900 =
#   0.011 takes an unsupported Gaussian from 0.1 below the 0.005 prune), so a short run decays as
#   long as it can afford and then lets the kept Gaussians settle to full opacity with L_dp on;
# * the position learning rate keeps the total travel of the published 10K schedule: init and
#   final x 10000 / iterations (PGSR's log-linear decay still ends at the last iteration);
# * pixel- and voxel-denominated settings follow the resolution rule (PixelRuleConfig "focal");
# * named deviations, fixed before any Chamfer was seen: L_dp and PGSR's L_geo / L_ncc only where
#   alpha > 0.5 (the threshold of L_normal and of the mesh's depths; GeometryLossConfig), and the
#   Gaussians that no training view can see are pruned (DensifyConfig.prune_unseen).
SHORT_RUN = {"densify_end": 0.5, "decay_end": 0.5, "position_lr_iterations": 10_000}


def short_run(iterations: int, resolution: tuple) -> dict:
    """The override mapping of a reduced preset: ``iterations`` at ``resolution`` under SHORT_RUN."""
    lr = OptimConfig()
    travel = SHORT_RUN["position_lr_iterations"] / iterations
    return {"iterations": iterations, "resolution": resolution,
            "optim": {"position_lr_init": lr.position_lr_init * travel,
                      "position_lr_final": lr.position_lr_final * travel},
            "loss": {"geometry": {"dp_min_alpha": 0.5, "pgsr_min_alpha": 0.5}},
            "densify": {"until_iter": int(round(SHORT_RUN["densify_end"] * iterations)),
                        "opacity_decay_until_iter": int(round(SHORT_RUN["decay_end"] * iterations)),
                        "prune_unseen": True},
            "pixel_rule": {"rule": "focal"}}


# Presets are override mappings for TrainConfig. A mapping that sets "iterations" first rescales
# every iteration-valued setting to the new length (scale_iterations), then applies the rest.
PRESETS = {
    # DP-GS as published: 10K iterations at 800x600 on DTU [paper; method §1.2, §4.7].
    "paper": {"iterations": 10_000, "resolution": (800, 600)},
    # The same method for a 2-core CPU: 400x300, 2000 iterations, schedules scaled and SHORT_RUN.
    "quick": short_run(2000, (400, 300)),
    # The benchmark suite's CPU setting (tools/benchmark.py): its dozens of runs do not fit a 2-core
    # CPU at the quick preset, so a quarter of the pixels and half the iterations, as quick.
    "small": short_run(1000, (200, 150)),
}


def scale_iterations(cfg, new_iterations: int, old_iterations: int | None = None):
    """``cfg`` (a nested config holding ``iterations`` unless ``old_iterations`` is given) with every
    iteration-valued setting multiplied by new/old (rounded; intervals stay >= 1). Per-iteration
    rates (the opacity decay factor) and learning rates are kept as they are: what a short run
    changes beyond that is SHORT_RUN's policy, applied by the presets."""
    old = cfg.iterations if old_iterations is None else old_iterations
    if new_iterations <= 0 or old <= 0:
        raise ValueError(f"iteration counts must be positive, got {old} -> {new_iterations}")
    ratio = new_iterations / old
    updates = {}
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        kind = f.metadata.get("scale")
        if is_dataclass(value):
            updates[f.name] = scale_iterations(value, new_iterations, old)
        elif kind == "iterations":
            scaled = int(round(value * ratio))
            updates[f.name] = max(scaled, 1) if value > 0 else scaled
    return replace(cfg, **updates)


def _apply(cfg, changes: dict):
    changes = dict(changes)
    if "iterations" in changes:
        cfg = scale_iterations(cfg, typed_value("iterations", "int", changes.pop("iterations")))
    return override(cfg, changes)


def resolve(preset: str = "paper", overrides: dict | None = None) -> TrainConfig:
    """The TrainConfig of a preset, then ``overrides`` (a nested mapping; setting "iterations"
    rescales the schedules again, explicit schedule values in the same mapping win)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    cfg = _apply(TrainConfig(), PRESETS[preset])
    return _apply(cfg, overrides or {})


def parse_setting(text: str) -> tuple:
    """A command line's "KEY=VALUE" -> (KEY, VALUE), the value read as JSON when it is JSON
    (numbers, [616, 1064], true), else kept as a string ("+x-y-z")."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def dotted_overrides(settings, into: dict | None = None) -> dict:
    """(KEY, VALUE) pairs with dotted keys ("confidence.tau", 0.7), as tools/run_scene.py --set
    parses them, as a nested mapping for ``resolve``, merged into ``into``. ``resolve`` rejects an
    unknown key with its name."""
    out = {} if into is None else into
    for key, value in settings:
        *groups, leaf = key.split(".")
        node = out
        for group in groups:
            node = node.setdefault(group, {})
            if not isinstance(node, dict):
                raise ValueError(f"setting {key!r}: {group!r} is a value, not a group of settings")
        node[leaf] = value
    return out


# The paper's published numbers: mean DTU Chamfer distance (mm) over its 15 scans with 3 small-overlap
# views. The benchmark report prints them beside ours as a labelled reference column, never a target.
PAPER_ABLATION_CD = {"rgb": 2.79, "normal": 2.28, "decay": 1.55, "dp": 1.13, "ds": 1.38,  # benchmark method
                     "full": 1.02}  # names of the Table 4 rows [paper Table 4; method §0]
PAPER_PROPAGATION_CD = {4: 1.126, 6: 1.069, 8: 1.052, 10: 1.021, 12: 1.063, 14: 1.027, 16: 1.019, 18: 1.056,
                        20: 1.032}  # propagation iterations t -> CD [paper Table 5; method §0]
PAPER_PRIOR_CD = {"Omnidata": 1.14, "Metric3Dv2": 1.02, "StableNormal": 1.05}  # normal prior [paper Table 6]
PAPER_INIT_CD = {"colmap": 1.02, "mast3r": 0.85}  # "Ours" (COLMAP cloud) / "Ours#" (MASt3R) [paper Table 1; method §0]
PAPER_PGSR_CD = 2.38  # PGSR, the dense-view method, on the same 3 views [paper Table 1; method §0]
PAPER_TNT_F1 = {5: 0.081, 10: 0.173, 20: 0.293}  # views -> mean F1 on TNT Barn, Caterpillar, Ignatius, Truck with a
#                                                 MASt3R initialisation [paper Table 2; method §0]
PAPER_EFFICIENCY = {"gpu": "RTX3090", "gpu_memory_gb": 3.0, "training_min": 10.0}  # [paper Table 3]


# --------------------------------------------------------------------------------------------------
# Synthetic DTU-format benchmark (scenes/synthetic)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticRigConfig:
    """The 49-view DTU-like camera cap and intrinsics, in world millimetres."""

    reference_width: int = 1600  # DTU images are 1600x1200 [eval §1.2]
    reference_height: int = 1200
    fx: float = 2892.0  # approximate DTU intrinsics at 1600x1200 (MVSNet cam files) [eval §1.2]
    fy: float = 2883.0
    cx: float = 823.0  # the principal point is off-centre in DTU [eval §1.2]
    cy: float = 619.0
    rows: int = 7  # 49 views on a 7x7 grid [data §5]
    columns: int = 7
    elevation_deg: tuple = (20.0, 56.0)  # elevation of the first and the last row [data §5: 20-60 deg]
    azimuth_step_deg: float = 8.0  # 22 -> 25 is 3 steps (24 deg), 25 -> 28 the next row [data §5: 20-25 deg]
    azimuth_centre_deg: float = -90.0  # the cap looks at the object from -y
    distance_mm: tuple = (500.0, 580.0)  # camera distance range from the scene centre [data §5: 500-700]
    aim_jitter_mm: float = 4.0  # each camera aims at the centre plus this much noise (no perfect symmetry)
    roll_jitter_deg: float = 1.0
    near_mm: float = 100.0
    far_mm: float = 1500.0


@dataclass(frozen=True)
class SyntheticRenderConfig:
    """Image formation of the synthetic views (our choices, documented in README)."""

    ambient: float = 0.25  # Lambertian shading: ambient + sum_k max(0, n . l_k) * intensity_k
    light_directions: tuple = ((0.3, -0.5, 0.8), (-0.6, -0.2, 0.5))  # world directions towards the lights
    light_intensities: tuple = (0.6, 0.3)
    background: tuple = (0.06, 0.06, 0.07)  # empty pixels (DTU backgrounds are dark)
    exposure_range: tuple = (0.9, 1.1)  # per-view gain drawn uniformly in this range ("exposure change")
    image_noise_sigma: float = 0.004  # additive Gaussian sensor noise (image in [0, 1]) before 8-bit rounding
    texture_octaves: int = 4  # solid value noise octaves (SIFT-friendly detail from 1/f down to 1/(8 f))
    supersample: int = 2  # colour rendered at 2x2 samples per pixel and box-averaged (anti-aliased edges)


@dataclass(frozen=True)
class SyntheticGroundTruthConfig:
    """Evaluation ground truth in the DTU SampleSet format."""

    point_spacing_mm: float = 0.2  # stl points: 0.2 mm spacing (DTUeval density) [eval §1.1]
    visibility_tolerance_px: float = 3.0  # a GT point is seen when |z - D| < this many pixel footprints
    obsmask_res_mm: float = 2.0  # ObsMask voxel size [data §5]
    obsmask_margin_mm: float = 10.0  # voxels within 10 mm of a seen surface along a view ray ("_10") [eval §1.1]
    plane_offset_mm: float = 1.0  # P = (0, 0, 1, -1): completeness uses GT points 1 mm above the table [eval §1.1]
    init_points: int = 100_000  # points_gt.ply: a stand-in for a dense learned initialisation
    init_noise_mm: float = 0.5  # isotropic Gaussian noise on points_gt.ply
    init_outlier_fraction: float = 0.01  # extra points uniform in the bounding sphere
    scan_base: int = 201  # synthetic scans are numbered 201, 202, ... (no clash with DTU's 1-128)
    small_overlap: tuple = (22, 25, 28)  # DTU small-overlap triple [eval §1.3]
    large_overlap: tuple = (23, 24, 33)  # DTU large-overlap triple [eval §1.3]


@dataclass(frozen=True)
class NormalDegradeLevel:
    """One strength of the monocular-normal stand-in [data §3: noise 5-15 deg, bias 3-10 deg, ...].

    Pixel sizes are given at 800 px image width and scale with the image.
    """

    noise_deg: float  # per-pixel angular noise (std of the tangent perturbation)
    noise_correlation_px: float  # Gaussian blur of the noise field (networks' errors are correlated)
    edge_blur_px: float  # Gaussian blur of the normals, applied within edge_band_px of depth edges
    edge_band_px: float
    bias_deg: float  # per-view low-frequency rotation (a global part plus a smooth 3x3-grid part)
    wrong_patches: int  # number of elliptical patches replaced by a wrong, smooth normal
    patch_radius_px: float


NORMAL_DEGRADE_LEVELS = {
    # A loose analogy to the paper's priors (Table 6): Metric3Dv2 best, Omnidata worst.
    "fine": NormalDegradeLevel(3.0, 1.5, 2.0, 3.0, 2.0, 0, 20.0),  # Metric3Dv2-like, the default [paper]
    "medium": NormalDegradeLevel(7.0, 2.0, 4.0, 6.0, 5.0, 2, 25.0),  # StableNormal-like
    "coarse": NormalDegradeLevel(14.0, 3.0, 8.0, 10.0, 10.0, 5, 35.0),  # Omnidata-like
}
DEFAULT_NORMAL_LEVEL = "fine"  # DP-GS uses Metric3Dv2 [paper §4]


@dataclass(frozen=True)
class SyntheticTntConfig:
    """The 360-degree Tanks-and-Temples-style scene (metres, like TNT)."""

    rings: tuple = ((0.9, 2.4, 32), (1.8, 2.2, 28))  # (camera height m, horizontal radius m, count) per ring
    aim_height_m: float = 0.7
    focal_per_width: float = 0.7  # fx = 0.7 W (about 71 deg horizontal field of view)
    near_m: float = 0.3
    far_m: float = 12.0
    tau_m: float = 0.01  # F-score threshold for this scene (as Barn / Meetingroom) [eval §1.5]
    point_spacing_m: float = 0.0025  # GT points at tau/4 (the evaluator thins at tau/2) [eval §1.5]
    colmap_scale: float = 0.6  # the COLMAP frame differs from the GT frame by this similarity
    colmap_points: int = 3000  # GT-sampled points3D with tracks in the COLMAP model


# ---------------------------------------------------------------------------------------------
# Mesh extraction (TSDF fusion, marching cubes, cleaning) and the DTU / Tanks and Temples
# evaluations [eval §1, §4]. Lengths of TSDFConfig are in the units of the depth maps (the
# unit-sphere frame during training); DTU lengths are millimetres, TNT lengths metres.


@dataclass(frozen=True)
class TSDFConfig:
    """Block-sparse TSDF fusion with Open3D's per-voxel rule and its mesh clean-up [eval §4.1].

    Defaults are PGSR's DTU settings except the component filter; ``TSDF_PRESETS`` names PGSR's
    exact protocol and the 2DGS ones."""

    voxel_size: float = 0.002  # PGSR render.py --voxel_size 0.002 (DTU, unit sphere) [eval §4.1]
    sdf_trunc: float = 0.008  # PGSR sdf_trunc = 4 * voxel_size [eval §4.1]
    depth_trunc: float = 5.0  # PGSR --max_depth 5.0; depths beyond are dropped [eval §4.1]
    brick_size: int = 8  # voxels per brick edge (Open3D's Scalable volume uses 16^3 blocks) [eval §4.2]
    chunk_bricks: int = 8  # bricks per marching-cubes chunk edge (64^3 cells per skimage call)
    max_voxels: int = 200_000_000  # refuse to allocate more voxels than this (memory bound)
    level_margin: float = 1e-3  # |tsdf| below this is pushed off the iso-level so vertices sit strictly
    #                             inside grid edges (exact vertex sharing between chunks)
    # Component filter: every edge-connected component of at least 500 faces (SparseRecon's rule).
    # 2DGS/PGSR keep only the largest (num_cluster 1, floor 50; preset "pgsr_dtu"), which deletes
    # whole objects of a multi-object scene [eval §4.1, §4.2]. keep_components = k > 0 keeps the k
    # largest; 0 keeps all that pass the floor.
    keep_components: int = 0
    min_component_faces: int = 500


TSDF_PRESETS = {
    # voxel 0.002, sdf_trunc 4 voxels, max_depth 5.0, largest component only [eval §1.4, §4.1]
    "pgsr_dtu": {"keep_components": 1, "min_component_faces": 50},
    # 2DGS's scripts also keep the largest component only (num_cluster 1) [eval §1.4, §1.5, §4.1]
    "2dgs_dtu": {"voxel_size": 0.004, "sdf_trunc": 0.016, "depth_trunc": 3.0,  # 2DGS scripts/dtu_eval.py
                 "keep_components": 1, "min_component_faces": 50},
    "2dgs_tnt": {"voxel_size": 0.004, "sdf_trunc": 0.016, "depth_trunc": 3.0,  # Barn, Caterpillar, Ignatius, Truck
                 "keep_components": 1, "min_component_faces": 50},
    "2dgs_tnt_large": {"voxel_size": 0.006, "sdf_trunc": 0.024, "depth_trunc": 4.5,  # large TNT scenes
                       "keep_components": 1, "min_component_faces": 50},
}


def tsdf_preset(name: str, overrides: dict | None = None) -> TSDFConfig:
    """The TSDFConfig of a named preset ("pgsr_dtu", "2dgs_dtu", ...), then ``overrides``."""
    if name not in TSDF_PRESETS:
        raise ValueError(f"unknown TSDF preset {name!r} (known: {', '.join(TSDF_PRESETS)})")
    return override(override(TSDFConfig(), TSDF_PRESETS[name]), overrides or {})


@dataclass(frozen=True)
class DTUEvalConfig:
    """The official DTU Chamfer procedure (jzhangbs/DTUeval-python eval.py defaults) [eval §1.1]."""

    downsample_density: float = 0.2  # mm: mesh sampling spacing and thinning radius [eval §1.1]
    patch_size: float = 60.0  # mm margin around the ObsMask BB (upper side doubled, reference quirk) [eval §1.1]
    max_dist: float = 20.0  # mm: distances >= this are dropped from the means [eval §1.1]
    visualize_threshold: float = 10.0  # mm: colour scale of the error point clouds [eval §1.1]
    mask_margin: int = 10  # the "_10" of ObsMask{scan}_10.mat (MATLAB Margin=10) [eval §1.1]
    seed: int = 0  # the reference shuffles unseeded (runs differ by ~1e-5 mm); we seed for reproducibility
    workers: int = -1  # cKDTree query threads


@dataclass(frozen=True)
class CullConfig:
    """Mesh culling protocols applied before the DTU evaluation [eval §1.3]."""

    fatesgs_disk_radius: int = 24  # skimage binary_dilation(mask, disk(24)) (2DGS/FatesGS) [eval §1.3]
    sparserecon_kernel: int = 11  # cv2.dilate with an 11x11 elliptical kernel (SparseRecon) [eval §1.3]
    sparserecon_min_views: int = 2  # vertex inside the dilated mask in >= 2 of the 3 views [eval §1.3]
    sparserecon_min_faces: int = 500  # components of <= 500 faces are removed (min_len=500, then > 500) [eval §1.3]
    sparserecon_largest_first_scans: tuple = (24, 34, 38, 40, 82, 106, 110, 114, 118)  # [eval §1.3]
    default_protocol: str = "fatesgs"  # used wherever a number is produced without a choice (issue 6)


@dataclass(frozen=True)
class HeldoutConfig:
    """PSNR and SSIM on views not trained on (novel views, what sparse-view papers compare) [issue 15]."""

    # the test views of the DTU sparse-view split (pixelNeRF / RegNeRF: train 25 22 28 40 44 48 0 8 13,
    # 15 views excluded for their background, these 25 tested)
    dtu_test_views: tuple = (1, 2, 9, 10, 11, 12, 14, 15, 23, 24, 26, 27, 29, 30, 31, 32, 33, 34, 35, 41, 42, 43,
                             45, 46, 47)
    count: int = 7  # views evaluated, evenly spaced through the candidates: cheap, at the training resolution
    ssim_sigma: float = 1.5  # 11x11 Gaussian window, sigma 1.5, as the training SSIM (3DGS)


@dataclass(frozen=True)
class TNTConfig:
    """The Tanks and Temples toolbox (F-score at tau, alignment) [eval §1.5]. Lengths in metres."""

    tau: tuple = (("Barn", 0.01), ("Caterpillar", 0.005), ("Church", 0.025), ("Courthouse", 0.025),
                  ("Ignatius", 0.003), ("Meetingroom", 0.01), ("Truck", 0.005))  # per-scene tau [eval §1.5]
    ransac_inlier_distance: float = 0.2  # trajectory RANSAC, point-to-point with scaling [eval §1.5]
    ransac_sample_size: int = 6  # [eval §1.5]
    ransac_iterations: int = 100_000  # [eval §1.5]
    icp_stages: tuple = ((1.0, 80.0, 20), (0.5, 20.0, 20), (0.0, 2.0, 20))  # (voxel/tau, max_corr/tau, iters);
    #   voxel 0 = uniform down-sampling to <= icp_max_points [eval §1.5]
    icp_max_points: int = 4_000_000  # [eval §1.5]
    plot_stretch: float = 5.0  # histogram range = plot_stretch * tau [eval §1.5]
    seed: int = 0

    def tau_of(self, scene: str) -> float:
        table = dict(self.tau)
        if scene not in table:
            raise ValueError(f"no Tanks and Temples tau for scene {scene!r} (known: {', '.join(table)})")
        return table[scene]


# -- PatchMatch multi-view stereo and fusion (issue 8) --------------------------------------------


@dataclass(frozen=True)
class PatchMatchConfig:
    """Per-view plane PatchMatch stereo, Gipuma/ACMM-like [data §3 item 2; issue 8]."""

    iterations: int = 4  # red-black sweeps (both colours each); Gipuma uses 8, ACMM 3 + refinement; at 800x600
    #   4 reach 90% of the textured_object pixels within 1% as 6 do, in 2/3 of the time (tools/bench_mvs.py)
    patch_radius: int = 3  # 7x7 NCC patch, as the confidence map (PGSR multi_view_patch_size = 3) [method §2.6]
    ncc_eps: float = 1e-8  # added to var_r * var_s, as the confidence map [method §2.6]
    top_k: int = 2  # matching cost = mean of the k best source costs (ACMM/Gipuma best-k; k = 2 of the neighbours)
    max_cost: float = 2.0  # 1 - NCC is in [0, 2]; a patch leaving an image costs this
    far_offset: int = 5  # checkerboard candidates at distance 1 and this (odd: the other colour) (Gipuma)
    perturbation: float = 0.25  # refinement range at sweep 0, a fraction of the depth range and of a unit
    #   normal, halved every sweep (Gipuma/COLMAP perturbation schedule)
    grazing_cos: float = 0.1  # planes seen within ~6 deg of edge-on are rejected (homography degenerate)
    seed: int = 0


@dataclass(frozen=True)
class FusionConfig:
    """Geometric consistency filtering and fusion of PatchMatch depth maps (COLMAP stereo_fusion)."""

    max_cost: float = 0.5  # a pixel enters only if its matching cost 1 - NCC <= 0.5 (NCC >= 0.5)
    max_reprojection_px: float = 1.0  # forward-backward error (COLMAP max_reproj_error = 2; 1 as the confidence map)
    max_relative_depth: float = 0.01  # |z_s - z| / z (COLMAP max_depth_error = 0.01)
    max_normal_deg: float = 10.0  # angle between the two views' normals (COLMAP max_normal_error = 10)
    min_consistent_views: int = 1  # other views that must agree (COLMAP min_num_pixels = 5 counts the ref
    #   too, but with 3 views at most 2 can agree)


# -- learned normal estimators exported to ONNX (issue 8) -----------------------------------------
# Sources of the presets, read in the estimators' own repositories: [omnidata] EPFL-VILAB/omnidata
# omnidata_tools/torch/{demo.py, train_normal.py, dataloader/transforms.py}; [dsine] baegwangbin/DSINE
# README.md ("About the coordinate system"), hubconf.py, utils/utils.py (get_padding, pad_input),
# data/d2n/cross.py; [metric3d] YvanYin/Metric3D hubconf.py, onnx/metric3d_onnx_export.py,
# onnx/test.onnx.py; and [method §4.6].


@dataclass(frozen=True)
class NormalModelConfig:
    """How a normal estimator exported to ONNX is fed and read (dpgs_ti/normal_model.py).

    In: the view's RGB image in [0, 1] is resized to ``input_size`` ("stretch": exactly; "fit":
    keeping its aspect ratio, inside it), padded (centred, with ``pad_rgb``) to input_size and to a
    multiple of ``pad_multiple``, put in ``channel_order``, mapped to (x * scale - mean) / std and
    laid out as ``layout`` with a batch of 1. With ``intrinsics_input`` a second input receives the
    (1, 3, 3) camera matrix of that network image. Out: output ``output_index`` (``output_layout``)
    holds the normal in its first three channels, in ``output_range``, with axes ``axes`` in the
    notation of NormalPriorConfig.axes.
    """

    input_size: tuple | None = None  # (height, width) of the network input; None: the image's own size
    resize: str = "stretch"  # "stretch" | "fit" (only with input_size)
    pad_multiple: int = 1  # pad height and width up to a multiple of this
    pad_rgb: tuple = (0.0, 0.0, 0.0)  # padding colour, RGB in [0, 1], before the normalisation
    channel_order: str = "rgb"  # "rgb" | "bgr"
    scale: float = 1.0  # the [0, 1] image is multiplied by this, then (x - mean) / std
    mean: tuple = (0.0, 0.0, 0.0)  # per channel of channel_order, in the scaled units
    std: tuple = (1.0, 1.0, 1.0)
    layout: str = "NCHW"  # "NCHW" | "NHWC" of the image input
    intrinsics_input: bool = False  # the model's second input takes the (1, 3, 3) K of its image
    output_index: int = 0  # which of the model's outputs is the normal map
    output_layout: str = "NCHW"  # "NCHW" | "NHWC"; channels 0..2 are the normal, any further ones ignored
    output_range: str = "-1..1"  # "-1..1" or "0..1" (mapped by 2 v - 1)
    axes: str = "opencv"  # the output's axes in ours, as NormalPriorConfig.axes ("+x-y-z", ...)


IMAGENET_MEAN = (0.485, 0.456, 0.406)  # torchvision Normalize, [dsine] hubconf.py
IMAGENET_STD = (0.229, 0.224, 0.225)

# Override mappings of NormalModelConfig (apply with normal_model_preset).
NORMAL_MODEL_PRESETS = {
    # Any size in, [-1, 1] NCHW out in our axes: a model exported for this project.
    "generic": {},
    # Omnidata DPT-hybrid v2: 384x384 input (demo.py resizes the short side to 384 and centre-crops;
    # we stretch the whole image so that every pixel gets a normal), RGB ToTensor only, no
    # mean/std (transforms.py transform_8bit); output clamped to [0, 1] (demo.py, train_normal.py);
    # axes "+X right, +Y down, +Z from screen to me" (transforms.py transform_normal_cam) [omnidata].
    "omnidata": {"input_size": (384, 384), "output_range": "0..1", "axes": "+x+y-z"},
    # DSINE: any size, zero-padded (black, centred) to a multiple of 32, ImageNet mean/std, the
    # intrinsics as a second input; output (B, 3, H, W) in [-1, 1], axes (right, down, front) with
    # normals pointing away from the camera (a wall facing it is (0, 0, 1)), i.e. -ours [dsine].
    "dsine": {"pad_multiple": 32, "mean": IMAGENET_MEAN, "std": IMAGENET_STD, "intrinsics_input": True,
              "axes": "-x-y-z"},
    # Metric3Dv2 ViT: keep-ratio resize into 616x1064, padded (centred) with the mean colour
    # (123.675, 116.28, 103.53) / 255; the official ONNX export normalises inside the model, so the
    # input is RGB in 0..255 [metric3d]; prediction_normal[:, :3] is the camera-frame normal in
    # [-1, 1] (channel 3, a confidence, is ignored) [metric3d; method §4.6]. Its axis signs are not
    # documented: OpenCV assumed, to be verified once per [method §4.6].
    "metric3d": {"input_size": (616, 1064), "resize": "fit", "pad_rgb": IMAGENET_MEAN, "scale": 255.0},
}


def normal_model_preset(name: str, overrides: dict | None = None) -> NormalModelConfig:
    """The NormalModelConfig of a named preset ("generic", "omnidata", "dsine", "metric3d"), then
    ``overrides`` (lists become tuples, so that values parsed from JSON fit)."""
    if name not in NORMAL_MODEL_PRESETS:
        raise ValueError(f"unknown normal-model preset {name!r} (known: {', '.join(NORMAL_MODEL_PRESETS)})")
    changes = {k: tuple(v) if isinstance(v, list) else v for k, v in (overrides or {}).items()}
    return override(override(NormalModelConfig(), NORMAL_MODEL_PRESETS[name]), changes)


# -- one run's whole configuration ----------------------------------------------------------------

# The RunConfig sections beside ``train``: the stages that come before training. Their names are
# not TrainConfig settings, so one namespace holds both (``--set patchmatch.iterations=2`` beside
# ``--set confidence.tau=0.7``), in config.json as on the command line.
STAGE_SECTIONS = ("scene_load", "patchmatch", "fusion", "colmap_init", "random_init")


@dataclass(frozen=True)
class RunConfig:
    """Every setting of a run_scene run: training, and the stages before it (scene loading, PatchMatch
    and its fusion, the COLMAP and random initialisations). ``resolve_run`` decides its defaults;
    the pipeline hands each stage its section."""

    train: TrainConfig = field(default_factory=TrainConfig)
    scene_load: SceneLoadConfig = field(default_factory=SceneLoadConfig)
    patchmatch: PatchMatchConfig = field(default_factory=PatchMatchConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    colmap_init: ColmapInitConfig = field(default_factory=ColmapInitConfig)
    random_init: RandomInitConfig = field(default_factory=RandomInitConfig)


def _split_sections(document: dict) -> tuple[dict, dict]:
    """A mapping in the run namespace -> (its TrainConfig part, its STAGE_SECTIONS part)."""
    train = dict(document)
    return train, {name: train.pop(name) for name in STAGE_SECTIONS if name in train}


def resolve_run(preset: str = "paper", overrides: dict | None = None) -> RunConfig:
    """The RunConfig of a training preset, then ``overrides``: a nested mapping that names TrainConfig
    settings at the top ({"confidence": {"tau": 0.7}}, applied as ``resolve`` does) and the other
    stages by section ({"patchmatch": {"iterations": 2}}). An unknown key raises ValueError naming it."""
    train, sections = _split_sections(overrides or {})
    known = sorted({f.name for f in fields(TrainConfig)} | set(STAGE_SECTIONS))
    for key in train:
        if key not in known:  # named here, where the known keys include the stage sections
            raise ValueError(f"RunConfig has no setting {key!r} (known: {', '.join(known)})")
    return override(RunConfig(train=resolve(preset, train)), sections)


def run_config_document(config: RunConfig) -> dict:
    """config.json's content: the TrainConfig settings at the top, where config.json has always held
    them, and one mapping per stage section."""
    return {**as_dict(config.train), **{name: as_dict(getattr(config, name)) for name in STAGE_SECTIONS}}


def run_config_from_document(document: dict) -> RunConfig:
    """The RunConfig that ``run_config_document`` wrote (as JSON); a section that a config.json of
    older code lacks keeps its defaults, which that code ran with."""
    train, sections = _split_sections(document)
    return override(RunConfig(), {"train": train, **sections})
