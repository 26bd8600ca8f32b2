"""Presets as data: override mappings applied to the defaults (``resolve``, ``tsdf_preset``,
``normal_model_preset``), never a code fork."""

from __future__ import annotations

from dpgs_ti.config.prior import NormalModelConfig
from dpgs_ti.config.settings import override, scale_iterations, typed_value
from dpgs_ti.config.train import OptimConfig, TrainConfig
from dpgs_ti.config.tsdf import TSDFConfig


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
#   Gaussians that no training view can see are pruned (DensifyConfig.prune_unseen);
# * a Gaussian budget of half the training pixels (DensifyConfig.gaussians_per_pixel): the dense
#   initialisation is thinned to one point per 2x2 pixels of surface (init.dense_voxel_px), and
#   densification may double that, no more. At 400x300 the cap is 60,000; without it the built-in
#   scene grew to 123-131K Gaussians and 800x600 scene folders to 125-250K (README, "The initial
#   cloud and the Gaussian budget", for the measurements).
SHORT_RUN = {"densify_end": 0.5, "decay_end": 0.5, "position_lr_iterations": 10_000, "gaussians_per_pixel": 0.5}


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
                        "prune_unseen": True, "gaussians_per_pixel": SHORT_RUN["gaussians_per_pixel"]},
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


def apply_overrides(cfg, changes: dict):
    """``cfg`` (a TrainConfig) changed by ``changes`` as a preset changes the defaults: "iterations"
    first rescales every schedule (scale_iterations), then the rest is applied (override)."""
    changes = dict(changes)
    if "iterations" in changes:
        cfg = scale_iterations(cfg, typed_value("iterations", "int", changes.pop("iterations")))
    return override(cfg, changes)


def resolve(preset: str = "paper", overrides: dict | None = None) -> TrainConfig:
    """The TrainConfig of a preset, then ``overrides`` (a nested mapping; setting "iterations"
    rescales the schedules again, explicit schedule values in the same mapping win)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    cfg = apply_overrides(TrainConfig(), PRESETS[preset])
    return apply_overrides(cfg, overrides or {})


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


# -- learned normal estimators exported to ONNX (issue 8) -----------------------------------------
# Sources of the presets, read in the estimators' own repositories: [omnidata] EPFL-VILAB/omnidata
# omnidata_tools/torch/{demo.py, train_normal.py, dataloader/transforms.py}; [dsine] baegwangbin/DSINE
# README.md ("About the coordinate system"), hubconf.py, utils/utils.py (get_padding, pad_input),
# data/d2n/cross.py; [metric3d] YvanYin/Metric3D hubconf.py, onnx/metric3d_onnx_export.py,
# onnx/test.onnx.py; and [method §4.6].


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
