"""Normal priors from a learned estimator exported to ONNX (optional; ``pip install "dpgs-ti[onnx]"``).

``estimate_normals(model, views, cache_root, config)`` runs the model through onnxruntime (CPU, or
CUDA when onnxruntime has it and the arch is cuda) on every view's photo, as ``NormalModelConfig``
says (input size, padding, normalisation, layout; presets in ``config.NORMAL_MODEL_PRESETS``), and
turns each output into a prior of ours: the padding cropped off, resized to the view's training
resolution, mapped to [-1, 1], converted to OpenCV camera axes, renormalised and turned to face the
camera. The maps are written as ``<view name>.npy``, (H, W, 3) float32, the format
``scenes.normal_prior_files.load_normal_prior`` reads with frame "camera" and axes "opencv" (a zero vector, where
the model gave no direction, carries no prior), into the cache folder
``cache_root/<model stem>-<key>/``. The key hashes the model file's bytes, the settings, and each
view's name, photo and both cameras, so a second run on the same scene with the same model reuses the
folder (``NormalModelRun.cached``) and any change to one of them makes a new one.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import NormalModelConfig
from scenes.normal_prior_files import axes_matrix

LAYOUTS = ("NCHW", "NHWC")
RESIZES = ("stretch", "fit")
OUTPUT_RANGES = ("-1..1", "0..1")
INPUT_TYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16}
META = "meta.json"
MIN_NORM = 1e-6  # an output vector shorter than this has no direction: no prior at that pixel


@dataclass
class NormalModelRun:
    """Where the priors are and how they were made.

    folder: the prior folder (``<view name>.npy``); cached: True when an earlier run's folder was
    reused; meta: the facts of the run that wrote it (model file and sha256, settings, provider,
    seconds, per view the fraction of pixels without a direction), as in ``folder/meta.json``.
    """

    folder: Path
    cached: bool
    meta: dict

    def summary(self) -> dict:
        return {"folder": str(self.folder), "cached": self.cached, **self.meta}


@dataclass(frozen=True)
class NetworkFrame:
    """Where a photo of size (width, height) lies in the network's input image.

    resized: (height, width) of the photo after the resize; size: (height, width) of the network
    image; top, left: offset of the resized photo in it (the rest is padding).
    """

    resized: tuple
    size: tuple
    top: int
    left: int

    @staticmethod
    def of(width: int, height: int, config: NormalModelConfig) -> "NetworkFrame":
        if config.input_size is None:
            resized = (height, width)
        elif config.resize == "stretch":
            resized = tuple(config.input_size)
        else:  # "fit": keep the aspect ratio (sizes truncated as Metric3D's hubconf.py does)
            s = min(config.input_size[0] / height, config.input_size[1] / width)
            resized = (int(height * s), int(width * s))
        base = resized if config.input_size is None else tuple(config.input_size)
        m = config.pad_multiple
        size = (-(-base[0] // m) * m, -(-base[1] // m) * m)
        return NetworkFrame(resized, size, (size[0] - resized[0]) // 2, (size[1] - resized[1]) // 2)

    def intrinsics(self, camera: Camera) -> np.ndarray:
        """(3, 3) K of the network image: the camera resized (pixel centres kept, README
        conventions) and shifted by the padding."""
        sx, sy = self.resized[1] / camera.width, self.resized[0] / camera.height
        return np.array([[camera.fx * sx, 0.0, (camera.cx + 0.5) * sx - 0.5 + self.left],
                         [0.0, camera.fy * sy, (camera.cy + 0.5) * sy - 0.5 + self.top],
                         [0.0, 0.0, 1.0]])


def check_config(config: NormalModelConfig) -> None:
    """ValueError naming the first setting of ``config`` that cannot work."""
    def bad(name, expected):
        raise ValueError(f"NormalModelConfig.{name} = {getattr(config, name)!r}: expected {expected}")

    size = config.input_size
    if size is not None and not (len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        bad("input_size", "None or (height, width), two positive integers")
    if config.resize not in RESIZES:
        bad("resize", " or ".join(RESIZES))
    if not (isinstance(config.pad_multiple, int) and config.pad_multiple >= 1):
        bad("pad_multiple", "a positive integer")
    if config.channel_order not in ("rgb", "bgr"):
        bad("channel_order", "'rgb' or 'bgr'")
    for name in ("pad_rgb", "mean", "std"):
        if len(getattr(config, name)) != 3:
            bad(name, "three numbers")
    if not all(s != 0 for s in config.std):
        bad("std", "non-zero values")
    if config.layout not in LAYOUTS:
        bad("layout", " or ".join(LAYOUTS))
    if config.output_layout not in LAYOUTS:
        bad("output_layout", " or ".join(LAYOUTS))
    if config.output_range not in OUTPUT_RANGES:
        bad("output_range", " or ".join(OUTPUT_RANGES))
    if not (isinstance(config.output_index, int) and config.output_index >= 0):
        bad("output_index", "a non-negative integer")
    axes_matrix(config.axes)  # raises naming the axes


def _onnxruntime():
    try:
        import onnxruntime
    except ImportError as err:
        raise ModuleNotFoundError('--normal-model needs onnxruntime, an optional dependency: '
                                  'pip install "dpgs-ti[onnx]"') from err
    return onnxruntime


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def _camera_key(camera: Camera) -> list:
    return [camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy]


def cache_key(model_sha256: str, config: NormalModelConfig, views, source_views) -> str:
    """16 hex digits of the sha256 over everything the priors depend on."""
    per_view = [{"name": v.name, "camera": _camera_key(v.camera), "source_camera": _camera_key(s.camera),
                 "photo": hashlib.sha256(np.ascontiguousarray(s.image, dtype=np.float32).tobytes()).hexdigest()}
                for v, s in zip(views, source_views)]
    text = json.dumps({"model": model_sha256, "config": asdict(config), "views": per_view}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _shape_text(node) -> str:
    return "[" + ", ".join(str(d) if d is not None else "?" for d in node.shape) + "]"


def check_model(session, config: NormalModelConfig, frame: NetworkFrame, path: Path) -> None:
    """ValueError when the model's declared inputs/outputs cannot take/give what ``config`` says;
    symbolic (dynamic) dimensions are accepted. frame: the network image of the first view."""
    inputs, outputs = session.get_inputs(), session.get_outputs()
    want = 2 if config.intrinsics_input else 1
    listing = ", ".join(f"{i.name} {_shape_text(i)}" for i in inputs)
    if len(inputs) != want:
        raise ValueError(f"{path}: the model has {len(inputs)} input(s) ({listing}); the settings expect "
                         f"{'the image and the (1, 3, 3) intrinsics' if want == 2 else 'one, the image'} "
                         f"(NormalModelConfig.intrinsics_input = {config.intrinsics_input})")
    image = inputs[0]
    if image.type not in INPUT_TYPES:
        raise ValueError(f"{path}: input {image.name} is {image.type}; expected tensor(float) or tensor(float16)")
    shape = list(image.shape)
    expect = [1, 3, *frame.size] if config.layout == "NCHW" else [1, *frame.size, 3]
    if len(shape) != 4 or any(isinstance(d, int) and d != e for d, e in zip(shape, expect)):
        raise ValueError(f"{path}: input {image.name} has shape {_shape_text(image)}; the settings feed "
                         f"{expect} (layout {config.layout}, input_size {config.input_size}, "
                         f"pad_multiple {config.pad_multiple})")
    if want == 2 and (len(inputs[1].shape) != 3 or any(isinstance(d, int) and d != e
                                                         for d, e in zip(inputs[1].shape, (1, 3, 3)))):
        raise ValueError(f"{path}: input {inputs[1].name} has shape {_shape_text(inputs[1])}; "
                         f"the intrinsics are fed as [1, 3, 3]")
    if config.output_index >= len(outputs):
        raise ValueError(f"{path}: NormalModelConfig.output_index = {config.output_index}, but the model has "
                         f"{len(outputs)} output(s): {', '.join(o.name + ' ' + _shape_text(o) for o in outputs)}")
    out = outputs[config.output_index]
    channel = 1 if config.output_layout == "NCHW" else 3
    if len(out.shape) != 4 or (isinstance(out.shape[channel], int) and out.shape[channel] < 3) \
            or (isinstance(out.shape[0], int) and out.shape[0] != 1):
        raise ValueError(f"{path}: output {out.name} has shape {_shape_text(out)}; expected a batch of 1 and "
                         f">= 3 channels in layout {config.output_layout}")


def network_input(image: np.ndarray, frame: NetworkFrame, config: NormalModelConfig, dtype) -> np.ndarray:
    """(H, W, 3) RGB in [0, 1] -> the network's (1, ...) input array."""
    h, w = frame.resized
    if (h, w) != image.shape[:2]:
        shrink = h * w < image.shape[0] * image.shape[1]
        image = cv2.resize(image.astype(np.float32), (w, h),
                           interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    canvas = np.empty((*frame.size, 3), dtype=np.float64)
    canvas[...] = np.asarray(config.pad_rgb, dtype=np.float64)
    canvas[frame.top:frame.top + h, frame.left:frame.left + w] = image
    if config.channel_order == "bgr":
        canvas = canvas[..., ::-1]
    x = (canvas * config.scale - np.asarray(config.mean)) / np.asarray(config.std)
    x = x if config.layout == "NHWC" else np.moveaxis(x, 2, 0)
    return np.ascontiguousarray(x[None], dtype=dtype)


def prior_from_output(output: np.ndarray, frame: NetworkFrame, camera: Camera,
                      config: NormalModelConfig, path: Path) -> tuple[np.ndarray, float]:
    """The model's raw output -> ((H, W, 3) float32 prior of ``camera``'s size, fraction of pixels
    without a direction). Unit, OpenCV camera axes, facing the camera; zero where no direction."""
    if output.ndim != 4 or output.shape[0] != 1:
        raise ValueError(f"{path}: output {config.output_index} has shape {list(output.shape)}; expected a batch of 1")
    hwc = output[0] if config.output_layout == "NHWC" else np.moveaxis(output[0], 0, 2)
    if hwc.shape[2] < 3:
        raise ValueError(f"{path}: output {config.output_index} has shape {list(output.shape)}: "
                         f"{hwc.shape[2]} channel(s) in layout {config.output_layout}, expected >= 3")
    v = hwc[..., :3].astype(np.float32)
    if config.output_range == "0..1":
        v = 2.0 * v - 1.0
    if v.shape[:2] != frame.size:  # an output at another resolution covers the same network image
        v = cv2.resize(v, (frame.size[1], frame.size[0]), interpolation=cv2.INTER_LINEAR)
    h, w = frame.resized
    v = v[frame.top:frame.top + h, frame.left:frame.left + w]
    if (h, w) != (camera.height, camera.width):
        shrink = camera.height * camera.width < h * w
        v = cv2.resize(np.ascontiguousarray(v), (camera.width, camera.height),
                       interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    n = v.astype(np.float64) @ axes_matrix(config.axes).T
    norm = np.linalg.norm(n, axis=2)
    valid = np.isfinite(norm) & (norm > MIN_NORM)
    n = np.where(valid[..., None], n / np.where(valid, norm, 1.0)[..., None], 0.0)
    away = np.einsum("hwk,hwk->hw", n, camera.pixel_rays()) > 0.0
    n = np.where(away[..., None], -n, n)
    return n.astype(np.float32), float(1.0 - valid.mean())


def _providers(ort, arch: str) -> list[str]:
    if arch == "cuda" and "CUDAExecutionProvider" in ort.get_available_providers():
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


def estimate_normals(model_path, views, cache_root, config: NormalModelConfig = NormalModelConfig(),
                     arch: str = "cpu", source_views=None) -> NormalModelRun:
    """Normal priors of ``views`` (scenes.scene.View: the training cameras and names) from the ONNX
    model at ``model_path``, cached under ``cache_root`` (see the module docstring).

    source_views: the same views at the resolution fed to the network (e.g. the photos before the
    training downscale; default ``views``). arch: "cuda" uses onnxruntime's CUDA provider when
    installed. Raises FileNotFoundError (no model file), ModuleNotFoundError (no onnxruntime) and
    ValueError (settings, or the model's inputs/outputs not matching them), each naming the culprit.
    """
    check_config(config)
    model_path = Path(model_path)
    if not model_path.is_file():
        raise FileNotFoundError(f"normal model {model_path} does not exist")
    source_views = views if source_views is None else source_views
    if len(source_views) != len(views) or any(s.name != v.name for s, v in zip(source_views, views)):
        raise ValueError("estimate_normals: source_views must be the same views as views, in the same order")
    if any(not v.name for v in views):
        raise ValueError("estimate_normals: a view has no name (the prior file is named after its image)")
    sha = file_sha256(model_path)
    folder = Path(cache_root) / f"{model_path.stem}-{cache_key(sha, config, views, source_views)}"
    if (folder / META).is_file() and all((folder / f"{v.name}.npy").is_file() for v in views):
        return NormalModelRun(folder, True, json.loads((folder / META).read_text()))

    ort = _onnxruntime()
    t0 = time.perf_counter()
    try:
        session = ort.InferenceSession(str(model_path), providers=_providers(ort, arch))
    except Exception as err:  # onnxruntime raises its own types for unreadable or invalid models
        raise ValueError(f"{model_path}: onnxruntime cannot load the model: {err}") from err
    first = source_views[0].camera
    check_model(session, config, NetworkFrame.of(first.width, first.height, config), model_path)
    inputs = session.get_inputs()
    dtype = INPUT_TYPES[inputs[0].type]
    out_name = session.get_outputs()[config.output_index].name
    work = folder.with_name(folder.name + ".partial")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    empty = []
    for view, source in zip(views, source_views):
        frame = NetworkFrame.of(source.camera.width, source.camera.height, config)
        feed = {inputs[0].name: network_input(source.image, frame, config, dtype)}
        if config.intrinsics_input:
            feed[inputs[1].name] = frame.intrinsics(source.camera)[None].astype(np.float32)
        try:
            (output,) = session.run([out_name], feed)
        except Exception as err:  # onnxruntime's errors for shapes the graph cannot take
            raise ValueError(f"{model_path}: running the model on view {view.name} "
                             f"(input {list(feed[inputs[0].name].shape)}) failed: {err}") from err
        prior, no_direction = prior_from_output(np.asarray(output), frame, view.camera, config, model_path)
        np.save(work / f"{view.name}.npy", prior)
        empty.append(no_direction)
    meta = {"model": model_path.name, "model_sha256": sha, "config": asdict(config),
            "provider": session.get_providers()[0], "seconds": time.perf_counter() - t0,
            "views": [v.name for v in views], "no_direction_fraction": empty}
    (work / META).write_text(json.dumps(meta, indent=2))
    shutil.rmtree(folder, ignore_errors=True)  # an incomplete folder of the same key
    work.rename(folder)
    return NormalModelRun(folder, False, meta)
