"""Benchmark of the training building blocks around the renderer (per training iteration).

    python tools/bench_train_blocks.py [--json] [--runs 7] [--arch cpu] [--gaussians 100000] [--configs quick,paper]

For each image size (quick 400x300, paper 800x600) and N Gaussians (SH degree 3, float32):
L_rgb forward (L1 + SSIM kernels) and its backward (Taichi autodiff, ``Tape.grad``), PSNR, the
scale-flattening term forward + backward, one Adam step, the densification statistics, opacity
decay, one densify_and_prune (host side, about 10 % of the Gaussians cloned or split), and the
3DGS PLY and checkpoint write/read of the store. Median of --runs runs after one warm-up run; the
warm-up's excess over the median is reported as compile time.
"""

import argparse
import json
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

SIZES = {"quick": (400, 300), "paper": (800, 600)}


def timed(fn, runs, ti, prepare=None):
    """(median wall s, compile s, all wall runs, median process CPU s) of fn() after one warm-up;
    prepare() is not timed. CPU time (all threads) tells a busy machine from a slow block."""
    wall, cpu = [], []
    for _ in range(runs + 1):
        if prepare is not None:
            prepare()
        ti.sync()
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ti.sync()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    median = statistics.median(wall[1:])
    return median, max(0.0, wall[0] - median), wall[1:], statistics.median(cpu[1:])


def random_store(GaussianStore, n, rng, capacity):
    store = GaussianStore(capacity=capacity, sh_degree=3)
    store.set_params(mean=rng.normal(size=(n, 3)), quat=rng.normal(size=(n, 4)),
                     log_scale=rng.uniform(-7, -3, size=(n, 3)), opacity=rng.normal(size=n),
                     sh=rng.normal(size=(n, 16, 3)) * 0.3)
    return store


