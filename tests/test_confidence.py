"""Depth confidence (C_geo, C_pho, C, mask) on analytic scenes with exact depth, against the
numpy twin in mvs_reference.py; neighbour selection."""

import numpy as np
import pytest

from dpgs_ti.camera import Camera
from dpgs_ti.config import ConfidenceConfig, NeighbourConfig
from dpgs_ti.mvs import ConfidenceMap, ViewPriors, select_neighbours
from dpgs_ti.testing.analytic import fill_frame
import tests.mvs_reference as ref_impl
from tests.mvs_reference import HEIGHT, SPHERE, TILTED_PLANE, WIDTH, TwoViewScene, grey_image

CFG = ConfidenceConfig()


@pytest.fixture(scope="module")
def conf_map():
    return ConfidenceMap(HEIGHT, WIDTH, CFG)


@pytest.fixture(scope="module")
def plane():
    return TwoViewScene(TILTED_PLANE, n_views=3)


@pytest.fixture(scope="module")
def sphere():
    return TwoViewScene(SPHERE)


def covisible(scene, margin):
    """Reference pixels on the surface whose point projects into the source at least ``margin``
    px inside it (exact geometry), and that lie ``margin`` px inside the reference image."""
    r0, (cam_r, cam_s) = scene.renders[0], scene.cams[:2]
    uv, z = cam_s.project(cam_r.backproject(r0["depth"]).reshape(-1, 3))
    uv = uv.reshape(HEIGHT, WIDTH, 2)
    ok = (r0["alpha"] > 0) & (z.reshape(HEIGHT, WIDTH) > 0)
    ok &= (uv[..., 0] >= margin) & (uv[..., 0] <= WIDTH - 1 - margin)
    ok &= (uv[..., 1] >= margin) & (uv[..., 1] <= HEIGHT - 1 - margin)
    border = np.zeros_like(ok)
    border[margin:-margin, margin:-margin] = True
    ok &= border
    # not hidden in the source, and away from its silhouette (where bilinear depth mixes in the
    # background): the source surface covers the whole margin-window around the projection
    covered = scene.renders[1]["alpha"] > 0
    for dy in range(-margin, margin + 1):
        for dx in range(-margin, margin + 1):
            covered = covered & np.roll(scene.renders[1]["alpha"] > 0, (dy, dx), axis=(0, 1))
    px = np.clip(np.round(uv[..., 0]).astype(int), 0, WIDTH - 1)
    py = np.clip(np.round(uv[..., 1]).astype(int), 0, HEIGHT - 1)
    z_src = ref_impl.bilinear(scene.renders[1]["depth"], np.clip(uv[..., 0], 0, WIDTH - 1),
                              np.clip(uv[..., 1], 0, HEIGHT - 1))
    return ok & covered[py, px] & (np.abs(z_src - z.reshape(HEIGHT, WIDTH)) < 1e-2 * z.reshape(HEIGHT, WIDTH))


def run(conf_map, scene, sources=((1, 1),)):
    conf_map.compute(scene.frame, scene.priors, scene.cams[0], 0, [(scene.cams[v], v, s) for v, s in sources])
    return conf_map.to_numpy()


def set_reference(scene, depth_scale=1.0, dist_scale=1.0):
    r0 = dict(scene.renders[0])
    r0["depth"] = r0["depth"] * depth_scale
    r0["dist"] = r0["dist"] * dist_scale
    fill_frame(scene.frame, 0, r0)


def test_exact_plane_depth_is_confident_where_both_views_see_texture(conf_map, plane):
    out = run(conf_map, plane)
    seen = covisible(plane, margin=CFG.patch_radius + 1)
    assert seen.mean() > 0.5  # the test scene really overlaps
    assert out["c_geo"][seen].min() > 0.99
    assert np.median(out["c_pho"][seen]) > 0.99 and np.quantile(out["c_pho"][seen], 0.05) > 0.95
    assert out["mask"][seen].mean() > 0.97
    assert not out["mask"][plane.renders[0]["alpha"] == 0].any()


