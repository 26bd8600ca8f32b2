"""Test data: a textured plane z = 0 (world mm) seen by a few cameras, rendered analytically in numpy,
written in the DTU/IDR layout or as a COLMAP model. Everything here is the independent reference
the loader and initialisation tests compare against.

The texture is value noise (4 octaves, 3-24 mm) so that SIFT finds features; the "object" mask is
the disc of radius DISC_RADIUS_MM around the origin of the plane.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from dpgs_ti.camera import Camera

DISC_RADIUS_MM = 90.0
SCALE_MAT = np.array([[150.0, 0, 0, 4.0], [0, 150.0, 0, -3.0], [0, 0, 150.0, 10.0], [0, 0, 0, 1]])


def plane_cameras(n_views: int, width: int, height: int, distance: float = 600.0,
                  azimuth_step_deg: float = 8.0) -> list[Camera]:
    """Cameras on a ring at elevation 60 deg looking at the origin, DTU-like intrinsics scaled to the size."""
    fx = 2892.0 * width / 1600.0
    cams = []
    for k in range(n_views):
        az = np.radians(azimuth_step_deg * (k - (n_views - 1) / 2.0))
        el = np.radians(60.0)
        eye = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        cams.append(Camera.look_at(eye, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], fx, fx * 0.997,
                                   width * 0.51, height * 0.52, width, height, name=f"{k:06d}"))
    return cams


def value_noise(xy: np.ndarray, seed: int = 0) -> np.ndarray:
    """(..., 2) plane coordinates in mm -> (..., 3) albedo in [0.05, 0.95], smooth value noise.

    4 octaves (cells of 24, 12, 6, 3 mm, weights 0.8^k) with the contrast stretched 2.5x: without
    the stretch SIFT finds ten times fewer keypoints.
    """
    rng = np.random.default_rng(seed)
    cells = (24.0, 12.0, 6.0, 3.0)
    lattice = rng.random((len(cells), 64, 64, 3))
    out = np.zeros(xy.shape[:-1] + (3,))
    for octave, cell in enumerate(cells):
        g = xy / cell
        g0 = np.floor(g)
        f = g - g0
        f = f * f * (3.0 - 2.0 * f)
        i0 = g0.astype(np.int64) % 64
        i1 = (i0 + 1) % 64
        lat = lattice[octave]
        v00, v10 = lat[i0[..., 0], i0[..., 1]], lat[i1[..., 0], i0[..., 1]]
        v01, v11 = lat[i0[..., 0], i1[..., 1]], lat[i1[..., 0], i1[..., 1]]
        fx, fy = f[..., :1], f[..., 1:]
        out += 0.8 ** octave * ((v00 * (1 - fx) + v10 * fx) * (1 - fy) + (v01 * (1 - fx) + v11 * fx) * fy)
    out /= sum(0.8 ** o for o in range(len(cells)))
    return np.clip((out - 0.5) * 2.5 + 0.5, 0.05, 0.95)


def render_plane(cam: Camera, seed: int = 0) -> dict:
    """image (H, W, 3) float, depth (H, W) mm, normal (H, W, 3) camera frame, mask (H, W) bool."""
    rays_cam = cam.pixel_rays()
    rays_world = rays_cam @ cam.R  # R^T r per pixel
    c = cam.center
    s = -c[2] / rays_world[..., 2]  # ray parameter = z-depth because r has z = 1
    xyz = c + s[..., None] * rays_world
    normal = np.broadcast_to(cam.R[:, 2], rays_cam.shape).copy()
    return {"image": value_noise(xyz[..., :2], seed), "depth": s, "normal": normal,
            "mask": np.linalg.norm(xyz[..., :2], axis=-1) < DISC_RADIUS_MM, "xyz": xyz}


def world_mat(cam: Camera, scale_mat: np.ndarray = SCALE_MAT) -> np.ndarray:
    """The IDR world_mat: P_world padded to 4x4 (P = world_mat @ scale_mat maps unit-sphere points)."""
    m = np.eye(4)
    m[:3] = cam.P
    return m


def write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.round(rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))


def write_dtu(out: Path, cams: list[Camera], mask_naming: str = "000", with_gt: bool = True,
              cameras_file: str = "cameras.npz", scan: int | None = 7, seed: int = 0) -> list[dict]:
    """Write the plane scene in the DTU layout; returns the renders (the reference)."""
    out = Path(out)
    renders, npz = [], {}
    for k, cam in enumerate(cams):
        r = render_plane(cam, seed)
        renders.append(r)
        write_png(out / "image" / f"{k:06d}.png", r["image"])
        mask_name = f"{k:03d}.png" if mask_naming == "000" else f"{k:06d}.png"
        write_png(out / "mask" / mask_name, np.repeat(r["mask"][..., None], 3, axis=2).astype(float))
        if with_gt:
            (out / "depth").mkdir(parents=True, exist_ok=True)
            (out / "normal_gt").mkdir(parents=True, exist_ok=True)
            np.save(out / "depth" / f"{k:06d}.npy", r["depth"].astype(np.float32))
            np.save(out / "normal_gt" / f"{k:06d}.npy", r["normal"].astype(np.float32))
        npz[f"world_mat_{k}"] = world_mat(cam)
        npz[f"scale_mat_{k}"] = SCALE_MAT
    np.savez(out / cameras_file, **npz)
    if scan is not None:
        (out / "scene.json").write_text(json.dumps({"scan": scan}))
    return renders


def write_colmap(out: Path, cams: list[Camera], binary: bool = True, seed: int = 0,
                 model: str = "PINHOLE") -> list[dict]:
    """Write the plane scene as a COLMAP model in out/sparse/0 with images in out/images."""
    out = Path(out)
    rec = pycolmap.Reconstruction()
    renders = []
    for k, cam in enumerate(cams):
        params = [cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5]  # COLMAP pixel centres are at +0.5
        if model == "OPENCV":
            params += [0.01, 0.0, 0.0, 0.0]
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=cam.width, height=cam.height,
                                                        params=params, camera_id=k + 1))
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(cam.R), cam.t)
        # names deliberately not in id order: views are sorted by name
        rec.add_image_with_trivial_frame(pycolmap.Image(name=f"img_{k:02d}.png", camera_id=k + 1,
                                                        image_id=len(cams) - k), pose)
        r = render_plane(cam, seed)
        renders.append(r)
        write_png(out / "images" / f"img_{k:02d}.png", r["image"])
    model_dir = out / "sparse" / "0"
    model_dir.mkdir(parents=True, exist_ok=True)
    (rec.write_binary if binary else rec.write_text)(str(model_dir))
    return renders
