"""The benchmark as data: methods, the tables (axes) they form, the suites, and the plan of runs.

A method is the full DP-GS method plus data: overrides of RunConfig settings, by the dotted names
that run_scene's --set takes (the ablations through run_command.ABLATIONS, the flags' own meaning),
and the run options that are not settings (the initialisation, the views); ``{scene}`` in a string
value stands for the scene folder. ``run_command`` turns a method into its run_scene command (a
``--set KEY=JSON`` per override, then the options), which runs by hand too. A method that only names
a default value (tau0.6, t10, prior_default, init_dense, views_small) is ``same_as`` the full method:
its numbers are the full run's, it is never trained again. An axis is one table of the report (the Table 4 ladder, the tau sweep, ...); a suite
is a list of axes.

The run layout (fixed; runs started by hand with the same commands are adopted):
    OUT/scenes/<scene>/                  synthetic scenes, written by the make_scene command
    OUT/runs/<scene>/<method>/seed<S>/   one run_scene output folder; finished = metrics.json
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from dpgs_ti.benchmark.criteria import FULL
from dpgs_ti.config import (DEFAULT_NORMAL_LEVEL, NORMAL_DEGRADE_LEVELS, PAPER_ABLATION_CD, PAPER_INIT_CD,
                            PAPER_PGSR_CD, PAPER_PRIOR_CD, PAPER_PROPAGATION_CD, PRESETS, ConfidenceConfig,
                            DensifyConfig, NeighbourConfig, PropagationConfig, SyntheticGroundTruthConfig, resolve)
from dpgs_ti.pipeline import DEFAULT_VIEWS, PATCHMATCH_PRIOR
from dpgs_ti.run_command import ABLATIONS
from scenes.synthetic import SCENES
from scenes.synthetic.views import normal_folder

# The commands a plan runs ("python" = the interpreter running the plan), as modules, so that they
# run wherever dpgs_ti imports, from a checkout or an install.
RUN_SCENE = ("python", "-m", "dpgs_ti.cli.run_scene")
MAKE_SCENE = ("python", "-m", "dpgs_ti.cli.make_scene")
DEFAULT_SCENES = ("textured_object", "smooth_curves", "sharp_planar", "multi_object")
DEFAULT_SEEDS = (0, 1)
# Scene images per preset: the preset's own training resolution, except "small", whose 200x150
# training images are area-averaged (downscale 2) from 400x300 scenes, the scenes of "quick".
SCENE_RESOLUTION = {"small": (400, 300)}
TAU_VALUES = (0.3, 0.5, 0.6, 0.7, 0.8)  # the confidence threshold around the paper's 0.6 (our choice)
PROPAGATION_VALUES = (0, 4, 10, 20)  # t: Table 5's end points and 10, plus 0 (anchors only, no propagation)
# Table 4's components, each by the run_scene ablation flag that drops it (run_command.ABLATIONS)
COMPONENTS = {"L_normal": "--no-normal-loss", "O.D.": "--no-opacity-decay", "L_dp": "--no-dp", "L_ds": "--no-ds"}


@dataclass(frozen=True)
class Method:
    """One way of training a scene: ``overrides`` and run options on top of the full method, or
    ``same_as`` another."""

    name: str
    label: str
    # dotted RunConfig setting (as --set names it) -> value; not hashed (a dict is not hashable)
    overrides: dict = field(default_factory=dict, hash=False)
    init: str | None = None  # run_scene --init: colmap-dense (the default), colmap, random, auto or PATH.ply
    views: tuple | None = None  # run_scene --views: DTU view indices (default pipeline.DEFAULT_VIEWS)
    n_views: int | None = None  # run_scene --n-views: that many uniformly sampled views of a COLMAP scene
    same_as: str | None = None

    @property
    def canonical(self) -> str:
        """The method whose run folder holds this method's runs."""
        return self.same_as or self.name

    def applies(self, flag: str) -> bool:
        """Whether the overrides make the change of run_scene's ablation ``flag`` (run_command.ABLATIONS)."""
        ablation = ABLATIONS[flag]
        return self.overrides.get(ablation.setting) == ablation.value

    def components(self) -> dict:
        """Which of Table 4's components are on: L_normal, O.D., L_dp, L_ds."""
        return {name: not self.applies(flag) for name, flag in COMPONENTS.items()}

    def document(self) -> dict:
        """The method as the reports' JSON records it: label, overrides, run options, same_as."""
        return {"label": self.label, "overrides": self.overrides, "init": self.init, "views": self.views,
                "n_views": self.n_views, "same_as": self.same_as}


@dataclass(frozen=True)
class Axis:
    """One table of the report: its methods in row order and the paper's numbers beside them."""

    name: str
    title: str
    methods: tuple
    reference: dict  # method name -> the paper's mean DTU CD (mm), shown as a labelled reference only
    reference_label: str = ""


def _setting(name: str, label: str, key: str, value, default) -> Method:
    """The method that sets ``key`` to ``value``; ``same_as`` the full method when that is the default."""
    if value == default:
        return Method(name, label, same_as=FULL)
    return Method(name, label, {key: value})


