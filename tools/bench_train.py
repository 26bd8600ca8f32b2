"""Benchmark of whole training iterations, every loss term on, split into stages.

    python tools/bench_train.py --preset quick|paper [--runs 20] [--gaussians N] [--json] [--arch cpu]
    python tools/bench_train.py --run RUN_FOLDER [--runs 5] [--json] [--kernel-times]

The synthetic scene ``textured_object`` (generated once at the preset's resolution under
--scene-dir) is trained on DTU views 22, 25, 28 with its own normal prior, each iteration with one
neighbour, the iteration counter set past every loss term's start (L_rgb, L_scale, L_normal, L_dp,
L_ds all on; densification statistics and opacity decay on). The Gaussians are --gaussians points
(default: quick 20 000, paper 100 000: the counts the issue's targets name) drawn from the
views' ground-truth depth, so the load is the same on every machine and run, rather than the
default initialisation's count, which then grows by densification. Iterations in which
densification fired are left out of the medians and timed as their own stage.

--run RUN_FOLDER times a finished (or checkpointed) run_scene run instead: its scene and views,
its config.json (--set applies over it) and the Gaussians of its checkpoint.npz, trained ones,
with the sizes and opacities a drawn store does not have (docs/benchmark/speed/README.md compares
the two). The iteration counter is set as above, so every term is on; the run's normal prior must
be files (the scene's own or --normals), as the scene is read again.

Per stage (Trainer.profile_stages, a device sync around each): render (the reference view with
gradients), render_neighbour (depth only, tape paused), confidence, propagation, edges, losses
(forward of every term), backward (Tape.grad: loss kernels' autodiff, the hand-written blend and
footprint reverse passes, SH colour and plane autodiff), optimizer (statistics, decay, Adam).
``stage_cores``: each stage's process CPU time over its wall time (on the CPU backend, the number
of cores it keeps busy). ``iteration_ms`` is the median wall time of the unsynchronised
iterations that follow the profiled ones; ``compile_s`` the first iteration's excess over that
median. --kernels adds ``compile_kernels_cpu_s``: the CPU seconds of each kernel's calls that took
over half a second while the Trainer was built and ran its first iteration (compiling, nearly all
of it; Taichi's reverse-mode kernels end in ``.grad``), largest first. --kernel-times runs --runs
more iterations with a device sync before and after every kernel call and adds ``kernel_ms``
{kernel: {ms, calls} per iteration}, largest first, over every iteration of that phase (those that
densified, ``kernel_times_densifications``, included), and ``kernel_times_iteration_ms``, the
mean wall time of those iterations (the kernels' sum is part of it). The last line of output is
one JSON object (--json: only that line).
"""

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

DEFAULT_GAUSSIANS = {"quick": 20_000, "paper": 100_000, "small": 5_000}
VIEWS = (22, 25, 28)


def depth_points(scene, n: int, seed: int = 0):
    """(points (n, 3) world, colours (n, 3)) drawn uniformly from the views' ground-truth depth."""
    pts, cols = [], []
    for v in scene.views:
        valid = v.depth_gt > 0
        pts.append(v.camera.backproject(v.depth_gt)[valid])
        cols.append(v.image[valid])
    pts, cols = np.concatenate(pts), np.concatenate(cols)
    pick = np.random.default_rng(seed).choice(len(pts), size=min(n, len(pts)), replace=False)
    return pts[pick], cols[pick]


def preset_scene(cfg, scene_dir: Path):
    """textured_object at the config's resolution with its own normal prior, generated once."""
    from scenes.load import load_scene
    from scenes.synthetic import make_scene

    width, height = cfg.resolution
    root = scene_dir / f"{width}x{height}"
    folder = root / "textured_object"
    if not (folder / "scene.json").exists():
        print(f"generating textured_object at {width}x{height} in {root}", file=sys.stderr, flush=True)
        make_scene("textured_object", root, width=width, height=height, seed=0)
    return load_scene(folder, views=VIEWS, normals="normal")


def trained_run(folder, changes: dict):
    """(scene as the run trained on it, its training config with ``changes`` over it, its
    checkpoint path) of a run_scene output folder."""
    from dpgs_ti.config import override
    from dpgs_ti.pipeline import load_run_scene
    from dpgs_ti.run_folder import RunFolder

    if not Path(folder).is_dir():
        raise FileNotFoundError(f"run folder {folder} does not exist")
    run = RunFolder(folder)
    run.require(run.checkpoint)
    scene, _, config = load_run_scene(run, with_prior=True)
    return scene, override(config.train, changes), run.checkpoint


