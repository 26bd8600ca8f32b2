"""On the synthetic generator's output: pycolmap known-pose init on a DTU-format scene (issue 3: at
least a few hundred points, median distance to the ground-truth surface below 2 pixel footprints),
the DTU loader (views 22, 25, 28, normal priors, GT depth) and the COLMAP loader on the 360-degree
TNT-style scene."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from dpgs_ti.testing.init_quality import relative_depth_errors, surface_distances
from scenes import load_scene
from scenes.init_points import colmap_points
from scenes.synthetic import make_scene

WIDTH, HEIGHT = 400, 300  # 320x240 gives ~300 points, too close to the "few hundred" bar


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return make_scene("textured_object", tmp_path_factory.mktemp("synthetic"), width=WIDTH, height=HEIGHT, seed=0)


@pytest.fixture(scope="module")
def small_overlap(folder):
    return load_scene(folder, views=[22, 25, 28], normals="normal")


def test_loader_reads_the_generated_scene(folder, small_overlap):
    scene = small_overlap
    stl = np.asarray(trimesh.load(folder / "Points" / "stl" / f"stl{scene.scan:03d}_total.ply").vertices)
    assert scene.scan is not None and scene.meta["scan_from"].endswith("scene.json")
    assert [v.index for v in scene.views] == [22, 25, 28]
    # the generator stores GT normals and priors facing the camera: nothing had to be turned round
    assert all(f["normal_gt_flipped"] == 0 and f["normal_prior_flipped"] == 0 for f in scene.meta["per_view"])
    for view in scene.views:
        assert (view.camera.width, view.camera.height) == (WIDTH, HEIGHT)
        assert view.mask.any() and view.depth_gt.max() > 0
        np.testing.assert_allclose(np.linalg.norm(view.normal_prior, axis=2), 1.0, atol=1e-5)
        known = view.depth_gt > 0
        assert view.camera.near < view.depth_gt[known].min() and view.camera.far > view.depth_gt.max()
        # the GT depth back-projects onto the GT surface samples: the cameras were decoded correctly
        X = view.camera.backproject(view.depth_gt)[known][::7]
        footprint = np.linalg.norm(view.camera.center - scene.unit_center) / view.camera.fx
        assert np.median(surface_distances(X, stl)) < 0.3 * footprint


def test_colmap_init_on_three_small_overlap_views(folder, small_overlap):
    scene = small_overlap
    pts = colmap_points(scene)
    assert len(pts) >= 250, pts.stats
    stl = np.asarray(trimesh.load(folder / "Points" / "stl" / f"stl{scene.scan:03d}_total.ply").vertices)
    footprint = np.mean([np.linalg.norm(c.center - scene.unit_center) / c.fx for c in scene.cameras])
    distance = surface_distances(pts.xyz, stl) / footprint
    assert np.median(distance) < 2.0
    # the same points against the GT depth maps (an independent route to the surface)
    rel = relative_depth_errors(pts.xyz, scene.views[0])
    assert len(rel) > 0.8 * len(pts) and np.median(rel) < 0.005


def test_colmap_loader_reads_the_360_scene_and_its_gt(tmp_path):
    folder = make_scene("statue_360", tmp_path, width=160, height=120, seed=0)
    info = json.loads((folder / "scene.json").read_text())
    scene = load_scene(folder, n_views=5, normals="normal")
    assert scene.kind == "colmap" and len(scene.views) == 5
    assert scene.meta["registered_images"] == info["num_views"]
    assert scene.meta["views"] == [round(k * (info["num_views"] - 1) / 4) for k in range(5)]
    gt_from_colmap = np.loadtxt(folder / f"{info['tnt_name']}_trans.txt")
    gt = np.asarray(trimesh.load(folder / f"{info['tnt_name']}.ply").vertices)
    scale = np.cbrt(np.linalg.det(gt_from_colmap[:3, :3]))
    for view in scene.views:
        assert view.normal_prior is not None and view.depth_gt is not None
        known = view.depth_gt > 0
        X = view.camera.backproject(view.depth_gt)[known][::5]
        X_gt = X @ gt_from_colmap[:3, :3].T + gt_from_colmap[:3, 3]
        footprint = scale * np.median(view.depth_gt[known]) / view.camera.fx  # metres per pixel
        assert np.median(surface_distances(X_gt, gt)) < 0.3 * footprint
