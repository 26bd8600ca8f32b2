"""Normal priors from files, checked and converted to ours: camera frame, unit, facing the camera.

A prior is one file per view, named after the image (``000000.npy`` or ``000000.png``; for DTU the
3-digit ``000.*`` naming is accepted too), in a folder the user names. Formats [data §3]:

* ``.npy`` float: (H, W, 3) or (3, H, W); a 4th channel, (H, W, 4) or (4, H, W), is a confidence
  in [0, 1].
* ``.png`` 8- or 16-bit RGB, each channel mapped from [0, max] to [-1, 1]; an alpha channel is a
  confidence (alpha / max).

The stored vectors are in the view's camera frame or in the world frame (``frame``), with axes
given by ``axes`` (see ``NormalPriorConfig``). A pixel whose stored components are all exactly zero,
or whose confidence is 0, carries no prior: its confidence is 0 and its normal (0, 0, -1). Any other
pixel must be finite and of unit length within the format's tolerance, else the load fails naming
the file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpgs_ti.camera import Camera
from dpgs_ti.config import NormalPriorConfig
from scenes.imageio import read_raw

AXES_PRESETS = {"opencv": "+x+y+z", "opengl": "+x-y-z"}
FRAMES = ("camera", "world")
SUFFIXES = (".npy", ".png")


@dataclass(frozen=True)
class NormalSource:
    """Where a scene's normal priors are: a folder (absolute, or relative to the scene folder)."""

    folder: Path
    frame: str = NormalPriorConfig.frame
    axes: str = NormalPriorConfig.axes


@dataclass
class NormalPrior:
    """A loaded prior. normals: (H, W, 3) float32 unit, camera frame, facing the camera.

    confidence: (H, W) float32 in [0, 1] (0 where the file has no prior); path: the file;
    flipped_fraction: share of the valid pixels that had to be turned to face the camera.
    """

    normals: np.ndarray
    confidence: np.ndarray
    path: Path
    flipped_fraction: float


def axes_matrix(axes: str) -> np.ndarray:
    """(3, 3) signed permutation M with ours = M @ stored, from "opencv", "opengl" or e.g. "+x-y-z".

    The k-th signed letter says which of our axes the k-th stored component measures.
    """
    spec = AXES_PRESETS.get(axes, axes)
    parts = re.fullmatch(r"([+-])([xyz])([+-])([xyz])([+-])([xyz])", spec or "")
    if parts is None or sorted(spec[1::2]) != ["x", "y", "z"]:
        raise ValueError(f"normal axes {axes!r}: expected 'opencv', 'opengl' or a signed permutation like '+x-y-z'")
    M = np.zeros((3, 3))
    for k in range(3):
        sign, letter = parts.group(2 * k + 1), parts.group(2 * k + 2)
        M["xyz".index(letter), k] = 1.0 if sign == "+" else -1.0
    return M


def find_prior_file(folder: Path, stems: list[str]) -> Path:
    """The one prior file in ``folder`` named by one of ``stems`` (.npy or .png)."""
    found = [folder / f"{s}{suf}" for s in stems for suf in SUFFIXES if (folder / f"{s}{suf}").is_file()]
    if not found:
        tried = ", ".join(f"{s}{suf}" for s in stems for suf in SUFFIXES)
        raise FileNotFoundError(f"missing normal prior in {folder} (tried {tried})")
    if len(found) > 1:
        raise ValueError(f"ambiguous normal prior in {folder}: {', '.join(p.name for p in found)}")
    return found[0]


