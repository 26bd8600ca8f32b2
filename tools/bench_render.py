"""Rasterizer benchmark: forward and backward timings, pair counts, GFLOP/s and fraction of peak.

    python tools/bench_render.py [--json] [--runs 7] [--arch cpu] [--configs a,b] [--variants rows,pixels]

(a) 512x512, 20 000 random Gaussians (sigma 1-8 px, opacity 0.05-0.95), colour only;
(b) 800x600, 100 000 flat Gaussians on a sphere seen by a DTU-like camera, all channels.
Pairs visited/blended come from the float64 numpy reference (dpgs_ti/testing/reference_render.py) on
the same scene, never from the timed kernels. FLOPs per the model of renderer.md §5:
forward 11 V + (24 + 2 e) B, backward 11 V + (75 + 7 e) B with e extra channels per pair.
fraction_of_peak divides the achieved rate by a float32 numpy matrix multiply timed in this run.
--variants times several renderer variants on the same scene, BLEND[/CULL] each (RasterConfig
blend_variant auto|rows|pixels, tile_cull auto|snug|box|rect, backward_row_bands; e.g. rows/snug,rows/box measures
the exact tile test against the bounding box alone), their runs interleaved so that machine load
drifts hit them alike. pairs_visited is counted per variant from its own tile lists and each
pixel's walked length (renderer outputs), pairs_evaluated (the rows blend's per-pixel work: listed
pairs whose Gaussian reaches the pixel's row, up to where the row stopped) likewise
(dpgs_ti/testing/pair_counts.py); pairs_blended and pairs_visited_rect_reference (the 3-sigma lists
walked) come from the float64 reference. project_ms and bin_ms split the forward's first two
stages (the rest is the blend).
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

from dpgs_ti.testing.pair_counts import pairs_evaluated, pairs_visited  # noqa: E402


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


def bench_config(name, params, cam, geometry, runs, variants, ti, Renderer, RasterConfig, GaussianStore, render_ref):
    """One result dict per blend variant; the variants' timed runs alternate."""
    sh_degree = int(round(np.sqrt(params["sh"].shape[1]))) - 1
    store = GaussianStore(len(params["mean"]), sh_degree=sh_degree)
    store.set_params(**params)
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

    timers = [VariantTimer(Renderer(cam.height, cam.width, cfg=variant_config(v, RasterConfig)), store, cam, geometry,
                           ti, loss, weighted_sum) for v in variants]
    for t in timers:
        t.warm_up()
    for _ in range(runs):
        for t in timers:
            t.run()
    ref = render_ref(params, cam, timers[0].renderer.cfg, count_pairs=True)
    B = ref["pairs_blended"]
    extra = 4 if geometry else 0
    results = []
    for variant, t in zip(variants, timers):
        t.forward()
        V = pairs_visited(t.renderer, cam)
        E = pairs_evaluated(t.renderer, cam)
        flop_fwd = 11 * V + (24 + 2 * extra) * B
        flop_bwd = 11 * V + (75 + 7 * extra) * B
        forward_s, backward_s = statistics.median(t.fwd), statistics.median(t.bwd)
        results.append(dict(
            name=name,
            variant=variant,
            blend_variant=t.renderer.blend_variant,
            tile_cull=t.renderer.tile_cull,
            width=cam.width,
            height=cam.height,
            gaussians=len(params["mean"]),
            channels="all" if geometry else "color",
            forward_ms=1e3 * forward_s,
            backward_ms=1e3 * backward_s,
            total_ms=1e3 * (forward_s + backward_s),
            project_ms=1e3 * statistics.median(t.project),
            bin_ms=1e3 * statistics.median(t.bin),
            forward_runs_ms=[1e3 * x for x in t.fwd],
            backward_runs_ms=[1e3 * x for x in t.bwd],
            compile_s=max(0.0, t.first_forward - forward_s) + max(0.0, t.first_backward - backward_s),
            intersections=t.renderer.last_counts[0]["intersections"],
            intersections_reference=ref["intersections"],
            pairs_visited=V,
            pairs_evaluated=E,
            pairs_blended=B,
            pairs_visited_rect_reference=ref["pairs_visited"],
            gflops=(flop_fwd + flop_bwd) / (forward_s + backward_s) / 1e9,
            gflops_forward=flop_fwd / forward_s / 1e9,
            gflops_backward=flop_bwd / backward_s / 1e9,
        ))
    return results


def variant_config(spec: str, RasterConfig):
    """RasterConfig of a --variants entry BLEND[/CULL[/BANDS]]."""
    blend, _, rest = spec.partition("/")
    cull, _, bands = rest.partition("/")
    return RasterConfig(blend_variant=blend, tile_cull=cull or RasterConfig.tile_cull,
                        backward_row_bands=int(bands) if bands else RasterConfig.backward_row_bands)