def kernel_name(kernel) -> str:
    """module:qualname of a Taichi kernel, ``.grad`` appended for its reverse-mode version."""
    from taichi.lang import kernel_impl

    grad = "" if kernel.autodiff_mode == kernel_impl.AutodiffMode.NONE else ".grad"
    return f"{kernel.func.__module__.rsplit('.', 1)[-1]}:{kernel.func.__qualname__}{grad}"


@contextlib.contextmanager
def each_kernel_call(observe):
    """While the block runs, every Taichi kernel call goes through ``observe(kernel, call)``, which
    must call ``call()`` (the kernel's own call) and return its result."""
    from taichi.lang import kernel_impl

    call = kernel_impl.Kernel.__call__

    def observed(self, *args, **kwargs):
        return observe(self, lambda: call(self, *args, **kwargs))

    kernel_impl.Kernel.__call__ = observed
    try:
        yield
    finally:
        kernel_impl.Kernel.__call__ = call


def kernel_call_cpu_seconds(record: dict, at_least: float = 0.5):
    """Add to ``record`` {kernel name: CPU seconds} every Taichi kernel call that takes at least
    ``at_least`` s of process CPU (a first call: compiling) while the block runs."""

    def observe(kernel, call):
        t0 = time.process_time()
        try:
            return call()
        finally:
            spent = time.process_time() - t0
            if spent >= at_least:
                name = kernel_name(kernel)
                record[name] = record.get(name, 0.0) + spent

    return each_kernel_call(observe)


