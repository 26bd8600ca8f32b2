"""Mesh extraction and DTU evaluation benchmark.

    python tools/bench_mesh.py [--json] [--runs 5] [--arch cpu] [--width 800 --height 600]

(a) TSDF fusion of 3 views (22, 25, 28) of a synthetic DTU scene at 800x600 (ground-truth depth,
    masks and images, in the unit-sphere frame) and marching cubes at the PGSR DTU settings
    (voxel 0.002, sdf_trunc 0.008, depth_trunc 5.0); peak RSS of the process after these runs.
(b) One DTU evaluation (FatesGS culling, the default protocol) of the scene's ground-truth mesh,
    culled once and then subdivided to >= 500k vertices, against the scene's generated SampleSet ground truth.
Median of --runs runs after one warm-up run (which includes Taichi compilation, reported apart).
The synthetic scene is generated into a temporary folder and deleted afterwards.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

VIEWS = (22, 25, 28)
SCENE = "textured_object"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(fn, runs):
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, first, statistics.median(times), times


def subdivided_to(mesh, min_vertices):
    import trimesh

    while len(mesh.vertices) < min_vertices:
        v, f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces)
        mesh = trimesh.Trimesh(v, f, process=False)
    return mesh


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--arch", default=None, help="auto | cpu | cuda | vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--width", type=int, default=800)
    parser.add_argument("--height", type=int, default=600)
    parser.add_argument("--eval-vertices", type=int, default=500_000)
    args = parser.parse_args()

    from dpgs_ti import arch

    settings = arch.init(arch=args.arch)
    import trimesh

    from dpgs_ti.config import TSDFConfig
    from dpgs_ti.evaluation.culling import cull_fatesgs
    from dpgs_ti.evaluation.dtu import evaluate_dtu, load_ground_truth
    from dpgs_ti.mesh import fuse_tsdf, mesh_from_tsdf
    from scenes.dtu import load_dtu

    result = {"arch": settings.arch, "dtype": settings.dtype, "runs": args.runs, "cpu_count": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        # The generator runs in a child process so that its memory does not enter our peak RSS.
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv[1]); "
                        "from scenes.synthetic.write_dtu import write_dtu_scene; "
                        "write_dtu_scene(sys.argv[2], sys.argv[3], width=int(sys.argv[4]), height=int(sys.argv[5]), seed=0)",
                        ROOT, SCENE, tmp, str(args.width), str(args.height)], check=True)
        result["scene_generation_s"] = time.perf_counter() - t0
        folder = Path(tmp) / SCENE
        scan = json.loads((folder / "scene.json").read_text())["scan"]
        scene = load_dtu(folder, views=list(VIEWS))
        cams = scene.unit_cameras()
        depths = [v.depth_gt / scene.unit_scale for v in scene.views]
        colors = [v.image for v in scene.views]
        masks = [v.mask for v in scene.views]
        cfg = TSDFConfig()
        rss_before = peak_rss_mb()
        splits = []

        def fusion_and_extraction():
            t = time.perf_counter()
            volume = fuse_tsdf(depths, cams, colors=colors, masks=masks, cfg=cfg)
            t_fuse = time.perf_counter() - t
            mesh = mesh_from_tsdf(volume, cfg)
            splits.append((t_fuse, time.perf_counter() - t - t_fuse))
            return volume, mesh

        (volume, mesh), first, median, times = timed(fusion_and_extraction, args.runs)
        result["tsdf"] = {
            "views": len(cams), "width": args.width, "height": args.height, "voxel_size": cfg.voxel_size,
            "sdf_trunc": cfg.sdf_trunc, "depth_trunc": cfg.depth_trunc, "brick_size": cfg.brick_size,
            "bricks": int(len(volume.bricks)), "voxels": volume.n_voxels, "volume_mb": volume.nbytes / 2**20,
            "mesh_vertices": int(len(mesh.vertices)), "mesh_faces": int(len(mesh.faces)),
            "first_run_s": first, "median_s": median, "runs_s": times,
            "fusion_median_s": statistics.median(s[0] for s in splits[1:]),
            "extraction_median_s": statistics.median(s[1] for s in splits[1:]),
            "peak_rss_mb": peak_rss_mb(), "rss_before_mb": rss_before, "target_s": 15.0,
        }
        del volume

        gt = load_ground_truth(folder, scan)
        cams_mm = scene.cameras
        # Cull first, so that the evaluated mesh keeps its >= 500k vertices through the protocol.
        eval_mesh = subdivided_to(cull_fatesgs(trimesh.load(folder / "mesh_gt.ply", process=False), cams_mm, masks),
                                  args.eval_vertices)
        metrics, first, median, times = timed(
            lambda: evaluate_dtu(eval_mesh, folder, scan, cull="fatesgs", cameras=cams_mm, masks=masks, gt=gt),
            args.runs)
        result["dtu_eval"] = {
            "protocol": metrics["protocol"], "mesh_vertices": int(len(eval_mesh.vertices)),
            "mesh_faces": int(len(eval_mesh.faces)), "gt_points": metrics["n_gt"],
            "sampled_points": metrics["n_sampled"], "thinned_points": metrics["n_thinned"],
            "in_obs_points": metrics["n_in_obs"], "overall_mm": metrics["overall"], "first_run_s": first, "median_s": median, "runs_s": times,
            "target_s": 30.0, "peak_rss_mb": peak_rss_mb(),
        }
    if args.json:
        print(json.dumps(result))
        return
    t, e = result["tsdf"], result["dtu_eval"]
    print(f"arch {result['arch']} ({result['dtype']}), {result['cpu_count']} CPUs, median of {args.runs} runs")
    print(f"{'stage':<34}{'median s':>10}{'first s':>10}{'target s':>10}{'peak RSS MB':>13}")
    print(f"{'TSDF fuse + extract (3 views)':<34}{t['median_s']:>10.2f}{t['first_run_s']:>10.2f}{15.0:>10.1f}{t['peak_rss_mb']:>13.0f}")
    print(f"{'DTU evaluation (fatesgs)':<34}{e['median_s']:>10.2f}{e['first_run_s']:>10.2f}{30.0:>10.1f}{e['peak_rss_mb']:>13.0f}")
    print(f"TSDF: {t['width']}x{t['height']}, voxel {t['voxel_size']}, {t['bricks']} bricks = {t['voxels']} voxels "
          f"({t['volume_mb']:.0f} MB), fusion {t['fusion_median_s']:.2f} s + extraction {t['extraction_median_s']:.2f} s, "
          f"mesh {t['mesh_vertices']} vertices / {t['mesh_faces']} faces")
    print(f"DTU: mesh {e['mesh_vertices']} vertices / {e['mesh_faces']} faces, GT {e['gt_points']} points, "
          f"{e['sampled_points']} sampled -> {e['thinned_points']} thinned ({e['in_obs_points']} in ObsMask), "
          f"overall {e['overall_mm']:.4f} mm")


if __name__ == "__main__":
    main()
