"""The numerical conventions of README.md, each checked on its own."""

import numpy as np
import pytest

from dpgs_ti.camera import Camera


def make_camera(**kw):
    base = dict(fx=100.0, fy=110.0, cx=31.5, cy=20.25, width=64, height=48, R=np.eye(3), t=np.zeros(3))
    base.update(kw)
    return Camera(**base)


def test_opencv_axes_x_right_y_down_z_forward():
    cam = make_camera()
    uv, z = cam.project(np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 2.0], [0.0, 0.1, 2.0]]))
    assert z[0] == 2.0  # in front of the camera along +z
    assert uv[1, 0] > uv[0, 0] and uv[1, 1] == uv[0, 1]  # +x is to the right
    assert uv[2, 1] > uv[0, 1] and uv[2, 0] == uv[0, 0]  # +y is down


def test_pixel_centre_at_integer_coordinates():
    cam = make_camera()
    # the optical axis hits image coordinates (cx, cy); pixel (i, j) has its centre at (i, j)
    uv, _ = cam.project(np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy])
    rays = cam.pixel_rays()
    np.testing.assert_allclose(rays[5, 7], [(7 - cam.cx) / cam.fx, (5 - cam.cy) / cam.fy, 1.0])


def test_world_to_camera_pose_and_centre():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    t = rng.normal(size=3)
    cam = make_camera(R=R, t=t)
    X = rng.normal(size=(5, 3))
    np.testing.assert_allclose(cam.to_camera(X), X @ R.T + t)
    np.testing.assert_allclose(cam.to_camera(cam.center[None])[0], 0.0, atol=1e-12)


def test_depth_is_z_and_backprojection_round_trips():
    cam = make_camera(R=Camera.look_at([1, 2, -3], [0, 0, 0], [0, -1, 0], 100, 100, 32, 24, 64, 48).R,
                      t=np.array([0.2, -0.1, 3.0]))
    depth = np.full((48, 64), 2.5)
    X = cam.backproject(depth).reshape(-1, 3)
    uv, z = cam.project(X)
    np.testing.assert_allclose(z, 2.5)
    jj, ii = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv[:, 0], ii.ravel(), atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], jj.ravel(), atol=1e-9)


def test_look_at_puts_target_on_the_optical_axis_with_up_on_top():
    cam = Camera.look_at([0, 0, -5], [0, 0, 0], [0, -1, 0], 100, 100, 31.5, 23.5, 64, 48)
    uv, z = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [31.5, 23.5])
    assert z[0] == pytest.approx(5.0)
    assert uv[1, 1] < uv[0, 1]  # world "up" (-y here) appears towards the top of the image


def test_resize_keeps_pixel_centre_convention():
    cam = make_camera()
    half = cam.scaled(2)
    assert (half.width, half.height) == (32, 24)
    X = np.array([[0.3, -0.2, 2.0]])
    u_full = cam.project(X)[0][0]
    u_half = half.project(X)[0][0]
    np.testing.assert_allclose(u_half, (u_full + 0.5) / 2 - 0.5)


def test_transformed_frame_scales_depth():
    cam = make_camera(t=np.array([0.0, 0.0, 4.0]))
    X = np.array([[1.0, 2.0, 3.0]])
    offset, scale = np.array([0.5, -0.5, 1.0]), 2.0
    moved = cam.transformed(scale, offset)
    uv_a, z_a = cam.project(X)
    uv_b, z_b = moved.project((X - offset) / scale)
    np.testing.assert_allclose(uv_a, uv_b)
    np.testing.assert_allclose(z_b, z_a / scale)


@pytest.mark.parametrize("bad", [dict(R=np.diag([1.0, 1.0, -1.0])), dict(t=np.array([np.nan, 0, 0])),
                                 dict(fx=-1.0), dict(width=0), dict(near=0.0)])
def test_bad_cameras_are_rejected(bad):
    with pytest.raises(ValueError):
        make_camera(**bad)
