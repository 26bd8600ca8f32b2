"""Mesh finished runs again from their final Gaussians with other TSDF settings, and re-evaluate.

    python tools/remesh_run.py out/run --set keep_components=0 --set min_component_faces=500
    python tools/remesh_run.py out/bench/runs/*/*/seed* --set keep_components=0

Each RUN is a run_scene output folder (config.json, metrics.json, checkpoint.npz). Its mesh.ply and
metrics.json are replaced (atomically); metrics.json "remeshed" keeps the mesh and evaluation as
trained. Runs of one image size share the Taichi fields, so many runs cost one compile.
"""

import argparse
import sys
import time

from dpgs_ti.run_command import parse_setting


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run_scene output folders")
    p.add_argument("--set", type=parse_setting, action="append", default=[], metavar="KEY=VALUE",
                   help="a TSDFConfig setting (dpgs_ti/config/tsdf.py), e.g. keep_components=0 (repeatable)")
    p.add_argument("--dtu-gt", help="DTU SampleSet folder, if not the scene's own")
    p.add_argument("--arch", default=None, help="auto|cpu|cuda|vulkan (default: DPGS_ARCH or auto)")
    args = p.parse_args(argv)
    if not args.set:
        p.error("nothing to change: give at least one --set KEY=VALUE")

    from dpgs_ti import arch
    from dpgs_ti.remesh import remesh_run

    arch.init(arch=args.arch)
    changes = dict(args.set)
    cache, failed = {}, 0
    for run in args.runs:
        start = time.perf_counter()
        try:
            metrics = remesh_run(run, changes, dtu_gt=args.dtu_gt, cache=cache)
        except (FileNotFoundError, ValueError) as err:
            print(f"{run}: error: {err}", file=sys.stderr)
            failed += 1
            continue
        print(f"{run}: {summary(metrics)} [{time.perf_counter() - start:.1f} s]")
    return 1 if failed else 0


def summary(metrics: dict) -> str:
    """The new mesh's faces and figures (before -> after when the run had an evaluation; none
    without ground truth)."""
    before = metrics["remeshed"]["previous"]["evaluation"]  # None: the run had no evaluation
    after = metrics["evaluation"]  # None: no ground truth for this scene
    was = "" if before is None else f"{before['overall']:.3f} -> "
    figures = "" if after is None else (f": overall {was}{after['overall']:.3f} mm "
                                        f"(accuracy {after['accuracy']:.3f}, completeness {after['completeness']:.3f})")
    return f"{metrics['mesh']['faces']} faces{figures}"


if __name__ == "__main__":
    sys.exit(main())
