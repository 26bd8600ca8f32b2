"""Initial point clouds: COLMAP known-pose triangulation (analytic plane, real Motorcycle pair),
random visual-hull points, user PLY, and the loud init="auto" fallback."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import skimage.data

from dpgs_ti.config import ColmapInitConfig, RandomInitConfig
from tests.plane_scene import DISC_RADIUS_MM, plane_cameras, value_noise, write_dtu
from scenes import load_scene
from scenes.init_points import (ColmapInitError, InitialPoints, colmap_points, initial_points, ply_points,
                                random_hull_points, thin_to_training_pixels, write_ply)
from scenes.motorcycle import load_motorcycle
from scenes.scene import Scene

W, H = 240, 180


@pytest.fixture(scope="module")
def plane(tmp_path_factory):
    """The textured plane z = 0 seen by 3 views 10 degrees apart, loaded through the DTU loader."""
    out = tmp_path_factory.mktemp("plane3")
    cams = plane_cameras(3, W, H, azimuth_step_deg=10.0)
    write_dtu(out, cams, with_gt=False)
    return load_scene(out)


@pytest.fixture(scope="module")
def plane_colmap(plane):
    return colmap_points(plane)


def footprint_mm(scene: Scene) -> float:
    """Pixel footprint at the mean camera distance (mm per pixel)."""
    cams = scene.cameras
    return float(np.mean([np.linalg.norm(c.center) / c.fx for c in cams]))


def test_colmap_points_lie_on_the_plane_with_its_colours(plane, plane_colmap):
    pts = plane_colmap
    assert pts.method == "colmap" and pts.fallback_reason is None
    assert len(pts) >= 500, pts.stats
    signed = pts.xyz[:, 2] / footprint_mm(plane)  # exact signed distance to the plane z = 0
    assert np.median(np.abs(signed)) < 1.0 and np.percentile(np.abs(signed), 90) < 3.0
    # no bias: handing COLMAP our pixel centres without its +0.5 offset moves the median by a footprint
    assert abs(np.median(signed)) < 0.2
    assert pts.stats["two_view_tracks"] > 0 and pts.stats["longer_tracks"] > 0
    assert pts.stats["mean_reprojection_error_px"] < 0.5
    # colours are the texture at the point (8-bit images, area blur of about a pixel)
    colour_error = np.abs(pts.rgb - value_noise(pts.xyz[:, :2])).max(axis=1)
    assert np.median(colour_error) < 0.06


def test_colmap_points_are_the_same_every_time(plane, plane_colmap):
    """The default run starts from this cloud: a second triangulation gives it again, to the bit."""
    again = colmap_points(plane)
    assert len(again) == len(plane_colmap)
    assert np.array_equal(again.xyz, plane_colmap.xyz) and np.array_equal(again.rgb, plane_colmap.rgb)


def test_two_view_tracks_matter_with_three_views(plane, plane_colmap):
    strict = colmap_points(plane, config=dataclasses.replace(ColmapInitConfig(), ignore_two_view_tracks=True))
    assert strict.stats["two_view_tracks"] == 0
    assert len(strict) < len(plane_colmap) - plane_colmap.stats["two_view_tracks"] // 2


def blank(scene: Scene) -> Scene:
    """The scene with textureless grey images: SIFT finds nothing."""
    views = [dataclasses.replace(v, image=np.full_like(v.image, 0.5)) for v in scene.views]
    return dataclasses.replace(scene, views=views)


def test_auto_falls_back_loudly_and_records_it(plane):
    scene = blank(plane)
    with pytest.raises(ColmapInitError, match="no points"):
        initial_points(scene, "colmap")
    with pytest.warns(RuntimeWarning, match="FALLING BACK to random"):
        pts = initial_points(scene, "auto", random_config=RandomInitConfig(num_points=500))
    assert pts.method == "random" and pts.requested == "auto"
    assert "COLMAP failed" in pts.fallback_reason and len(pts) == 500


def test_auto_uses_colmap_when_it_works(plane):
    pts = initial_points(plane, "auto")
    assert pts.method == "colmap" and pts.requested == "auto" and pts.fallback_reason is None


def disc_hull_reference(scene: Scene, xyz: np.ndarray) -> np.ndarray:
    """Analytic visual hull of the mask disc: the ray from each camera through the point meets the
    plane z = 0 inside the disc, and the point is in front of every camera and inside its image."""
    inside = np.ones(len(xyz), dtype=bool)
    for cam in scene.cameras:
        c = cam.center
        s = -c[2] / (xyz[:, 2] - c[2])
        hit = c[:2] + s[:, None] * (xyz[:, :2] - c[:2])
        uv, z = cam.project(xyz)
        inside &= (np.linalg.norm(hit, axis=1) < DISC_RADIUS_MM) & (z > 0)
        inside &= (uv[:, 0] > -0.5) & (uv[:, 0] < cam.width - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < cam.height - 0.5)
    return inside


def test_random_points_fill_the_visual_hull_of_the_masks(plane):
    cfg = RandomInitConfig(num_points=4000, seed=3)
    pts = random_hull_points(plane, cfg)
    assert pts.method == "random" and len(pts) == 4000 and pts.stats["masks"]
    assert np.all(np.linalg.norm(plane.to_unit(pts.xyz), axis=1) <= 1.0)
    # every point is in the analytic hull, up to the nearest-pixel rounding of the mask lookup
    fp = footprint_mm(plane)
    near_edge = np.zeros(len(pts), dtype=bool)
    for cam in plane.cameras:
        c = cam.center
        s = -c[2] / (pts.xyz[:, 2] - c[2])
        hit = c[:2] + s[:, None] * (pts.xyz[:, :2] - c[:2])
        near_edge |= np.abs(np.linalg.norm(hit, axis=1) - DISC_RADIUS_MM) < 3 * fp
    assert np.all(disc_hull_reference(plane, pts.xyz) | near_edge)
    # ... and it fills the hull: the acceptance rate matches the analytic hull's volume share
    rng = np.random.default_rng(11)
    d = rng.normal(size=(200_000, 3))
    unit = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.random((200_000, 1)) ** (1 / 3)
    expected = disc_hull_reference(plane, plane.to_world(unit)).mean()
    assert pts.stats["hull_fraction_of_unit_sphere"] == pytest.approx(expected, rel=0.05)
    again = random_hull_points(plane, cfg)
    np.testing.assert_array_equal(again.xyz, pts.xyz)


def test_random_points_report_an_empty_hull(plane):
    views = [dataclasses.replace(v, mask=np.zeros_like(v.mask)) for v in plane.views]
    with pytest.raises(ValueError, match="visual hull is \\(nearly\\) empty"):
        random_hull_points(dataclasses.replace(plane, views=views), RandomInitConfig(batch=1000, max_rounds=3))


def test_thinning_keeps_one_point_per_voxel_of_two_training_pixels(plane):
    """A lattice on the plane z = 0, 4 x 4 points per pixel footprint: the voxel edge is 2 pixels at the
    median z-depth over the views (from Camera.project), each occupied cell gives one point, the mean
    of its points, and a colour linear in x averages to the colour at that mean."""
    depths = np.concatenate([plane.views[k].camera.project(np.zeros((1, 3)))[1] for k in range(3)])
    step = float(np.median(depths)) / plane.views[0].camera.fx / 4.0
    grid = np.arange(-60, 61) * step
    x, y = np.meshgrid(grid, grid)
    xyz = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    rgb = np.repeat(((xyz[:, :1] - grid[0]) / (grid[-1] - grid[0])).astype(np.float32), 3, axis=1)
    thinned = thin_to_training_pixels(InitialPoints(xyz, rgb, "ply", "cloud.ply"), plane, 2.0)
    edge = thinned.stats["thinning"]["voxel_world"]
    fx_fy = [0.5 * (v.camera.fx + v.camera.fy) for v in plane.views]
    per_point = np.concatenate([v.camera.project(xyz)[1] / f for v, f in zip(plane.views, fx_fy)])
    assert edge == pytest.approx(2.0 * np.median(per_point), rel=1e-9)
    cells = {(int(a), int(b)) for a, b in np.floor((xyz[:, :2] - grid[0]) / edge)}
    assert len(thinned) == len(cells) and thinned.stats["thinning"]["points_before"] == len(xyz)
    assert 55 < len(xyz) / len(thinned) < 70  # 8 x 8 lattice points per cell of 2 x 2 pixels (edges partial)
    cell_of = np.floor((thinned.xyz[:, :2] - grid[0]) / edge)
    assert {(int(a), int(b)) for a, b in cell_of} == cells  # each mean lies in its own cell
    expected_rgb = (thinned.xyz[:, 0] - grid[0]) / (grid[-1] - grid[0])
    assert np.abs(thinned.rgb[:, 0] - expected_rgb).max() < 1e-5
    assert thin_to_training_pixels(thinned, plane, 0.0) is thinned


def test_ply_round_trip_and_init_choices(tmp_path, plane_colmap, plane):
    path = write_ply(tmp_path / "pts.ply", plane_colmap)
    back = initial_points(plane, str(path))
    assert back.method == "ply" and back.stats["colours"] == "from file"
    np.testing.assert_allclose(back.xyz, plane_colmap.xyz, rtol=1e-6, atol=1e-4)  # float32 in the file
    assert np.abs(back.rgb - plane_colmap.rgb).max() <= 0.5 / 255 + 1e-6
    with pytest.raises(FileNotFoundError, match="missing point cloud file .*none\\.ply"):
        ply_points(tmp_path / "none.ply")
    with pytest.raises(ValueError, match="init='sfm'"):
        initial_points(plane, "sfm")


# -- the real Motorcycle pair -----------------------------------------------------------------

@pytest.fixture(scope="module")
def motorcycle():
    return load_motorcycle()


def test_motorcycle_gt_depth_maps_left_pixels_onto_their_right_matches(motorcycle):
    left, right = motorcycle.views
    _, right_img, disparity = skimage.data.stereo_motorcycle()
    known = left.depth_gt > 0
    assert known.mean() == pytest.approx(np.isfinite(disparity).mean())
    X = left.camera.backproject(left.depth_gt)[known]
    uv, _ = right.camera.project(X)
    jj, ii = np.nonzero(known)
    # u_right = u_left - disparity (depth is stored in float32: ~1e-5 px)
    np.testing.assert_allclose(uv[:, 0], ii - disparity[known], atol=1e-4)
    np.testing.assert_allclose(uv[:, 1], jj, atol=1e-6)
    # photometric check on the real images: the GT match looks like the left pixel, a shifted one does not
    def sample(img, u, v):
        u0 = np.clip(np.floor(u).astype(int), 0, img.shape[1] - 2)
        a = (u - u0)[:, None]
        return img[v, u0] * (1 - a) + img[v, u0 + 1] * a
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= right.camera.width - 1)
    matched = sample(right.image, uv[inside, 0], jj[inside])
    shifted = sample(right.image, np.clip(uv[inside, 0] + 15, 0, right.camera.width - 1), jj[inside])
    ref = left.image[known][inside]
    good, bad = np.median(np.abs(matched - ref)), np.median(np.abs(shifted - ref))
    assert good < 0.05 and good < bad / 2


def test_motorcycle_colmap_points_agree_with_gt_depth(motorcycle):
    pts = colmap_points(motorcycle)
    assert len(pts) >= 1000 and pts.stats["verified_pairs"] == 1
    cam, gt = motorcycle.views[0].camera, motorcycle.views[0].depth_gt
    uv, z = cam.project(pts.xyz)
    i, j = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    ok = (i >= 0) & (i < cam.width) & (j >= 0) & (j < cam.height)
    d = gt[j[ok], i[ok]]
    rel = np.abs(z[ok][d > 0] - d[d > 0]) / d[d > 0]
    assert (d > 0).sum() >= 0.8 * len(pts)
    assert np.median(rel) < 0.01


def test_init_points_tool_writes_the_ply_and_says_what_it_used(tmp_path, plane):
    out = tmp_path / "random.ply"
    tool = Path(__file__).resolve().parents[1] / "tools" / "init_points.py"
    run = subprocess.run([sys.executable, str(tool), str(plane.source), "--views", "0,2", "--init", "random",
                          "--out", str(out), "--json"], capture_output=True, text=True, check=True)
    record = json.loads(run.stdout.strip().splitlines()[-1])
    assert record["method"] == "random" and record["views"] == ["000000", "000002"]
    assert len(ply_points(out)) == record["points"] == RandomInitConfig().num_points
