"""Evaluate a mesh: DTU Chamfer distance (official procedure) or Tanks and Temples F-score.

    python tools/eval_scene.py --mesh MESH --dtu-gt DIR --scan N [--data SCENE] [--views 22,25,28]
        [--protocol none|fatesgs|sparserecon] [--vis-dir DIR] [--json]
    python tools/eval_scene.py --mesh MESH --tnt-gt DIR [--tnt-scene NAME] [--tau METRES]
        [--tnt-log PRED.log] [--no-align] [--json]

DTU: MESH is in world millimetres (as run_scene writes it); DIR is laid out like the official
SampleSet (Points/stl/stl{N:03}_total.ply, ObsMask/ObsMask{N}_10.mat, ObsMask/Plane{N}.mat);
--data is the scene folder (DTU/IDR layout) whose --views give the cameras and masks of the culling
protocol (default fatesgs: 2DGS/FatesGS masks dilated by disk(24)). --vis-dir writes error-coloured
point clouds and a histogram.
Before the DTU evaluation the mesh's bounding box is compared with the ground truth's (a mesh in
metres instead of millimetres, or in another frame, would otherwise run for many minutes and fill the
memory): it is refused when the boxes overlap by less than BOX_MIN_OVERLAP of the smaller box or their
diagonals differ by more than BOX_MAX_SIZE_FACTOR (--no-box-check skips this). A NaN result (no mesh
point within max_dist of the ground truth) is an error, never a number.
TNT: DIR holds <S>.ply, <S>.json (crop), <S>_trans.txt and <S>_COLMAP_SfM.log; MESH is in the COLMAP
frame of --tnt-log (default: the GT COLMAP log itself, i.e. reconstructions from the given poses).
The scene name S is DIR/scene.json's "tnt_name", else DIR's folder name (--tnt-scene overrides it);
tau is --tau, else the official table's value for S, else DIR/scene.json's "tau".
"""

import argparse
import math

import numpy as np

from dpgs_ti.config import CullConfig
from dpgs_ti.evaluation import culling
from dpgs_ti.evaluation.dtu import metrics_json
from scenes.cli import parse_views


def load_mesh(path):
    import trimesh

    from dpgs_ti.io.ply import load_ply

    try:
        mesh = load_ply(path)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(f"error: --mesh {err}") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise SystemExit(f"--mesh: {path} is not a single triangle mesh (trimesh read a {type(mesh).__name__})")
    return mesh


# -- input checks: a mesh that cannot be compared with the ground truth, and results that are not numbers --
BOX_MIN_OVERLAP = 0.1  # the boxes' intersection must fill >= 10 % of the smaller box (our choice)
BOX_MAX_SIZE_FACTOR = 10.0  # box diagonals may differ by up to 10x: a partial or a floater-ridden mesh
#                             passes, a unit slip (x1000 mm <-> m) does not (our choice)


def box_mismatch(mesh_points, gt_points, min_overlap: float = BOX_MIN_OVERLAP,
                 max_size_factor: float = BOX_MAX_SIZE_FACTOR) -> str | None:
    """Why the axis-aligned boxes of mesh_points (N, 3) and gt_points (M, 3) cannot hold the same
    object (their intersection fills less than ``min_overlap`` of the smaller box's volume, or their
    diagonals differ by more than ``max_size_factor``), with both boxes; None when they can. Each
    box is padded to at least 1 % of its diagonal per axis, so that a flat mesh has a volume."""
    boxes = []
    for points in (mesh_points, gt_points):
        lo, hi = np.min(points, axis=0), np.max(points, axis=0)
        pad = np.maximum(0.01 * np.linalg.norm(hi - lo) - (hi - lo), 0) / 2
        boxes.append((lo - pad, hi + pad))
    (mesh_lo, mesh_hi), (gt_lo, gt_hi) = boxes
    shown = (f"mesh box {np.round(mesh_lo, 3).tolist()} .. {np.round(mesh_hi, 3).tolist()}, ground truth box "
             f"{np.round(gt_lo, 3).tolist()} .. {np.round(gt_hi, 3).tolist()}")
    sizes = [float(np.linalg.norm(hi - lo)) for lo, hi in boxes]
    factor = max(sizes) / max(min(sizes), 1e-300)
    if factor > max_size_factor:
        return f"the boxes differ in size by a factor {factor:.3g} (> {max_size_factor:g}; wrong units?): {shown}"
    intersection = np.prod(np.clip(np.minimum(mesh_hi, gt_hi) - np.maximum(mesh_lo, gt_lo), 0, None))
    overlap = intersection / min(np.prod(hi - lo) for lo, hi in boxes)
    if overlap < min_overlap:
        return (f"the boxes overlap by {overlap:.3g} of the smaller one (< {min_overlap:g}; another frame?): "
                f"{shown}")
    return None