class VariantTimer:
    """Forward, backward and stage timings of one renderer on one scene."""

    def __init__(self, renderer, store, cam, geometry, ti, loss, weighted_sum):
        self.renderer, self.ti = renderer, ti
        self.fwd, self.bwd, self.project, self.bin = [], [], [], []
        self._weighted_sum = weighted_sum
        self._args = (store, cam, geometry, loss)

    def forward(self):
        store, cam, geometry, _ = self._args
        self.renderer.render(store, cam, 0, geometry=geometry)
        self.ti.sync()

    def backward_time(self):
        store, cam, geometry, loss = self._args
        f = self.renderer.frames
        tape = self.ti.ad.Tape(loss)
        tape.eval_on_exit = False
        with tape:
            self.renderer.render(store, cam, 0, geometry=geometry)
            self._weighted_sum(f.color, f.alpha, f.depth, f.normal)
        self.ti.sync()
        t0 = time.perf_counter()
        tape.grad()
        self.ti.sync()
        return time.perf_counter() - t0

    def stage_times(self):
        """(project, bin) seconds of one forward's first two stages."""
        store, cam, _, _ = self._args
        r = self.renderer
        t0 = time.perf_counter()
        r._project(store, cam, 0, store.sh_degree)
        self.ti.sync()
        t1 = time.perf_counter()
        r._bin(store.count, 0, cam.width, cam.height)
        self.ti.sync()
        return t1 - t0, time.perf_counter() - t1

    def warm_up(self):
        t0 = time.perf_counter()
        self.forward()
        self.first_forward = time.perf_counter() - t0
        self.first_backward = self.backward_time()
        # one more untimed pass: the first run after compiling measured 2-6x slower than the rest
        self.forward()
        self.backward_time()

    def run(self):
        t0 = time.perf_counter()
        self.forward()
        self.fwd.append(time.perf_counter() - t0)
        self.bwd.append(self.backward_time())
        project, bin_ = self.stage_times()
        self.project.append(project)
        self.bin.append(bin_)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--runs", type=int, default=7, help="timed runs per phase after warm-up (median)")
    parser.add_argument("--arch", default=None, help="auto|cpu|cuda|vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--configs", default="a,b", help="comma-separated subset of a,b,tiny (default a,b)")
    parser.add_argument("--variants", default="auto",
                        help="comma-separated renderer variants BLEND[/CULL] to compare, BLEND auto|rows|pixels, "
                             "CULL auto|snug|box|rect (default auto, i.e. auto/auto)")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be at least 1")

    from dpgs_ti import arch

    settings = arch.init(arch=args.arch, dtype="f32")
    import taichi as ti

    from dpgs_ti.config import RasterConfig
    from dpgs_ti.render import Renderer
    from dpgs_ti.testing.gaussian_scenes import random_screen_scene, surface_scene
    from dpgs_ti.testing.reference_render import render_ref
    from fields.gaussians import GaussianStore

    makers = {
        "a": lambda: ("a_512x512_20k_color", *random_screen_scene(20_000, 512, 512, seed=0), False),
        "b": lambda: ("b_800x600_100k_all", *surface_scene(100_000, 800, 600, seed=0), True),
        # a smoke-test size (tools/gpu_check.sh --dry-run), not a benchmark
        "tiny": lambda: ("tiny_128x96_2k_all", *surface_scene(2_000, 128, 96, seed=0), True),
    }
    peak_before = matmul_peak_gflops()
    results = []
    for key in args.configs.split(","):
        if key not in makers:
            parser.error(f"unknown config {key!r}; choose from {', '.join(makers)}")
        name, params, cam, geometry = makers[key]()
        results += bench_config(name, params, cam, geometry, args.runs, args.variants.split(","), ti, Renderer,
                                RasterConfig, GaussianStore, render_ref)
    peak = statistics.median([peak_before, matmul_peak_gflops()])
    for r in results:
        r["fraction_of_peak"] = r["gflops"] / peak
    report = dict(arch=settings.arch, dtype=settings.dtype, peak_gflops=peak, runs=args.runs, configs=results)
    if args.json:
        print(json.dumps(report))
        return
    print(f"arch {settings.arch}, float32 matmul peak {peak:.1f} GFLOP/s, median of {args.runs} runs")
    head = f"{'config':<22}{'variant':>12}{'fwd ms':>9}{'bwd ms':>9}{'total':>9}{'compile s':>10}{'isects':>10}" \
           f"{'visited':>12}{'evaluated':>12}{'blended':>12}{'GFLOP/s':>9}{'of peak':>9}"
    print(head)
    for r in results:
        print(f"{r['name']:<22}{r['variant']:>12}{r['forward_ms']:>9.1f}{r['backward_ms']:>9.1f}{r['total_ms']:>9.1f}"
              f"{r['compile_s']:>10.2f}{r['intersections']:>10d}{r['pairs_visited']:>12d}"
              f"{r['pairs_evaluated'] if r['pairs_evaluated'] is not None else '-':>12}{r['pairs_blended']:>12d}"
              f"{r['gflops']:>9.2f}{100 * r['fraction_of_peak']:>8.2f}%")


if __name__ == "__main__":
    main()
