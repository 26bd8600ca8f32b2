"""The learned normal-estimator plug-in (dpgs_ti/normal_model.py) with tiny ONNX models built here.

The models are per-pixel affine maps (a 1x1 convolution, optionally plus terms of the intrinsics
input), so the expected prior is computed in numpy from the photo: the normalisation and the
affine map, the block mean of a 2x downscale, the axis change, the unit length and the turn towards
the camera. Resizes by non-integer factors are compared within the error of resampling a smooth
ramp.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from dpgs_ti.camera import Camera
from dpgs_ti.config import NormalModelConfig, PriorChoiceConfig, normal_model_preset
from dpgs_ti.normal_model import NetworkFrame, estimate_normals
from dpgs_ti.pipeline import RunOptions, choose_normal_prior, prepare_scene
from dpgs_ti.run_folder import RunFolder
from scenes.normal_prior_files import attach_normal_priors
from scenes.scene import View

W_SRC, H_SRC = 80, 60  # the photos the network sees
# 1x1 convolution of the normalised input channels (rows: output channels) and its bias
WEIGHT = np.array([[0.9, -0.4, 0.2], [0.1, 0.5, -0.3], [0.05, -0.05, 0.1]])
BIAS = np.array([-0.2, 0.1, 0.15])
ALPHA, BETA = 0.01, 0.004  # intrinsics terms: channel 0 += ALPHA * cx, channel 1 += BETA * fx


def ramp(width, height):
    """(H, W, 3) smooth RGB ramp in [0.2, 0.8]."""
    u, v = np.meshgrid(np.linspace(0, 1, width), np.linspace(0, 1, height))
    return np.stack([0.2 + 0.6 * u, 0.3 + 0.4 * v, 0.5 + 0.3 * (u - v)], axis=2).astype(np.float32)


def camera(width, height, name="000000"):
    return Camera(0.9 * width, 0.9 * width, 0.49 * width, 0.51 * height, width, height,
                  np.eye(3), np.zeros(3), name=name)


def views_at(width, height, names=("000000", "000001")):
    """Views of the ramp (the second one mirrored, so that the views differ)."""
    image = ramp(width, height)
    return [View(camera=camera(width, height, n), image=image if k == 0 else image[:, ::-1].copy(), index=k, name=n)
            for k, n in enumerate(names)]


def write_model(path, in_shape=("batch", 3, "h", "w"), layout="NCHW", out_channels=3, intrinsics=False,
                bias=BIAS, pool=False):
    """A 1x1-conv model (optionally 2x2 average-pooled, and plus the intrinsics terms) at ``path``."""
    weight = np.resize(WEIGHT, (out_channels, 3)).reshape(out_channels, 3, 1, 1)
    nodes, inits = [], [numpy_helper.from_array(weight.astype(np.float32), "Wc"),
                        numpy_helper.from_array(np.resize(bias, out_channels).astype(np.float32), "Bc")]
    x = "image"
    if layout == "NHWC":
        nodes.append(helper.make_node("Transpose", ["image"], ["x_nchw"], perm=[0, 3, 1, 2]))
        x = "x_nchw"
    nodes.append(helper.make_node("Conv", [x, "Wc", "Bc"], ["y"]))
    y = "y"
    if pool:
        nodes.append(helper.make_node("AveragePool", [y], ["y_pool"], kernel_shape=[2, 2], strides=[2, 2]))
        y = "y_pool"
    inputs = [helper.make_tensor_value_info("image", TensorProto.FLOAT, list(in_shape))]
    if intrinsics:
        inputs.append(helper.make_tensor_value_info("intrins", TensorProto.FLOAT, [1, 3, 3]))
        terms = np.zeros((3, 3), np.float32)
        terms[2, 0], terms[0, 1] = ALPHA, BETA  # row 0 of K is (fx, 0, cx)
        inits += [numpy_helper.from_array(np.array([0], np.int64), "row0"),
                  numpy_helper.from_array(terms, "terms"),
                  numpy_helper.from_array(np.array([1, 3, 1, 1], np.int64), "shape4")]
        nodes += [helper.make_node("Gather", ["intrins", "row0"], ["k0"], axis=1),  # (1, 1, 3)
                  helper.make_node("MatMul", ["k0", "terms"], ["k_terms"]),
                  helper.make_node("Reshape", ["k_terms", "shape4"], ["k_img"]),
                  helper.make_node("Add", [y, "k_img"], ["y_k"])]
        y = "y_k"
    if layout == "NHWC":
        nodes.append(helper.make_node("Transpose", [y], ["normal"], perm=[0, 2, 3, 1]))
    else:
        nodes.append(helper.make_node("Identity", [y], ["normal"]))
    out = helper.make_tensor_value_info("normal", TensorProto.FLOAT, ["n", "c_or_h", "h_or_w", "w_or_c"])
    graph = helper.make_graph(nodes, "tiny_normals", inputs, [out], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8  # readable by onnxruntime >= 1.16 (the optional dependency's floor)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def expected_prior(photo, config, train_cam, offset=(0.0, 0.0, 0.0), bias=BIAS, factor=1):
    """numpy reference for a model that sees the whole photo unresized: normalise, affine map,
    range, block mean (factor), axes, unit, facing ``train_cam``."""
    x = photo[..., ::-1] if config.channel_order == "bgr" else photo
    x = (x * config.scale - np.asarray(config.mean)) / np.asarray(config.std)
    v = x @ WEIGHT.T + bias + np.asarray(offset)
    if config.output_range == "0..1":
        v = 2 * v - 1
    h, w = v.shape[0] // factor, v.shape[1] // factor
    v = v.reshape(h, factor, w, factor, 3).mean(axis=(1, 3))
    signs = {"+": 1.0, "-": -1.0}
    spec = {"opencv": "+x+y+z", "opengl": "+x-y-z"}.get(config.axes, config.axes)
    ours = np.zeros_like(v)
    for k in range(3):  # k-th stored component measures our axis spec[2k+1] with sign spec[2k]
        ours[..., "xyz".index(spec[2 * k + 1])] += signs[spec[2 * k]] * v[..., k]
    n = ours / np.linalg.norm(ours, axis=2, keepdims=True)
    away = (n * train_cam.pixel_rays()).sum(axis=2) > 0
    return np.where(away[..., None], -n, n), away


def assert_unit_and_facing(prior, cam):
    np.testing.assert_allclose(np.linalg.norm(prior, axis=2), 1.0, atol=1e-5)
    assert ((prior * cam.pixel_rays()).sum(axis=2) <= 1e-7).all()


# -- conversion --------------------------------------------------------------------------------

def test_padding_intrinsics_layouts_and_downscale_exact(tmp_path):
    """DSINE-like settings (pad to 32, intrinsics input, ImageNet normalisation) with NHWC in/out,
    BGR and permuted axes, on photos twice the training size: exact to float32."""
    model = write_model(tmp_path / "nhwc.onnx", in_shape=(1, "h", "w", 3), layout="NHWC", intrinsics=True)
    config = normal_model_preset("dsine", {"layout": "NHWC", "output_layout": "NHWC", "channel_order": "bgr",
                                           "axes": "-z+x-y"})
    source = views_at(W_SRC, H_SRC)
    train = [View(camera=v.camera.scaled(2), image=v.image[::2, ::2], index=v.index, name=v.name) for v in source]
    run = estimate_normals(model, train, tmp_path / "cache", config, source_views=source)
    frame = NetworkFrame.of(W_SRC, H_SRC, config)
    assert frame.size == (64, 96) and (frame.top, frame.left) == (2, 8)  # 60x80 padded to multiples of 32
    cam = source[0].camera
    offset = (ALPHA * (cam.cx + frame.left), BETA * cam.fx, 0.0)  # K of the padded network image
    flipped = []
    for src, view in zip(source, train):
        prior = np.load(run.folder / f"{view.name}.npy")
        assert prior.shape == (H_SRC // 2, W_SRC // 2, 3) and prior.dtype == np.float32
        want, away = expected_prior(src.image, config, view.camera, offset, factor=2)
        np.testing.assert_allclose(prior, want, atol=2e-6)
        assert_unit_and_facing(prior, view.camera)
        flipped.append(away.mean())
    assert 0.05 < np.mean(flipped) < 0.95  # the test exercises both orientations
    assert run.meta["provider"] == "CPUExecutionProvider" and run.meta["no_direction_fraction"] == [0.0, 0.0]


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(axis=2), -1.0, 1.0)))


def test_stretched_input_and_half_resolution_output_back_to_training_size(tmp_path):
    """Omnidata-like: a fixed 24x24 input the 40x30 photo is squeezed into, an output at half that
    resolution in [0, 1], OpenGL axes: the prior is 40x30, unit, facing, and inside a 2-pixel
    border within 0.3 deg of the full-resolution reference (the error of resampling the ramp)."""
    model = write_model(tmp_path / "stretch.onnx", in_shape=(1, 3, 24, 24), pool=True)
    config = NormalModelConfig(input_size=(24, 24), output_range="0..1", axes="opengl")
    views = views_at(40, 30)
    run = estimate_normals(model, views, tmp_path / "cache", config)
    for view in views:
        prior = np.load(run.folder / f"{view.name}.npy")
        assert prior.shape == (30, 40, 3)
        assert_unit_and_facing(prior, view.camera)
        err = angle_deg(prior, expected_prior(view.image, config, view.camera)[0])
        assert np.median(err) < 0.1 and err[2:-2, 2:-2].max() < 0.3


def test_fit_letterbox_crops_the_padding(tmp_path):
    """Metric3D-like keep-ratio resize of the 40x30 photo into 24x24 (18x24 and 3 rows of padding
    above and below): black and magenta padding give identical priors, close to the reference."""
    model = write_model(tmp_path / "fit.onnx", in_shape=(1, 3, 24, 24))
    priors = []
    for pad in ((0.0, 0.0, 0.0), (1.0, 0.0, 1.0)):
        config = NormalModelConfig(input_size=(24, 24), resize="fit", pad_rgb=pad)
        assert NetworkFrame.of(40, 30, config) == NetworkFrame((18, 24), (24, 24), 3, 0)
        run = estimate_normals(model, views_at(40, 30), tmp_path / "cache", config)
        priors.append(np.load(run.folder / "000000.npy"))
    np.testing.assert_array_equal(priors[0], priors[1])
    view = views_at(40, 30)[0]
    assert_unit_and_facing(priors[0], view.camera)
    err = angle_deg(priors[0], expected_prior(view.image, config, view.camera)[0])
    assert np.median(err) < 0.1 and err.max() < 2.0 and err[2:-2, 2:-2].max() < 0.3


def test_pixels_without_a_direction_carry_no_prior(tmp_path):
    """A zero output (black photo, zero bias) cannot be normalised: stored as the format's zero
    vector (no prior), counted in the run's facts."""
    model = write_model(tmp_path / "zero.onnx", bias=np.zeros(3))
    views = [View(camera=camera(40, 30), image=np.zeros((30, 40, 3), np.float32), name="000000")]
    views[0].image[:10] = ramp(40, 10)  # the top third has a direction
    run = estimate_normals(model, views, tmp_path / "cache")
    prior = np.load(run.folder / "000000.npy")
    np.testing.assert_array_equal(prior[10:], 0.0)
    np.testing.assert_allclose(np.linalg.norm(prior[:10], axis=2), 1.0, atol=1e-5)
    assert run.meta["no_direction_fraction"] == [pytest.approx(2 / 3)]


