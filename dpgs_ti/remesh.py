"""Mesh a finished run again from its final Gaussians with other TSDF settings, and evaluate again.

The run folder (``run_scene``'s output) holds everything needed: ``config.json`` (the resolved
training config), ``metrics.json`` (scene folder and views) and ``checkpoint.npz`` (the final
Gaussians). The depths are rendered exactly as ``run_scene`` rendered them, so with the run's own
TSDF settings the mesh and its Chamfer distance come out as ``metrics.json`` has them; the point is
to change the extraction (e.g. the component filter) without training again.
"""

import json
import os
from dataclasses import dataclass
from pathlib import Path

from dpgs_ti.config import as_dict, override
from dpgs_ti.io.checkpoint import load_checkpoint
from dpgs_ti.pipeline import evaluate_mesh, extract_mesh, find_dtu_ground_truth, load_run_scene
from dpgs_ti.render import Renderer
from dpgs_ti.resolution import apply_pixel_rule
from dpgs_ti.run_folder import RunFolder
from fields.gaussians import GaussianStore


@dataclass
class _Rendering:
    """A Gaussian store and a renderer of one image size, reused across runs of that size (new
    fields would make Taichi compile every kernel again)."""

    store: object
    renderer: object


def _write_atomically(path: Path, write):
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def remesh_run(out_dir, tsdf_changes: dict, dtu_gt=None, cache: dict | None = None) -> dict:
    """Re-extract ``out_dir``/mesh.ply from ``out_dir``/checkpoint.npz with the run's TSDF settings
    changed by ``tsdf_changes`` (TSDFConfig field -> value), re-evaluate it when the scene has DTU
    ground truth (``dtu_gt``: the SampleSet folder, if not the scene's own), and update metrics.json:
    "evaluation", "mesh" and config "tsdf" become the new ones, "remeshed" keeps the previous ones.
    ``cache`` (a dict the caller keeps) reuses the Taichi fields between runs of one image size.
    Under the resolution rule (pixel_rule "focal") the TSDF lengths given are read at the reference
    pixel footprint and scaled to the run's, as training read them (dpgs_ti.resolution).
    Returns the updated metrics. mesh.ply and metrics.json are replaced atomically."""
    run = RunFolder(out_dir)
    run.require(run.metrics, run.checkpoint)
    scene, metrics, run_config = load_run_scene(run, with_prior=False)
    trained = run_config.train
    cfg = override(trained, {"tsdf": tsdf_changes})
    folder = Path(metrics["scene"])
    cameras = scene.unit_cameras()
    height, width = max(c.height for c in cameras), max(c.width for c in cameras)

    cache = {} if cache is None else cache
    key = (height, width, trained.gaussians.sh_degree)
    if key not in cache:
        store = GaussianStore(trained.gaussians.initial_capacity, sh_degree=trained.gaussians.sh_degree)
        cache[key] = _Rendering(store, Renderer(height, width, slots=1, cfg=trained.raster, capacity=store.capacity))
    rendering = cache[key]
    load_checkpoint(run.checkpoint, rendering.store)

    def render_view(v):
        rendering.renderer.render(rendering.store, cameras[v], 0, sh_degree=rendering.store.sh_degree)
        return rendering.renderer.frames.to_numpy(0)

    mesh = extract_mesh(render_view, cameras, scene, cfg)
    gt = find_dtu_ground_truth(dtu_gt, scene, folder)
    evaluation = evaluate_mesh(mesh, scene, gt, cfg) if gt is not None else None

    # "previous" is always the mesh as trained: a second remesh keeps it, and "changes" are
    # relative to the run's config.json, which remeshing never rewrites
    previous = metrics.get("remeshed", {}).get("previous") or {
        "tsdf": metrics["config"]["tsdf"], "mesh": metrics.get("mesh"), "evaluation": metrics.get("evaluation")}
    metrics["remeshed"] = {"previous": previous, "changes": dict(tsdf_changes)}
    metrics["mesh"] = {"vertices": len(mesh.vertices), "faces": len(mesh.faces)}
    metrics["evaluation"] = evaluation
    metrics["config"]["tsdf"] = as_dict(apply_pixel_rule(cfg, cameras).tsdf)  # the lengths fused with
    _write_atomically(run.mesh, lambda p: mesh.export(p, file_type="ply"))
    _write_atomically(run.metrics, lambda p: p.write_text(json.dumps(metrics, indent=2, default=str)))
    return metrics
