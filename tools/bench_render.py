"""Rasterizer benchmark: forward and backward timings, pair counts, GFLOP/s and fraction of peak.

    python tools/bench_render.py [--json] [--runs 7] [--arch cpu] [--configs a,b]

(a) 512x512, 20 000 random Gaussians (sigma 1-8 px, opacity 0.05-0.95), colour only;
(b) 800x600, 100 000 flat Gaussians on a sphere seen by a DTU-like camera, all channels.
Pairs visited/blended come from the float64 numpy reference (tests/reference_render.py) on the same
scene, never from the timed kernels. FLOPs per the model of renderer.md §5:
forward 11 V + (24 + 2 e) B, backward 11 V + (75 + 7 e) B with e extra channels per pair.
fraction_of_peak divides the achieved rate by a float32 numpy matrix multiply timed in this run.
"""

import argparse
import json
import os
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402


def matmul_peak_gflops(size: int = 2048, runs: int = 5) -> float:
    a = np.random.default_rng(0).standard_normal((size, size), dtype=np.float32)
    b = a.T.copy()
    a @ b
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * size**3 / statistics.median(times) / 1e9


def bench_config(name, params, cam, geometry, runs, ti, Renderer, GaussianStore, render_ref):
    sh_degree = int(round(np.sqrt(params["sh"].shape[1]))) - 1
    store = GaussianStore(len(params["mean"]), sh_degree=sh_degree)
    store.set_params(**params)
    renderer = Renderer(cam.height, cam.width)
    frames = renderer.frames
    rng = np.random.default_rng(1)
    cot_color = ti.Vector.field(3, float, shape=(cam.height, cam.width))
    cot_scalar = ti.field(float, shape=(cam.height, cam.width))
    cot_color.from_numpy(rng.standard_normal((cam.height, cam.width, 3)).astype(np.float32))
    cot_scalar.from_numpy(rng.standard_normal((cam.height, cam.width)).astype(np.float32))
    loss = ti.field(float, shape=(), needs_grad=True)

    @ti.kernel
    def weighted_sum(color: ti.template(), alpha: ti.template(), depth: ti.template(), normal: ti.template()):
        for y, x in ti.ndrange(cam.height, cam.width):
            v = cot_color[y, x].dot(color[0, y, x]) + cot_scalar[y, x] * alpha[0, y, x]
            if ti.static(geometry):
                v += cot_scalar[y, x] * (depth[0, y, x] + normal[0, y, x].sum())
            loss[None] += v

    def forward():
        renderer.render(store, cam, 0, geometry=geometry)
        ti.sync()

    def backward_time():
        tape = ti.ad.Tape(loss)
        tape.eval_on_exit = False
        with tape:
            renderer.render(store, cam, 0, geometry=geometry)
            weighted_sum(frames.color, frames.alpha, frames.depth, frames.normal)
        ti.sync()
        t0 = time.perf_counter()
        tape.grad()
        ti.sync()
        return time.perf_counter() - t0

    t0 = time.perf_counter()
    forward()
    first_forward = time.perf_counter() - t0
    first_backward = backward_time()
    fwd, bwd = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        forward()
        fwd.append(time.perf_counter() - t0)
        bwd.append(backward_time())
    forward_s, backward_s = statistics.median(fwd), statistics.median(bwd)
    counts = renderer.last_counts[0]
    ref = render_ref(params, cam, renderer.cfg, count_pairs=True)
    V, B = ref["pairs_visited"], ref["pairs_blended"]
    extra = 4 if geometry else 0
    flop_fwd = 11 * V + (24 + 2 * extra) * B
    flop_bwd = 11 * V + (75 + 7 * extra) * B
    return dict(
        name=name,
        width=cam.width,
        height=cam.height,
        gaussians=len(params["mean"]),
        channels="all" if geometry else "color",
        forward_ms=1e3 * forward_s,
        backward_ms=1e3 * backward_s,
        total_ms=1e3 * (forward_s + backward_s),
        forward_runs_ms=[1e3 * t for t in fwd],
        backward_runs_ms=[1e3 * t for t in bwd],
        compile_s=max(0.0, first_forward - forward_s) + max(0.0, first_backward - backward_s),
        intersections=counts["intersections"],
        intersections_reference=ref["intersections"],
        pairs_visited=V,
        pairs_blended=B,
        gflops=(flop_fwd + flop_bwd) / (forward_s + backward_s) / 1e9,
        gflops_forward=flop_fwd / forward_s / 1e9,
        gflops_backward=flop_bwd / backward_s / 1e9,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--runs", type=int, default=7, help="timed runs per phase after warm-up (median)")
    parser.add_argument("--arch", default=None, help="auto|cpu|cuda|vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--configs", default="a,b", help="comma-separated subset of a,b")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be at least 1")

    from dpgs_ti import arch

    settings = arch.init(arch=args.arch, dtype="f32")
    import taichi as ti

    from dpgs_ti.bench_scenes import random_screen_scene, surface_scene
    from dpgs_ti.render import Renderer
    from fields.gaussians import GaussianStore
    from tests.reference_render import render_ref

    makers = {
        "a": lambda: ("a_512x512_20k_color", *random_screen_scene(20_000, 512, 512, seed=0), False),
        "b": lambda: ("b_800x600_100k_all", *surface_scene(100_000, 800, 600, seed=0), True),
    }
    peak_before = matmul_peak_gflops()
    results = []
    for key in args.configs.split(","):
        if key not in makers:
            parser.error(f"unknown config {key!r}; choose from {', '.join(makers)}")
        name, params, cam, geometry = makers[key]()
        results.append(bench_config(name, params, cam, geometry, args.runs, ti, Renderer, GaussianStore, render_ref))
    peak = statistics.median([peak_before, matmul_peak_gflops()])
    for r in results:
        r["fraction_of_peak"] = r["gflops"] / peak
    report = dict(arch=settings.arch, dtype=settings.dtype, peak_gflops=peak, runs=args.runs, configs=results)
    if args.json:
        print(json.dumps(report))
        return
    print(f"arch {settings.arch}, float32 matmul peak {peak:.1f} GFLOP/s, median of {args.runs} runs")
    head = f"{'config':<22}{'fwd ms':>9}{'bwd ms':>9}{'total':>9}{'compile s':>10}{'isects':>10}" \
           f"{'visited':>12}{'blended':>12}{'GFLOP/s':>9}{'of peak':>9}"
    print(head)
    for r in results:
        print(f"{r['name']:<22}{r['forward_ms']:>9.1f}{r['backward_ms']:>9.1f}{r['total_ms']:>9.1f}"
              f"{r['compile_s']:>10.2f}{r['intersections']:>10d}{r['pairs_visited']:>12d}{r['pairs_blended']:>12d}"
              f"{r['gflops']:>9.2f}{100 * r['fraction_of_peak']:>8.2f}%")


if __name__ == "__main__":
    main()