# -- cache ---------------------------------------------------------------------------------------

def test_cache_reused_then_invalidated_by_model_bytes_and_settings(tmp_path):
    views = views_at(40, 30)
    model = write_model(tmp_path / "m.onnx")
    first = estimate_normals(model, views, tmp_path / "cache")
    stamps = {p.name: p.stat().st_mtime_ns for p in first.folder.iterdir()}
    again = estimate_normals(model, views, tmp_path / "cache")
    assert not first.cached and again.cached and again.folder == first.folder
    assert {p.name: p.stat().st_mtime_ns for p in again.folder.iterdir()} == stamps
    assert json.loads((first.folder / "meta.json").read_text())["model_sha256"] == again.meta["model_sha256"]

    write_model(tmp_path / "m.onnx", bias=BIAS + 0.1)  # same file name, other weights
    changed = estimate_normals(model, views, tmp_path / "cache")
    assert not changed.cached and changed.folder != first.folder
    want, _ = expected_prior(views[0].image, NormalModelConfig(), views[0].camera, bias=BIAS + 0.1)
    np.testing.assert_allclose(np.load(changed.folder / "000000.npy"), want, atol=2e-6)
    other = estimate_normals(model, views, tmp_path / "cache", NormalModelConfig(axes="opengl"))
    assert not other.cached and other.folder not in (first.folder, changed.folder)


