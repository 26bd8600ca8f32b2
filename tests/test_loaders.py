"""DTU/IDR and COLMAP loaders, normal priors from files, load_scene: against the analytic plane scene."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from tests.plane_scene import SCALE_MAT, plane_cameras, render_plane, write_colmap, write_dtu, write_png
from scenes import load_scene
from scenes.colmap import load_colmap, uniform_view_indices
from scenes.dtu import camera_from_world_mat, load_dtu
from scenes.normal_prior_files import NormalSource, axes_matrix, load_normal_prior

W, H = 64, 48


@pytest.fixture(scope="module")
def cams():
    return plane_cameras(5, W, H)


@pytest.fixture(scope="module")
def dtu_dir(tmp_path_factory, cams):
    out = tmp_path_factory.mktemp("dtu_plane")
    write_dtu(out, cams)
    return out


def assert_same_camera(a, b, tol=1e-9):
    np.testing.assert_allclose(a.K, b.K, rtol=tol, atol=tol * a.fx)
    np.testing.assert_allclose(a.R, b.R, atol=tol)
    np.testing.assert_allclose(a.t, b.t, atol=tol * max(1.0, np.abs(b.t).max()))
    assert (a.width, a.height) == (b.width, b.height)


# -- DTU layout ----------------------------------------------------------------------------------

def test_world_mat_decomposition_round_trips_K_R_t(cams):
    cam = cams[1]
    m = np.eye(4)
    m[:3] = cam.P * -3.7  # P is homogeneous: any non-zero scale, negative included
    got, skew = camera_from_world_mat(m, SCALE_MAT, W, H)
    assert_same_camera(got, cam)
    assert skew < 1e-12


def test_dtu_loader_cameras_images_masks_and_gt(dtu_dir, cams):
    scene = load_dtu(dtu_dir, views=[3, 0, 2])
    assert [v.index for v in scene.views] == [3, 0, 2]
    assert scene.scan == 7 and scene.kind == "dtu"
    np.testing.assert_allclose(scene.scale_mat, SCALE_MAT)
    for view in scene.views:
        ref = render_plane(cams[view.index])
        assert_same_camera(view.camera, cams[view.index])
        assert view.camera.near < ref["depth"].min() and view.camera.far > ref["depth"].max()
        assert np.abs(view.image - ref["image"]).max() <= 0.5 / 255 + 1e-6
        np.testing.assert_array_equal(view.mask, ref["mask"])
        np.testing.assert_allclose(view.depth_gt, ref["depth"], rtol=1e-6)
        np.testing.assert_allclose(view.normal_gt, ref["normal"], atol=1e-6)
        assert view.normal_prior is None
    assert [f["normal_gt_flipped"] for f in scene.meta["per_view"]] == [0.0, 0.0, 0.0]
    # unit cameras: the unit-sphere frame projects the same pixels
    unit = scene.unit_cameras()[0]
    X = render_plane(cams[3])["xyz"][::7, ::9].reshape(-1, 3)
    np.testing.assert_allclose(unit.project(scene.to_unit(X))[0], cams[3].project(X)[0], atol=1e-8)


def test_dtu_downscale_matches_scaled_camera_and_analytic_depth(dtu_dir, cams):
    scene = load_scene(dtu_dir, views=[1], downscale=2)
    view = scene.views[0]
    small = cams[1].scaled(2)
    assert_same_camera(view.camera, small)
    ref = render_plane(small)  # the plane rendered directly at half size
    np.testing.assert_allclose(view.depth_gt, ref["depth"], rtol=1e-6)  # 1/z block mean is exact on a plane
    np.testing.assert_allclose(view.normal_gt, ref["normal"], atol=1e-6)
    full = render_plane(cams[1])["image"]
    np.testing.assert_allclose(view.image, full.reshape(H // 2, 2, W // 2, 2, 3).mean(axis=(1, 3)), atol=1.0 / 255)
    assert scene.meta["downscale"] == 2


def test_dtu_accepts_six_digit_masks_and_cameras_sphere(tmp_path, cams):
    write_dtu(tmp_path, cams[:2], mask_naming="000000", with_gt=False, cameras_file="cameras_sphere.npz", scan=None)
    scene = load_scene(tmp_path)
    assert len(scene.views) == 2 and scene.scan is None
    np.testing.assert_array_equal(scene.views[1].mask, render_plane(cams[1])["mask"])
    assert scene.views[0].depth_gt is None


def test_dtu_errors_name_the_file(tmp_path, cams):
    write_dtu(tmp_path, cams[:3], with_gt=False)
    with pytest.raises(IndexError, match=r"view index 3 out of range.*3 images"):
        load_dtu(tmp_path, views=[0, 3])
    with pytest.raises(ValueError, match="downscale"):
        load_dtu(tmp_path, downscale=5)
    (tmp_path / "mask" / "001.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"mask of view 1.*001\.png"):
        load_dtu(tmp_path)
    (tmp_path / "image" / "000002.png").unlink()
    with pytest.raises(ValueError, match=r"cameras\.npz has 3 cameras.*image has 2 images"):
        load_dtu(tmp_path)
    shutil.copy(tmp_path / "cameras.npz", tmp_path / "cameras_sphere.npz")
    with pytest.raises(ValueError, match="both cameras.npz and cameras_sphere.npz"):
        load_dtu(tmp_path)


# -- normal priors ----------------------------------------------------------------------------

def to_png(n, bits):
    top = 255 if bits == 8 else 65535
    q = np.round((n + 1.0) / 2.0 * top).astype(np.uint8 if bits == 8 else np.uint16)
    return q[..., ::-1]  # cv2 writes BGR


@pytest.mark.parametrize("layout", ["hwc", "chw", "png8", "png16"])
def test_normal_prior_formats_match_the_analytic_normal(tmp_path, cams, layout):
    cam = cams[2]
    n = render_plane(cam)["normal"]
    path = tmp_path / ("p.npy" if layout in ("hwc", "chw") else "p.png")
    if layout == "hwc":
        np.save(path, n.astype(np.float32))
    elif layout == "chw":
        np.save(path, np.moveaxis(n, 2, 0).astype(np.float32))
    else:
        cv2.imwrite(str(path), to_png(n, 8 if layout == "png8" else 16))
    prior = load_normal_prior(path, cam)
    tol = {"hwc": 1e-6, "chw": 1e-6, "png8": 1.5 / 255, "png16": 1e-4}[layout]  # rounding + renormalising
    np.testing.assert_allclose(prior.normals, n, atol=tol)
    np.testing.assert_allclose(np.linalg.norm(prior.normals, axis=2), 1.0, atol=1e-6)
    assert prior.confidence.min() == 1.0 and prior.flipped_fraction == 0.0


def test_normal_prior_world_frame_opengl_axes_confidence_and_flip(tmp_path, cams):
    cam = cams[0]
    n_cam = render_plane(cam)["normal"]
    n_world = n_cam @ cam.R  # R^T n
    stored = n_world @ axes_matrix("opengl")  # ours = M stored, M orthogonal -> stored = M^T ours
    stored[:5] *= -1.0  # some rows point away from the camera: they must be flipped back
    stored[10:12] = 0.0  # no prior here
    conf = np.full((H, W, 1), 0.75)
    np.save(tmp_path / "000000.npy", np.concatenate([stored, conf], axis=2))
    prior = load_normal_prior(tmp_path / "000000.npy", cam, frame="world", axes="opengl")
    np.testing.assert_allclose(prior.normals[12:], n_cam[12:], atol=1e-6)
    np.testing.assert_allclose(prior.normals[:5], n_cam[:5], atol=1e-6)
    np.testing.assert_allclose(prior.normals[10:12], np.broadcast_to([0, 0, -1.0], (2, W, 3)))
    assert np.all(prior.confidence[10:12] == 0) and np.allclose(prior.confidence[12:], 0.75)
    assert prior.flipped_fraction == pytest.approx(5 / (H - 2))


def test_normal_prior_png_alpha_is_a_confidence(tmp_path, cams):
    cam = cams[1]
    n = render_plane(cam)["normal"]
    alpha = np.full((H, W, 1), 255, dtype=np.uint8)
    alpha[:4] = 0  # no prior in the top rows, whatever the colour there says
    alpha[4:8] = 51
    rgba = np.concatenate([to_png(n, 8), alpha], axis=2)
    rgba[:4, :, :3] = 255  # (1, 1, 1) is not unit length, but it carries no prior
    cv2.imwrite(str(tmp_path / "p.png"), rgba)
    prior = load_normal_prior(tmp_path / "p.png", cam)
    assert np.all(prior.confidence[:4] == 0) and np.allclose(prior.confidence[4:8], 0.2)
    assert np.all(prior.confidence[8:] == 1.0)
    np.testing.assert_allclose(prior.normals[:4], np.broadcast_to([0, 0, -1.0], (4, W, 3)))
    np.testing.assert_allclose(prior.normals[4:], n[4:], atol=1.5 / 255)


def test_axes_matrix():
    np.testing.assert_array_equal(axes_matrix("opencv"), np.eye(3))
    # stored (1, 2, 3) measures our -y, +z, +x: ours = (x, y, z) = (3, -1, 2)
    np.testing.assert_array_equal(axes_matrix("-y+z+x") @ [1.0, 2.0, 3.0], [3.0, -1.0, 2.0])
    with pytest.raises(ValueError, match="signed permutation"):
        axes_matrix("+x+x+z")


def test_normal_prior_errors_name_the_file(tmp_path, cams):
    cam = cams[0]
    n = render_plane(cam)["normal"].astype(np.float32)
    np.save(tmp_path / "small.npy", n[:-1])
    with pytest.raises(ValueError, match=r"small\.npy.*shape \(47, 64, 3\)"):
        load_normal_prior(tmp_path / "small.npy", cam)
    bad = n.copy()
    bad[3, 4] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    with pytest.raises(ValueError, match=r"nan\.npy.*NaN.*row 3, column 4"):
        load_normal_prior(tmp_path / "nan.npy", cam)
    bad = n.copy()
    bad[5, 6] *= 1.1
    np.save(tmp_path / "long.npy", bad)
    with pytest.raises(ValueError, match=r"long\.npy: 1 normals are not unit.*row 5, column 6"):
        load_normal_prior(tmp_path / "long.npy", cam)
    cv2.imwrite(str(tmp_path / "big.png"), to_png(np.zeros((H + 2, W, 3)) + [0, 0, -1], 8))
    with pytest.raises(ValueError, match=r"big\.png.*64x50"):
        load_normal_prior(tmp_path / "big.png", cam)
    with pytest.raises(FileNotFoundError, match=r"absent\.npy"):
        load_normal_prior(tmp_path / "absent.npy", cam)


def test_dtu_loader_reads_priors_by_either_naming_and_downscales_them(tmp_path, cams):
    write_dtu(tmp_path, cams[:2], with_gt=False)
    (tmp_path / "normal").mkdir()
    np.save(tmp_path / "normal" / "000000.npy", render_plane(cams[0])["normal"].astype(np.float32))
    cv2.imwrite(str(tmp_path / "normal" / "001.png"), to_png(render_plane(cams[1])["normal"], 16))
    scene = load_scene(tmp_path, normals="normal", downscale=2)
    for view in scene.views:
        np.testing.assert_allclose(view.normal_prior, render_plane(view.camera)["normal"], atol=1e-4)
        assert view.normal_prior_confidence.min() == 1.0
    assert scene.meta["normal_prior"]["frame"] == "camera"
    with pytest.raises(FileNotFoundError, match="normal prior folder"):
        load_scene(tmp_path, normals=NormalSource(tmp_path / "nowhere"))


# -- COLMAP models --------------------------------------------------------------------------------

@pytest.mark.parametrize("binary", [True, False])
def test_colmap_loader_removes_half_pixel_and_keeps_poses(tmp_path, cams, binary):
    write_colmap(tmp_path, cams, binary=binary)
    scene = load_scene(tmp_path)
    assert scene.kind == "colmap" and [v.name for v in scene.views] == [f"img_{k:02d}" for k in range(5)]
    for view, cam in zip(scene.views, cams):
        assert_same_camera(view.camera, cam)
        assert np.abs(view.image - render_plane(cam)["image"]).max() <= 0.5 / 255 + 1e-6
    centres = np.array([c.center for c in cams])
    np.testing.assert_allclose(scene.unit_center, centres.mean(axis=0), atol=1e-9)
    assert scene.unit_scale == pytest.approx(1.1 * np.linalg.norm(centres - centres.mean(axis=0), axis=1).max())


def test_colmap_uniform_sampling_and_errors(tmp_path, cams):
    assert uniform_view_indices(10, 3) == [0, 4, 9]
    assert uniform_view_indices(5, 5) == [0, 1, 2, 3, 4]
    write_colmap(tmp_path, cams)
    scene = load_colmap(tmp_path, n_views=3)
    assert scene.meta["views"] == [0, 2, 4] and len(scene.views) == 3
    with pytest.raises(ValueError, match="n_views=6"):
        load_colmap(tmp_path, n_views=6)
    with pytest.raises(IndexError, match="view index 7 out of range"):
        load_colmap(tmp_path, views=[7])
    (tmp_path / "images" / "img_03.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"missing image file .*img_03\.png"):
        load_colmap(tmp_path)


def test_colmap_rejects_distorted_cameras(tmp_path, cams):
    write_colmap(tmp_path, cams[:2], model="OPENCV")
    with pytest.raises(ValueError, match="OPENCV with distortion.*undistort"):
        load_colmap(tmp_path)


def test_load_scene_rejects_unknown_folders(tmp_path, cams):
    with pytest.raises(ValueError, match="neither a DTU layout"):
        load_scene(tmp_path)
    write_png(tmp_path / "image" / "000000.png", np.zeros((H, W, 3)))
    with pytest.raises(ValueError, match="neither a DTU layout"):
        load_scene(tmp_path)
