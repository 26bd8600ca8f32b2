"""Write one synthetic benchmark scene (DTU/IDR layout with DTU SampleSet ground truth, or the
360-degree COLMAP + Tanks-and-Temples scene).

    python tools/make_scene.py NAME --out DIR [--width W --height H] [--seed S] [--arch cpu|cuda|auto]
    python tools/make_scene.py --list
"""

import argparse
import json
import os
import sys
import time

# Keep stdout to our own output (the --list names, the --json object): no Taichi banner.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")

from dpgs_ti import arch  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name", nargs="?", help="scene name (see --list)")
    parser.add_argument("--out", help="output folder; the scene is written to OUT/NAME")
    parser.add_argument("--width", type=int, default=800)
    parser.add_argument("--height", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--arch", default=None, help="Taichi backend (default: DPGS_ARCH or auto)")
    parser.add_argument("--list", action="store_true", help="print the scene names, one per line, name first")
    args = parser.parse_args(argv)

    from scenes.synthetic import SCENES, make_scene

    if args.list:
        for name, description in SCENES.items():
            print(f"{name}\t{description}")
        return 0
    if args.name is None or args.out is None:
        parser.error("give a scene NAME and --out DIR (or --list)")
    if args.name not in SCENES:
        parser.error(f"unknown scene {args.name!r}; known: {', '.join(SCENES)}")
    arch.init(arch=args.arch)
    start = time.perf_counter()
    folder = make_scene(args.name, args.out, width=args.width, height=args.height, seed=args.seed,
                        progress=lambda line: print(line, file=sys.stderr, flush=True))
    timing = json.loads((folder / "scene.json").read_text())["timing_s"]
    steps = ", ".join(f"{k} {v:.1f} s" for k, v in timing.items())
    print(f"wrote {folder} in {time.perf_counter() - start:.1f} s ({steps})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