# -- errors --------------------------------------------------------------------------------------

def test_errors_name_the_missing_file_the_extra_and_the_shapes(tmp_path, monkeypatch):
    views = views_at(40, 30)
    with pytest.raises(FileNotFoundError, match="nothere.onnx"):
        estimate_normals(tmp_path / "nothere.onnx", views, tmp_path / "cache")
    model = write_model(tmp_path / "m.onnx")
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "onnxruntime", None)  # import fails as if not installed
        with pytest.raises(ModuleNotFoundError, match=r'pip install "dpgs-ti\[onnx\]"'):
            estimate_normals(model, views, tmp_path / "cache")
    fixed = write_model(tmp_path / "fixed.onnx", in_shape=(1, 3, 24, 24))
    with pytest.raises(ValueError, match=r"input image has shape \[1, 3, 24, 24\].*\[1, 3, 30, 40\]"):
        estimate_normals(fixed, views, tmp_path / "cache")  # the generic preset keeps the photo's size
    with pytest.raises(ValueError, match=r"input image has shape \[batch, 3, h, w\].*layout NHWC"):
        estimate_normals(model, views, tmp_path / "cache", NormalModelConfig(layout="NHWC"))
    with pytest.raises(ValueError, match=r"1 input\(s\) \(image \[batch, 3, h, w\]\).*intrinsics"):
        estimate_normals(model, views, tmp_path / "cache", NormalModelConfig(intrinsics_input=True))
    two = write_model(tmp_path / "two.onnx", out_channels=2)
    with pytest.raises(ValueError, match=r"two.onnx: output normal has shape \[n, 2, .*>= 3 channels in layout NCHW"):
        estimate_normals(two, views, tmp_path / "cache")
    with pytest.raises(ValueError, match=r"output_index = 1, but the model has 1 output"):
        estimate_normals(model, views, tmp_path / "cache", NormalModelConfig(output_index=1))
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.onnx: onnxruntime cannot load the model"):
        estimate_normals(tmp_path / "junk.onnx", views, tmp_path / "cache")
    with pytest.raises(ValueError, match=r"NormalModelConfig.output_range = '0..255'"):
        estimate_normals(model, views, tmp_path / "cache", NormalModelConfig(output_range="0..255"))