def check_numbers(metrics: dict, mesh_path: str):
    """SystemExit naming the result that is NaN or infinite (JSON and the report hold numbers only)."""
    bad = [k for k, v in metrics.items() if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        used = {k: metrics[k] for k in ("n_accuracy_used", "n_completeness_used") if k in metrics}
        raise SystemExit(f"error: {mesh_path}: {', '.join(f'{k} is {metrics[k]}' for k in bad)} -- no mesh sample "
                         f"lies within the evaluation distance of the ground truth ({used}); is the mesh in the "
                         f"ground truth's frame and units?")


def run_dtu(args, mesh) -> dict:
    from dpgs_ti.evaluation.dtu import evaluate_dtu, load_ground_truth

    cameras = masks = None
    if args.data is not None:
        from scenes.dtu import load_dtu

        scene = load_dtu(args.data, views=args.views)
        cameras, masks = scene.cameras, [v.mask for v in scene.views]
    elif args.protocol != "none":
        raise SystemExit(f"--protocol {args.protocol} needs --data SCENE (the input views' cameras and masks)")
    try:
        gt = load_ground_truth(args.dtu_gt, args.scan)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(f"error: {err}") from None
    mismatch = None if args.no_box_check else box_mismatch(np.asarray(mesh.vertices), gt.points)
    if mismatch:
        raise SystemExit(f"error: {args.mesh} does not fit the ground truth of scan {args.scan}: {mismatch} "
                         f"(--no-box-check evaluates it anyway)")
    return evaluate_dtu(mesh, args.dtu_gt, args.scan, cull=args.protocol, cameras=cameras, masks=masks,
                        vis_dir=args.vis_dir, gt=gt)


def run_tnt(args, mesh) -> dict:
    """The F-score of run_scene's own TNT evaluation (evaluation.tnt.evaluate_tnt_mesh), so that a
    re-evaluation of a run's mesh.ply gives the metrics.json numbers."""
    from dpgs_ti.evaluation.tnt import evaluate_tnt_mesh, find_tnt_ground_truth, read_trajectory_log

    try:
        source = find_tnt_ground_truth(args.tnt_gt, gt_dir=args.tnt_gt, scene=args.tnt_scene, tau=args.tau)
        pred_log = None if args.tnt_log is None else read_trajectory_log(args.tnt_log)
    except (FileNotFoundError, ValueError) as err:
        raise SystemExit(f"error: {err}") from None
    return evaluate_tnt_mesh(mesh, source, trajectory_pred=pred_log, align_to_gt=not args.no_align)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mesh", required=True, help="mesh PLY (DTU: world mm; TNT: COLMAP frame)")
    parser.add_argument("--dtu-gt", default=None, help="SampleSet-layout folder")
    parser.add_argument("--scan", type=int, default=None, help="DTU scan number")
    parser.add_argument("--data", default=None, help="scene folder giving the input views' cameras and masks")
    parser.add_argument("--views", type=parse_views, default="22,25,28",
                        help="input views for culling (default 22,25,28)")
    parser.add_argument("--protocol", default=CullConfig.default_protocol, choices=sorted(culling.PROTOCOLS),
                        help=f"culling protocol (default {CullConfig.default_protocol})")
    parser.add_argument("--vis-dir", default=None, help="write error-coloured clouds and a histogram here")
    parser.add_argument("--tnt-gt", default=None, help="Tanks and Temples evaluation folder")
    parser.add_argument("--tnt-scene", default=None,
                        help="Tanks and Temples scene name, the stem of its files (default: DIR/scene.json's "
                             "tnt_name, else DIR's name)")
    parser.add_argument("--tau", type=float, default=None,
                        help="TNT threshold in metres (default: the official table, else DIR/scene.json's tau)")
    parser.add_argument("--tnt-log", default=None, help="trajectory of the reconstruction (.log)")
    parser.add_argument("--no-align", action="store_true", help="TNT: score without the alignment")
    parser.add_argument("--arch", default=None, help="auto | cpu | cuda | vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    parser.add_argument("--no-box-check", action="store_true",
                        help=f"DTU: evaluate even when the mesh's bounding box and the ground truth's overlap by "
                             f"less than {BOX_MIN_OVERLAP:g} or differ in size by more than {BOX_MAX_SIZE_FACTOR:g}x")
    args = parser.parse_args(argv)
    if (args.dtu_gt is None) == (args.tnt_gt is None):
        raise SystemExit("give exactly one of --dtu-gt DIR (with --scan) or --tnt-gt DIR")
    if args.dtu_gt is not None and args.scan is None:
        raise SystemExit("--dtu-gt needs --scan N")

    from dpgs_ti import arch

    arch.init(arch=args.arch)
    mesh = load_mesh(args.mesh)
    metrics = run_dtu(args, mesh) if args.dtu_gt is not None else run_tnt(args, mesh)
    check_numbers(metrics, args.mesh)
    if args.json:
        print(metrics_json(metrics))
    elif args.dtu_gt is not None:
        print(f"DTU scan {metrics['scan']} ({metrics['protocol']} culling): accuracy {metrics['accuracy']:.4f} mm, "
              f"completeness {metrics['completeness']:.4f} mm, overall {metrics['overall']:.4f} mm")
        print(f"points: {metrics['n_sampled']} sampled, {metrics['n_thinned']} thinned, {metrics['n_in_obs']} in the "
              f"ObsMask; GT {metrics['n_gt']} ({metrics['n_gt_above']} above the plane); {metrics['seconds']:.1f} s")
    else:
        from dpgs_ti.evaluation.tnt import summary_line

        print(summary_line(metrics))


if __name__ == "__main__":
    main()
