"""Synthetic-benchmark generator timings: the numeric stages, and optionally whole scenes.

    python tools/bench_synthetic.py [--json] [--runs 5] [--arch cpu] [--scene textured_object]
                                    [--width 800 --height 600] [--full [--out DIR]]

Stages (median of --runs after one warm-up run; compile_s = first run - median):
  render_views     all 49 DTU views of the scene (rasterize + shade + noise), one kernel set
  degrade_normals  one view at every degradation level
  sample_gt        the 0.2 mm lattice on every triangle (stl points before the visibility test)
  visibility       views_seeing for those points in the 49 views
  obsmask          the 2 mm ObsMask grid
--full also writes every catalogue scene once with make_scene (into --out, default a temporary
folder) and reports its wall time per scene (one run each: a scene takes about a minute).
"""

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time

# Keep stdout to our own output (the --list names, the --json object): no Taichi banner.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402


def timed(fn, runs):
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    return {"median_s": median, "runs_s": times, "compile_s": max(0.0, first - median)}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--arch", default=None, help="auto|cpu|cuda|vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--scene", default="textured_object")
    parser.add_argument("--width", type=int, default=800)
    parser.add_argument("--height", type=int, default=600)
    parser.add_argument("--full", action="store_true", help="also time make_scene for every scene")
    parser.add_argument("--out", default=None, help="where --full writes the scenes")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be at least 1")

    from dpgs_ti import arch

    with contextlib.redirect_stdout(sys.stderr):  # ti.init prints "[Taichi] Starting on arch=..."
        settings = arch.init(arch=args.arch)
    from dpgs_ti.config import NORMAL_DEGRADE_LEVELS, SyntheticGroundTruthConfig
    from scenes.synthetic import SCENES, make_scene
    from scenes.synthetic.catalogue import build_geometry
    from scenes.synthetic.degrade import degrade_normals
    from scenes.synthetic.groundtruth import count_views_seeing, observed_voxels, sample_surface_grid
    from scenes.synthetic.rig import dtu_cameras
    from scenes.synthetic.views import render_views
    from scenes.synthetic.write_dtu import bounding_sphere

    truth = SyntheticGroundTruthConfig()
    geometry = build_geometry(args.scene)
    centre, _ = bounding_sphere(geometry.vertices)
    cameras = dtu_cameras(centre, args.width, args.height, np.random.default_rng(0))
    rng = np.random.default_rng(0)
    state = {}

    def render():
        state["views"] = render_views(geometry, cameras, rng)

    def degrade():
        r = state["views"].renders[22]
        for level in NORMAL_DEGRADE_LEVELS.values():
            degrade_normals(r.normal, r.depth, cameras[22].pixel_rays(), level, rng)

    def sample():
        state["points"] = sample_surface_grid(geometry.vertices, geometry.faces, truth.point_spacing_mm)[0]

    def visibility():
        views = state["views"]
        state["seen"] = count_views_seeing(state["points"], views.camera_rows, views.depth_stack(),
                                           truth.visibility_tolerance_px) > 0

    def obsmask():
        views = state["views"]
        observed_voxels(state["points"][state["seen"]], views.camera_rows, views.depth_stack(),
                        truth.obsmask_res_mm, truth.obsmask_margin_mm, truth.visibility_tolerance_px)

    stages = {}
    for name, fn in [("render_views", render), ("degrade_normals", degrade), ("sample_gt", sample),
                     ("visibility", visibility), ("obsmask", obsmask)]:
        stages[name] = timed(fn, args.runs)
    result = {"arch": settings.arch, "dtype": settings.dtype, "scene": args.scene, "width": args.width,
              "height": args.height, "views": len(cameras), "faces": int(len(geometry.faces)),
              "gt_points": int(len(state["points"])), "seen_gt_points": int(state["seen"].sum()),
              "stages": stages}
    if args.full:
        out = args.out or tempfile.mkdtemp(prefix="dpgs_synthetic_")
        scenes = {}
        for name in SCENES:
            t0 = time.perf_counter()
            folder = make_scene(name, out, args.width, args.height)
            scenes[name] = {"total_s": time.perf_counter() - t0,
                            "steps_s": json.loads((folder / "scene.json").read_text())["timing_s"]}
        result["scenes"] = scenes
        result["out"] = out

    if args.json:
        print(json.dumps(result))
        return
    print(f"{args.scene}: {len(cameras)} views {args.width}x{args.height}, {result['faces']} faces, "
          f"arch={settings.arch} {settings.dtype}")
    print(f"{'stage':<18}{'median s':>10}{'compile s':>11}")
    for name, s in stages.items():
        print(f"{name:<18}{s['median_s']:>10.3f}{s['compile_s']:>11.2f}")
    if args.full:
        print(f"\n{'scene':<18}{'total s':>9}  steps")
        for name, s in result["scenes"].items():
            steps = ", ".join(f"{k} {v:.1f}" for k, v in s["steps_s"].items() if k != "total")
            print(f"{name:<18}{s['total_s']:>9.1f}  {steps}")


if __name__ == "__main__":
    main()
