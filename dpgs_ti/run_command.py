"""The run_scene command line: its flags, and the RunOptions and RunConfig they stand for.

The command (dpgs_ti.cli.run_scene) parses its arguments here, and so does the benchmark, which names
each run by its command line and must know the settings hash that command records
(benchmark.runner.command_settings_hash); the ablation flags' meaning is decided here only (ABLATIONS).
"""

import argparse
from typing import NamedTuple

from dpgs_ti.config import (NORMAL_MODEL_PRESETS, PRESETS, STAGE_SECTIONS, changed_run, dotted_overrides, resolve_run,
                            run_config_from_file)
from dpgs_ti.config import parse_setting as parse_config_setting
from scenes.cli import parse_views

DEFAULT_PRESET = "quick"


class Ablation(NamedTuple):
    """What an ablation flag of run_scene stands for: the setting it changes, by the dotted name that
    --set takes, and the value it gives it."""

    setting: str
    value: bool
    help: str


# The ablation flags (the paper's Table 4) and the PGSR-style baseline, by flag. parse_run applies
# them before --set; the benchmark's methods (benchmark.suites) name their overrides through them.
ABLATIONS = {
    "--no-normal-loss": Ablation("loss.use_normal_prior", False, "drop L_normal"),
    "--no-opacity-decay": Ablation("densify.opacity_decay", False, "drop the opacity decay"),
    "--no-dp": Ablation("loss.use_dp", False, "drop L_dp (confidence + propagation)"),
    "--no-ds": Ablation("loss.use_ds", False, "drop L_ds (abnormal depth-edge smoothing)"),
    "--pgsr-multiview": Ablation("loss.use_pgsr_multiview", True,
                                 "PGSR's geometric + NCC multi-view losses (the benchmark's baseline; use with --no-dp)"),
}


