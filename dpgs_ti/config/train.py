"""One training run (TrainConfig) and its parts: depth confidence, propagation, edges, losses,
Adam, densification and the resolution rule."""

from __future__ import annotations

from dataclasses import dataclass, field

from dpgs_ti.config.evaluation import CullConfig, DTUEvalConfig
from dpgs_ti.config.init import PointInitConfig
from dpgs_ti.config.raster import GaussianConfig, RasterConfig
from dpgs_ti.config.settings import iteration_valued
from dpgs_ti.config.tsdf import TSDFConfig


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


# ---- training building blocks: colour losses, Adam, densification (issue 5) ---------------------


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
    max_gaussians: int = 6_000_000  # total cap, clones too (PGSR max_all_points caps splits only) [method §2.8]
    # A budget per training pixel (our rule, off = PGSR): with the resolution rule the cap becomes
    # min(max_gaussians, budget x W x H of the training frame) (resolution.py); the reduced presets
    # set it (SHORT_RUN["gaussians_per_pixel"]). 0 = no budget.
    gaussians_per_pixel: float = 0.0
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
    # the mesh and its evaluation
    tsdf: TSDFConfig = field(default_factory=TSDFConfig)
    cull: CullConfig = field(default_factory=CullConfig)
    dtu_eval: DTUEvalConfig = field(default_factory=DTUEvalConfig)
    checkpoint_interval: int = iteration_valued(1000)  # iterations between checkpoints (our choice)
    preview_interval: int = iteration_valued(0)  # >0: also write previews every so many iterations
