"""Checks made before any work: each names the bad option, file or view, so that a run fails in
seconds rather than after PatchMatch or training (README "When something is wrong").

check_options:        duplicate view indices, contradicting flags;
check_output_folder:  --out is a file, cannot be created or written, holds another run's outputs;
check_scene:          a view's mask is empty, no camera sees the scene's bounding sphere;
check_initial_points: no initial point projects into any view.
"""

from __future__ import annotations

import shutil
import tempfile

import numpy as np

from dpgs_ti.run_folder import RunFolder

def check_options(views, resume: bool, overwrite: bool, resume_with_changes: bool, init: str | None = None):
    """ValueError for view indices given twice, an unknown initialisation and flags that
    contradict each other."""
    from scenes.init_points import INIT_CHOICES

    known = (*INIT_CHOICES, "colmap-dense")
    if init is not None and init not in known and not str(init).lower().endswith(".ply"):
        raise ValueError(f"--init {init}: expected one of {', '.join(known)} or a .ply file")
    if views is not None:
        views = [int(v) for v in views]
        twice = sorted({v for v in views if views.count(v) > 1})
        if twice:
            raise ValueError(f"--views {','.join(map(str, views))}: view {', '.join(map(str, twice))} given more "
                             f"than once")
    if resume and overwrite:
        raise ValueError("--resume continues the run in --out, --overwrite replaces it: give one of them")
    if resume_with_changes and not resume:
        raise ValueError("--resume-with-changes needs --resume")


def check_output_folder(run: RunFolder, resume: bool, overwrite: bool) -> list:
    """Make sure the run folder can take this run's outputs: it is (or can be made) a writable folder,
    and it holds no other run's outputs (run_folder.RUN_OUTPUTS) unless ``resume`` (continue that
    run) or ``overwrite`` (those outputs are deleted here). Creates the folder; returns the names of
    the outputs found."""
    out = run.path
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as err:
        raise ValueError(f"--out {out}: not a writable folder ({err.strerror or err})") from None
    found = run.outputs()
    if found and not (resume or overwrite):
        raise ValueError(f"--out {out} holds another run's outputs ({', '.join(found)}); give --resume to "
                         f"continue that run, --overwrite to replace it, or another --out")
    if overwrite:
        for name in found:
            path = out / name
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    return found


def _sees_sphere(camera, centre: np.ndarray, radius: float) -> bool:
    """Whether the sphere (world frame) reaches into the camera's view cone: the angle between
    the optical axis and the direction to the centre, less the sphere's angular radius, is below
    the largest angle of an image corner's ray (a cone around the image, so a slight over-estimate)."""
    local = camera.to_camera(centre[None])[0]
    distance = float(np.linalg.norm(local))
    if distance <= radius:
        return True
    to_centre = np.arccos(np.clip(local[2] / distance, -1.0, 1.0))
    corners = np.array([[(x - camera.cx) / camera.fx, (y - camera.cy) / camera.fy, 1.0]
                        for x in (0, camera.width) for y in (0, camera.height)])
    half_cone = np.arccos(1.0 / np.linalg.norm(corners, axis=1)).max()
    return to_centre - np.arcsin(radius / distance) < half_cone


def check_scene(scene):
    """ValueError when a view's mask has no foreground pixel or no camera sees the scene's
    bounding sphere (scale_mat: centre and radius, world frame)."""
    for view in scene.views:
        if view.mask is not None and not view.mask.any():
            raise ValueError(f"scene {scene.source}: every mask pixel of view {view.index} is empty (no "
                             f"foreground to reconstruct)")
    if not any(_sees_sphere(c, scene.unit_center, scene.unit_scale) for c in scene.cameras):
        raise ValueError(f"scene {scene.source}: no camera sees the scene's bounding sphere (centre "
                         f"{np.round(scene.unit_center, 3).tolist()}, radius {scene.unit_scale:.4g}): the cameras "
                         f"face away from it, or cameras and scale_mat disagree")


def check_initial_points(scene, xyz: np.ndarray, source: str):
    """ValueError when none of the (N, 3) world-frame points ``xyz`` lies in front of a camera and
    inside its image."""
    for camera in scene.cameras:
        uv, z = camera.project(xyz)
        with np.errstate(invalid="ignore"):
            inside = ((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width)
                      & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height))
        if inside.any():
            return
    raise ValueError(f"initial points {source}: none of the {len(xyz)} points projects into any view (are they "
                     f"in the scene's world frame and units?)")