def parse_setting(text):
    """"KEY=VALUE" -> (KEY, VALUE) (dpgs_ti.config.parse_setting), as an argparse type."""
    try:
        return parse_config_setting(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def parse_run(argv=None, description=None):
    """(arguments, RunOptions, RunConfig) of a run_scene command line (argv without the program;
    description: the --help text above the flags). Bad flags and settings end it with a usage error
    (SystemExit 2), before any work."""
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scene", nargs="?", help="DTU-layout or COLMAP scene folder (default: built-in synthetic scene)")
    p.add_argument("--views", type=parse_views, help="DTU view indices (default 22,25,28)")
    p.add_argument("--n-views", type=int, help="COLMAP scenes: that many uniformly sampled views")
    p.add_argument("--preset", choices=sorted(PRESETS),
                   help=f"settings preset, dpgs_ti/config/presets.py PRESETS (default: {DEFAULT_PRESET}: 2000 iterations "
                        f"at 400x300)")
    p.add_argument("--config", metavar="RUN/config.json",
                   help="replay the settings of a run from the config.json it wrote (preset, --set, ablation and prior "
                        "flags included); the flags and --set given beside it change them; not with --preset. The "
                        "scene, --views, --n-views and --init are given as for the run"),
    p.add_argument("--iters", type=int, help="training iterations, every schedule scaled with it (default: the "
                                             "preset's)")
    p.add_argument("--set", type=parse_setting, action="append", default=[], metavar="KEY=VALUE", dest="settings",
                   help="any setting of the run by its dotted name as config.json holds it, the value as JSON: a "
                        "TrainConfig setting (confidence.tau=0.7, propagation.iterations=4) or one in the sections "
                        f"{', '.join(STAGE_SECTIONS)} (patchmatch.iterations=2) "
                        "(repeatable; applied after the other flags)")
    p.add_argument("--arch", default=None, help="auto|cpu|cuda|vulkan (default: DPGS_ARCH or auto)")
    p.add_argument("--normals", help="normal-prior folder, or 'patchmatch' for PatchMatch normals from the "
                                     "photos (default: the scene's normal/ folder, else PatchMatch)")
    p.add_argument("--normal-model", metavar="MODEL.onnx",
                   help="normal prior from this ONNX estimator (needs onnxruntime: pip install \"dpgs-ti[onnx]\"); "
                        "used instead of the scene's own normal/ folder, since you asked for it; not with "
                        "--normals. Its maps are cached in SCENE/dpgs_cache/normal_model/")
    p.add_argument("--normal-model-preset", choices=list(NORMAL_MODEL_PRESETS),
                   help="the estimator's input/output conventions (dpgs_ti/config/presets.py NORMAL_MODEL_PRESETS; "
                        "default: generic); the same as --set prior.model_preset=NAME")
    p.add_argument("--normal-model-set", type=parse_setting, action="append", default=[], metavar="KEY=VALUE",
                   help="a NormalModelConfig setting over the preset, e.g. input_size=[480,640] or axes=+x-y-z "
                        "(repeatable); the same as --set normal_model.KEY=VALUE")
    p.add_argument("--init", default=None,
                   help="colmap-dense (PatchMatch fusion thinned to the training resolution; default for a given "
                        "scene) | colmap (sparse SIFT) | random | auto (colmap, else random, loudly; default for the "
                        "built-in scene) | PATH.ply")
    p.add_argument("--dtu-gt", help="DTU SampleSet folder (Points/stl, ObsMask) for the evaluation")
    p.add_argument("--tnt-gt", help="Tanks and Temples evaluation folder (<S>.ply, <S>.json, <S>_trans.txt, "
                                    "<S>_COLMAP_SfM.log) of a COLMAP scene (default: in or beside the scene folder)")
    p.add_argument("--out", default="out/run", help="output folder (default: %(default)s)")
    p.add_argument("--seed", type=int, help="random seed (default: the preset's, 22 as in PGSR)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz (with the same settings)")
    p.add_argument("--resume-with-changes", action="store_true",
                   help="with --resume: continue although settings differ from the checkpoint's (they are listed "
                        "in metrics.json)")
    p.add_argument("--overwrite", action="store_true", help="replace the outputs of another run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    ablation = p.add_argument_group("ablations (the paper's Table 4) and the PGSR-style baseline")
    for flag, meaning in ABLATIONS.items():
        ablation.add_argument(flag, action="append_const", const=(meaning.setting, meaning.value), default=[],
                              dest="ablations", help=meaning.help)
    args = p.parse_args(argv)

    from dpgs_ti.pipeline import RunOptions  # here, not at the top: --help should not wait for Taichi

    overrides = {}
    if args.iters is not None:
        if args.iters < 1:
            p.error("--iters must be positive")
        overrides["iterations"] = args.iters
    if args.seed is not None:
        overrides["seed"] = args.seed
    prior = {key: value for key, value in (("normals", args.normals), ("model", args.normal_model),
                                           ("model_preset", args.normal_model_preset)) if value is not None}
    if prior:
        overrides["prior"] = prior
    if args.normal_model_set:
        overrides["normal_model"] = dict(args.normal_model_set)
    if args.config and args.preset:
        p.error("--config replays a run's settings, its preset's included: give --config or --preset, not both")
    replayed = None
    if args.config:
        try:
            replayed = run_config_from_file(args.config)
        except ValueError as err:  # the file and the bad setting, named
            p.error(f"--config {err}")
    try:
        overrides = dotted_overrides(args.settings, dotted_overrides(args.ablations, overrides))
        config = resolve_run(args.preset or DEFAULT_PRESET, overrides) if replayed is None else \
            changed_run(replayed, overrides)
    except ValueError as err:  # an unknown --set key, named
        p.error(str(err))
    if config.prior.model:  # bad settings fail here, before a default scene is generated
        from dpgs_ti.normal_model import check_config

        try:
            check_config(config.normal_model)
        except ValueError as err:
            p.error(str(err))
    opts = RunOptions(scene=args.scene, out_dir=args.out, views=args.views, n_views=args.n_views, init_method=args.init,
                      dtu_gt=args.dtu_gt, tnt_gt=args.tnt_gt,
                      resume=args.resume, overwrite=args.overwrite, resume_with_changes=args.resume_with_changes,
                      progress=not args.no_progress)
    return args, opts, config
