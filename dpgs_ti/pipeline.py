"""From photos to a mesh: load a scene, initialise, train, extract the mesh, evaluate, report.

``run_scene`` is what the run_scene command (dpgs_ti.cli.run_scene) calls. Outputs in ``out_dir``
(their layout: dpgs_ti.run_folder.RunFolder):
    mesh.ply          TSDF mesh in the scene's world frame (millimetres for DTU-layout scenes)
    gaussians.ply     the trained Gaussians in the standard 3DGS layout, world frame
    metrics.json      settings, timings per stage, peak memory, final losses, Gaussian count,
                      init and prior used, evaluation numbers (DTU Chamfer with its culling protocol,
                      or TNT precision / recall / F-score at tau with the alignment used)
    config.json       the full resolved configuration (config.run_config_document: training and a
                      section per other stage; run_scene --config replays it)
    previews/         per input view: render, depth, normal, confidence, propagated and abnormal-edge masks
    loss_curve.png    every loss term and PSNR over the iterations
    checkpoint.npz    the latest checkpoint (``resume=True`` continues from it)
"""

from __future__ import annotations

import dataclasses
import json
import resource
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dpgs_ti import arch, preflight
from dpgs_ti.config import PriorChoiceConfig, RunConfig, TrainConfig, as_dict, run_config_document
from dpgs_ti.eta import EtaForecast, EtaSchedule
from dpgs_ti.evaluation import tnt
from dpgs_ti.evaluation.dtu import evaluate_dtu
from dpgs_ti.evaluation.views import choose_heldout_views, heldout_metrics
from dpgs_ti.io.checkpoint import load_checkpoint, read_meta, save_checkpoint
from dpgs_ti.io.ply import to_world, write_gaussians_ply
from dpgs_ti.mesh import mesh_from_tsdf as marching_cubes
from dpgs_ti.mesh import fuse_tsdf
from dpgs_ti.mvs.fusion import colours_8bit, dense_reconstruction
from dpgs_ti.normal_model import estimate_normals
from dpgs_ti.provenance import finite_or_none, provenance, run_settings, settings_changes, write_json_atomically
from dpgs_ti.report import write_report
from dpgs_ti.resolution import apply_pixel_rule
from dpgs_ti.run_folder import RunFolder
from dpgs_ti.train import Trainer
from scenes.colmap import is_colmap_folder
from scenes.dtu import IMAGE_SUFFIXES, is_dtu_folder
from scenes.init_points import InitialPoints, initial_points, ply_points, thin_to_training_pixels
from scenes.load import load_scene
from scenes.normal_prior_files import NormalSource, attach_normal_priors
from scenes.scene import Scene
from scenes.synthetic import make_scene

DEFAULT_SCENE = "textured_object"
DEFAULT_VIEWS = (22, 25, 28)  # DTU's small-overlap triple [method §1.1]
PATCHMATCH_PRIOR = "patchmatch"  # PriorChoiceConfig.normals value (--normals patchmatch): PatchMatch normals
#                                  even when the scene has its own normal/ folder


@dataclass
class RunOptions:
    """What the command line chose besides the RunConfig: the scene, its views, the initialisation,
    the ground truth and the output folder."""

    scene: str | None = None  # scene folder; None = the built-in default synthetic scene
    out_dir: str = "out/run"
    views: tuple | None = None  # DTU view indices; default (22, 25, 28) for DTU-layout scenes
    n_views: int | None = None  # COLMAP: that many uniformly sampled views
    # colmap-dense (PatchMatch fusion) | colmap (sparse SIFT) | random | auto | a PLY (world frame);
    # None = colmap-dense for a user's scene, auto (sparse SIFT) for the built-in default scene
    init_method: str | None = None
    dtu_gt: str | None = None  # SampleSet-layout ground truth; default: the scene folder if it has it
    tnt_gt: str | None = None  # Tanks and Temples evaluation folder; default: in or beside a COLMAP scene folder
    resume: bool = False
    progress: bool = True
    overwrite: bool = False  # replace another run's outputs in out_dir (else such a folder is refused)
    resume_with_changes: bool = False  # resume although the settings differ from the checkpoint's


class Interrupted(Exception):
    """Raised after Ctrl-C (SIGINT) or SIGTERM once the checkpoint is safely written; ``signum``
    is the signal (the run_scene command exits with 128 + signum: 130, 143)."""

    def __init__(self, message: str, signum: int = signal.SIGINT):
        super().__init__(message)
        self.signum = int(signum)


