"""One run's whole configuration: RunConfig, the one place its defaults are decided
(``resolve_run``), and config.json's document of it."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from dpgs_ti.config.evaluation import HeldoutConfig, TNTConfig
from dpgs_ti.config.init import ColmapInitConfig, RandomInitConfig
from dpgs_ti.config.mvs import FusionConfig, PatchMatchConfig
from dpgs_ti.config.presets import apply_overrides, normal_model_preset, resolve
from dpgs_ti.config.prior import NormalModelConfig, NormalPriorConfig, PriorChoiceConfig
from dpgs_ti.config.scene import SceneLoadConfig
from dpgs_ti.config.settings import as_dict, override
from dpgs_ti.config.train import TrainConfig


# The RunConfig sections beside ``train``. Their names are not TrainConfig settings, so one namespace
# holds both (``--set patchmatch.iterations=2`` beside ``--set confidence.tau=0.7``), in config.json as
# on the command line. The mesh and the DTU evaluation are TrainConfig's tsdf, cull and dtu_eval.
STAGE_SECTIONS = ("scene_load", "patchmatch", "fusion", "colmap_init", "random_init", "prior", "normal_prior",
                  "normal_model", "heldout", "tnt_eval")


@dataclass(frozen=True)
class RunConfig:
    """Every setting of a run_scene run: training (with the mesh and the DTU evaluation), and the other
    stages: scene loading, the choice of normal prior, how prior files are read, the normal model,
    PatchMatch and its fusion, the COLMAP and random initialisations, the held-out views and the
    Tanks and Temples evaluation. ``resolve_run`` decides its defaults; the pipeline hands each stage
    its section."""

    train: TrainConfig = field(default_factory=TrainConfig)
    scene_load: SceneLoadConfig = field(default_factory=SceneLoadConfig)
    patchmatch: PatchMatchConfig = field(default_factory=PatchMatchConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    colmap_init: ColmapInitConfig = field(default_factory=ColmapInitConfig)
    random_init: RandomInitConfig = field(default_factory=RandomInitConfig)
    prior: PriorChoiceConfig = field(default_factory=PriorChoiceConfig)
    normal_prior: NormalPriorConfig = field(default_factory=NormalPriorConfig)
    normal_model: NormalModelConfig = field(default_factory=NormalModelConfig)  # the "generic" preset
    heldout: HeldoutConfig = field(default_factory=HeldoutConfig)
    tnt_eval: TNTConfig = field(default_factory=TNTConfig)


def _split_sections(document: dict) -> tuple[dict, dict]:
    """A mapping in the run namespace -> (its TrainConfig part, its STAGE_SECTIONS part)."""
    train = dict(document)
    return train, {name: train.pop(name) for name in STAGE_SECTIONS if name in train}


def changed_run(config: RunConfig, overrides: dict | None = None) -> RunConfig:
    """``config`` changed by ``overrides``: a nested mapping that names TrainConfig settings at the top
    ({"confidence": {"tau": 0.7}}, applied as a preset is: "iterations" rescales the schedules) and
    the other stages by section ({"patchmatch": {"iterations": 2}}). A new prior.model_preset
    restarts the normal_model section from that preset (then its overrides). An unknown key raises
    ValueError naming it."""
    train, sections = _split_sections(overrides or {})
    known = sorted({f.name for f in fields(TrainConfig)} | set(STAGE_SECTIONS))
    for key in train:
        if key not in known:  # named here, where the known keys include the stage sections
            raise ValueError(f"RunConfig has no setting {key!r} (known: {', '.join(known)})")
    model = sections.pop("normal_model", {})
    changed = override(replace(config, train=apply_overrides(config.train, train)), sections)
    if "model_preset" in sections.get("prior", {}):
        changed = replace(changed, normal_model=normal_model_preset(changed.prior.model_preset))
    return override(changed, {"normal_model": model})


def resolve_run(preset: str = "paper", overrides: dict | None = None) -> RunConfig:
    """The RunConfig of a training preset (``resolve``), then ``overrides`` (``changed_run``)."""
    return changed_run(RunConfig(train=resolve(preset)), overrides)


def run_config_document(config: RunConfig) -> dict:
    """config.json's content: the TrainConfig settings at the top, where config.json has always held
    them, and one mapping per stage section."""
    return {**as_dict(config.train), **{name: as_dict(getattr(config, name)) for name in STAGE_SECTIONS}}


def run_config_from_document(document: dict) -> RunConfig:
    """The RunConfig that ``run_config_document`` wrote (as JSON); a section that a config.json of
    older code lacks keeps its defaults, which that code ran with."""
    train, sections = _split_sections(document)
    return override(RunConfig(), {"train": train, **sections})


def run_config_from_file(path) -> RunConfig:
    """The RunConfig that the config.json at ``path`` records (run_config_from_document); ValueError
    naming the file, and the setting where one is unknown or of the wrong type, when it does not read."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except OSError as err:
        raise ValueError(f"{path}: cannot read it ({err.strerror})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(document, dict):
        raise ValueError(f"{path}: not a run's config.json (a mapping of settings)")
    try:
        return run_config_from_document(document)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
