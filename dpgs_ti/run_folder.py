"""The layout of a run folder (run_scene's ``--out``), in one place for run_scene, remesh_run, the
error map, the report and the benchmark runner:

    config.json       the resolved RunConfig (config.run_config_document); run_scene --config replays it
    checkpoint.npz    the latest checkpoint (--resume continues from it; remesh_run meshes it again)
    metrics.json      written last and atomically: its presence means the run is complete
    gaussians.ply     the trained Gaussians; mesh.ply: the TSDF mesh
    previews/         one picture per training view; loss_curve.png; error_map.png; report.html
    patchmatch/       PatchMatch's fused.ply (an artifact: the run takes the cloud in memory) and normals
    init/             the COLMAP initialisation's work folder
    normal_model/     the normal model's priors when the scene folder is not writable
    scene/            the built-in synthetic scene, generated there (an input, not an output)
    run.log, error.json   the benchmark runner's log of the run and its record of a failure
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dpgs_ti.config import RunConfig, run_config_from_file

# What run_scene writes into its output folder (what --overwrite deletes and a new run refuses to mix
# with). The benchmark runner's run.log and error.json are not among them (the runner writes run.log
# before it starts run_scene), nor is the generated default scene (an input, the same for every run at
# one resolution).
RUN_OUTPUTS = ("config.json", "metrics.json", "mesh.ply", "gaussians.ply", "checkpoint.npz", "loss_curve.png",
               "previews", "patchmatch", "init", "normal_model")


@dataclass(frozen=True)
class RunFolder:
    """A run folder at ``path``: the paths of its files (see the module's table)."""

    path: Path

    def __post_init__(self):
        object.__setattr__(self, "path", Path(self.path))  # a str is welcome; the paths are Paths

    config = property(lambda self: self.path / "config.json")
    checkpoint = property(lambda self: self.path / "checkpoint.npz")
    metrics = property(lambda self: self.path / "metrics.json")
    gaussians = property(lambda self: self.path / "gaussians.ply")
    mesh = property(lambda self: self.path / "mesh.ply")
    previews = property(lambda self: self.path / "previews")
    loss_curve = property(lambda self: self.path / "loss_curve.png")
    error_map = property(lambda self: self.path / "error_map.png")
    report = property(lambda self: self.path / "report.html")
    patchmatch = property(lambda self: self.path / "patchmatch")
    init = property(lambda self: self.path / "init")
    normal_model = property(lambda self: self.path / "normal_model")
    scene = property(lambda self: self.path / "scene")
    log = property(lambda self: self.path / "run.log")
    error = property(lambda self: self.path / "error.json")

    def outputs(self) -> list:
        """The names of RUN_OUTPUTS that exist in the folder."""
        return [name for name in RUN_OUTPUTS if (self.path / name).exists()]

    def read_config(self) -> RunConfig:
        """The resolved RunConfig that config.json (written by run_scene) records; FileNotFoundError
        when the folder has none, ValueError naming the file when it does not read."""
        if not self.config.is_file():
            raise FileNotFoundError(f"{self.path}: no config.json (not a run_scene output folder)")
        return run_config_from_file(self.config)

    def require(self, *paths: Path):
        """FileNotFoundError naming the first of ``paths`` (this folder's files) that is missing: the run
        has not finished."""
        for path in paths:
            if not path.is_file():
                raise FileNotFoundError(f"{self.path}: no {path.name} (the run has not finished)")
