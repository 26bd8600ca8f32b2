"""The layout of a run folder (dpgs_ti/run_folder.py): the names run_scene, remesh_run, the report and the
benchmark runner share, which of them count as a run's outputs, and the errors of an unfinished folder."""

import json

import pytest

from dpgs_ti.config import resolve_run, run_config_document
from dpgs_ti.run_folder import RUN_OUTPUTS, RunFolder


def test_the_layout_names_every_file_once(tmp_path):
    run = RunFolder(str(tmp_path))  # a str is taken as its Path
    assert run.path == tmp_path
    names = {"config": "config.json", "checkpoint": "checkpoint.npz", "metrics": "metrics.json",
             "gaussians": "gaussians.ply", "mesh": "mesh.ply", "previews": "previews", "loss_curve": "loss_curve.png",
             "error_map": "error_map.png", "report": "report.html", "patchmatch": "patchmatch", "init": "init",
             "normal_model": "normal_model", "scene": "scene", "log": "run.log", "error": "error.json"}
    for attribute, name in names.items():
        assert getattr(run, attribute) == tmp_path / name, attribute
    # the runner's log and error record and the generated scene are no run outputs: --overwrite keeps them
    assert set(RUN_OUTPUTS) == set(names.values()) - {"run.log", "error.json", "scene", "report.html", "error_map.png"}


def test_outputs_config_and_an_unfinished_folder(tmp_path):
    run = RunFolder(tmp_path)
    assert run.outputs() == []
    run.log.write_text("the runner's log")
    run.previews.mkdir()
    with pytest.raises(FileNotFoundError, match="no config.json"):
        run.read_config()
    config = resolve_run("small", {"patchmatch": {"iterations": 2}})
    run.config.write_text(json.dumps(run_config_document(config), default=str))
    assert run.outputs() == ["config.json", "previews"] and run.read_config() == config
    run.config.write_text('{"patchmatch": {"iteratons": 2}}')
    with pytest.raises(ValueError, match=f"{run.config}: PatchMatchConfig has no setting 'iteratons'"):
        run.read_config()
    run.metrics.write_text("{}")
    with pytest.raises(FileNotFoundError, match=r"no checkpoint.npz \(the run has not finished\)"):
        run.require(run.metrics, run.checkpoint)
