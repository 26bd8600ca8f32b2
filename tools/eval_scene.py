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
TNT: DIR holds <S>.ply, <S>.json (crop), <S>_trans.txt and <S>_COLMAP_SfM.log; MESH is in the COLMAP
frame of --tnt-log (default: the GT COLMAP log itself, i.e. reconstructions from the given poses).
The scene name S is DIR/scene.json's "tnt_name", else DIR's folder name (--tnt-scene overrides it);
tau is --tau, else the official table's value for S, else DIR/scene.json's "tau".
"""

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from dpgs_ti.config import CullConfig  # noqa: E402
from dpgs_ti.evaluation import culling  # noqa: E402
from dpgs_ti.evaluation.dtu import metrics_json  # noqa: E402


def parse_views(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"--views must be comma-separated integers, got {text!r}") from None


def load_mesh(path):
    import trimesh

    if not os.path.isfile(path):
        raise SystemExit(f"--mesh: no such file {path}")
    mesh = trimesh.load(path, process=False)
    if not isinstance(mesh, trimesh.Trimesh):
        raise SystemExit(f"--mesh: {path} is not a single triangle mesh (trimesh read a {type(mesh).__name__})")
    return mesh


def run_dtu(args, mesh) -> dict:
    from dpgs_ti.evaluation.dtu import evaluate_dtu

    cameras = masks = None
    if args.data is not None:
        from scenes.dtu import load_dtu

        scene = load_dtu(args.data, views=parse_views(args.views))
        cameras, masks = scene.cameras, [v.mask for v in scene.views]
    elif args.protocol != "none":
        raise SystemExit(f"--protocol {args.protocol} needs --data SCENE (the input views' cameras and masks)")
    return evaluate_dtu(mesh, args.dtu_gt, args.scan, cull=args.protocol, cameras=cameras, masks=masks,
                        vis_dir=args.vis_dir)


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


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mesh", required=True, help="mesh PLY (DTU: world mm; TNT: COLMAP frame)")
    parser.add_argument("--dtu-gt", default=None, help="SampleSet-layout folder")
    parser.add_argument("--scan", type=int, default=None, help="DTU scan number")
    parser.add_argument("--data", default=None, help="scene folder giving the input views' cameras and masks")
    parser.add_argument("--views", default="22,25,28", help="input views for culling (default 22,25,28)")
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
    args = parser.parse_args()
    if (args.dtu_gt is None) == (args.tnt_gt is None):
        raise SystemExit("give exactly one of --dtu-gt DIR (with --scan) or --tnt-gt DIR")
    if args.dtu_gt is not None and args.scan is None:
        raise SystemExit("--dtu-gt needs --scan N")

    from dpgs_ti import arch

    arch.init(arch=args.arch)
    mesh = load_mesh(args.mesh)
    metrics = run_dtu(args, mesh) if args.dtu_gt is not None else run_tnt(args, mesh)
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
