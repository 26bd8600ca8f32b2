"""Renderer forward against the brute-force float64 reference, plus analytic checks."""

import numpy as np
import pytest

from dpgs_ti.camera import Camera
from dpgs_ti.rotations import frame_with_axis, matrix_to_quat
from dpgs_ti.testing.reference_render import render_ref

CHANNELS = ("color", "alpha", "normal", "dist", "depth")


def random_gaussians(rng, n, spread=0.6, log_scale=(-2.5, -1.0), sh_degree=3):
    return dict(mean=rng.normal(size=(n, 3)) * spread, quat=rng.normal(size=(n, 4)),
                log_scale=rng.uniform(*log_scale, size=(n, 3)), opacity=rng.normal(size=n) * 1.5,
                sh=rng.normal(size=(n, (sh_degree + 1) ** 2, 3)) * 0.3)


def odd_camera(width=37, height=29, eye=(0.2, -0.1, -3.0)):
    """An image that is not a multiple of the tile size, with an off-centre principal point."""
    return Camera.look_at(eye, [0, 0, 0], [0, -1, 0], 55.0, 58.0, 17.3, 15.8, width, height)


def render(renderer, store, params, cam, **kw):
    store.set_params(**params)
    renderer.render(store, cam, slot=kw.pop("slot", 0), **kw)
    return renderer.frames.to_numpy(kw.get("slot", 0))


def assert_matches_reference(out, ref):
    for k in CHANNELS:
        np.testing.assert_allclose(out[k], ref[k], atol=1e-5, rtol=1e-5, err_msg=k)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_scene_matches_reference_with_partial_tiles(renderer, store, seed):
    rng = np.random.default_rng(seed)
    params = random_gaussians(rng, 50)
    cam = odd_camera()
    out = render(renderer, store, params, cam, background=(0.2, 0.4, 0.6))
    ref = render_ref(params, cam, renderer.cfg, background=(0.2, 0.4, 0.6))
    assert ref["alpha"].max() > 0.5  # the scene is not empty
    assert_matches_reference(out, ref)


def test_gaussians_behind_the_camera_are_culled(renderer, store):
    rng = np.random.default_rng(3)
    params = random_gaussians(rng, 30)
    params["mean"][:15, 2] -= 4.0  # behind the camera at z = -3 (and some straddling it)
    cam = odd_camera()
    out = render(renderer, store, params, cam)
    ref = render_ref(params, cam, renderer.cfg)
    assert_matches_reference(out, ref)
    # the visible count excludes everything behind the near plane
    z = cam.to_camera(params["mean"])[:, 2]
    assert renderer.last_counts[0]["visible"] <= int((z > cam.near).sum())


def test_saturated_pixels_stop_at_the_transmittance_cut(renderer, store):
    rng = np.random.default_rng(4)
    params = random_gaussians(rng, 60, spread=0.15, log_scale=(-1.5, -0.8))
    params["opacity"][:] = 6.0  # opacity ~ 0.998 -> alpha clamps at 0.99
    cam = odd_camera()
    out = render(renderer, store, params, cam)
    ref = render_ref(params, cam, renderer.cfg)
    assert ref["final_T"].min() < 1e-3 and ref["final_T"].min() >= 1e-4  # the cut-off is exercised
    assert_matches_reference(out, ref)


def test_empty_view(renderer, store):
    rng = np.random.default_rng(5)
    params = random_gaussians(rng, 20)
    cam = odd_camera(eye=(0.0, 0.0, 30.0))
    cam = Camera.look_at([0, 0, 30.0], [0, 0, 60.0], [0, -1, 0], 55, 58, 17.3, 15.8, 37, 29)  # looks away
    out = render(renderer, store, params, cam, background=(0.1, 0.2, 0.3))
    assert renderer.last_counts[0]["visible"] == 0
    np.testing.assert_array_equal(out["alpha"], 0.0)
    np.testing.assert_array_equal(out["depth"], 0.0)
    np.testing.assert_allclose(out["color"], np.broadcast_to([0.1, 0.2, 0.3], out["color"].shape))


def test_two_slots_hold_two_views(renderer, store):
    rng = np.random.default_rng(6)
    params = random_gaussians(rng, 40)
    cam_a, cam_b = odd_camera(), odd_camera(eye=(0.8, 0.1, -2.9))
    store.set_params(**params)
    renderer.render(store, cam_a, slot=0)
    renderer.render(store, cam_b, slot=1)
    assert_matches_reference(renderer.frames.to_numpy(0), render_ref(params, cam_a, renderer.cfg))
    assert_matches_reference(renderer.frames.to_numpy(1), render_ref(params, cam_b, renderer.cfg))


def flat_gaussian_on_plane(normal, point, size=1.0):
    """One Gaussian whose smallest axis is ``normal``, centred on ``point``."""
    q = matrix_to_quat(frame_with_axis(np.asarray(normal, float)[None]))
    sh = np.zeros((1, 16, 3))
    sh[0, 0] = 0.5
    return dict(mean=np.asarray(point, float)[None], quat=q, log_scale=np.log([[size, size, 1e-3 * size]]),
                opacity=np.array([3.0]), sh=sh)


def test_unbiased_depth_and_normal_of_a_tilted_plane_are_exact(renderer, store):
    cam = odd_camera(width=64, height=48, eye=(0.0, 0.0, -3.0))
    normal_world = np.array([0.3, -0.2, -1.0])
    point = np.array([0.1, 0.05, 0.2])
    params = flat_gaussian_on_plane(normal_world, point)
    out = render(renderer, store, params, cam)
    covered = out["alpha"] > 0.05
    assert covered.sum() > 500
    # analytic plane depth: n . (D r - p_c) = 0 in camera coordinates
    n_c = cam.R @ (normal_world / np.linalg.norm(normal_world))
    p_c = cam.to_camera(point[None])[0]
    rays = cam.pixel_rays()
    D = (n_c @ p_c) / (rays @ n_c)
    # exact up to the 1e-8 guard in the denominator (relative 1e-8 / alpha)
    np.testing.assert_allclose(out["depth"][covered], D[covered], rtol=1e-6)
    # the blended normal is alpha times the unit normal, and it faces the camera
    unit = out["normal"][covered] / out["alpha"][covered][:, None]
    facing = n_c if n_c @ p_c < 0 else -n_c
    np.testing.assert_allclose(unit, np.broadcast_to(facing, unit.shape), atol=1e-9)
    assert np.all(np.einsum("ki,ki->k", unit, rays[covered]) < 0)


def test_gaussian_at_a_pixel_centre_peaks_there(renderer, store):
    cam = Camera(60.0, 60.0, 20.0, 15.0, 40, 30, np.eye(3), np.zeros(3))
    target = (11, 7)  # column, row
    z = 3.0
    point = [(target[0] - cam.cx) / cam.fx * z, (target[1] - cam.cy) / cam.fy * z, z]
    params = flat_gaussian_on_plane([0, 0, -1.0], point, size=0.03)
    params["opacity"][:] = -1.0
    out = render(renderer, store, params, cam)
    a = out["alpha"]
    assert np.unravel_index(np.argmax(a), a.shape) == (target[1], target[0])
    assert a[target[1], target[0] - 1] == pytest.approx(a[target[1], target[0] + 1], rel=1e-9)
    assert a[target[1] - 1, target[0]] == pytest.approx(a[target[1] + 1, target[0]], rel=1e-9)