def test_depth_off_by_pixels_is_not_confident(conf_map, plane):
    seen = covisible(plane, margin=CFG.patch_radius + 1)
    set_reference(plane, depth_scale=1.3, dist_scale=1.3)  # disparity ~9 px -> ~7 px: 2 px off
    try:
        out = run(conf_map, plane)
    finally:
        set_reference(plane)
    assert out["conf"][seen].mean() < 0.02
    assert out["mask"][seen].mean() < 0.01


def test_wrong_plane_lowers_photometric_confidence_only(conf_map, plane):
    seen = covisible(plane, margin=CFG.patch_radius + 1)
    set_reference(plane, dist_scale=1.3)  # exact depth, homography of a plane 30 % too far
    try:
        out = run(conf_map, plane)
    finally:
        set_reference(plane)
    assert out["c_geo"][seen].min() > 0.99
    assert np.median(out["c_pho"][seen]) < 0.6
    assert out["mask"][seen].mean() < 0.5


def test_photometric_confidence_ignores_affine_intensity_changes(conf_map, plane):
    base = run(conf_map, plane)
    images = [grey_image(r) for r in plane.renders]
    changed = ViewPriors([1.3 * images[0] - 0.1, 0.6 * images[1] + 0.2, images[2]],
                         [r["normal"] for r in plane.renders])
    conf_map.compute(plane.frame, changed, plane.cams[0], 0, [(plane.cams[1], 1, 1)])
    out = conf_map.to_numpy()
    assert (base["c_pho"] > 0.9).mean() > 0.5
    np.testing.assert_allclose(out["c_pho"], base["c_pho"], atol=1e-9)


def test_kernel_matches_twin_on_a_sphere_with_noisy_depth(conf_map, sphere):
    rng = np.random.default_rng(4)
    noise = 1.0 + 0.01 * rng.standard_normal((HEIGHT, WIDTH))  # ~0.1 px reprojection noise, some > 1 px
    r0 = dict(sphere.renders[0])
    r0["depth"], r0["dist"] = r0["depth"] * noise, r0["dist"] * noise
    fill_frame(sphere.frame, 0, r0)
    try:
        out = run(conf_map, sphere)
    finally:
        fill_frame(sphere.frame, 0, sphere.renders[0])
    c_geo, c_pho, conf = ref_impl.confidence(r0["depth"], r0["normal"], r0["dist"], r0["grey"],
                                             sphere.renders[1]["depth"], sphere.renders[1]["grey"],
                                             sphere.cams[0], sphere.cams[1], CFG)
    np.testing.assert_allclose(out["c_geo"], c_geo, atol=1e-9)
    np.testing.assert_allclose(out["c_pho"], c_pho, atol=1e-9)
    np.testing.assert_allclose(out["conf"], conf, atol=1e-9)
    np.testing.assert_array_equal(out["mask"], conf > CFG.tau)
    # the comparison covers every case: rejected, partly and fully confident pixels
    on_sphere = sphere.renders[0]["alpha"] > 0
    assert (c_geo[on_sphere] == 0).mean() > 0.05 and ((conf > 0.1) & (conf < 0.9)).mean() > 0.05
    assert (conf > CFG.tau).mean() > 0.2


def test_exact_sphere_is_confident_on_the_shared_surface(conf_map, sphere):
    out = run(conf_map, sphere)
    seen = covisible(sphere, margin=CFG.patch_radius + 1)
    r0 = sphere.renders[0]
    # a patch straddling the silhouette mixes background into the warp; keep patches on the sphere
    inner = seen & (np.abs(r0["normal"][..., 2]) > 0.5)
    assert inner.mean() > 0.2
    assert out["c_geo"][inner].min() > 0.99 and out["mask"][inner].mean() > 0.95
    assert (out["conf"][r0["alpha"] == 0] == 0).all()


def test_several_sources_take_the_maximum(conf_map, plane):
    single = [run(conf_map, plane, [(v, v)])["conf"] for v in (1, 2)]
    both = run(conf_map, plane, [(1, 1), (2, 2)])
    np.testing.assert_allclose(both["conf"], np.maximum(*single), atol=1e-12)
    run(conf_map, plane, [(1, 1)])  # one source at a time, as with a single neighbour slot
    conf_map.compute(plane.frame, plane.priors, plane.cams[0], 0, [(plane.cams[2], 2, 2)], keep_previous=True)
    np.testing.assert_allclose(conf_map.to_numpy()["conf"], np.maximum(*single), atol=1e-12)
    assert (np.abs(single[0] - single[1]) > 0.05).mean() > 0.05  # the two sources really differ


