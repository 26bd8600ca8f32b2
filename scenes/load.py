"""``load_scene``: one entry point that picks the loader from what the folder holds."""

from __future__ import annotations

from pathlib import Path

from dpgs_ti.config import NormalPriorConfig, SceneLoadConfig
from scenes.colmap import is_colmap_folder, load_colmap
from scenes.dtu import is_dtu_folder, load_dtu
from scenes.scene import Scene


def load_scene(path, views=None, n_views=None, downscale=1, normals=None, ground_truth=True,
               config: SceneLoadConfig = SceneLoadConfig(),
               prior_config: NormalPriorConfig = NormalPriorConfig()) -> Scene:
    """Load a scene folder: the DTU/IDR layout (image/ + cameras.npz) or a COLMAP model with images.

    views: view indices (DTU: into the sorted images, e.g. [22, 25, 28]; COLMAP: into the
    registered images sorted by name); n_views: COLMAP only, that many uniformly spaced views;
    downscale: integer factor; normals: None, a normal-prior folder or a priors.NormalSource;
    ground_truth: False leaves out a DTU scene's depth/ and normal_gt/ (photos and masks only);
    config: how the loader builds the cameras (a run's RunConfig.scene_load); prior_config: how the
    prior files are read (RunConfig.normal_prior).
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"scene folder {path} does not exist")
    dtu, colmap = is_dtu_folder(path), is_colmap_folder(path)
    if dtu and colmap:
        raise ValueError(f"{path} holds both a DTU layout and a COLMAP model; call load_dtu or load_colmap")
    if dtu:
        if n_views is not None:
            raise ValueError(f"{path}: n_views is for COLMAP scenes; a DTU scene takes views=[...]")
        return load_dtu(path, views=views, downscale=downscale, normals=normals, ground_truth=ground_truth,
                        config=config, prior_config=prior_config)
    if colmap:
        return load_colmap(path, views=views, n_views=n_views, downscale=downscale, normals=normals, config=config,
                           prior_config=prior_config)
    raise ValueError(f"{path} is neither a DTU layout (image/ and cameras.npz or cameras_sphere.npz) "
                     f"nor a COLMAP model (sparse/0, sparse or the folder itself with cameras.bin|txt)")