def peak_memory_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _log(msg: str):
    print(msg, file=sys.stderr, flush=True)


def with_defaults(opts: RunOptions) -> RunOptions:
    """``opts`` with the defaults that depend on other options filled in (the initialisation)."""
    if opts.init_method is None:
        return dataclasses.replace(opts, init_method="auto" if opts.scene is None else "colmap-dense")
    return opts


def check_resume(opts: RunOptions, checkpoint: Path, settings: dict) -> list | None:
    """Before any work: the checkpoint exists and was trained with ``settings``; else ValueError
    naming the settings that differ (unless opts.resume_with_changes: then those are returned)."""
    if not checkpoint.exists():
        raise FileNotFoundError(f"--resume: no checkpoint at {checkpoint}")
    saved = read_meta(checkpoint)["extra"].get("settings")
    changes = ["(the checkpoint records no settings)"] if saved is None else settings_changes(saved, settings)
    if changes and not opts.resume_with_changes:
        raise ValueError(f"--resume: {checkpoint} was trained with other settings: {'; '.join(changes)}. Resume "
                         f"with the same settings, or give --resume-with-changes")
    return changes or None


# -- stage 1: the scene ---------------------------------------------------------------------------
def training_downscale(native_width: int, training_width: int) -> int:
    """The integer factor by which a run shrinks images ``native_width`` px wide towards the
    configured training width (``TrainConfig.resolution[0]``)."""
    return max(1, int(round(native_width / training_width)))


def choose_normal_prior(choice: PriorChoiceConfig, folder: Path) -> str:
    """Which normal prior a run on the scene ``folder`` uses: "patchmatch" when choice.normals is
    PATCHMATCH_PRIOR, else "given" (choice.normals), else "model"
    (choice.model: asked for explicitly, so it wins over the scene's own files), else "scene"
    (the scene's normal/ folder), else "patchmatch" (PatchMatch stereo on the photos)."""
    if choice.normals and choice.model:
        raise ValueError(f"give either a normal-prior folder ({choice.normals}) or a normal model "
                         f"({choice.model}), not both")
    if choice.normals == PATCHMATCH_PRIOR:
        return "patchmatch"
    if choice.normals:
        return "given"
    if choice.model:
        return "model"
    return "scene" if (folder / "normal").is_dir() else "patchmatch"


def run_normal_model(config: RunConfig, scene, probe, folder: Path, run: RunFolder):
    """Priors of ``scene``'s views from config.prior.model (read as config.normal_model says), fed the
    full-size photos of ``probe``, cached in the scene folder's dpgs_cache/normal_model/ (the run
    folder's normal_model/ when the scene folder is not writable), attached to the views. Returns the
    NormalModelRun."""
    cache = folder / "dpgs_cache" / "normal_model"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        _log(f"scene folder not writable ({err}); caching the model's normals in {run.normal_model}")
        cache = run.normal_model
    model = config.prior.model
    estimated = estimate_normals(model, scene.views, cache, config.normal_model, arch.settings().arch, probe.views)
    done = (f"reusing the cached maps in {estimated.folder}" if estimated.cached else
            f"{len(scene.views)} views in {estimated.meta['seconds']:.1f} s on {estimated.meta['provider']}, "
            f"cached in {estimated.folder}")
    _log(f"normal prior from {model} (preset {config.prior.model_preset}): {done}")
    attach_normal_priors(scene, estimated.folder, config=config.normal_prior)
    return estimated


def prior_files(prior: str, choice: PriorChoiceConfig) -> str | None:
    """The normal-prior folder (relative to the scene folder, or absolute) that load_training_views
    reads for choose_normal_prior's answer ``prior``; None when the prior is not read from files
    ("patchmatch" and "model:..." are attached after loading)."""
    return {"given": choice.normals, "scene": "normal"}.get(prior)


