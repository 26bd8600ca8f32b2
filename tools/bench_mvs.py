"""Benchmark of PatchMatch multi-view stereo: seconds per reference view with two source views
(target on the 2-core CPU: <= 20 s at 800x600), and the consistency filter + fusion of two views.

Scene: an analytic textured plane with a sphere in front (exact depth and normals from ray
casting, dpgs_ti.testing.analytic), a reference camera and two sources ~8 deg away. Prints a table, or
with --json one JSON object; median of --runs timed runs after one warm-up call, whose extra time
is reported as compile time. Process CPU time (all threads) is reported beside the wall time: on a
shared machine it shows the work when other load inflates the wall. The depth and normal quality of
the last run is reported against the exact maps.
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
    p.add_argument("--iterations", type=int, default=None, help="PatchMatch sweeps (default: PatchMatchConfig)")
    p.add_argument("--runs", type=int, default=5, help="timed runs (>= 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = p.parse_args()
    if args.runs < 5:
        p.error(f"--runs must be >= 5, got {args.runs}")
    return args


def build_scene(width, height):
    from dpgs_ti.camera import Camera
    from dpgs_ti.testing.analytic import Plane, Sphere, render

    focal = 1.25 * width  # ~ DTU at 800x600 (fx ~ 1450 px)
    kw = dict(fx=focal, fy=focal, cx=width / 2 - 0.7, cy=height / 2 - 0.4, width=width, height=height,
              near=2.0, far=4.5)
    eyes = [(0, 0, -3), (0.4, 0.1, -2.95), (-0.35, -0.2, -2.97)]
    cams = [Camera.look_at(eye, (0, 0, 0), (0, -1, 0), **kw) for eye in eyes]
    surfaces = [Plane((0, 0, 0.6), (0.2, -0.1, -1.0)), Sphere((0.0, 0.0, 0.0), 0.5)]
    frequency = 2 * np.pi / (8 * 3.0 / focal)  # base period ~8 px at depth 3
    return cams, [render(c, surfaces, frequency) for c in cams]


def main():
    args = parse_args()
    from dpgs_ti import arch
    from dpgs_ti.testing.timing import timed

    settings = arch.init(arch=args.arch, dtype=args.dtype)
    from dpgs_ti.config import PatchMatchConfig
    from dpgs_ti.mvs.fusion import fuse
    from dpgs_ti.mvs.patchmatch import PatchMatchStereo

    cfg = PatchMatchConfig() if args.iterations is None else PatchMatchConfig(iterations=args.iterations)
    cams, renders = build_scene(args.width, args.height)
    images = [np.repeat(r["grey"][..., None], 3, -1) for r in renders]
    stereo = PatchMatchStereo(images, cfg)
    sources = [(cams[1], 1), (cams[2], 2)]
    results = {}
    results["patchmatch_s"], results["patchmatch_cpu_s"], results["patchmatch_compile_s"] = timed(
        lambda: stereo.run(0, cams[0], sources), args.runs)
    stereo.run(1, cams[1], [(cams[0], 0), (cams[2], 2)])
    results["fusion_2_views_s"], results["fusion_2_views_cpu_s"], results["fusion_2_views_compile_s"] = timed(
        lambda: fuse(stereo, cams, images), args.runs)

    ref, exact = stereo.result(0), renders[0]
    surface = exact["depth"] > 0
    rel = np.abs(ref["depth"] - exact["depth"]) / np.where(surface, exact["depth"], 1.0)
    angle = np.degrees(np.arccos(np.clip(np.einsum("hwk,hwk->hw", ref["normal"], exact["normal"]), -1, 1)))
    matched = surface & (ref["cost"] <= 0.5)
    stats = {"within_1pct_of_surface": float((rel[surface] < 0.01).mean()),
             "ncc_above_half_fraction": float(matched.sum() / surface.sum()),
             "within_1pct_where_ncc_above_half": float((rel[matched] < 0.01).mean()),
             "median_normal_error_deg": float(np.median(angle[matched]))}
    report = {"benchmark": "bench_mvs", "arch": settings.arch, "dtype": settings.dtype, "width": args.width,
              "height": args.height, "sources": 2, "iterations": cfg.iterations, "patch_radius": cfg.patch_radius,
              "runs": args.runs, **{k: round(v, 3) for k, v in results.items()},
              **{k: round(v, 4) for k, v in stats.items()}}
    if args.json:
        print(json.dumps(report))
        return
    print(f"PatchMatch MVS at {args.width}x{args.height}, arch={settings.arch}, dtype={settings.dtype}, "
          f"{cfg.iterations} sweeps, median of {args.runs} runs")
    print(f"{'stage':<40}{'median s':>10}{'CPU s':>10}{'compile s':>11}")
    for name, key in (("PatchMatch, 1 reference + 2 sources", "patchmatch"),
                      ("consistency filter + fusion, 2 views", "fusion_2_views")):
        print(f"{name:<40}{results[key + '_s']:>10.3f}{results[key + '_cpu_s']:>10.2f}{results[key + '_compile_s']:>11.2f}")
    for k, v in stats.items():
        print(f"  {k}: {v:.4f}")


if __name__ == "__main__":
    main()