def kernel_wall_seconds(record: dict, ti):
    """Add to ``record`` {kernel name: [wall seconds, calls]} every Taichi kernel call while the
    block runs, each between two device syncs (so that the time is the kernel's own)."""

    def observe(kernel, call):
        ti.sync()
        t0 = time.perf_counter()
        result = call()
        ti.sync()
        entry = record.setdefault(kernel_name(kernel), [0.0, 0])
        entry[0] += time.perf_counter() - t0
        entry[1] += 1
        return result

    return each_kernel_call(observe)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="quick", help="quick | paper | small (default quick)")
    parser.add_argument("--run", default=None, metavar="RUN_FOLDER",
                        help="time a run_scene output folder's config and checkpointed Gaussians (not --preset)")
    parser.add_argument("--runs", type=int, default=20, help="timed iterations per phase (default 20)")
    parser.add_argument("--gaussians", type=int, default=None, help="initial Gaussians (default per preset)")
    parser.add_argument("--scene-dir", default="out/bench_train", help="where the scene is generated once")
    parser.add_argument("--arch", default=None, help="auto|cpu|cuda|vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                        help="a TrainConfig setting over the preset, as run_scene.py --set (e.g. "
                             "raster.tile_cull=rect to time the previous tile lists); repeatable")
    parser.add_argument("--kernels", action="store_true",
                        help="also report the CPU seconds of each kernel's compile (first call)")
    parser.add_argument("--kernel-times", action="store_true",
                        help="also time every kernel call (synced) over --runs more iterations")
    parser.add_argument("--json", action="store_true", help="print only the JSON line")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    if args.run and args.gaussians:
        parser.error("--gaussians draws a store; --run uses the run's checkpoint")

    from dpgs_ti import arch

    settings = arch.init(arch=args.arch, dtype="f32")
    import taichi as ti

    from dpgs_ti.config import dotted_overrides, parse_setting, resolve
    from dpgs_ti.densify import densify_due
    from dpgs_ti.io.checkpoint import load_checkpoint, read_centres
    from dpgs_ti.train import Trainer

    changes = dotted_overrides([parse_setting(t) for t in args.settings])
    try:
        if args.run:
            scene, cfg, checkpoint = trained_run(args.run, changes)
            # the store is replaced by the checkpoint; its own centres size the Trainer's buffers
            points = scene.to_world(read_centres(checkpoint))
            colours = np.full_like(points, 0.5)
            n = None
        else:
            cfg = resolve(args.preset, changes)
            scene = preset_scene(cfg, Path(args.scene_dir))
            n = args.gaussians or DEFAULT_GAUSSIANS.get(args.preset, 20_000)
            points, colours = depth_points(scene, n)
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    width, height = cfg.resolution
    label = f"run {args.run}" if args.run else f"preset {args.preset}"
    kernels = {}
    def measuring():
        return kernel_call_cpu_seconds(kernels) if args.kernels else contextlib.nullcontext()

    with measuring():
        trainer = Trainer(scene, points, colours, cfg)
        if args.run:
            state = load_checkpoint(checkpoint, trainer.store)
            trainer.load_state(state["iteration"], state["rng"], state["optimizer"], state["extra"])
    loss = cfg.loss
    start = max(loss.dp_from_iter, loss.ds_from_iter, loss.normal_from_iter, loss.scale_from_iter,
                cfg.densify.from_iter, cfg.densify.opacity_decay_from_iter)
    trainer.iteration = start
    terms = trainer.active_terms(start + 1)
    missing = [k for k in ("rgb", "scale", "normal", "dp", "ds") if not terms[k]]
    if missing:
        sys.exit(f"error: {label}: terms {missing} are switched off; nothing to benchmark")

    def run(count):
        """Wall seconds of ``count`` iterations without densification, and of those with it."""
        plain, densifying = [], []
        while len(plain) < count:
            fires = densify_due(trainer.iteration + 1, cfg.densify)
            t0 = time.perf_counter()
            trainer.step()
            ti.sync()
            (densifying if fires else plain).append(time.perf_counter() - t0)
        return plain, densifying

    print(f"{label}: {width}x{height}, {trainer.store.count} Gaussians, arch {settings.arch}",
          file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    with measuring():
        trainer.step()
    first = time.perf_counter() - t0
    run(2)  # the first runs after compiling measured slower than the rest
    trainer.profile_stages(True)
    profiled, densified = run(args.runs)
    stages = {k: 1e3 * statistics.median(v) for k, v in trainer.stage_seconds.items()}
    cores = {k: sum(trainer.stage_cpu_seconds[k]) / max(sum(v), 1e-12) for k, v in trainer.stage_seconds.items()}
    trainer.profile_stages(False)
    plain, densify_runs = run(args.runs)
    densified += densify_runs
    iteration = statistics.median(plain)
    kernel_calls = {}
    if args.kernel_times:
        with kernel_wall_seconds(kernel_calls, ti):
            synced, synced_densifying = run(args.runs)
    report = dict(
        preset=None if args.run else args.preset, run=args.run,
        settings=dict(parse_setting(t) for t in args.settings), width=width, height=height,
        arch=settings.arch, dtype=settings.dtype,
        gaussians=trainer.store.count, gaussians_initial=n, runs=len(plain),
        iteration_ms=1e3 * iteration, iteration_runs_ms=[1e3 * x for x in plain],
        iteration_profiled_ms=1e3 * statistics.median(profiled), stages=stages, stage_cores=cores,
        densify_iteration_ms=1e3 * statistics.median(densified) if densified else None,
        compile_s=max(0.0, first - iteration), load_average=os.getloadavg()[0],
    )
    if args.kernels:
        report["compile_kernels_cpu_s"] = dict(sorted(kernels.items(), key=lambda kv: -kv[1]))
    if args.kernel_times:
        per_iteration = len(synced) + len(synced_densifying)
        report["kernel_times_iteration_ms"] = 1e3 * (sum(synced) + sum(synced_densifying)) / per_iteration
        report["kernel_times_densifications"] = len(synced_densifying)
        report["kernel_ms"] = {name: dict(ms=1e3 * seconds / per_iteration, calls=calls / per_iteration)
                               for name, (seconds, calls) in sorted(kernel_calls.items(), key=lambda kv: -kv[1][0])}
    if not args.json:
        print(f"{'stage':<20}{'ms':>9}{'cores':>7}")
        for k, v in stages.items():
            print(f"{k:<20}{v:>9.1f}{cores[k]:>7.2f}")
        print(f"{'sum of stages':<20}{sum(stages.values()):>9.1f}")
        print(f"iteration {report['iteration_ms']:.1f} ms (median of {len(plain)}), profiled "
              f"{report['iteration_profiled_ms']:.1f} ms, compile {report['compile_s']:.1f} s, "
              f"{report['gaussians']} Gaussians, load average {report['load_average']:.1f}")
        for name, seconds in report.get("compile_kernels_cpu_s", {}).items():
            print(f"  compile {seconds:6.1f} s CPU  {name}")
        for name, entry in report.get("kernel_ms", {}).items():
            print(f"  {entry['ms']:8.2f} ms {entry['calls']:5.1f}x  {name}")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