def load_training_views(folder: Path, views, n_views, config: RunConfig, normals: str | None):
    """(scene at the training resolution (config.train.resolution) with the ``normals`` prior
    folder, read as config.normal_prior says, the same views at full size, the integer downscale
    between them), both loaded with config.scene_load."""
    width = config.train.resolution[0]
    probe = load_scene(folder, views=views, n_views=n_views, downscale=1, normals=None, config=config.scene_load)
    native = probe.views[0].camera.width
    downscale = training_downscale(native, width)
    if downscale > 1 and native % downscale:
        raise ValueError(f"scene images are {native} px wide; the training width {width} needs an "
                         f"integer downscale of it (got {native / width:.3f})")
    source = None if normals is None else NormalSource(Path(normals), config.normal_prior.frame,
                                                       config.normal_prior.axes)
    scene = load_scene(folder, views=views, n_views=n_views, downscale=downscale, normals=source,
                       config=config.scene_load, prior_config=config.normal_prior) if (downscale > 1 or normals) \
        else probe
    return scene, probe, downscale


def load_run_scene(run: RunFolder, with_prior: bool) -> tuple[Scene, dict, RunConfig]:
    """(the scene as the run's training loaded it, its metrics.json, its RunConfig) of a run_scene
    output folder: the scene folder and views of metrics.json at config.json's training
    resolution, with the normal prior read from its files when ``with_prior`` (a run whose prior
    came from PatchMatch or a model has no files to read: ValueError)."""
    run.require(run.metrics)
    metrics = json.loads(run.metrics.read_text())
    config = run.read_config()
    normals = None
    if with_prior:
        normals = prior_files(metrics.get("normal_prior"), config.prior)
        if normals is None:
            raise ValueError(f"{run.path}: its normal prior came from {metrics.get('normal_prior')!r}, not from "
                             f"files (the scene's own or --normals), so it cannot be read again")
    scene, _, _ = load_training_views(Path(metrics["scene"]), metrics["views"], None, config, normals=normals)
    return scene, metrics, config


@dataclass(frozen=True)
class DenseCloud:
    """The PatchMatch fusion as its artifact fused.ply stores it, so that a run from memory is the run
    from the file: points (N, 3) float64 world units holding float32 values, colours (N, 3) float32
    in [0, 1] holding 8-bit values; stats: the file, the point count, each view's neighbours and
    consistent fraction, and what set the depth ranges (dense_reconstruction)."""

    points: np.ndarray
    colours: np.ndarray
    stats: dict


def dense_cloud(dense: dict) -> DenseCloud:
    """The DenseCloud of dense_reconstruction's result."""
    cloud = dense["cloud"]
    return DenseCloud(cloud.points.astype(np.float32).astype(np.float64),
                      (colours_8bit(cloud.colours) / 255.0).astype(np.float32), {"ply": str(dense["ply"]),
                                                                                  **dense["stats"]})


@dataclass(frozen=True)
class PreparedScene:
    """What the scene stage hands on: ``scene`` at the training resolution with its normal prior
    attached, loaded from ``folder``; prior_used: "scene", "given", "patchmatch" or "model:<file>";
    normal_model: the model run's summary (NormalModelRun.summary), None without a model;
    training_downscale: the integer factor from the photos to the training views; dense: the
    PatchMatch cloud, None when neither the prior nor the initialisation needed PatchMatch."""

    scene: Scene
    folder: Path
    prior_used: str
    normal_model: dict | None
    training_downscale: int
    dense: DenseCloud | None


def default_scene_folder(opts: RunOptions, config: RunConfig, run: RunFolder) -> Path:
    """The built-in synthetic scene's folder in the run folder's scene/, generated at the training
    resolution unless it is there already with the depth and normal maps of opts.views."""
    width, height = config.train.resolution
    scene_root = run.scene
    folder = scene_root / DEFAULT_SCENE
    info = folder / "scene.json"
    # depth and normal maps only of the views trained on (the full set is 49 views' worth);
    # a scene written earlier for other views is rewritten with theirs too
    written = json.loads(info.read_text()).get("map_views", "all") if info.exists() else []
    wanted = set(opts.views or DEFAULT_VIEWS)
    if written != "all" and not wanted <= set(written):
        map_views = sorted(wanted | set(written))
        _log(f"generating the default synthetic scene '{DEFAULT_SCENE}' at {width}x{height} in {folder} "
             f"(about 20 s; depth and normal maps of the views {map_views} only, tools/make_scene.py writes "
             f"every view's)")
        t = time.perf_counter()
        make_scene(DEFAULT_SCENE, scene_root, width=width, height=height, seed=0, map_views=map_views,
                   progress=_log)
        _log(f"scene written in {time.perf_counter() - t:.0f} s")
    return folder


