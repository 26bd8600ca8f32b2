"""Load a scene and write its initial point cloud as a PLY (world units).

    python tools/init_points.py SCENE [--views 22,25,28 | --n-views N] [--downscale F]
        [--init auto|colmap|random|PATH.ply] [--out points.ply] [--work-dir DIR] [--json] [--verbose]

SCENE is a DTU/IDR-layout folder, a COLMAP model folder, or the word ``motorcycle`` (the real
Middlebury pair bundled with scikit-image). The summary says which initialisation was used and, under
``--init auto``, why it fell back to random points if it did.
"""

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402
import pycolmap  # noqa: E402

from scenes.cli import add_scene_arguments, scene_from_arguments  # noqa: E402
from scenes.init_points import initial_points, write_ply  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scene_arguments(parser)
    parser.add_argument("--init", default="auto", help="auto | colmap | random | a .ply file (default auto)")
    parser.add_argument("--out", default="points.ply", help="output PLY (world units)")
    parser.add_argument("--work-dir", default=None, help="keep COLMAP's images, database and model here")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    parser.add_argument("--verbose", action="store_true", help="show COLMAP's log")
    args = parser.parse_args()
    if not args.verbose:
        pycolmap.logging.minloglevel = 1  # warnings and errors only
    scene = scene_from_arguments(args)
    points = initial_points(scene, args.init, work_dir=args.work_dir)
    write_ply(args.out, points)
    record = {"scene": str(scene.source or args.scene), "kind": scene.kind, "views": [v.name for v in scene.views],
              "size": [scene.views[0].camera.width, scene.views[0].camera.height],
              "requested": points.requested, "method": points.method, "fallback_reason": points.fallback_reason,
              "points": len(points), "out": args.out,
              "stats": {k: v for k, v in points.stats.items() if not isinstance(v, np.ndarray)}}
    if args.json:
        print(json.dumps(record))
        return
    print(f"scene   {record['scene']} ({scene.kind}, {len(scene.views)} views {record['size'][0]}x{record['size'][1]})")
    print(f"init    {points.method} (asked: {points.requested})"
          + (f"  FALLBACK: {points.fallback_reason}" if points.fallback_reason else ""))
    print(f"points  {len(points)} -> {args.out}")
    for key, value in record["stats"].items():
        print(f"  {key:28s} {value}")


if __name__ == "__main__":
    main()