def bench_size(name, width, height, n, runs, ti, modules):
    (cfg_mod, losses, optim, densify, ply, checkpoint, GaussianStore, FrameBuffers, ProjectedBuffers) = modules
    cfg = cfg_mod.resolve(name)
    rng = np.random.default_rng(0)
    real = float
    frames = FrameBuffers(height, width, slots=2)
    projected = ProjectedBuffers(capacity=n, slots=2)
    gt = [rng.uniform(size=(height, width, 3)) for _ in range(3)]
    photometric = losses.PhotometricLoss(gt, frames, cfg.loss)
    color = np.zeros(frames.color.shape + (3,), dtype=np.float32)
    color[0] = np.clip(gt[1] + 0.1 * rng.normal(size=gt[1].shape), 0, 1)
    frames.color.from_numpy(color)
    frames.sizes[0] = (height, width)
    store = random_store(GaussianStore, n, rng, capacity=n)
    radius = np.zeros((2, n), dtype=np.int32)
    radius[0] = rng.integers(0, 30, size=n)
    projected.radius.from_numpy(radius)
    projected.mean2d.grad.from_numpy(rng.normal(size=(2, n, 2)).astype(np.float32) * 1e-5)
    projected.absgrad2d.from_numpy(np.abs(rng.normal(size=(2, n, 2))).astype(np.float32) * 3e-5)
    loss = ti.field(real, shape=(), needs_grad=True)
    flattening = losses.ScaleFlattening(cfg.loss)
    adam = optim.Adam(cfg.optim, extent=1.0)
    results = {}

    tape_box = {}

    # clear_gradients=False: Tape's clearing of every gradient field in the program is the loop's
    # cost, not this block's
    def rgb_forward():
        tape = ti.ad.Tape(loss, clear_gradients=False)
        tape.eval_on_exit = False
        with tape:
            photometric.add_rgb(loss, view=1)
        tape_box["tape"] = tape

    results["rgb_forward"] = timed(rgb_forward, runs, ti)
    results["rgb_backward"] = timed(lambda: tape_box["tape"].grad(), runs, ti, prepare=rgb_forward)
    results["psnr"] = timed(lambda: photometric.psnr(1), runs, ti)

    def scale_term():
        with ti.ad.Tape(loss, clear_gradients=False):
            flattening.add(loss, store, projected, slot=0)

    results["scale_flattening_fwd_bwd"] = timed(scale_term, runs, ti)
    results["adam_step"] = timed(lambda: adam.step(store, 100), runs, ti)
    results["accumulate_stats"] = timed(lambda: densify.accumulate_stats(store, projected, 0, width, height), runs, ti)
    results["opacity_decay"] = timed(lambda: densify.decay_opacity(store, 0.995), runs, ti)

    # densification on its own store (roomy, so that appending never reallocates mid-benchmark)
    dense = random_store(GaussianStore, n, rng, capacity=2 * n)
    state = dense.snapshot()
    views = rng.integers(1, 5, size=n).astype(np.int32)
    state[("stat", "grad2d_count")] = views
    state[("stat", "grad2d_accum")] = rng.exponential(1e-4, size=n) * views  # ~13 % above 2e-4
    state[("stat", "absgrad2d_accum")] = rng.exponential(3e-4, size=n) * views
    state[("stat", "max_radius2d")] = rng.uniform(0, 40, size=n)
    last = {}

    def densify_once():
        last["result"] = densify.densify_and_prune(dense, cfg.densify, 1.0, np.random.default_rng(1), 600)

    results["densify_and_prune"] = timed(densify_once, runs, ti, prepare=lambda: dense.restore(state, n))

    with tempfile.TemporaryDirectory() as tmp:
        ply_path, ckpt_path = os.path.join(tmp, "g.ply"), os.path.join(tmp, "c.npz")
        results["ply_write"] = timed(lambda: ply.write_gaussians_ply(ply_path, store.get_params()), runs, ti)
        results["ply_read"] = timed(lambda: ply.read_gaussians_ply(ply_path), runs, ti)
        results["checkpoint_save"] = timed(lambda: checkpoint.save_checkpoint(ckpt_path, store, 1, rng, adam),
                                           runs, ti)
        results["checkpoint_load"] = timed(lambda: checkpoint.load_checkpoint(ckpt_path, store), runs, ti)
        ply_mb = os.path.getsize(ply_path) / 2**20
        ckpt_mb = os.path.getsize(ckpt_path) / 2**20
    per_iteration = sum(results[k][0] for k in ("rgb_forward", "rgb_backward", "scale_flattening_fwd_bwd",
                                                "adam_step", "accumulate_stats", "opacity_decay"))
    return dict(
        name=name, width=width, height=height, gaussians=n,
        ms={k: 1e3 * v[0] for k, v in results.items()},
        compile_s={k: v[1] for k, v in results.items()},
        runs_ms={k: [1e3 * t for t in v[2]] for k, v in results.items()},
        min_ms={k: 1e3 * min(v[2]) for k, v in results.items()},
        cpu_ms={k: 1e3 * v[3] for k, v in results.items()},
        per_iteration_ms=1e3 * per_iteration,
        densify_result=last["result"], ply_mb=ply_mb, checkpoint_mb=ckpt_mb,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--runs", type=int, default=7, help="timed runs per block after warm-up (median)")
    parser.add_argument("--arch", default=None, help="auto|cpu|cuda|vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--gaussians", type=int, default=100_000, help="Gaussians in the store")
    parser.add_argument("--configs", default="quick,paper", help="comma-separated subset of quick,paper")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    if args.gaussians < 10:
        parser.error("--gaussians must be at least 10")
    names = args.configs.split(",")
    for name in names:
        if name not in SIZES:
            parser.error(f"unknown config {name!r}; choose from {', '.join(SIZES)}")

    from dpgs_ti import arch

    settings = arch.init(arch=args.arch, dtype="f32")
    import taichi as ti

    from dpgs_ti import config, densify, losses, optim
    from dpgs_ti.io import checkpoint, ply
    from fields.frame import FrameBuffers, ProjectedBuffers
    from fields.gaussians import GaussianStore

    modules = (config, losses, optim, densify, ply, checkpoint, GaussianStore, FrameBuffers, ProjectedBuffers)
    results = [bench_size(name, *SIZES[name], args.gaussians, args.runs, ti, modules) for name in names]
    report = dict(arch=settings.arch, dtype=settings.dtype, runs=args.runs, configs=results)
    if args.json:
        print(json.dumps(report))
        return
    print(f"arch {settings.arch}, {settings.dtype}, {args.runs} runs after warm-up: wall median / min / "
          f"process CPU median (ms), compile (s)")
    blocks = list(results[0]["ms"])
    print(f"{'block':<28}" + "".join(f"{r['name'] + ' ' + str(r['width']) + 'x' + str(r['height']):>36}"
                                     for r in results))
    for block in blocks:
        print(f"{block:<28}" + "".join(f"{r['ms'][block]:>10.2f} {r['min_ms'][block]:>8.2f} {r['cpu_ms'][block]:>8.2f}"
                                       f" ({r['compile_s'][block]:>5.2f})" for r in results))
    print(f"{'per iteration (no render)':<28}" + "".join(f"{r['per_iteration_ms']:>10.2f}{'':>26}" for r in results))
    for r in results:
        print(f"{r['name']}: {r['gaussians']} Gaussians, densify {r['densify_result']}, "
              f"PLY {r['ply_mb']:.1f} MiB, checkpoint {r['checkpoint_mb']:.1f} MiB")


if __name__ == "__main__":
    main()