# -- the pipeline's choice ---------------------------------------------------------------------

def test_choice_order(tmp_path):
    plain, own = tmp_path / "plain", tmp_path / "own"
    plain.mkdir()
    (own / "normal").mkdir(parents=True)
    cases = [(plain, None, None, "patchmatch"), (own, None, None, "scene"), (own, "p", None, "given"),
             (plain, None, "m.onnx", "model"), (own, None, "m.onnx", "model")]
    for folder, normals, model, want in cases:
        assert choose_normal_prior(PriorChoiceConfig(normals=normals, model=model), folder) == want
    with pytest.raises(ValueError, match="not both"):
        choose_normal_prior(PriorChoiceConfig(normals="p", model="m.onnx"), own)


def test_prepare_scene_uses_the_model_at_the_training_resolution(tmp_path):
    """A 64x48 DTU-layout scene with its own normal/ folder, trained at 32x24: the model wins, sees
    the full-size photos, its priors land on the training views; the second run reuses the cache."""
    from dpgs_ti.config import resolve_run
    from tests.plane_scene import plane_cameras, write_dtu

    scene_dir = tmp_path / "scene"
    write_dtu(scene_dir, plane_cameras(3, 64, 48))
    (scene_dir / "normal").mkdir()
    model = write_model(tmp_path / "tiny.onnx")
    opts = RunOptions(scene=str(scene_dir), views=(0, 1, 2))
    config = resolve_run("quick", {"resolution": (32, 24), "prior": {"model": str(model)}})
    prepared = prepare_scene(opts, config, RunFolder(tmp_path / "out"))
    assert prepared.prior_used == "model:tiny.onnx" and prepared.training_downscale == 2 and prepared.dense is None
    summary = prepared.normal_model
    assert not summary["cached"] and summary["folder"].startswith(str(scene_dir / "dpgs_cache" / "normal_model"))
    for view in prepared.scene.views:
        stored = np.load(f"{summary['folder']}/{view.name}.npy")
        assert view.normal_prior.shape == (24, 32, 3)
        np.testing.assert_allclose(view.normal_prior, stored, atol=1e-6)
        np.testing.assert_array_equal(view.normal_prior_confidence, 1.0)
    again = prepare_scene(opts, config, RunFolder(tmp_path / "out2")).normal_model
    assert again["cached"] and again["folder"] == summary["folder"]


def test_attach_priors_made_at_the_training_resolution(tmp_path):
    """Priors written for downscaled views (PatchMatch's, the model's) load onto those views."""
    from scenes import load_scene
    from tests.plane_scene import plane_cameras, write_dtu

    write_dtu(tmp_path / "scene", plane_cameras(2, 64, 48))
    scene = load_scene(tmp_path / "scene", views=[0, 1], downscale=2)
    folder = tmp_path / "priors"
    folder.mkdir()
    for view in scene.views:
        stored = np.zeros((24, 32, 4), np.float32)
        stored[..., 2], stored[..., 3] = 1.0, 0.5  # facing away: turned round on loading
        np.save(folder / f"{view.name}.npy", stored)
    attach_normal_priors(scene, folder)
    for view, facts in zip(scene.views, scene.meta["per_view"]):
        np.testing.assert_array_equal(view.normal_prior, np.broadcast_to([0.0, 0.0, -1.0], (24, 32, 3)))
        np.testing.assert_array_equal(view.normal_prior_confidence, 0.5)
        assert facts["normal_prior_flipped"] == 1.0
    assert scene.meta["normal_prior"]["folder"] == str(folder)
