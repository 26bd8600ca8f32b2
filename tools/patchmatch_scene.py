"""PatchMatch multi-view stereo of a scene: a fused dense cloud and per-view normal priors.

    python tools/patchmatch_scene.py SCENE [--views 22,25,28 | --n-views N] [--downscale F]
        [--out DIR] [--iterations N] [--arch cpu|cuda|...] [--json]

SCENE is a DTU/IDR-layout folder, a COLMAP model folder, or the word ``motorcycle``. Writes
``DIR/fused.ply`` (x y z, normals, colours; the scene's world frame) and
``DIR/normal_patchmatch/<image>.npy`` ((H, W, 4): camera-frame normal facing the camera and a
confidence; read them with ``--normals DIR/normal_patchmatch``), and prints a summary.
"""

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from dpgs_ti import arch  # noqa: E402
from dpgs_ti.config import PatchMatchConfig  # noqa: E402
from scenes.cli import add_scene_arguments, scene_from_arguments  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scene_arguments(parser)
    parser.add_argument("--out", default="patchmatch", help="output folder (default ./patchmatch)")
    parser.add_argument("--iterations", type=int, default=PatchMatchConfig.iterations, help="PatchMatch sweeps")
    parser.add_argument("--arch", default=None, help="auto | cpu | cuda | vulkan (default: DPGS_ARCH or auto)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    args = parser.parse_args()
    settings = arch.init(arch=args.arch, dtype="f32")
    from dpgs_ti.mvs.fusion import dense_reconstruction

    scene = scene_from_arguments(args)
    start = time.perf_counter()
    result = dense_reconstruction(scene, args.out, patchmatch_cfg=PatchMatchConfig(iterations=args.iterations))
    record = {"scene": str(scene.source or args.scene), "views": [v.name for v in scene.views],
              "arch": settings.arch, "seconds": round(time.perf_counter() - start, 2), "ply": str(result["ply"]),
              "normal_folder": str(result["normal_folder"]), **result["stats"]}
    if args.json:
        print(json.dumps(record))
        return
    for key, value in record.items():
        print(f"{key}: {value}")


if __name__ == "__main__":
    main()
