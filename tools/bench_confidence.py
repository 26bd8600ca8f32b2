"""Benchmark of the MVS stages at the training resolution: the confidence map (one source view),
normal-guided propagation, and abnormal-edge detection + pair sampling + the L_ds forward.

Scene: an analytic textured plane with a sphere in front (exact depth from ray casting), the
sphere's depth pushed back by 2 % on a band of rows (a fake depth step for the edge stage).
Prints a table, or with --json one JSON object; median of --runs timed runs after one warm-up
call, whose extra time is reported as compile time. Besides wall time, the process CPU time of
all threads is reported: on a shared machine it shows the work when other load inflates the wall.
"""

import argparse
import json

import numpy as np


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--arch", default=None, help="auto | cpu | cuda | vulkan (default: DPGS_ARCH or auto)")
    p.add_argument("--dtype", default=None, help="f32 | f64 (default: DPGS_DTYPE or f32)")
    p.add_argument("--width", type=int, default=800)
    p.add_argument("--height", type=int, default=600)
    p.add_argument("--iterations", type=int, default=10, help="propagation iterations")
    p.add_argument("--runs", type=int, default=7, help="timed runs per stage (>= 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = p.parse_args()
    if args.runs < 5:
        p.error(f"--runs must be >= 5, got {args.runs}")
    return args


def build_scene(width, height):
    from dpgs_ti.camera import Camera
    from dpgs_ti.testing.analytic import Plane, Sphere, render

    focal = 1.25 * width  # ~ DTU at 800x600 (fx ~ 1450 px)
    kw = dict(fx=focal, fy=focal, cx=width / 2 - 0.7, cy=height / 2 - 0.4, width=width, height=height)
    ref = Camera.look_at((0, 0, -3), (0, 0, 0), (0, -1, 0), **kw)
    src = Camera.look_at((0.4, 0.1, -2.95), (0, 0, 0), (0, -1, 0), **kw)
    surfaces = [Plane((0, 0, 0.6), (0.2, -0.1, -1.0)), Sphere((0.0, 0.0, 0.0), 0.5)]
    frequency = 2 * np.pi / (8 * 3.0 / focal)  # base period ~8 px at depth 3
    return ref, src, [render(c, surfaces, frequency) for c in (ref, src)]


def main():
    args = parse_args()
    from dpgs_ti import arch
    from dpgs_ti.testing.timing import timed

    settings = arch.init(arch=args.arch, dtype=args.dtype)
    import taichi as ti

    from dpgs_ti.config import ConfidenceConfig, EdgeConfig, GeometryLossConfig, PropagationConfig
    from dpgs_ti.losses import add_edge_smoothing_loss
    from dpgs_ti.mvs import AbnormalEdges, ConfidenceMap, DepthPropagation, ViewPriors
    from dpgs_ti.testing.analytic import fill_frame
    from fields.frame import FrameBuffers

    h, w = args.height, args.width
    ref, src, (r_ref, r_src) = build_scene(w, h)
    on_sphere = (r_ref["alpha"] > 0) & (np.abs(r_ref["depth"] - 3.0) < 0.6)
    band = np.zeros((h, w), bool)
    band[h // 3: h // 2] = True
    stepped = dict(r_ref, depth=np.where(on_sphere & band, 1.02, 1.0) * r_ref["depth"])
    frame = FrameBuffers(h, w, slots=2)
    fill_frame(frame, 0, stepped)
    fill_frame(frame, 1, r_src)
    grey = [np.repeat(r["grey"][..., None], 3, -1) for r in (r_ref, r_src)]
    priors = ViewPriors(grey, [r_ref["normal"], r_src["normal"]])

    conf = ConfidenceMap(h, w, ConfidenceConfig())
    prop = DepthPropagation(h, w, PropagationConfig(iterations=args.iterations))
    edges = AbnormalEdges(priors, EdgeConfig())
    loss = ti.field(settings.real, shape=(), needs_grad=True)
    rng = np.random.default_rng(0)
    weight = GeometryLossConfig().lambda_ds

    def edges_and_lds():
        edges.detect(frame, ref, 0).sample_pairs(frame, rng)
        loss[None] = 0.0
        add_edge_smoothing_loss(frame, edges, priors, ref, 0, loss, weight)

    stages = {"confidence": lambda: conf.compute(frame, priors, ref, 0, [(src, 1, 1)]),
              "propagation": lambda: prop.run(frame, conf.mask, priors, ref, 0),
              "edges_lds": edges_and_lds}
    results = {}
    for name, fn in stages.items():
        results[f"{name}_ms"], results[f"{name}_cpu_ms"], results[f"{name}_compile_ms"] = (
            1e3 * t for t in timed(fn, args.runs))
    results["total_ms"] = sum(results[f"{name}_ms"] for name in stages)
    results["total_cpu_ms"] = sum(results[f"{name}_cpu_ms"] for name in stages)

    c = conf.to_numpy()
    surface = r_ref["alpha"] > 0
    stats = {"mean_conf_on_surface": float(c["conf"][surface].mean()),
             "anchor_fraction_on_surface": float(c["mask"][surface].mean()),
             "propagated_fraction_on_surface": float(prop.to_numpy()["mask"][surface].mean()),
             "abnormal_edge_pixels": int(edges.n_edges[None]), "lds_pairs_valid": int(edges.n_valid[None])}
    report = {"benchmark": "bench_confidence", "arch": settings.arch, "dtype": settings.dtype, "width": w,
              "height": h, "propagation_iterations": args.iterations, "sources": 1, "runs": args.runs,
              **{k: round(v, 3) for k, v in results.items()}, **stats}
    if args.json:
        print(json.dumps(report))
        return
    print(f"MVS stages at {w}x{h}, arch={settings.arch}, dtype={settings.dtype}, median of {args.runs} runs")
    print(f"{'stage':<34}{'median ms':>12}{'CPU ms':>10}{'compile ms':>12}")
    for name, key in (("confidence (1 source)", "confidence"),
                      (f"propagation ({args.iterations} iterations)", "propagation"),
                      ("edges + pairs + L_ds forward", "edges_lds")):
        print(f"{name:<34}{results[key + '_ms']:>12.2f}{results[key + '_cpu_ms']:>10.1f}"
              f"{results[key + '_compile_ms']:>12.1f}")
    print(f"{'total':<34}{results['total_ms']:>12.2f}{results['total_cpu_ms']:>10.1f}")
    for k, v in stats.items():
        print(f"  {k}: {v:.4f}" if isinstance(v, float) else f"  {k}: {v}")


if __name__ == "__main__":
    main()