def prepare_scene(opts: RunOptions, config: RunConfig, run: RunFolder) -> PreparedScene:
    """Load (or, for the default, generate) the scene at the training resolution, with its normal
    prior (choose_normal_prior); PatchMatch and fusion, when the prior or the initialisation needs
    them, run with config.patchmatch and config.fusion. Fails before any training work with a
    message naming the bad input."""
    if opts.scene is None:
        folder = default_scene_folder(opts, config, run)
    else:
        folder = Path(opts.scene)
        if not folder.is_dir():
            raise FileNotFoundError(f"scene folder {folder} does not exist")
    colmap = is_colmap_folder(folder)
    views = opts.views
    if views is None and not colmap and opts.n_views is None:
        views = DEFAULT_VIEWS
    prior = choose_normal_prior(config.prior, folder)
    normals = prior_files(prior, config.prior)
    scene, probe, downscale = load_training_views(folder, views, opts.n_views, config, normals)
    if len(scene.views) < 2:
        raise ValueError(f"scene {folder}: {len(scene.views)} view(s) selected; DP-GS needs at least 2")
    preflight.check_scene(scene)
    if opts.init_method not in (None, "colmap-dense") and str(opts.init_method).lower().endswith(".ply"):
        preflight.check_initial_points(scene, ply_points(opts.init_method).xyz, opts.init_method)
    model_run = None
    if prior == "model":
        model_run = run_normal_model(config, scene, probe, folder, run)
        prior = f"model:{Path(config.prior.model).name}"
    dense = None
    if prior == "patchmatch" or opts.init_method == "colmap-dense":
        # no prior files: PatchMatch stereo on the photos gives the normal prior (and the dense cloud)
        _log(f"PatchMatch stereo on the {len(scene.views)} views (normal prior / dense initialisation)")
        dense = dense_reconstruction(scene, run.patchmatch, patchmatch_cfg=config.patchmatch,
                                     fusion_cfg=config.fusion)
        if prior == "patchmatch":
            attach_normal_priors(scene, dense["normal_folder"], config=config.normal_prior)
    return PreparedScene(scene, folder, prior, None if model_run is None else model_run.summary(), downscale,
                         None if dense is None else dense_cloud(dense))


def dense_initial_points(prepared: PreparedScene, voxel_px: float) -> InitialPoints:
    """The initialisation "colmap-dense": the prepared scene's dense cloud thinned to ``voxel_px``
    training pixels (thin_to_training_pixels)."""
    cloud = prepared.dense
    points = InitialPoints(cloud.points, cloud.colours, "colmap-dense", "colmap-dense",
                           stats={"points": len(cloud.points), "file": cloud.stats["ply"]})
    return thin_to_training_pixels(points, prepared.scene, voxel_px)


def find_dtu_ground_truth(dtu_gt: str | None, scene, folder: Path):
    """(gt_dir, scan) when DTU-format ground truth is available for this scene (in ``dtu_gt``, the
    SampleSet folder given, else in the scene folder), else None."""
    if scene.scan is None:
        return None
    gt_dir = Path(dtu_gt) if dtu_gt else folder
    if (gt_dir / "Points" / "stl" / f"stl{scene.scan:03d}_total.ply").exists():
        return gt_dir, scene.scan
    if dtu_gt:
        raise FileNotFoundError(f"{gt_dir}: no Points/stl/stl{scene.scan:03d}_total.ply for scan {scene.scan}")
    return None


def find_tnt_ground_truth(tnt_gt: str | None, scene, folder: Path, cfg):
    """The Tanks and Temples ground truth of a COLMAP scene (evaluation.tnt.find_tnt_ground_truth: in
    the ``tnt_gt`` folder given, else in or beside the scene folder; its tau from ``cfg``, a
    TNTConfig), else None."""
    if scene.kind != "colmap":
        if tnt_gt:
            raise ValueError(f"--tnt-gt {tnt_gt}: scene {folder} is not a COLMAP scene; Tanks and Temples "
                             f"ground truth is in the COLMAP frame")
        return None
    return tnt.find_tnt_ground_truth(folder, tnt_gt, cfg=cfg)


