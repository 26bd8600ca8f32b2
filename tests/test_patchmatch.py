"""PatchMatch stereo, fusion and the normal-prior export (issue 8) against independent references:
numpy float64 twins of the cost and the consistency check, the synthetic scene's ground-truth
depth/normals/points (DTU evaluator) and the real Motorcycle pair's ground-truth depth."""

import cv2
import numpy as np
import pytest

from dpgs_ti.config import FusionConfig, PatchMatchConfig
from dpgs_ti.evaluation.dtu import chamfer, load_ground_truth, thin_points
from dpgs_ti.mvs.fusion import ConsistencyFilter, dense_reconstruction, export_normal_priors, fuse, write_fused_ply
from dpgs_ti.mvs.patchmatch import PatchMatchStereo, run_patchmatch, view_depth_range
from dpgs_ti.testing.depth_maps import depth_normals
from scenes.init_points import initial_points, ply_points
from scenes.load import load_scene
from scenes.motorcycle import load_motorcycle
from scenes.normal_prior_files import load_normal_prior
from scenes.synthetic import make_scene
from tests.patchmatch_reference import agreeing_views, plane_cost

WIDTH, HEIGHT = 100, 75
SMALL_OVERLAP = [22, 25, 28]


def others(n):
    return [[j for j in range(n) if j != i] for i in range(n)]


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("...k,...k->...", a, b), -1.0, 1.0)))


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    return make_scene("textured_object", tmp_path_factory.mktemp("pm"), WIDTH, HEIGHT, seed=0)


@pytest.fixture(scope="module")
def scene(scene_dir):
    return load_scene(scene_dir, views=SMALL_OVERLAP)


@pytest.fixture(scope="module")
def stereo(scene):
    """One PatchMatchStereo for the module (a new one would recompile every kernel)."""
    return PatchMatchStereo([v.image for v in scene.views])


@pytest.fixture(scope="module")
def fused(scene, stereo):
    """PatchMatch of the 3 views (each against the other two), fused; numpy copies of the maps."""
    cams, images = scene.cameras, [v.image for v in scene.views]
    for i, cam in enumerate(cams):
        stereo.run(i, cam, [(cams[j], j) for j in others(3)[i]])
    maps = [stereo.result(v) for v in range(3)]
    agreeing = ConsistencyFilter(stereo).run(cams).agreeing.to_numpy()
    return {"maps": maps, "agreeing": agreeing, "cloud": fuse(stereo, cams, images)}


def test_cost_matches_numpy_twin_on_ground_truth_planes(scene, stereo):
    cams, v0 = scene.cameras, scene.views[0]
    object_px = v0.depth_gt > 0
    depth = np.where(object_px, v0.depth_gt, 550.0)  # elsewhere: a fronto-parallel plane behind the object
    normal = np.where(object_px[..., None], v0.normal_gt, np.array([0.0, 0.0, -1.0]))
    sources = [(cams[1], 1), (cams[2], 2)]
    cost = stereo.score(0, cams[0], sources, depth, normal)
    grey = stereo.grey.to_numpy()
    expected = plane_cost(depth, normal, grey[0], cams[0], [(grey[1], cams[1]), (grey[2], cams[2])],
                          stereo.cfg)
    np.testing.assert_allclose(cost, expected, atol=1e-9)
    # the true planes match well: NCC >= 0.8 on most of the object
    assert np.median(cost[object_px & (cost < stereo.cfg.max_cost)]) < 0.2


def test_depth_and_normals_of_small_overlap_views(scene, fused):
    """3 small-overlap views at 100x75: measured 95% of the consistent pixels within 1% of the GT
    depth, covering 67% of the object pixels; median normal error 3.4 deg."""
    within, covered, errors = [], [], []
    for v, view in enumerate(scene.views):
        ok = fused["cloud"].consistent[v] & (view.depth_gt > 0)
        rel = np.abs(fused["maps"][v]["depth"] - view.depth_gt) / np.where(view.depth_gt > 0, view.depth_gt, 1.0)
        within.append(rel[ok] < 0.01)
        covered.append(ok.sum() / (view.depth_gt > 0).sum())
        errors.append(angle_deg(fused["maps"][v]["normal"], view.normal_gt)[ok])
    fraction, median_deg = np.concatenate(within).mean(), np.median(np.concatenate(errors))
    print(f"within 1%: {fraction:.3f}, coverage {np.mean(covered):.3f}, median normal error {median_deg:.2f} deg")
    assert fraction > 0.8
    assert min(covered) > 0.6
    assert median_deg < 6.0


def test_consistency_counts_match_numpy_twin(scene, fused):
    for v in range(3):
        expected = agreeing_views(fused["maps"], scene.cameras, v, FusionConfig())
        h, w = expected.shape
        mismatch = fused["agreeing"][v, :h, :w] != expected
        assert mismatch.mean() < 1e-3, f"view {v}: {mismatch.sum()} pixels differ"  # rounding ties at .5 px


def test_fused_cloud_against_ground_truth_points(scene, scene_dir, fused):
    """DTU evaluator on the fused cloud: measured accuracy 0.89 mm, completeness 4.7 mm (pixel
    footprint ~3 mm at 100x75, and 3 views see less than the 49 that define the GT); its normals agree with the GT camera normals of the points."""
    cloud = fused["cloud"]
    assert np.all(np.isfinite(cloud.points)) and len(cloud.points) > 3000
    gt = load_ground_truth(scene_dir, scene.scan)
    points = cloud.points[thin_points(cloud.points, 0.2)]
    result = chamfer(points, gt)
    print({k: result[k] for k in ("accuracy", "completeness", "overall", "n_in_obs")})
    assert result["accuracy"] < 2.0
    assert result["completeness"] < 6.0
    assert result["n_in_obs"] > 0.95 * len(points)
    # world normals back in view 0 = the fused camera normals of view 0's pixels
    v0 = cloud.view == 0
    np.testing.assert_allclose(cloud.normals[v0] @ scene.cameras[0].R.T,
                               cloud.normal_maps[0][cloud.consistent[0]], atol=0.2)


