"""One run's whole configuration: RunConfig, the one place its defaults are decided
(``resolve_run``), and config.json's document of it."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from dpgs_ti.config.init import ColmapInitConfig, RandomInitConfig
from dpgs_ti.config.mvs import FusionConfig, PatchMatchConfig
from dpgs_ti.config.presets import resolve
from dpgs_ti.config.scene import SceneLoadConfig
from dpgs_ti.config.settings import as_dict, override
from dpgs_ti.config.train import TrainConfig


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