def _ablated(*flags) -> dict:
    """The overrides that the run_scene ablation ``flags`` stand for (run_command.ABLATIONS)."""
    return {ABLATIONS[flag].setting: ABLATIONS[flag].value for flag in flags}


def _listed(views) -> str:
    """View indices as a label shows them ("23, 24, 33")."""
    return ", ".join(str(v) for v in views)


_LARGE_VIEWS = SyntheticGroundTruthConfig.large_overlap

AXES = {
    "ladder": Axis("ladder", "Ablation ladder (the paper's Table 4, cumulative) and the PGSR-style baseline", (
        Method("rgb", "L_rgb only", _ablated(*COMPONENTS.values())),
        Method("normal", "+ L_normal", _ablated("--no-opacity-decay", "--no-dp", "--no-ds")),
        Method("decay", "+ opacity decay", _ablated("--no-dp", "--no-ds")),
        Method("dp", "+ L_dp", _ablated("--no-ds")),
        Method("ds", "+ L_ds without L_dp", _ablated("--no-dp")),
        Method(FULL, "full DP-GS (all)"),
        Method("pgsr", "PGSR-style: C_geo + NCC as losses, no L_dp", _ablated("--no-dp", "--pgsr-multiview")),
    ), {**PAPER_ABLATION_CD, "pgsr": PAPER_PGSR_CD},
        "paper Table 4, DTU 15 scans (pgsr: Table 1's PGSR, the original dense-view method on 3 views)"),
    "tau": Axis("tau", "Confidence threshold tau", tuple(
        _setting(f"tau{v}", f"tau = {v}", "confidence.tau", v, ConfidenceConfig().tau) for v in TAU_VALUES), {}),
    "propagation": Axis("propagation", "Propagation iterations t (the paper's Table 5)", tuple(
        _setting(f"t{v}", f"t = {v}", "propagation.iterations", v, PropagationConfig().iterations)
        for v in PROPAGATION_VALUES), {f"t{t}": cd for t, cd in PAPER_PROPAGATION_CD.items()},
        "paper Table 5, DTU"),
    "priors": Axis("priors", "Normal-prior quality (the paper's Table 6 analogue)", (
        Method("prior_gt", "ground-truth normals", {"prior.normals": "{scene}/normal_gt"}),
        *(Method("prior_default", f"default level ({level})", same_as=FULL) if level == DEFAULT_NORMAL_LEVEL
          else Method(f"prior_{level}", f"level {level}", {"prior.normals": "{scene}/" + normal_folder(level)})
          for level in NORMAL_DEGRADE_LEVELS),
        Method("prior_patchmatch", "PatchMatch normals from the photos", {"prior.normals": PATCHMATCH_PRIOR}),
    ), {"prior_default": PAPER_PRIOR_CD["Metric3Dv2"], "prior_medium": PAPER_PRIOR_CD["StableNormal"],
        "prior_coarse": PAPER_PRIOR_CD["Omnidata"]},
        "paper Table 6, DTU: fine ~ Metric3Dv2, medium ~ StableNormal, coarse ~ Omnidata"),
    "init": Axis("init", "Initial point cloud", (
        Method("init_dense", "PatchMatch fusion (colmap-dense, the default)", same_as=FULL),
        Method("init_sparse", "pycolmap sparse SIFT triangulation", init="colmap"),
        Method("init_random", "random points in the visual hull", init="random"),
        Method("init_gt", "ground-truth-sampled cloud (the '#' analogue)", init="{scene}/points_gt.ply"),
    ), {"init_dense": PAPER_INIT_CD["colmap"], "init_gt": PAPER_INIT_CD["mast3r"]},
        "paper Table 1, DTU: Ours (COLMAP cloud) / Ours# (MASt3R dense cloud)"),
    # The settings of issue 12 that the dev suite decides (docs/benchmark/small/README.md says how).
    "choices": Axis("choices", "Settings decided on the dev suite", (
        _setting("pd0.01", "percent_dense 0.01 (3DGS, Binocular3DGS; default PGSR's 0.001)", "densify.percent_dense",
                 0.01, DensifyConfig().percent_dense),
        _setting("source_drawn", "source view drawn among 2 neighbours (PGSR; default the nearest)",
                 "neighbours.count", 2, NeighbourConfig().count),
        _setting("anchors_reaverage", "L_dp anchors re-averaged (default: keep their depth)", "propagation.anchors",
                 "reaverage", PropagationConfig().anchors),
    ), {}),
    "views": Axis("views", "View sets", (
        Method("views_small", f"small overlap {_listed(DEFAULT_VIEWS)} (the default)", same_as=FULL),
        Method("views_large", f"large overlap {_listed(_LARGE_VIEWS)}", views=_LARGE_VIEWS),
    ), {}),
}
SUITES = {
    "ladder": ("ladder",),
    "sweeps": ("tau", "propagation"),
    "priors": ("priors",),
    "init": ("init",),
    "views": ("views",),
    "choices": ("choices",),
}
SUITES["all"] = tuple(axis for axes in SUITES.values() for axis in axes)
METHODS = {m.name: m for axis in AXES.values() for m in axis.methods}


