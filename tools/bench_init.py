"""Initial-point-cloud benchmark: pycolmap known-pose triangulation, timings, point counts, errors.

    python tools/bench_init.py [--json] [--runs 5] [--configs motorcycle,synthetic]
        [--synthetic-name textured_object] [--size 400x300] [--arch cpu]

motorcycle: the real Middlebury pair (741x500, scikit-image); error = |z - D_gt| / D_gt at each
    point's nearest left pixel with GT depth.
synthetic: the named scene of scenes.synthetic generated once at --size, views 22,25,28 (small
    overlap) and 23,24,33 (large overlap); error = distance to the nearest GT surface sample
    (Points/stl, 0.2 mm lattice), in mm and in pixel footprints (mean camera distance / fx).
Times are the median of --runs runs after one warm-up run (pycolmap compiles nothing; the warm-up
absorbs file-system caches). Loading (load_scene) is timed the same way.
"""

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402
import pycolmap  # noqa: E402
import trimesh  # noqa: E402

from dpgs_ti.testing.init_quality import relative_depth_errors, surface_distances  # noqa: E402
from scenes import load_scene  # noqa: E402
from scenes.init_points import colmap_points  # noqa: E402
from scenes.motorcycle import load_motorcycle  # noqa: E402

STAGES = ("extract_s", "match_s", "triangulate_s")


def timed(fn, runs):
    fn()
    times, result = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, result


def bench_scene(name, load, runs, errors):
    load_s, _, scene = timed(load, runs)
    runs_stats = []
    colmap_points(scene)  # warm-up
    for _ in range(runs):
        runs_stats.append(colmap_points(scene))
    last = runs_stats[-1]
    row = dict(name=name, views=[v.name for v in scene.views],
               width=scene.views[0].camera.width, height=scene.views[0].camera.height,
               load_ms=1e3 * load_s, points=len(last), two_view_tracks=last.stats["two_view_tracks"],
               longer_tracks=last.stats["longer_tracks"],
               keypoints=int(sum(last.stats["keypoints"].values())),
               reprojection_px=last.stats["mean_reprojection_error_px"])
    for stage in STAGES:
        row[stage[:-2] + "_ms"] = 1e3 * statistics.median(p.stats[stage] for p in runs_stats)
    row["total_ms"] = sum(row[s[:-2] + "_ms"] for s in STAGES)
    row["total_runs_ms"] = [1e3 * sum(p.stats[s] for s in STAGES) for p in runs_stats]
    row.update(errors(scene, last))
    return row


def motorcycle_errors(scene, points):
    rel = relative_depth_errors(points.xyz, scene.views[0])
    return dict(error="rel. depth", median=float(np.median(rel)), p90=float(np.percentile(rel, 90)),
                compared=int(len(rel)))


def synthetic_errors(scene, points):
    stl = np.asarray(trimesh.load(scene.source / "Points" / "stl" / f"stl{scene.scan:03d}_total.ply").vertices)
    d = surface_distances(points.xyz, stl)
    footprint = float(np.mean([np.linalg.norm(c.center - scene.unit_center) / c.fx for c in scene.cameras]))
    return dict(error="mm to GT", median=float(np.median(d)), p90=float(np.percentile(d, 90)),
                footprint_mm=footprint, median_footprints=float(np.median(d) / footprint),
                p90_footprints=float(np.percentile(d, 90) / footprint), compared=int(len(d)))


def run(args):
    configs = args.configs.split(",")
    rows, generation = [], {}
    if "motorcycle" in configs:
        rows.append(bench_scene("motorcycle", load_motorcycle, args.runs, motorcycle_errors))
    if "synthetic" in configs:
        from dpgs_ti import arch
        from scenes.synthetic import make_scene

        arch.init(arch=args.arch)
        width, height = (int(v) for v in args.size.split("x"))
        with tempfile.TemporaryDirectory(prefix="dpgs_bench_init_") as tmp:
            t0 = time.perf_counter()
            folder = make_scene(args.synthetic_name, tmp, width=width, height=height, seed=0)
            generation = {"scene": args.synthetic_name, "size": args.size, "seconds": time.perf_counter() - t0}
            for label, views in (("small overlap", [22, 25, 28]), ("large overlap", [23, 24, 33])):
                rows.append(bench_scene(f"{args.synthetic_name} {label}",
                                        lambda v=views: load_scene(folder, views=v), args.runs, synthetic_errors))
    return rows, generation


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--runs", type=int, default=5, help="timed runs after warm-up (median)")
    parser.add_argument("--configs", default="motorcycle,synthetic", help="comma-separated subset")
    parser.add_argument("--synthetic-name", default="textured_object", help="scenes.synthetic scene name")
    parser.add_argument("--size", default="400x300", help="synthetic image size WxH")
    parser.add_argument("--arch", default=None, help="Taichi backend of the scene generator (auto|cpu|cuda)")
    args = parser.parse_args()
    pycolmap.logging.minloglevel = 1
    # Taichi prints banners on stdout; under --json stdout carries the JSON object only.
    with contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):
        rows, generation = run(args)
    if args.json:
        print(json.dumps({"rows": rows, "generation": generation, "runs": args.runs}))
        return
    if generation:
        print(f"generated {generation['scene']} at {generation['size']} in {generation['seconds']:.1f} s")
    head = f"{'config':32s} {'size':>9s} {'points':>6s} {'2-view':>6s} {'>2':>5s} {'reproj':>6s} " \
           f"{'load':>7s} {'extract':>8s} {'match':>7s} {'triang':>7s} {'total':>7s}  error"
    print(head)
    for r in rows:
        err = (f"{r['error']} median {r['median']:.4g}, p90 {r['p90']:.4g}"
               + (f" ({r['median_footprints']:.2f} / {r['p90_footprints']:.2f} footprints)" if "footprint_mm" in r else ""))
        print(f"{r['name']:32s} {r['width']:>4d}x{r['height']:<4d} {r['points']:6d} {r['two_view_tracks']:6d} "
              f"{r['longer_tracks']:5d} {r['reprojection_px']:6.3f} {r['load_ms']:5.0f}ms {r['extract_ms']:6.0f}ms "
              f"{r['match_ms']:5.0f}ms {r['triangulate_ms']:5.0f}ms {r['total_ms']:5.0f}ms  {err}")


if __name__ == "__main__":
    main()
