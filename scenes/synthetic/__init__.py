"""The synthetic benchmark: procedural scenes rendered by our Taichi rasterizer and written in the
DTU/IDR layout with the DTU SampleSet ground truth, plus one 360-degree scene as a COLMAP model
with Tanks-and-Temples ground truth.

    make_scene(name, out_dir, width=800, height=600, seed=0) -> Path of the scene folder
    SCENES: {name: description}
"""

from pathlib import Path

from scenes.synthetic.catalogue import SCENES as _SPECS

SCENES = {name: spec.description for name, spec in _SPECS.items()}


def make_scene(name: str, out_dir, width: int = 800, height: int = 600, seed: int = 0, map_views=None,
               progress=None) -> Path:
    """Write the scene ``name`` into ``out_dir/name`` and return that folder.

    width, height: image size in pixels (the intrinsics are DTU's scaled to it); seed fixes the
    cameras' jitter, exposures, noise, priors and random shapes. map_views (DTU-layout scenes): the
    views whose depth and normal maps are written (None: all); progress (DTU-layout scenes): called
    with a line per stage. Taichi starts with the defaults (``dpgs_ti.arch``) if nothing started it yet.
    """
    if name not in _SPECS:
        raise ValueError(f"unknown synthetic scene {name!r} (known: {', '.join(_SPECS)})")
    if width < 8 or height < 8:
        raise ValueError(f"image size {width}x{height} is too small (at least 8x8)")
    if _SPECS[name].kind == "tnt":
        from scenes.synthetic.write_tnt import write_tnt_scene

        if map_views is not None:
            raise ValueError(f"{name} is a Tanks-and-Temples-layout scene: map_views is for DTU-layout scenes")
        return write_tnt_scene(name, out_dir, width, height, seed)
    from scenes.synthetic.write_dtu import write_dtu_scene

    return write_dtu_scene(name, out_dir, width, height, seed, map_views=map_views, progress=progress)


__all__ = ["SCENES", "make_scene"]