def median_depth_error(trainer, scene) -> float | None:
    """Median relative error |D - D_gt| / D_gt of the rendered depth over the ground-truth pixels
    (inside the masks when there are masks) of every input view, a pixel with alpha <= 0.5
    counting as depth 0 (error 1); None without ground truth."""
    if any(v.depth_gt is None for v in scene.views):
        return None
    errors = []
    for i, view in enumerate(scene.views):
        out = trainer.render_view(i)
        gt = view.depth_gt / scene.unit_scale
        valid = gt > 0 if view.mask is None else (gt > 0) & view.mask
        depth = np.where(out["alpha"] > 0.5, out["depth"], 0.0)
        errors.append(np.abs(depth[valid] - gt[valid]) / gt[valid])
    return float(np.median(np.concatenate(errors)))


def load_heldout_views(folder: Path, scene, downscale: int, config: RunConfig) -> list:
    """(View, training-frame camera) of the held-out views of a DTU-layout scene
    (evaluation.views.choose_heldout_views with config.heldout), photos and masks only, at the
    training resolution, loaded with config.scene_load as the training views were; [] for other
    layouts or when every view is trained on."""
    if not is_dtu_folder(folder):
        return []
    n_images = sum(1 for f in (folder / "image").iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    picks = choose_heldout_views(n_images, [v.index for v in scene.views], config.heldout)
    if not picks:
        return []
    heldout = load_scene(folder, views=picks, downscale=downscale, normals=None, ground_truth=False,
                         config=config.scene_load)
    size = (scene.views[0].camera.width, scene.views[0].camera.height)
    if not np.allclose(heldout.scale_mat, scene.scale_mat) or any(
            (v.camera.width, v.camera.height) != size for v in heldout.views):
        _log(f"held-out views {picks}: another scale_mat or image size than the training views; not evaluated")
        return []
    return list(zip(heldout.views, heldout.unit_cameras()))


# -- stage 2: training with checkpoints -----------------------------------------------------------
def _save(trainer, path: Path, settings: dict | None):
    extra = {**trainer.state_extra(), "settings": settings}
    save_checkpoint(path, trainer.store, trainer.iteration, trainer.rng, trainer.optimizer, extra)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C, and a scheduler's or timeout's stop


class _ForecastBar(tqdm):
    """tqdm with dpgs_ti.eta's forecast in place of its own remaining time (``eta``: the text)."""

    BAR_FORMAT = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{eta}, {rate_fmt}{postfix}]"
    eta = "?"

    @property
    def format_dict(self):
        return {**super().format_dict, "eta": self.eta}


def train_with_checkpoints(trainer, cfg: TrainConfig, checkpoint: Path, progress: bool, settings: dict | None = None):
    """Run the remaining iterations; checkpoint on schedule, at the end, and on Ctrl-C or SIGTERM
    (then raise Interrupted). ``settings`` (provenance.run_settings) go into the checkpoint, so that
    a resume can tell whether it continues the same run."""
    interrupted = []

    def on_stop(signum, frame):
        interrupted.append(signum)

    previous = {signum: signal.signal(signum, on_stop) for signum in STOP_SIGNALS}
    bar = None  # made after the first iteration, so that its rate and ETA leave out the compilation
    forecast = EtaForecast(EtaSchedule.of(trainer.cfg, trainer.cameras))
    latest_psnr = {}  # view -> PSNR of its latest iteration: the bar shows their mean, not one view's
    active = {name for name, on in trainer.active_terms(trainer.iteration + 1).items() if on}
    if trainer.iteration < cfg.iterations:
        _log(f"iteration {trainer.iteration + 1} (compiles the training kernels); the progress bar starts after it")
    try:
        while trainer.iteration < cfg.iterations:
            now = {name for name, on in trainer.active_terms(trainer.iteration + 1).items() if on}
            if now - active:
                (bar.write if bar else _log)(f"iteration {trainer.iteration + 1}: {', '.join(sorted(now - active))} "
                                             f"on (the first use compiles its kernels)")
            compiling = bool(now - active)
            active = now
            record = trainer.step()
            losses = record.losses
            if bar is None:
                _log(f"first iteration in {record.seconds:.1f} s; {forecast.schedule.describe(trainer.iteration)}")
                bar = _ForecastBar(total=cfg.iterations, initial=trainer.iteration, disable=not progress, unit="it",
                                   dynamic_ncols=True, file=sys.stderr, bar_format=_ForecastBar.BAR_FORMAT)
            else:
                forecast.add(record.iteration, record.seconds, record.gaussians, compiling=compiling)
                bar.eta = forecast.text()
                bar.update(1)
            latest_psnr[record.view] = losses["psnr"]
            terms = " ".join(f"{name} {value:.3g}" for name, value in losses.items() if name not in ("total", "psnr"))
            psnr = np.mean(list(latest_psnr.values()))
            bar.set_postfix_str(f"loss {losses['total']:.4f} = {terms} | psnr {psnr:.2f} (mean of {len(latest_psnr)} "
                                f"views) G {record.gaussians}", refresh=False)
            if cfg.checkpoint_interval > 0 and trainer.iteration % cfg.checkpoint_interval == 0:
                _save(trainer, checkpoint, settings)
            if interrupted:
                _save(trainer, checkpoint, settings)
                name = signal.Signals(interrupted[0]).name
                raise Interrupted(f"interrupted ({name}) at iteration {trainer.iteration}; checkpoint saved to "
                                  f"{checkpoint} (continue with --resume)", interrupted[0])
        _save(trainer, checkpoint, settings)
    finally:
        if bar is not None:
            bar.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


