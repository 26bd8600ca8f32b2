"""Sanity figure of the depth confidence on real photographs: the Middlebury Motorcycle pair
bundled with scikit-image, with its ground-truth depth as the "rendered" depth.

The left view is the reference: depth = GT, normal and plane distance from the GT depth. The
right view's depth is the GT splatted into it. Confidence, anchors and 10 propagation iterations
(prior = GT normals) are computed for the GT depth and for the GT depth pushed back by
--shift-px pixels of disparity; statistics are printed, panels are written to --out.
"""

import argparse
import json

import numpy as np


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--arch", default=None, help="auto | cpu | cuda | vulkan (default: DPGS_ARCH or auto)")
    p.add_argument("--shift-px", type=float, default=2.0, help="disparity error of the perturbed depth, px")
    p.add_argument("--out", default=None, help="PNG of the panels (omit for statistics only)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    return p.parse_args()


def main():
    args = parse_args()
    from dpgs_ti import arch

    arch.init(arch=args.arch)
    stats, panels = motorcycle_confidence(args.shift_px)
    if args.json:
        print(json.dumps(stats))
    else:
        for name, value in stats.items():
            print(f"{name:<44}{value:.4f}" if isinstance(value, float) else f"{name:<44}{value}")
    if args.out:
        write_figure(panels, args.out, args.shift_px)


def motorcycle_confidence(shift_px):
    """Statistics (dict) and figure panels of the confidence for the GT depth and the shifted one."""
    from dpgs_ti.mvs import ConfidenceMap, DepthPropagation, ViewPriors
    from dpgs_ti.testing.analytic import fill_frame
    from dpgs_ti.testing.depth_maps import depth_normals, splat_depth
    from fields.frame import FrameBuffers
    from scenes.motorcycle import load_motorcycle

    scene = load_motorcycle()
    left, right = scene.views
    cam_l, cam_r = left.camera, right.camera
    gt = left.depth_gt.astype(np.float64)
    known = gt > 0
    normal = depth_normals(gt, cam_l)
    h, w = gt.shape
    frame = FrameBuffers(h, w, slots=2)
    priors = ViewPriors([left.image, right.image], [normal, np.zeros_like(normal)])
    conf = ConfidenceMap(h, w)
    prop = DepthPropagation(h, w)
    focal_baseline = cam_l.fx * np.linalg.norm(cam_r.center - cam_l.center)
    right_depth = splat_depth(gt, cam_l, cam_r)
    stats, panels = {"pixels_with_gt": int(known.sum())}, {"image": left.image}
    for label, depth in (("gt", gt), (f"shift{shift_px:g}px", np.where(known, focal_baseline / (
            focal_baseline / np.where(known, gt, 1.0) - shift_px), 0.0))):
        X = cam_l.pixel_rays() * depth[..., None]
        fill_frame(frame, 0, dict(depth=depth, normal=normal, dist=-np.einsum("hwk,hwk->hw", normal, X),
                                  alpha=(depth > 0).astype(np.float64)))
        fill_frame(frame, 1, dict(depth=right_depth, normal=np.zeros((h, w, 3)), dist=np.zeros((h, w)),
                                  alpha=(right_depth > 0).astype(np.float64)))
        c = conf.compute(frame, priors, cam_l, 0, [(cam_r, 1, 1)]).to_numpy()
        p = prop.run(frame, conf.mask, priors, cam_l, 0).to_numpy()
        grown = p["mask"] & ~c["mask"] & known
        rel = np.abs(p["depth"] - gt)[grown] / gt[grown]
        stats.update({f"{label}_mean_conf": float(c["conf"][known].mean()),
                      f"{label}_median_c_pho": float(np.median(c["c_pho"][known & (c["c_geo"] > 0)]))
                      if (known & (c["c_geo"] > 0)).any() else 0.0,
                      f"{label}_c_geo_positive_fraction": float((c["c_geo"][known] > 0).mean()),
                      f"{label}_anchor_fraction": float(c["mask"][known].mean()),
                      f"{label}_propagated_fraction": float(p["mask"][known].mean()),
                      f"{label}_grown_median_rel_error_vs_gt": float(np.median(rel)) if rel.size else 0.0})
        panels[label] = c
    return stats, panels


def write_figure(panels, path, shift_px):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [k for k in panels if k != "image"]
    fig, axes = plt.subplots(len(labels), 4, figsize=(16, 3.4 * len(labels)))
    for row, label in zip(axes, labels):
        c = panels[label]
        row[0].imshow(panels["image"])
        row[0].set_title(f"left image ({label} depth)")
        for ax, key in zip(row[1:], ("c_geo", "c_pho", "conf")):
            im = ax.imshow(c[key], vmin=0, vmax=1, cmap="viridis")
            ax.set_title(f"{key} ({label}); mask {c['mask'].mean():.2f}")
        fig.colorbar(im, ax=row[3], fraction=0.04)
        for ax in row:
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


if __name__ == "__main__":
    main()