def test_fused_ply_and_prior_files_round_trip(scene, fused, tmp_path):
    cloud = fused["cloud"]
    loaded = ply_points(write_fused_ply(tmp_path / "fused.ply", cloud))
    np.testing.assert_allclose(loaded.xyz, cloud.points, rtol=1e-6, atol=1e-4)  # float32 storage
    np.testing.assert_allclose(loaded.rgb, cloud.colours, atol=0.5 / 255 + 1e-6)
    paths = export_normal_priors(cloud, [v.name for v in scene.views], tmp_path / "normal_patchmatch")
    for v, (view, path) in enumerate(zip(scene.views, paths)):
        prior = load_normal_prior(path, view.camera)
        keep = cloud.consistent[v]
        assert prior.flipped_fraction == 0.0
        np.testing.assert_allclose(prior.confidence, cloud.confidence[v], atol=1e-6)
        np.testing.assert_allclose(prior.normals[keep], cloud.normal_maps[v][keep], atol=1e-6)
        assert np.all(prior.confidence[keep] >= 0.5) and np.all(prior.confidence[~keep] == 0.0)


def test_dense_reconstruction_feeds_the_loaders(scene_dir, scene, tmp_path):
    """The scene-level entry point: its PLY is an --init PLY and its priors load as --normals; the
    run's in-memory hand-over (pipeline.dense_cloud) holds the cloud exactly as that PLY does."""
    from dpgs_ti.pipeline import dense_cloud

    result = dense_reconstruction(scene, tmp_path, patchmatch_cfg=PatchMatchConfig(iterations=2))
    init = initial_points(scene, str(result["ply"]))
    assert init.method == "ply" and len(init.xyz) == result["stats"]["points"] > 1000
    held = dense_cloud(result)
    np.testing.assert_array_equal(held.points, init.xyz)
    np.testing.assert_array_equal(held.colours, init.rgb)
    assert held.colours.dtype == init.rgb.dtype and held.stats["ply"] == str(result["ply"])
    with_priors = load_scene(scene_dir, views=SMALL_OVERLAP, normals=result["normal_folder"])
    for v, view in enumerate(with_priors.views):
        keep = result["cloud"].consistent[v]
        assert result["stats"]["consistent_fraction"][v] == pytest.approx(keep.mean())
        np.testing.assert_allclose(view.normal_prior[keep], result["cloud"].normal_maps[v][keep], atol=1e-6)
        assert np.all(view.normal_prior_confidence[~keep] == 0.0)


def test_motorcycle_pair_depth_and_normals():
    """The real Middlebury Motorcycle pair, halved to 370x250, depth range the cameras' 22-8000 mm:
    measured 70% of all GT pixels within 1% of the GT depth; after the consistency filter 93% of
    the consistent pixels (20% of the GT pixels: the 10 deg normal test keeps few) within 1%,
    median normal error 5.6 deg against normals of the GT depth."""
    scene = load_motorcycle()
    cams = [v.camera.scaled(2) for v in scene.views]
    images = [cv2.resize(v.image, (c.width, c.height), interpolation=cv2.INTER_AREA) for v, c in zip(scene.views, cams)]
    gt_full = scene.views[0].depth_gt
    h, w = cams[0].height, cams[0].width
    blocks = gt_full[: 2 * h, : 2 * w].reshape(h, 2, w, 2)
    gt = np.where((blocks > 0).all(axis=(1, 3)), blocks.mean(axis=(1, 3)), 0.0)  # the 2x2 block's depth
    stereo = run_patchmatch(cams, images, others(2))
    cloud = fuse(stereo, cams, images)
    left = stereo.result(0)
    known = gt > 0
    within = np.abs(left["depth"] - gt) / np.where(known, gt, 1.0) < 0.01
    ok = cloud.consistent[0] & known
    gt_normals = depth_normals(gt, cams[0])
    has_normal = ok & (np.linalg.norm(gt_normals, axis=-1) > 0)
    median_deg = np.median(angle_deg(left["normal"][has_normal], gt_normals[has_normal]))
    print(f"motorcycle: within 1% {within[known].mean():.3f} of all, {within[ok].mean():.3f} of the consistent "
          f"({ok.sum() / known.sum():.3f} of the GT pixels), median normal error {median_deg:.1f} deg")
    assert within[known].mean() > 0.6
    assert within[ok].mean() > 0.85
    assert ok.sum() > 0.15 * known.sum()
    assert median_deg < 9.0


def test_depth_range_from_points_and_bad_input(scene, stereo):
    cam = scene.cameras[0]
    points = np.concatenate([cam.backproject(np.full((cam.height, cam.width), z))[::97] for z in (400.0, 600.0)])
    assert view_depth_range(cam, points) == pytest.approx((380.0, 620.0))  # 10% of the spread either side
    assert view_depth_range(cam) == (cam.near, cam.far)
    with pytest.raises(ValueError, match="reference view is listed as a source"):
        stereo.run(0, cam, [(cam, 0)])
    with pytest.raises(ValueError, match="bad depth range"):
        stereo.run(0, cam, [(scene.cameras[1], 1)], depth_range=(600.0, 500.0))
    with pytest.raises(ValueError, match="top_k"):
        PatchMatchStereo([scene.views[0].image] * 2, PatchMatchConfig(top_k=0))