# -- stage 3: mesh --------------------------------------------------------------------------------
def extract_mesh(render_view, cameras, scene, cfg: TrainConfig):
    """TSDF fusion of the training views' unbiased depths (unit frame), mapped to the world frame.

    render_view(v) -> the outputs of view v as numpy (alpha, depth in unit-sphere units, color);
    cameras: the views' unit-frame cameras."""
    tsdf = apply_pixel_rule(cfg, cameras).tsdf  # voxel and truncation for these cameras

    depths, colors = [], []
    for v in range(len(cameras)):
        out = render_view(v)
        depths.append(np.where(out["alpha"] > 0.5, out["depth"], 0.0))
        colors.append(np.clip(out["color"], 0.0, 1.0))
    masks = [view.mask for view in scene.views] if all(view.mask is not None for view in scene.views) else None
    volume = fuse_tsdf(depths, cameras, colors=colors, masks=masks, cfg=tsdf)
    mesh = marching_cubes(volume, tsdf)
    # mesh.ply stores float32 vertices: round to them, so that the evaluation here and any later
    # evaluation of the file see the same mesh (the evaluator's thinning is not continuous)
    mesh.vertices = scene.to_world(mesh.vertices).astype(np.float32).astype(np.float64)
    return mesh


# -- stage 4: evaluation --------------------------------------------------------------------------
def evaluate_mesh(mesh, scene, source, cfg: TrainConfig, **options) -> dict:
    """DTU Chamfer of the world-frame mesh against source = (gt_dir, scan), culled with the default
    protocol when every view has a mask (else none). options go to evaluate_dtu (gt, details)."""
    masks = [v.mask for v in scene.views] if all(v.mask is not None for v in scene.views) else None
    protocol = cfg.cull.default_protocol if masks is not None else "none"
    return evaluate_dtu(mesh, source[0], source[1], cull=protocol, cameras=scene.cameras, masks=masks,
                        cfg=cfg.dtu_eval, cull_cfg=cfg.cull, **options)


