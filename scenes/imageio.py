"""Reading images, masks and per-pixel arrays for the loaders, and integer block downscaling.

Every reader names the file in its error. Downscaling is by an integer factor f over f x f pixel
blocks, which matches ``Camera.scaled(f)`` exactly (new pixel centre (i, j) sits at old
((i + 0.5) f - 0.5, (j + 0.5) f - 0.5), the centre of the block).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def read_image(path: Path) -> np.ndarray:
    """An 8- or 16-bit RGB/gray image file -> (H, W, 3) float32 RGB in [0, 1]."""
    raw = read_raw(path)
    if raw.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"{path}: image type {raw.dtype} is not 8- or 16-bit")
    scale = 255.0 if raw.dtype == np.uint8 else 65535.0
    if raw.ndim == 2:
        raw = np.repeat(raw[..., None], 3, axis=2)
    if raw.ndim != 3 or raw.shape[2] not in (3, 4):
        raise ValueError(f"{path}: expected a gray, RGB or RGBA image, got shape {raw.shape}")
    rgb = cv2.cvtColor(raw[..., :3], cv2.COLOR_BGR2RGB)
    return (rgb.astype(np.float32) / np.float32(scale)).astype(np.float32)


def read_mask(path: Path) -> np.ndarray:
    """A mask image (any channel count; foreground = bright) -> (H, W) bool (value > half range)."""
    raw = read_raw(path)
    if raw.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"{path}: mask type {raw.dtype} is not 8- or 16-bit")
    half = 127 if raw.dtype == np.uint8 else 32767
    gray = raw if raw.ndim == 2 else raw[..., :3].max(axis=2)
    return gray > half


def read_raw(path: Path) -> np.ndarray:
    """The stored pixels of an image file, unchanged (cv2 channel order BGR[A])."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing image file {path}")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"{path}: not a readable image")
    return raw


def read_array(path: Path, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A .npy file that must have ``shape`` and finite values -> float32 array."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"missing {what} file {path}")
    arr = np.load(path)
    if tuple(arr.shape) != tuple(shape):
        raise ValueError(f"{path}: {what} has shape {tuple(arr.shape)}, expected {tuple(shape)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: {what} contains NaN or inf")
    return arr.astype(np.float32)


def check_downscale(factor, width: int, height: int, where) -> int:
    """The integer downscale factor, after checking that it divides the image size."""
    if int(factor) != factor or factor < 1:
        raise ValueError(f"{where}: downscale must be a positive integer, got {factor!r}")
    factor = int(factor)
    if width % factor or height % factor:
        raise ValueError(f"{where}: image size {width}x{height} is not divisible by downscale {factor}")
    return factor


def _blocks(a: np.ndarray, f: int) -> np.ndarray:
    h, w = a.shape[:2]
    return a.reshape(h // f, f, w // f, f, *a.shape[2:])


def downscale_image(image: np.ndarray, f: int) -> np.ndarray:
    """(H, W, C) -> (H/f, W/f, C): mean over f x f blocks (an area filter)."""
    if f == 1:
        return image
    return _blocks(image, f).mean(axis=(1, 3), dtype=np.float64).astype(image.dtype)


def downscale_mask(mask: np.ndarray, f: int) -> np.ndarray:
    """(H, W) bool -> (H/f, W/f) bool: foreground where more than half of the block is."""
    if f == 1:
        return mask
    return _blocks(mask, f).mean(axis=(1, 3)) > 0.5


def downscale_depth(depth: np.ndarray, f: int) -> np.ndarray:
    """(H, W) z-depth, 0 = empty -> (H/f, W/f): 1 / mean(1/z) over blocks that are fully valid, else 0.

    1/z is affine in image coordinates over a plane, so this is the exact depth at the block centre
    for planar surfaces (a plain mean of z is not).
    """
    if f == 1:
        return depth
    b = _blocks(depth.astype(np.float64), f)
    full = (b > 0).all(axis=(1, 3))
    with np.errstate(divide="ignore"):
        inv = np.where(b > 0, 1.0 / np.where(b > 0, b, 1.0), 0.0).mean(axis=(1, 3))
    return np.where(full, 1.0 / np.where(full, inv, 1.0), 0.0).astype(np.float32)


def downscale_normals(normals: np.ndarray, f: int, valid: np.ndarray | None = None):
    """(H, W, 3) unit normals -> (H/f, W/f, 3) normalised block means, and the block validity.

    valid: (H, W) bool pixels that carry a normal (None = all); a block is valid when all are.
    Returns (normals, valid) with invalid blocks set to (0, 0, -1) (facing the camera).
    """
    h, w = normals.shape[:2]
    if valid is None:
        valid = np.ones((h, w), dtype=bool)
    if f == 1:
        return normals, valid
    mean = _blocks(normals.astype(np.float64) * valid[..., None], f).sum(axis=(1, 3))
    full = _blocks(valid, f).all(axis=(1, 3))
    norm = np.linalg.norm(mean, axis=2, keepdims=True)
    ok = full & (norm[..., 0] > 1e-6)
    out = np.where(ok[..., None], mean / np.where(norm > 1e-6, norm, 1.0), np.array([0.0, 0.0, -1.0]))
    return out.astype(np.float32), ok
