"""Every constant that the paper or the references fix, with its source, and the presets.

One dataclass per stage, one module per stage: raster (renderer, Gaussian state), scene (loaders,
synthetic generator), prior (normal-prior files, the ONNX estimator), init (initial points), mvs
(PatchMatch, fusion), train (TrainConfig and its parts), tsdf (mesh), evaluation (DTU, TNT,
held-out views), run (RunConfig); presets (the presets as data), paper (published numbers) and
settings (overrides, iteration scaling, KEY=VALUE). A preset is data: a mapping of overrides
applied to the defaults (see ``PRESETS`` and ``resolve``), never a code fork. Every public name is
importable from here.

Sources are abbreviated: [paper] = ../shared/paper/DP-GS.tex; [method §x] / [renderer §x] /
[eval §x] / [data §x] = the sections of ../shared/reference/{method,renderer,evaluation,data}.md.
"""

from dpgs_ti.config.evaluation import CullConfig, DTUEvalConfig, HeldoutConfig, TNTConfig
from dpgs_ti.config.init import ColmapInitConfig, PointInitConfig, RandomInitConfig
from dpgs_ti.config.mvs import FusionConfig, PatchMatchConfig
from dpgs_ti.config.paper import (PAPER_ABLATION_CD, PAPER_EFFICIENCY, PAPER_INIT_CD, PAPER_PGSR_CD, PAPER_PRIOR_CD,
                                  PAPER_PROPAGATION_CD, PAPER_TNT_F1)
from dpgs_ti.config.presets import (IMAGENET_MEAN, IMAGENET_STD, NORMAL_MODEL_PRESETS, PRESETS, SHORT_RUN,
                                    TSDF_PRESETS, apply_overrides, normal_model_preset, resolve, short_run,
                                    tsdf_preset)
from dpgs_ti.config.prior import NormalModelConfig, NormalPriorConfig, PriorChoiceConfig
from dpgs_ti.config.raster import GaussianConfig, RasterConfig
from dpgs_ti.config.run import (STAGE_SECTIONS, RunConfig, changed_run, resolve_run, run_config_document,
                               run_config_from_document, run_config_from_file)
from dpgs_ti.config.scene import (DEFAULT_NORMAL_LEVEL, NORMAL_DEGRADE_LEVELS, NormalDegradeLevel, SceneLoadConfig,
                                  SyntheticGroundTruthConfig, SyntheticRenderConfig, SyntheticRigConfig,
                                  SyntheticTntConfig)
from dpgs_ti.config.settings import (as_dict, dotted_overrides, iteration_valued, override, parse_setting,
                                     scale_iterations, typed_value)
from dpgs_ti.config.train import (ConfidenceConfig, DensifyConfig, EdgeConfig, GeometryLossConfig, LossConfig,
                                  NeighbourConfig, OptimConfig, PixelRuleConfig, PropagationConfig, TrainConfig)
from dpgs_ti.config.tsdf import TSDFConfig

__all__ = [
    "CullConfig", "DTUEvalConfig", "HeldoutConfig", "TNTConfig",
    "ColmapInitConfig", "PointInitConfig", "RandomInitConfig",
    "FusionConfig", "PatchMatchConfig",
    "PAPER_ABLATION_CD", "PAPER_EFFICIENCY", "PAPER_INIT_CD", "PAPER_PGSR_CD", "PAPER_PRIOR_CD",
    "PAPER_PROPAGATION_CD", "PAPER_TNT_F1",
    "IMAGENET_MEAN", "IMAGENET_STD", "NORMAL_MODEL_PRESETS", "PRESETS", "SHORT_RUN", "TSDF_PRESETS",
    "apply_overrides", "normal_model_preset", "resolve", "short_run", "tsdf_preset",
    "NormalModelConfig", "NormalPriorConfig", "PriorChoiceConfig",
    "GaussianConfig", "RasterConfig",
    "STAGE_SECTIONS", "RunConfig", "changed_run", "resolve_run", "run_config_document", "run_config_from_document",
    "run_config_from_file",
    "DEFAULT_NORMAL_LEVEL", "NORMAL_DEGRADE_LEVELS", "NormalDegradeLevel", "SceneLoadConfig",
    "SyntheticGroundTruthConfig", "SyntheticRenderConfig", "SyntheticRigConfig", "SyntheticTntConfig",
    "as_dict", "dotted_overrides", "iteration_valued", "override", "parse_setting", "scale_iterations",
    "typed_value",
    "ConfidenceConfig", "DensifyConfig", "EdgeConfig", "GeometryLossConfig", "LossConfig", "NeighbourConfig",
    "OptimConfig", "PixelRuleConfig", "PropagationConfig", "TrainConfig",
    "TSDFConfig",
]