# -- stage 5: pictures ----------------------------------------------------------------------------
def write_previews(trainer, scene, folder: Path):
    # matplotlib only where a picture is drawn: pyplot takes its backend at import, Agg here, which
    # must not change the backend of a program that imports this module
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for v, view in enumerate(scene.views):
        d = trainer.diagnostics(v)
        alpha = d["alpha"]
        depth = np.where(alpha > 0.5, d["depth"], np.nan)
        normal = d["normal"] / np.maximum(np.linalg.norm(d["normal"], axis=-1, keepdims=True), 1e-12)
        panels = [("photo", view.image, None), ("render", np.clip(d["color"], 0, 1), None),
                  ("depth, unit sphere\n(white: alpha <= 0.5, no surface)", depth, "viridis"),
                  ("normal (camera frame)", 0.5 - 0.5 * normal, None)]
        for key, title in (("confidence_mask", "confidence > tau\n(white: anchor pixels)"),
                           ("propagated_mask", "propagated depth\n(white: supervised by L_dp)"),
                           ("abnormal_edges", "abnormal depth edges\n(white: smoothed by L_ds)")):
            if key in d:
                panels.append((title, d[key].astype(float), "gray"))
        cols = 4
        rows = -(-len(panels) // cols)
        # constrained layout keeps each title clear of the row above and leaves room for the colour bar
        fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.6 * rows), layout="constrained")
        for ax in np.ravel(axes):
            ax.axis("off")
        for ax, (title, img, cmap) in zip(np.ravel(axes), panels):
            shown = ax.imshow(img, cmap=cmap)
            ax.axis("on")  # a frame without ticks: the image's extent stays visible around white pixels
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(title, fontsize=10)
            if img is depth:
                fig.colorbar(shown, ax=ax, shrink=0.8, label="z-depth (unit sphere)")
        fig.suptitle(f"view {view.name or view.index}")
        path = folder / f"view_{view.index:03d}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_loss_curve(history, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    its = np.array([r.iteration for r in history.records])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4))
    names = sorted({k for r in history.records for k in r.losses} - {"psnr"})
    for name in names:
        values = np.array([r.losses.get(name, np.nan) for r in history.records])
        ax.plot(its, values, label=name, lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.legend()
    ax.set_title("loss terms (weighted)")
    latest, running = {}, []
    for r in history.records:
        latest[r.view] = r.losses["psnr"]
        running.append(np.mean(list(latest.values())))
    ax2.plot(its, [r.losses["psnr"] for r in history.records], lw=0.5, alpha=0.4, label="the iteration's view")
    ax2.plot(its, running, lw=1.2, label="mean over views (latest of each)")
    ax2.set_xlabel("iteration")
    ax2.legend()
    ax2.set_title("PSNR of the training views (dB)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# -- everything -----------------------------------------------------------------------------------
def run_scene(opts: RunOptions, config: RunConfig) -> dict:
    """The whole run of ``opts`` with ``config``, each stage given its section; returns metrics.json's content."""
    run = RunFolder(opts.out_dir)
    checkpoint = run.checkpoint
    opts = with_defaults(opts)
    cfg = config.train
    shaping = run_settings(opts, config)  # every setting that shapes the outputs (arch settings are below)
    preflight.check_options(opts.views, opts.resume, opts.overwrite, opts.resume_with_changes, opts.init_method)
    preflight.check_output_folder(run, opts.resume, opts.overwrite)
    resumed_changes = check_resume(opts, checkpoint, shaping) if opts.resume else None
    if opts.resume:  # the run is unfinished again until its new metrics.json is in place
        run.metrics.unlink(missing_ok=True)
    timings = {}
    t = time.perf_counter()
    prepared = prepare_scene(opts, config, run)
    scene, folder = prepared.scene, prepared.folder
    gt = find_dtu_ground_truth(opts.dtu_gt, scene, folder)
    tnt_gt = find_tnt_ground_truth(opts.tnt_gt, scene, folder, config.tnt_eval)
    timings["load_s"] = time.perf_counter() - t
    settings = arch.settings()
    _log(f"scene {folder}: {len(scene.views)} views {[v.index for v in scene.views]} at "
         f"{scene.views[0].camera.width}x{scene.views[0].camera.height}; normal prior: {prepared.prior_used}; "
         f"arch {settings.arch}")

    t = time.perf_counter()
    if opts.init_method == "colmap-dense":
        points = dense_initial_points(prepared, cfg.init.dense_voxel_px)
    else:
        points = initial_points(scene, opts.init_method, work_dir=run.init, colmap_config=config.colmap_init,
                                random_config=config.random_init)
    timings["init_s"] = time.perf_counter() - t
    preflight.check_initial_points(scene, points.xyz, points.requested)
    thinning = points.stats.get("thinning")
    _log(f"initial points: {len(points)} from {points.method}"
         + (f" (fell back: {points.fallback_reason})" if points.fallback_reason else "")
         + (f" (thinned from {thinning['points_before']}: {thinning['rule']})" if thinning else ""))

    _log("compiling the Taichi kernels: the first render and the first iteration take 10 s to a minute on a "
         "cold cache (~/.cache/taichi), depending on the CPU and its load; seconds once cached")
    trainer = Trainer(scene, points.xyz, np.clip(points.rgb, 0, 1), cfg)
    if opts.resume:
        state = load_checkpoint(checkpoint, trainer.store)
        trainer.load_state(state["iteration"], state["rng"], state["optimizer"], state["extra"])
        _log(f"resumed from {checkpoint} at iteration {trainer.iteration}")
    run.config.write_text(json.dumps(run_config_document(config), indent=2, default=str))

    depth_error_initial = median_depth_error(trainer, scene)
    t = time.perf_counter()
    start_iteration = trainer.iteration
    train_with_checkpoints(trainer, cfg, checkpoint, opts.progress, shaping)
    timings["train_s"] = time.perf_counter() - t
    done = trainer.iteration - start_iteration
    # the first iteration compiles the kernels: the speed a user waits for is the rest's
    first_iteration_s = trainer.history.records[-done].seconds if done else None

    t = time.perf_counter()
    mesh = extract_mesh(trainer.render_view, trainer.cameras, scene, cfg)
    mesh.export(run.mesh)
    write_gaussians_ply(run.gaussians, to_world(trainer.store.get_params(), scene.scale_mat))
    timings["mesh_s"] = time.perf_counter() - t

    evaluation = None
    if gt is not None or tnt_gt is not None:
        t = time.perf_counter()
        evaluation = evaluate_mesh(mesh, scene, gt, cfg) if gt is not None else \
            tnt.evaluate_tnt_mesh(mesh, tnt_gt, cfg=config.tnt_eval)
        timings["eval_s"] = time.perf_counter() - t

    t = time.perf_counter()
    heldout_views = load_heldout_views(folder, scene, prepared.training_downscale, config)
    heldout = heldout_metrics(lambda cam: trainer.render_view(0, camera=cam)["color"], heldout_views,
                              config.heldout) if heldout_views else None
    psnr_inputs = trainer.input_psnr()
    _log(f"PSNR of the {len(psnr_inputs)} training views {np.mean(psnr_inputs):.2f} dB; "
         + (f"{len(heldout['views'])} held-out views {heldout['views']}: PSNR {heldout['psnr']:.2f} dB, "
            f"SSIM {heldout['ssim']:.3f}" if heldout else "no held-out views"))
    timings["heldout_s"] = time.perf_counter() - t

    t = time.perf_counter()
    write_previews(trainer, scene, run.previews)
    plot_loss_curve(trainer.history, run.loss_curve)
    timings["report_s"] = time.perf_counter() - t

    last = trainer.history.records[-1] if trainer.history.records else None
    metrics = {
        "scene": str(folder), "views": [v.index for v in scene.views], "arch": settings.arch, "dtype": settings.dtype,
        "iterations": trainer.iteration, "iterations_per_second": done / timings["train_s"] if done else None,
        "first_iteration_s": first_iteration_s,
        "timings": timings, "peak_memory_mb": peak_memory_mb(), "gaussians": trainer.store.count,
        "final_losses": last.losses if last else None, "init": {"method": points.method, "requested": points.requested,
                                                                 "fallback_reason": points.fallback_reason,
                                                                 "points": len(points),
                                                                 "thinning": points.stats.get("thinning")},
        "psnr_inputs": psnr_inputs, "heldout": heldout,
        "depth_error_median": {"start": depth_error_initial, "final": median_depth_error(trainer, scene)},
        "scale_mat_center": scene.unit_center.tolist(), "scale_mat_radius": scene.unit_scale,
        "normal_prior": prepared.prior_used, "normal_model": prepared.normal_model,
        "mesh": {"vertices": len(mesh.vertices), "faces": len(mesh.faces)},
        "evaluation": evaluation, "densify_events": trainer.history.densify_events,
        "config": as_dict(trainer.cfg),  # as trained: with the resolution rule's conversions
        "settings": shaping, "resumed_with_changes": resumed_changes,
        "provenance": provenance(shaping),
    }
    metrics = finite_or_none(json.loads(json.dumps(metrics, default=str)))
    write_run_report(run, metrics)
    write_json_atomically(run.metrics, metrics)  # last: its presence means the run is complete
    return metrics


def write_run_report(run: RunFolder, metrics: dict) -> Path:
    """report.html, with the error map (error_map.png) drawn first when the run has a DTU evaluation."""
    evaluation = metrics["evaluation"]
    if evaluation and evaluation.get("kind") != "tnt" and evaluation.get("overall") is not None:
        from dpgs_ti.error_map import error_map  # here: error_map imports this module

        error_map(run.path, run.error_map, title=f"{Path(metrics['scene']).name}, views {metrics['views']}",
                  metrics=metrics)
    path = write_report(run, metrics)
    _log(f"report: {path}")
    return path
