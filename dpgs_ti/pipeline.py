"""From photos to a mesh: load a scene, initialise, train, extract the mesh, evaluate, report.

``run_scene`` is what ``tools/run_scene.py`` calls. Outputs in ``out_dir``:
    mesh.ply          TSDF mesh in the scene's world frame (millimetres for DTU-layout scenes)
    gaussians.ply     the trained Gaussians in the standard 3DGS layout, world frame
    metrics.json      settings, timings per stage, peak memory, final losses, Gaussian count,
                      init and prior used, evaluation numbers (with their culling protocol)
    config.json       the full resolved configuration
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

from dpgs_ti.config import TrainConfig, as_dict

DEFAULT_SCENE = "textured_object"
DEFAULT_VIEWS = (22, 25, 28)  # DTU's small-overlap triple [method §1.1]
PATCHMATCH_PRIOR = "patchmatch"  # RunOptions.normals value (--normals patchmatch): PatchMatch normals even
#                                  when the scene has its own normal/ folder


@dataclass
class RunOptions:
    """What the command line chose besides the TrainConfig."""

    scene: str | None = None  # scene folder; None = the built-in default synthetic scene
    out_dir: str = "out/run"
    views: tuple | None = None  # DTU view indices; default (22, 25, 28) for DTU-layout scenes
    n_views: int | None = None  # COLMAP: that many uniformly sampled views
    normals: str | None = None  # normal-prior folder; default: see choose_normal_prior
    normal_model: str | None = None  # ONNX normal estimator (dpgs_ti.normal_model); wins over the scene's normal/
    normal_model_preset: str = "generic"  # config.NORMAL_MODEL_PRESETS
    normal_model_overrides: dict | None = None  # NormalModelConfig settings over the preset
    # colmap-dense (PatchMatch fusion) | colmap (sparse SIFT) | random | auto | a PLY (world frame);
    # None = colmap-dense for a user's scene, auto (sparse SIFT) for the built-in default scene
    init: str | None = None
    dtu_gt: str | None = None  # SampleSet-layout ground truth; default: the scene folder if it has it
    resume: bool = False
    progress: bool = True


class Interrupted(Exception):
    """Raised after Ctrl-C once the checkpoint is safely written."""


def peak_memory_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _log(msg: str):
    print(msg, file=sys.stderr, flush=True)


# -- stage 1: the scene ---------------------------------------------------------------------------
def training_downscale(native_width: int, training_width: int) -> int:
    """The integer factor by which a run shrinks images ``native_width`` px wide towards the
    configured training width (``TrainConfig.resolution[0]``)."""
    return max(1, int(round(native_width / training_width)))


def choose_normal_prior(opts: RunOptions, folder: Path) -> str:
    """Which normal prior a run on the scene ``folder`` uses: "patchmatch" when opts.normals is
    PATCHMATCH_PRIOR, else "given" (opts.normals), else "model"
    (opts.normal_model: asked for explicitly, so it wins over the scene's own files), else "scene"
    (the scene's normal/ folder), else "patchmatch" (PatchMatch stereo on the photos)."""
    if opts.normals and opts.normal_model:
        raise ValueError(f"give either a normal-prior folder ({opts.normals}) or a normal model "
                         f"({opts.normal_model}), not both")
    if opts.normals == PATCHMATCH_PRIOR:
        return "patchmatch"
    if opts.normals:
        return "given"
    if opts.normal_model:
        return "model"
    return "scene" if (folder / "normal").is_dir() else "patchmatch"


def run_normal_model(opts: RunOptions, scene, probe, folder: Path, out_dir: Path):
    """Priors of ``scene``'s views from opts.normal_model, fed the full-size photos of ``probe``,
    cached in the scene folder's dpgs_cache/normal_model/ (out_dir's when the scene folder is not
    writable), attached to the views. Returns the NormalModelRun."""
    from dpgs_ti import arch
    from dpgs_ti.config import normal_model_preset
    from dpgs_ti.normal_model import estimate_normals
    from scenes.priors import attach_normal_priors

    config = normal_model_preset(opts.normal_model_preset, opts.normal_model_overrides)
    cache = folder / "dpgs_cache" / "normal_model"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        _log(f"scene folder not writable ({err}); caching the model's normals in {out_dir}")
        cache = out_dir / "normal_model"
    run = estimate_normals(opts.normal_model, scene.views, cache, config, arch.settings().arch, probe.views)
    done = (f"reusing the cached maps in {run.folder}" if run.cached else
            f"{len(scene.views)} views in {run.meta['seconds']:.1f} s on {run.meta['provider']}, "
            f"cached in {run.folder}")
    _log(f"normal prior from {opts.normal_model} (preset {opts.normal_model_preset}): {done}")
    attach_normal_priors(scene, run.folder)
    return run


def load_training_views(folder: Path, views, n_views, cfg: TrainConfig, normals: str | None):
    """(scene at the training resolution with the ``normals`` prior folder, the same views at full
    size, the integer downscale between them)."""
    from scenes.load import load_scene

    probe = load_scene(folder, views=views, n_views=n_views, downscale=1, normals=None)
    native = probe.views[0].camera.width
    downscale = training_downscale(native, cfg.resolution[0])
    if downscale > 1 and native % downscale:
        raise ValueError(f"scene images are {native} px wide; the training width {cfg.resolution[0]} needs an "
                         f"integer downscale of it (got {native / cfg.resolution[0]:.3f})")
    scene = load_scene(folder, views=views, n_views=n_views, downscale=downscale, normals=normals) \
        if (downscale > 1 or normals) else probe
    return scene, probe, downscale


def prepare_scene(opts: RunOptions, cfg: TrainConfig, out_dir: Path):
    """Load (or, for the default, generate) the scene at the training resolution, with its normal
    prior (choose_normal_prior). Fails before any training work with a message naming the bad input."""
    from scenes.colmap import is_colmap_folder
    from scenes.load import load_scene
    from scenes.priors import attach_normal_priors

    if opts.scene is None:
        from scenes.synthetic import make_scene

        width, height = cfg.resolution
        scene_root = out_dir / "scene"
        folder = scene_root / DEFAULT_SCENE
        if not (folder / "scene.json").exists():
            _log(f"generating the default synthetic scene '{DEFAULT_SCENE}' at {width}x{height} in {folder}")
            make_scene(DEFAULT_SCENE, scene_root, width=width, height=height, seed=0)
    else:
        folder = Path(opts.scene)
        if not folder.is_dir():
            raise FileNotFoundError(f"scene folder {folder} does not exist")
    colmap = is_colmap_folder(folder)
    views = opts.views
    if views is None and not colmap and opts.n_views is None:
        views = DEFAULT_VIEWS
    prior = choose_normal_prior(opts, folder)
    normals = {"given": opts.normals, "scene": "normal"}.get(prior)
    scene, probe, downscale = load_training_views(folder, views, opts.n_views, cfg, normals)
    if len(scene.views) < 2:
        raise ValueError(f"scene {folder}: {len(scene.views)} view(s) selected; DP-GS needs at least 2")
    model_run = None
    if prior == "model":
        model_run = run_normal_model(opts, scene, probe, folder, out_dir)
        prior = f"model:{Path(opts.normal_model).name}"
    dense = None
    if prior == "patchmatch" or opts.init == "colmap-dense":
        # no prior files: PatchMatch stereo on the photos gives the normal prior (and the dense cloud)
        from dpgs_ti.mvs.fusion import dense_reconstruction

        _log(f"PatchMatch stereo on the {len(scene.views)} views (normal prior / dense initialisation)")
        dense = dense_reconstruction(scene, out_dir / "patchmatch")
        if prior == "patchmatch":
            attach_normal_priors(scene, dense["normal_folder"])
    scene.meta["prior_used"] = prior
    scene.meta["normal_model"] = None if model_run is None else model_run.summary()
    scene.meta["training_downscale"] = downscale
    scene.meta["patchmatch"] = None if dense is None else {"ply": str(dense["ply"]), **dense["stats"]}
    return scene, folder


def find_dtu_ground_truth(opts: RunOptions, scene, folder: Path):
    """(gt_dir, scan) when DTU-format ground truth is available for this scene, else None."""
    if scene.scan is None:
        return None
    gt_dir = Path(opts.dtu_gt) if opts.dtu_gt else folder
    if (gt_dir / "Points" / "stl" / f"stl{scene.scan:03d}_total.ply").exists():
        return gt_dir, scene.scan
    if opts.dtu_gt:
        raise FileNotFoundError(f"{gt_dir}: no Points/stl/stl{scene.scan:03d}_total.ply for scan {scene.scan}")
    return None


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


# -- stage 2: training with checkpoints -----------------------------------------------------------
def _save(trainer, path: Path):
    from dpgs_ti.io.checkpoint import save_checkpoint

    save_checkpoint(path, trainer.store, trainer.iteration, trainer.rng, trainer.optimizer, trainer.state_extra())


def train_with_checkpoints(trainer, cfg: TrainConfig, checkpoint: Path, progress: bool):
    """Run the remaining iterations; checkpoint on schedule, at the end, and on Ctrl-C."""
    from tqdm import tqdm

    interrupted = []

    def on_sigint(signum, frame):
        interrupted.append(signum)

    previous = signal.signal(signal.SIGINT, on_sigint)
    bar = tqdm(total=cfg.iterations, initial=trainer.iteration, disable=not progress, unit="it",
               dynamic_ncols=True, file=sys.stderr)
    try:
        while trainer.iteration < cfg.iterations:
            record = trainer.step()
            losses = record.losses
            bar.update(1)
            terms = " ".join(f"{name} {losses[name]:.4g}" for name in ("rgb", "dp", "ds", "normal", "geo", "ncc")
                             if name in losses)
            bar.set_postfix_str(f"loss {losses['total']:.4f} {terms} psnr {losses['psnr']:.2f} G {record.gaussians}",
                                refresh=False)
            if cfg.checkpoint_interval > 0 and trainer.iteration % cfg.checkpoint_interval == 0:
                _save(trainer, checkpoint)
            if interrupted:
                _save(trainer, checkpoint)
                raise Interrupted(f"interrupted at iteration {trainer.iteration}; checkpoint saved to {checkpoint} "
                                  f"(continue with --resume)")
        _save(trainer, checkpoint)
    finally:
        bar.close()
        signal.signal(signal.SIGINT, previous)


# -- stage 3: mesh --------------------------------------------------------------------------------
def extract_mesh(render_view, cameras, scene, cfg: TrainConfig):
    """TSDF fusion of the training views' unbiased depths (unit frame), mapped to the world frame.

    render_view(v) -> the outputs of view v as numpy (alpha, depth in unit-sphere units, color);
    cameras: the views' unit-frame cameras."""
    from dpgs_ti.mesh import extract_mesh as marching_cubes
    from dpgs_ti.mesh import fuse_tsdf
    from dpgs_ti.resolution import apply_pixel_rule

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
    from dpgs_ti.evaluation.dtu import evaluate_dtu

    masks = [v.mask for v in scene.views] if all(v.mask is not None for v in scene.views) else None
    protocol = cfg.cull.default_protocol if masks is not None else "none"
    return evaluate_dtu(mesh, source[0], source[1], cull=protocol, cameras=scene.cameras, masks=masks,
                        cfg=cfg.dtu_eval, cull_cfg=cfg.cull, **options)


def load_run_config(out_dir) -> TrainConfig:
    """The resolved TrainConfig that a run folder's config.json (written by run_scene) records."""
    from dpgs_ti.config import override

    path = Path(out_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{out_dir}: no config.json (not a run_scene output folder)")
    data = json.loads(path.read_text())
    data["resolution"] = tuple(data["resolution"])
    return override(TrainConfig(), data)


# -- stage 5: pictures ----------------------------------------------------------------------------
def write_previews(trainer, scene, folder: Path):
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
                  ("depth (unit sphere)", depth, "viridis"), ("normal", 0.5 - 0.5 * normal, None)]
        for key, title in (("confidence_mask", "confidence > tau"), ("propagated_mask", "propagated mask"),
                           ("abnormal_edges", "abnormal depth edges")):
            if key in d:
                panels.append((title, d[key].astype(float), "gray"))
        cols = 4
        rows = -(-len(panels) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows))
        for ax in np.ravel(axes):
            ax.axis("off")
        for ax, (title, img, cmap) in zip(np.ravel(axes), panels):
            ax.imshow(img, cmap=cmap)
            ax.set_title(title)
        fig.suptitle(f"view {view.name or view.index}")
        fig.tight_layout()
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
    ax2.plot(its, [r.losses["psnr"] for r in history.records], lw=0.8)
    ax2.set_xlabel("iteration")
    ax2.set_title("PSNR of the trained view (dB)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# -- everything -----------------------------------------------------------------------------------
def run_scene(opts: RunOptions, cfg: TrainConfig) -> dict:
    from dpgs_ti import arch
    from dpgs_ti.io.ply import write_gaussians_ply
    from dpgs_ti.io.ply import to_world
    from dpgs_ti.train import Trainer
    from scenes.init_points import initial_points

    out_dir = Path(opts.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    checkpoint = out_dir / "checkpoint.npz"
    if opts.resume and not checkpoint.exists():
        raise FileNotFoundError(f"--resume: no checkpoint at {checkpoint}")
    if opts.init is None:
        opts = dataclasses.replace(opts, init="auto" if opts.scene is None else "colmap-dense")
    timings = {}
    t = time.perf_counter()
    scene, folder = prepare_scene(opts, cfg, out_dir)
    gt = find_dtu_ground_truth(opts, scene, folder)
    timings["load_s"] = time.perf_counter() - t
    settings = arch.settings()
    _log(f"scene {folder}: {len(scene.views)} views {[v.index for v in scene.views]} at "
         f"{scene.views[0].camera.width}x{scene.views[0].camera.height}; normal prior: {scene.meta['prior_used']}; "
         f"arch {settings.arch}")

    t = time.perf_counter()
    if opts.init == "colmap-dense":
        points = initial_points(scene, scene.meta["patchmatch"]["ply"])
        points.method = points.requested = "colmap-dense"
    else:
        points = initial_points(scene, opts.init, work_dir=out_dir / "init")
    timings["init_s"] = time.perf_counter() - t
    _log(f"initial points: {len(points)} from {points.method}"
         + (f" (fell back: {points.fallback_reason})" if points.fallback_reason else ""))

    trainer = Trainer(scene, points.xyz, np.clip(points.rgb, 0, 1), cfg)
    if opts.resume:
        from dpgs_ti.io.checkpoint import load_checkpoint

        state = load_checkpoint(checkpoint, trainer.store)
        trainer.load_state(state["iteration"], state["rng"], state["optimizer"], state["extra"])
        _log(f"resumed from {checkpoint} at iteration {trainer.iteration}")
    (out_dir / "config.json").write_text(json.dumps(as_dict(cfg), indent=2, default=str))

    depth_error_initial = median_depth_error(trainer, scene)
    t = time.perf_counter()
    start_iteration = trainer.iteration
    train_with_checkpoints(trainer, cfg, checkpoint, opts.progress)
    timings["train_s"] = time.perf_counter() - t
    done = trainer.iteration - start_iteration

    t = time.perf_counter()
    mesh = extract_mesh(trainer.render_view, trainer.cameras, scene, cfg)
    mesh.export(out_dir / "mesh.ply")
    write_gaussians_ply(out_dir / "gaussians.ply", to_world(trainer.store.get_params(), scene.scale_mat))
    timings["mesh_s"] = time.perf_counter() - t

    evaluation = None
    if gt is not None:
        t = time.perf_counter()
        evaluation = evaluate_mesh(mesh, scene, gt, cfg)
        timings["eval_s"] = time.perf_counter() - t

    t = time.perf_counter()
    write_previews(trainer, scene, out_dir / "previews")
    plot_loss_curve(trainer.history, out_dir / "loss_curve.png")
    timings["report_s"] = time.perf_counter() - t

    last = trainer.history.records[-1] if trainer.history.records else None
    metrics = {
        "scene": str(folder), "views": [v.index for v in scene.views], "arch": settings.arch, "dtype": settings.dtype,
        "iterations": trainer.iteration, "iterations_per_second": done / timings["train_s"] if done else None,
        "timings": timings, "peak_memory_mb": peak_memory_mb(), "gaussians": trainer.store.count,
        "final_losses": last.losses if last else None, "init": {"method": points.method, "requested": points.requested,
                                                                 "fallback_reason": points.fallback_reason,
                                                                 "points": len(points)},
        "psnr_inputs": trainer.input_psnr(),
        "depth_error_median": {"start": depth_error_initial, "final": median_depth_error(trainer, scene)},
        "scale_mat_center": scene.unit_center.tolist(), "scale_mat_radius": scene.unit_scale,
        "normal_prior": scene.meta["prior_used"], "normal_model": scene.meta["normal_model"],
        "mesh": {"vertices": len(mesh.vertices), "faces": len(mesh.faces)},
        "evaluation": evaluation, "densify_events": trainer.history.densify_events,
        "config": as_dict(trainer.cfg),  # as trained: with the resolution rule's conversions
    }
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    return metrics