def _read_stored(path: Path, height: int, width: int, config: NormalPriorConfig):
    """(H, W, 3) float64 stored vectors, (H, W) confidence or None, (H, W) no-data mask, tolerance."""
    if path.suffix == ".npy":
        arr = np.load(path)
        if arr.ndim == 3 and arr.shape[:2] == (height, width) and arr.shape[2] in (3, 4):
            hwc = arr
        elif arr.ndim == 3 and arr.shape[1:] == (height, width) and arr.shape[0] in (3, 4):
            hwc = np.moveaxis(arr, 0, 2)
        else:
            raise ValueError(f"{path}: normal map has shape {arr.shape}, expected ({height}, {width}, 3|4) "
                             f"or (3|4, {height}, {width}) for the view's {width}x{height} image")
        if not np.issubdtype(hwc.dtype, np.floating):
            raise ValueError(f"{path}: normal map type {hwc.dtype}, expected float")
        hwc = hwc.astype(np.float64)
        vec = hwc[..., :3]
        empty = np.all(vec == 0.0, axis=2)
        tol = config.unit_tolerance_float
    elif path.suffix == ".png":
        raw = read_raw(path)
        if raw.dtype not in (np.uint8, np.uint16) or raw.ndim != 3 or raw.shape[2] not in (3, 4):
            raise ValueError(f"{path}: normal PNG must be 8- or 16-bit RGB(A), got {raw.dtype} {raw.shape}")
        if raw.shape[:2] != (height, width):
            raise ValueError(f"{path}: normal map is {raw.shape[1]}x{raw.shape[0]}, "
                             f"expected the view's {width}x{height}")
        top = 255.0 if raw.dtype == np.uint8 else 65535.0
        rgba = raw[..., [2, 1, 0, 3][: raw.shape[2]]].astype(np.float64)
        empty = np.all(rgba[..., :3] == 0, axis=2)
        vec = rgba[..., :3] / top * 2.0 - 1.0
        hwc = np.concatenate([vec, rgba[..., 3:] / top], axis=2)
        tol = config.unit_tolerance_8bit if raw.dtype == np.uint8 else config.unit_tolerance_16bit
    else:
        raise ValueError(f"{path}: normal prior must be .npy or .png")
    if not np.all(np.isfinite(hwc)):
        bad = np.argwhere(~np.all(np.isfinite(hwc), axis=2))[0]
        raise ValueError(f"{path}: normal map contains NaN or inf (first at row {bad[0]}, column {bad[1]})")
    confidence = hwc[..., 3] if hwc.shape[2] == 4 else None
    if confidence is not None and (confidence.min() < 0.0 or confidence.max() > 1.0):
        raise ValueError(f"{path}: confidence channel outside [0, 1] "
                         f"(range {confidence.min():.3g} .. {confidence.max():.3g})")
    return vec, confidence, empty, tol


def load_normal_prior(path: Path, camera: Camera, frame: str = NormalPriorConfig.frame,
                      axes: str = NormalPriorConfig.axes, config: NormalPriorConfig = NormalPriorConfig()) -> NormalPrior:
    """Read one normal-prior file for ``camera`` and convert it to ours (see the module docstring).

    path: .npy or .png file; camera: the view's camera (its size must match the file);
    frame: "camera" or "world" (world vectors are rotated by camera.R); axes: see ``axes_matrix``.
    """
    path = Path(path)
    if frame not in FRAMES:
        raise ValueError(f"normal prior frame {frame!r}: expected one of {FRAMES}")
    if not path.is_file():
        raise FileNotFoundError(f"missing normal prior file {path}")
    vec, confidence, empty, tol = _read_stored(path, camera.height, camera.width, config)
    valid = ~empty if confidence is None else (~empty & (confidence > 0.0))
    norm = np.linalg.norm(vec, axis=2)
    off = valid & (np.abs(norm - 1.0) > tol)
    if off.any():
        r, c = np.argwhere(off)[0]
        raise ValueError(f"{path}: {int(off.sum())} normals are not unit length within {tol:g} "
                         f"(e.g. |n| = {norm[r, c]:.4f} at row {r}, column {c})")
    n = vec / np.where(valid, norm, 1.0)[..., None]
    n = n @ axes_matrix(axes).T
    if frame == "world":
        n = n @ camera.R.T
    away = valid & (np.einsum("hwk,hwk->hw", n, camera.pixel_rays()) > 0.0)
    n = np.where(away[..., None], -n, n)
    n = np.where(valid[..., None], n, np.array([0.0, 0.0, -1.0]))
    conf = valid.astype(np.float64) if confidence is None else np.where(valid, confidence, 0.0)
    flipped = float(away.sum() / max(valid.sum(), 1))
    return NormalPrior(n.astype(np.float32), conf.astype(np.float32), path, flipped)


def attach_normal_priors(scene, folder, frame: str = "camera", axes: str = "opencv",
                         config: NormalPriorConfig = NormalPriorConfig()) -> None:
    """Give every view of ``scene`` (a scenes.scene.Scene) the prior ``folder/<view name>.npy|png``,
    read at the view's own (training) resolution: priors made for the loaded views, such as
    PatchMatch's or a learned model's. Records the folder and per-view files in ``scene.meta`` as
    the loaders do."""
    folder = Path(folder)
    per_view = scene.meta.setdefault("per_view", [{} for _ in scene.views])
    for view, facts in zip(scene.views, per_view):
        loaded = load_normal_prior(find_prior_file(folder, [view.name]), view.camera, frame, axes, config)
        view.normal_prior, view.normal_prior_confidence = loaded.normals, loaded.confidence
        facts.update(normal_prior_file=str(loaded.path), normal_prior_flipped=loaded.flipped_fraction)
    scene.meta["normal_prior"] = {"folder": str(folder), "frame": frame, "axes": axes}