def axes_of(suites) -> list[Axis]:
    """The axes of the named suites, in order, without repeats (errors name an unknown suite)."""
    out = []
    for suite in suites:
        if suite not in SUITES:
            raise ValueError(f"unknown suite {suite!r} (known: {', '.join(SUITES)})")
        out += [AXES[a] for a in SUITES[suite] if AXES[a] not in out]
    return out


def methods_of(suites, names=None) -> list[Method]:
    """The methods of the suites in table order, or exactly ``names`` when given (each must exist)."""
    if names is not None:
        unknown = [n for n in names if n not in METHODS]
        if unknown:
            raise ValueError(f"unknown method(s) {', '.join(unknown)} (known: {', '.join(METHODS)})")
        return [METHODS[n] for n in dict.fromkeys(names)]
    return list(dict.fromkeys(m for axis in axes_of(suites) for m in axis.methods))


@dataclass(frozen=True)
class SceneSource:
    """A scene of the plan: a synthetic scene under OUT/scenes (generated when missing) or a user folder."""

    name: str
    folder: Path
    generate: tuple | None  # the MAKE_SCENE command when the scene is synthetic, else None


@dataclass(frozen=True)
class Run:
    """One (scene, method, seed) training run and its exact command (argv; "python" = the interpreter)."""

    scene: str
    method: str  # canonical: never a same_as alias
    seed: int
    folder: Path
    command: tuple

    @property
    def key(self) -> str:
        return f"{self.scene}/{self.method}/seed{self.seed}"


@dataclass
class Plan:
    """scenes x methods x seeds. ``runs`` holds each canonical run once, aliases resolved."""

    out: Path
    preset: str
    scenes: list
    methods: list
    seeds: list
    runs: list

    def run_for(self, scene: str, method: str, seed: int) -> Run:
        key = f"{scene}/{METHODS[method].canonical if method in METHODS else method}/seed{seed}"
        return self._by_key[key]

    def __post_init__(self):
        self._by_key = {r.key: r for r in self.runs}


def scene_resolution(preset: str) -> tuple:
    """(width, height) of the synthetic scenes a preset trains on."""
    return SCENE_RESOLUTION.get(preset, resolve(preset).resolution)


def scene_source(spec: str, out: Path, preset: str) -> SceneSource:
    """A --scenes entry: a synthetic scene name, or the path of an existing scene folder."""
    if spec in SCENES:
        width, height = scene_resolution(preset)
        return SceneSource(spec, out / "scenes" / spec,
                           (*MAKE_SCENE, spec, "--out", str(out / "scenes"),
                            "--width", str(width), "--height", str(height)))
    folder = Path(spec)
    if not folder.is_dir():
        raise ValueError(f"--scenes: {spec!r} is neither a synthetic scene ({', '.join(SCENES)}) nor a folder")
    return SceneSource(folder.name, folder.resolve(), None)


def run_command(scene: SceneSource, method: Method, seed: int, folder: Path, preset: str, extra=()) -> tuple:
    """The run_scene command of one run: the layout's fixed part, ``--set KEY=JSON`` per override of
    the method, its run options (``{scene}`` in a string value replaced by the scene folder), then
    ``extra``."""
    def at_scene(value):
        return value.replace("{scene}", str(scene.folder)) if isinstance(value, str) else value

    settings = (arg for key, value in method.overrides.items()
                for arg in ("--set", f"{key}={json.dumps(at_scene(value))}"))
    options = {"--init": at_scene(method.init),
               "--views": None if method.views is None else ",".join(str(v) for v in method.views),
               "--n-views": None if method.n_views is None else str(method.n_views)}
    return (*RUN_SCENE, str(scene.folder), "--preset", preset, "--seed", str(seed), "--out", str(folder),
            "--no-progress", *settings,
            *(arg for flag, value in options.items() if value is not None for arg in (flag, value)), *extra)


def build_plan(out, preset: str, scenes, seeds, suites=("ladder",), methods=None, extra=()) -> Plan:
    """The runs of scenes x (methods of the suites, or ``methods``) x seeds under ``out``.

    An alias contributes the run of the method it is the same as (added once); ``extra`` is appended
    to every run_scene command (e.g. ("--iters", "20") for a smoke test)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    out = Path(out).resolve()
    chosen = methods_of(suites, methods)
    sources = [scene_source(s, out, preset) for s in scenes]
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise ValueError(f"--scenes: two scenes share a name ({', '.join(names)})")
    canonical = list(dict.fromkeys(METHODS[m.canonical] for m in chosen))
    runs = []
    for scene in sources:
        for method in canonical:
            for seed in seeds:
                folder = out / "runs" / scene.name / method.name / f"seed{seed}"
                runs.append(Run(scene.name, method.name, int(seed), folder,
                                run_command(scene, method, seed, folder, preset, extra)))
    return Plan(out, preset, sources, chosen, [int(s) for s in seeds], runs)
