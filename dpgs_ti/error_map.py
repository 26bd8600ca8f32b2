"""The error map of a finished DTU run: its mesh re-evaluated exactly as run_scene did it, drawn from
above. Every run's report.html shows it (pipeline), and the benchmark report shows the full
method's best and worst scene (benchmark.report)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dpgs_ti.run_folder import RunFolder

MAX_MAP_POINTS = 150_000  # points drawn per error-map panel (a seeded random subset beyond that)


def error_map(run_folder: Path, path: Path, title: str | None = None, metrics: dict | None = None) -> dict:
    """Re-evaluate a finished run's mesh.ply exactly as run_scene did (its views, training
    resolution, culling protocol and evaluation settings) and draw a top-down map: evaluated mesh
    samples coloured by their distance to the ground truth, ground-truth points by their distance to
    the samples. title: the figure's first words (default: the run folder's last three parts).
    metrics: the run's metrics (default: its metrics.json; run_scene passes them before writing it).
    Returns the recomputed {"accuracy", "completeness", "overall"} (mm)."""
    import trimesh

    from dpgs_ti.evaluation.dtu import load_ground_truth
    from dpgs_ti.pipeline import evaluate_mesh, load_training_views

    run = RunFolder(run_folder)
    if metrics is None:
        metrics = json.loads(run.metrics.read_text())
    ev = metrics.get("evaluation")
    if not ev:
        raise ValueError(f"{run.path}: the run has no DTU evaluation to map")
    run_config = run.read_config()
    cfg = run_config.train
    folder = Path(metrics["scene"])
    scene, _, _ = load_training_views(folder, metrics["views"], None, run_config, normals=None)
    eval_cfg = cfg.dtu_eval
    gt = load_ground_truth(folder, ev["scan"], eval_cfg)
    mesh = trimesh.load(run.mesh, process=False)
    result = evaluate_mesh(mesh, scene, (folder, ev["scan"]), cfg, gt=gt, details=True)
    panels = [("accuracy: mesh samples -> GT", result["_points"][result["_in_obs_index"]], result["_dist_d2s"]),
              ("completeness: GT -> mesh samples", gt.points[result["_above"]], result["_dist_s2d"])]
    if title is None:
        title = f"{run.path.parent.parent.name} / {run.path.parent.name} / {run.path.name}"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5), sharex=True, sharey=True)
    rng = np.random.default_rng(0)
    for ax, (panel, points, dist) in zip(axes, panels):
        if len(points) > MAX_MAP_POINTS:
            pick = rng.choice(len(points), MAX_MAP_POINTS, replace=False)
            points, dist = points[pick], dist[pick]
        order = np.argsort(points[:, 2])  # higher points drawn last: a view from above
        shown = ax.scatter(points[order, 0], points[order, 1], c=np.clip(dist[order], 0, eval_cfg.visualize_threshold),
                           s=0.5, cmap="inferno", vmin=0, vmax=eval_cfg.visualize_threshold)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(panel)
    fig.colorbar(shown, ax=axes, label=f"distance (mm, clipped at {eval_cfg.visualize_threshold:g})")
    fig.suptitle(f"{title}: accuracy "
                 f"{result['accuracy']:.3f}, completeness {result['completeness']:.3f}, overall "
                 f"{result['overall']:.3f} mm ({ev['protocol']} culling)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return {k: result[k] for k in ("accuracy", "completeness", "overall")}