def test_mismatched_sizes_are_refused(conf_map, plane):
    small = plane.cams[0].scaled(2.0)
    with pytest.raises(ValueError, match="view 0 has priors of size"):
        conf_map.compute(plane.frame, plane.priors, small, 0, [(plane.cams[1], 1, 1)])
    plane.frame.sizes[1] = (HEIGHT // 2, WIDTH // 2)
    try:
        with pytest.raises(ValueError, match="frame slot 1 holds a rendering of size"):
            conf_map.compute(plane.frame, plane.priors, plane.cams[0], 0, [(plane.cams[1], 1, 1)])
    finally:
        plane.frame.sizes[1] = (HEIGHT, WIDTH)


def rig(eyes):
    kw = dict(fx=100.0, fy=100.0, cx=50.0, cy=40.0, width=100, height=80)
    return [Camera.look_at(e, (0, 0, 0), (0, -1, 0), **kw) for e in eyes]


def test_neighbours_are_ordered_by_distance_among_preferred_cameras():
    cams = rig([(0, 0, -3), (0.5, 0, -3), (0.2, 0, -3), (-1.0, 0, -3), (0, 0, 3)])
    got = select_neighbours(cams, NeighbourConfig(count=3))
    assert got[0] == [2, 1, 3]
    assert got[2] == [0, 1, 3]
    assert 4 not in got[0]  # opposite camera: 180 deg, far away


def test_every_view_gets_a_neighbour_even_beyond_the_thresholds():
    cams = rig([(0, 0, -3), (3, 0, 0), (0, 0, 3)])  # 90 deg apart, > 1.5 units: none preferred
    got = select_neighbours(cams, NeighbourConfig(count=1))
    assert got == [[1], [0], [1]]
    assert all(len(n) == 2 for n in select_neighbours(cams, NeighbourConfig(count=5)))


def test_neighbour_selection_needs_two_cameras():
    with pytest.raises(ValueError, match="at least 2"):
        select_neighbours(rig([(0, 0, -3)]))


def test_normals_from_depth_and_splatted_depth_match_the_exact_plane(plane):
    from dpgs_ti.testing.depth_maps import depth_normals, splat_depth

    r0, r1 = plane.renders[:2]
    normal = depth_normals(r0["depth"], plane.cams[0])
    inner = np.linalg.norm(normal, axis=-1) > 0
    assert inner.sum() == (HEIGHT - 2) * (WIDTH - 2)
    np.testing.assert_allclose(normal[inner], r0["normal"][inner], atol=1e-9)
    splatted = splat_depth(r0["depth"], plane.cams[0], plane.cams[1])
    landed = splatted > 0
    assert landed.mean() > 0.6
    # the nearest of the points landing within a pixel: within a pixel's depth change of the truth
    np.testing.assert_allclose(splatted[landed], r1["depth"][landed], rtol=0.01)


def test_motorcycle_ground_truth_depth_is_confident_and_half_a_pixel_off_is_not():
    """The real Middlebury pair (skimage): GT depth as the rendering, the right depth splatted."""
    from dpgs_ti.testing.depth_maps import depth_normals, splat_depth
    from fields.frame import FrameBuffers
    from scenes.motorcycle import load_motorcycle

    left, right = load_motorcycle().views
    gt = left.depth_gt.astype(np.float64)
    known = gt > 0
    h, w = gt.shape
    normal = depth_normals(gt, left.camera)
    frame = FrameBuffers(h, w, slots=2)
    right_depth = splat_depth(gt, left.camera, right.camera)
    fill_frame(frame, 1, dict(depth=right_depth, alpha=(right_depth > 0) * 1.0, normal=np.zeros((h, w, 3)),
                              dist=np.zeros((h, w))))
    priors = ViewPriors([left.image, right.image], [normal, np.zeros_like(normal)])
    conf = ConfidenceMap(h, w, CFG)
    fb = left.camera.fx * np.linalg.norm(right.camera.center - left.camera.center)  # disparity = fb / Z
    fractions = []
    for shift in (0.0, 0.5):
        depth = np.where(known, fb / (fb / np.where(known, gt, 1.0) - shift), 0.0)
        dist = -np.einsum("hwk,hwk->hw", normal, left.camera.pixel_rays() * depth[..., None])
        fill_frame(frame, 0, dict(depth=depth, alpha=known * 1.0, normal=normal, dist=dist))
        out = conf.compute(frame, priors, left.camera, 0, [(right.camera, 1, 1)]).to_numpy()
        fractions.append(out["mask"][known].mean())
    assert fractions[0] > 0.7 and fractions[1] < 0.05, fractions


def test_priors_refuse_bad_normals_and_missing_priors(plane):
    image = grey_image(plane.renders[0])
    with pytest.raises(ValueError, match="view 0: normal prior is neither unit length nor zero"):
        ViewPriors([image], [2.0 * plane.renders[0]["normal"]])
    with pytest.raises(ValueError, match="view 0: normal prior has shape"):
        ViewPriors([image], [plane.renders[0]["normal"][:-1]])
    from scenes.scene import View

    with pytest.raises(ValueError, match="views cam0 have no normal prior"):
        ViewPriors.from_views([View(camera=plane.cams[0], image=image.astype(np.float32), name="cam0")])


def test_prior_pixels_with_zero_confidence_carry_no_prior():
    from scenes.scene import View

    cam = Camera(20.0, 20.0, 3.5, 2.5, 8, 6, np.eye(3), np.zeros(3))
    normal = np.broadcast_to(np.array([0.0, 0.0, -1.0], np.float32), (6, 8, 3)).copy()
    confidence = np.ones((6, 8), np.float32)
    confidence[2:4, 1:5] = 0.0
    views = [View(cam, np.full((6, 8, 3), 0.5, np.float32), normal_prior=normal, normal_prior_confidence=confidence)]
    stored = ViewPriors.from_views(views).normal.to_numpy()[0]
    np.testing.assert_array_equal(stored[2:4, 1:5], 0.0)
    np.testing.assert_array_equal(stored[confidence > 0], normal[confidence > 0])


def test_reprojection_error_in_reference_pixels(sphere):
    """With error_unit_px = s (the resolution rule), e is counted in units of s training pixels:
    C_geo = exp(-e / s), cut off at e / s <= 1, against the twin."""
    from dataclasses import replace

    rng = np.random.default_rng(4)
    noise = 1.0 + 0.01 * rng.standard_normal((HEIGHT, WIDTH))
    r0 = dict(sphere.renders[0])
    r0["depth"], r0["dist"] = r0["depth"] * noise, r0["dist"] * noise
    cfg = replace(CFG, error_unit_px=2.0)
    fill_frame(sphere.frame, 0, r0)
    try:
        out = run(ConfidenceMap(HEIGHT, WIDTH, cfg), sphere)
    finally:
        fill_frame(sphere.frame, 0, sphere.renders[0])
    twin = ref_impl.confidence(r0["depth"], r0["normal"], r0["dist"], r0["grey"], sphere.renders[1]["depth"],
                               sphere.renders[1]["grey"], sphere.cams[0], sphere.cams[1], cfg)
    unit = ref_impl.confidence(r0["depth"], r0["normal"], r0["dist"], r0["grey"], sphere.renders[1]["depth"],
                               sphere.renders[1]["grey"], sphere.cams[0], sphere.cams[1], CFG)
    np.testing.assert_allclose(out["c_geo"], twin[0], atol=1e-9)
    np.testing.assert_allclose(out["conf"], twin[2], atol=1e-9)
    both = unit[0] > 0  # exp(-e / 2) = sqrt(exp(-e)), and the cut-off moves from 1 px to 2 px
    np.testing.assert_allclose(twin[0][both], np.sqrt(unit[0][both]), rtol=1e-9)
    assert both.sum() > 500 and (twin[0] > 0).sum() > both.sum()
