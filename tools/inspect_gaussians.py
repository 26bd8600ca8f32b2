"""Summarise a Gaussians file: a 3DGS-layout PLY (gaussians.ply) or a dpgs-ti checkpoint (.npz).

    python tools/inspect_gaussians.py PATH [--json]

Prints the count, SH degree, bounding box and opacity/scale quantiles (and, for a checkpoint, the
iteration and optimizer step).
"""

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", help="gaussians.ply or checkpoint .npz")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    if not os.path.isfile(args.path):
        parser.error(f"{args.path}: no such file")

    from dpgs_ti.io.ply import read_gaussians_ply, summarize

    if args.path.endswith(".npz"):
        from dpgs_ti import arch
        from dpgs_ti.io.checkpoint import load_checkpoint, read_meta
        from fields.gaussians import GaussianStore

        arch.init(arch="cpu")
        meta = read_meta(args.path)
        store = GaussianStore(capacity=max(meta["count"], 1), sh_degree=meta["sh_degree"])
        loaded = load_checkpoint(args.path, store)
        report = summarize(store.get_params())
        report.update(iteration=loaded["iteration"], optimizer=loaded["optimizer"])
    else:
        report = summarize(read_gaussians_ply(args.path))
    if args.json:
        print(json.dumps(report))
        return
    for key, value in report.items():
        print(f"{key:<24}{value}")


if __name__ == "__main__":
    main()
