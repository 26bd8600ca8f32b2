"""Every bad input is named before any work (README "When something is wrong"), in process.

Each run_scene case asserts the exit code, that the message names the culprit, that neither
PatchMatch nor training started (both are replaced by functions that fail the test) and that the
output folder holds nothing. No Trainer is built here, so nothing compiles but the scene generator.
"""

import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dpgs_ti.cli import eval_scene, run_scene
from dpgs_ti.config import (STAGE_SECTIONS, RunConfig, as_dict, resolve, resolve_run, run_config_document,
                             run_config_from_document, typed_value)
from dpgs_ti.run_command import parse_run

WIDTH, HEIGHT = 64, 48


@pytest.fixture(scope="module")
def scene_dir(tiny_scene_folder):
    return tiny_scene_folder  # WIDTH x HEIGHT


@pytest.fixture
def no_work(monkeypatch):
    """PatchMatch and the Trainer fail the test if they are reached; arch.init accepts the tests' f64."""
    import dpgs_ti.pipeline

    def reached(*args, **kwargs):
        raise AssertionError("the run got past its checks (PatchMatch or training started)")

    monkeypatch.setattr(dpgs_ti.pipeline, "dense_reconstruction", reached)
    monkeypatch.setattr(dpgs_ti.pipeline, "Trainer", reached)
    monkeypatch.setenv("DPGS_DTYPE", "f64")


def run_cli(argv, capsys):
    """(exit code, stderr) of the run_scene command with ARGV, run in this process."""
    try:
        code = run_scene.main([str(a) for a in argv])
    except SystemExit as stop:
        code = stop.code
    return code, capsys.readouterr().err


def assert_refused(argv, capsys, out: Path, *names):
    code, err = run_cli([*argv, "--out", out, "--no-progress"], capsys)
    assert code == 2, err
    assert "error:" in err, err
    for name in names:
        assert name in err, (name, err)
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())  # nothing half-written
    return err


def copy_scene(scene_dir, tmp_path) -> Path:
    copy = tmp_path / "scan"
    shutil.copytree(scene_dir, copy)
    return copy


# -- settings ---------------------------------------------------------------------------------------

def test_set_values_are_checked_against_the_setting_type(capsys, tmp_path):
    for setting, wanted in (("confidence.tau=abc", "expected a number"), ("loss.use_dp=no", "true or false"),
                            ("checkpoint_interval=2.5", "expected an integer"), ("iterations=2.5", "an integer"),
                            ("loss=3", "group of settings")):
        code, err = run_cli(["--set", setting, "--out", tmp_path / "o"], capsys)
        assert code == 2 and setting.split("=")[0] in err and wanted in err, (setting, err)
    assert not (tmp_path / "o").exists()
    # what is accepted: an integer for a float, a list for a tuple (also nested), true/false, None where allowed
    cfg = resolve("quick", {"confidence": {"tau": 1}, "resolution": [32, 24], "loss": {"use_dp": False}})
    assert cfg.confidence.tau == 1.0 and isinstance(cfg.confidence.tau, float)
    assert cfg.resolution == (32, 24) and cfg.loss.use_dp is False
    assert typed_value("x", "tuple", [[1, 2], [3]]) == ((1, 2), (3,))
    assert typed_value("x", "tuple | None", None) is None
    with pytest.raises(ValueError, match="x = True: expected an integer"):
        typed_value("x", "int", True)


def test_set_reaches_the_stages_before_training(scene_dir, tmp_path, capsys, no_work, monkeypatch):
    """--set patchmatch.* / fusion.* / scene_load.* / random_init.* arrive where those stages run, beside
    the TrainConfig settings; an unknown key in a section is refused with its name."""
    import dpgs_ti.pipeline
    from scenes.load import load_scene

    reached = {}

    def stage_reached(name):
        def stop(scene, *args, **kwargs):
            reached[name] = (scene, kwargs)
            raise ValueError(f"{name} reached")
        return stop

    monkeypatch.setattr(dpgs_ti.pipeline, "dense_reconstruction", stage_reached("patchmatch"))
    monkeypatch.setattr(dpgs_ti.pipeline, "initial_points", stage_reached("init"))
    code, err = run_cli([scene_dir, "--init", "colmap-dense", "--out", tmp_path / "dense",
                         "--set", "patchmatch.iterations=2", "--set", "fusion.max_cost=0.4",
                         "--set", "scene_load.depth_range_margin=3"], capsys)
    assert code == 2 and "patchmatch reached" in err, err
    scene, kwargs = reached["patchmatch"]
    assert kwargs["patchmatch_cfg"].iterations == 2 and kwargs["fusion_cfg"].max_cost == 0.4
    as_loaded_by_default = load_scene(scene_dir, views=[22, 25, 28])
    assert scene.cameras[0].far > as_loaded_by_default.cameras[0].far  # far = d + margin r
    code, err = run_cli([scene_dir, "--init", "random", "--out", tmp_path / "random",
                         "--set", "random_init.num_points=500", "--set", "colmap_init.min_points=7"], capsys)
    assert code == 2 and "init reached" in err, err
    _, kwargs = reached["init"]
    assert kwargs["random_config"].num_points == 500 and kwargs["colmap_config"].min_points == 7
    _, _, config = parse_run(["--set", "patchmatch.iterations=2", "--set", "confidence.tau=0.7"])
    assert config.patchmatch.iterations == 2 and config.train.confidence.tau == 0.7
    for setting, named in (("patchmatch.iteratons=2", "'iteratons'"), ("fusion=1", "fusion is a group"),
                           ("random_init.num_points=many", "random_init.num_points = 'many'"),
                           ("patchmatc.iterations=2", "'patchmatc' (known: "),
                           ("patchmatc.iterations=2", "patchmatch, pixel_rule")):
        code, err = run_cli(["--set", setting, "--out", tmp_path / "o"], capsys)
        assert code == 2 and named in err, (setting, err)


def test_config_json_holds_every_section_and_reads_back(tmp_path):
    """config.json's document: the TrainConfig settings at the top, as before, and a section per stage;
    a document of older code (no sections) reads back with the defaults it ran with."""
    config = resolve_run("small", {"confidence": {"tau": 0.7}, "patchmatch": {"iterations": 2}})
    document = json.loads(json.dumps(run_config_document(config)))
    assert document["confidence"]["tau"] == 0.7 and document["patchmatch"]["iterations"] == 2
    assert set(document) == set(as_dict(config.train)) | set(STAGE_SECTIONS)
    assert run_config_from_document(document) == config
    older = {key: value for key, value in document.items() if key not in STAGE_SECTIONS}
    assert run_config_from_document(older) == RunConfig(train=config.train)


def test_settings_of_a_default_run_hash_as_before_the_sections_were_settable(scene_dir):
    """The settings document (and so the hash that the benchmark's finished-run check and --resume
    compare) of a run with default sections is the one older code built from the defaults."""
    from dpgs_ti.config import ColmapInitConfig, FusionConfig, NormalPriorConfig, PatchMatchConfig, RandomInitConfig
    from dpgs_ti.config import SceneLoadConfig
    from dpgs_ti.pipeline import RunOptions, with_defaults
    from dpgs_ti.provenance import run_settings, settings_hash

    opts = with_defaults(RunOptions(scene=str(scene_dir), views=(22, 25, 28)))
    settings = run_settings(opts, resolve_run("quick"))
    older = {"scene_load": SceneLoadConfig(), "normal_prior": NormalPriorConfig(), "patchmatch": PatchMatchConfig(),
             "fusion": FusionConfig(), "colmap_init": ColmapInitConfig(), "random_init": RandomInitConfig()}
    assert set(settings) == {"train", "run", "normal_model", *older}
    assert settings["run"]["init"] == "colmap-dense"  # RunOptions.init_method, under its older name
    for name, defaults in older.items():
        assert settings[name] == json.loads(json.dumps(as_dict(defaults))), name
    changed = run_settings(opts, resolve_run("quick", {"patchmatch": {"iterations": 2}}))
    assert settings_hash(changed) != settings_hash(settings)



def test_prior_model_and_evaluation_sections_are_settable_and_keep_the_hash_of_older_runs():
    """The normal-prior choice, the normal model, the held-out views and the TNT evaluation are RunConfig
    sections (config.json holds them, --set reaches them); the settings document keeps the prior choice
    where older code had it ("run"), and leaves out the evaluation sections at their defaults."""
    from dpgs_ti.config import normal_model_preset
    from dpgs_ti.pipeline import RunOptions, with_defaults
    from dpgs_ti.provenance import run_settings, settings_hash

    opts = with_defaults(RunOptions(scene="scene", views=(22, 25, 28)))
    settings = run_settings(opts, resolve_run("small"))
    assert settings["run"] == {"scene": "scene", "views": [22, 25, 28], "n_views": None, "normals": None,
                               "normal_model": None, "normal_model_preset": "generic", "normal_model_overrides": {},
                               "init": "colmap-dense", "dtu_gt": None, "tnt_gt": None}
    assert settings["normal_model"] is None and not {"prior", "heldout", "tnt_eval"} & set(settings)
    _, _, config = parse_run(["--normal-model", "m.onnx", "--normal-model-preset", "dsine", "--normal-model-set",
                              "axes=+x+y+z", "--set", "heldout.count=3", "--set", "normal_prior.axes=opengl"])
    assert config.prior.model == "m.onnx" and config.normal_model == normal_model_preset("dsine", {"axes": "+x+y+z"})
    assert config.heldout.count == 3 and config.normal_prior.axes == "opengl"
    model_run = run_settings(opts, config)
    assert model_run["run"]["normal_model_overrides"] == {"axes": "+x+y+z"}
    assert model_run["normal_model"] == json.loads(json.dumps(as_dict(config.normal_model)))
    assert model_run["heldout"]["count"] == 3 and "tnt_eval" not in model_run
    document = json.loads(json.dumps(run_config_document(config)))
    assert document["prior"]["model_preset"] == "dsine" and document["heldout"]["count"] == 3
    assert run_config_from_document(document) == config
    for setting in ("prior.normals=patchmatch", "tnt_eval.seed=1", "normal_model.scale=2"):
        _, _, changed = parse_run(["--set", setting])
        assert settings_hash(run_settings(opts, changed)) != settings_hash(settings), setting



def test_config_json_replays_a_run_and_set_applies_on_top(tmp_path, capsys):
    """run_scene --config OUT/config.json: the RunConfig that file records (document -> RunConfig ->
    document is the identity for every preset), flags and --set changing it; a bad file is named."""
    from dpgs_ti.config import PRESETS, changed_run

    for preset in PRESETS:
        document = json.loads(json.dumps(run_config_document(resolve_run(preset)), default=str))
        assert json.loads(json.dumps(run_config_document(run_config_from_document(document)), default=str)) == document
    config = resolve_run("small", {"confidence": {"tau": 0.7}, "patchmatch": {"iterations": 2},
                                   "prior": {"normals": "patchmatch"}, "normal_model": {"axes": "+x-y-z"}})
    path = tmp_path / "config.json"
    path.write_text(json.dumps(run_config_document(config), indent=2, default=str))  # as run_scene writes it
    assert parse_run(["--config", str(path)])[2] == config
    _, _, changed = parse_run(["--config", str(path), "--set", "confidence.tau=0.5", "--no-dp", "--iters", "500"])
    assert changed == changed_run(config, {"confidence": {"tau": 0.5}, "loss": {"use_dp": False}, "iterations": 500})
    assert changed.train.densify.until_iter == config.train.densify.until_iter // 2  # schedules rescaled
    assert changed.patchmatch.iterations == 2 and changed.prior.normals == "patchmatch"
    bad = tmp_path / "bad.json"
    for text, named in (('{"confidence": {"tauu": 1}}', "ConfidenceConfig has no setting 'tauu'"),
                        ('{"patchmatch": {"iterations": "many"}}', "patchmatch.iterations = 'many'"),
                        ("{not json", "not valid JSON"), ("[1, 2]", "not a run's config.json")):
        bad.write_text(text)
        code, err = run_cli(["--config", bad, "--out", tmp_path / "o"], capsys)
        assert code == 2 and f"--config {bad}: " in err and named in err, (text, err)
    code, err = run_cli(["--config", tmp_path / "missing.json", "--out", tmp_path / "o"], capsys)
    assert code == 2 and f"--config {tmp_path / 'missing.json'}: cannot read it" in err, err
    code, err = run_cli(["--config", path, "--preset", "small", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "give --config or --preset, not both" in err, err


# -- options and the output folder -------------------------------------------------------------------

def test_duplicate_views_are_refused_by_name(scene_dir, tmp_path, capsys, no_work):
    assert_refused([scene_dir, "--views", "22,22,28"], capsys, tmp_path / "o1", "view 22 given more than once")
    assert_refused([scene_dir, "--views", "22,22"], capsys, tmp_path / "o2", "22,22")
    assert_refused([scene_dir, "--init", "cloud.txt"], capsys, tmp_path / "o3", "--init cloud.txt: expected one of")


def test_output_folder_that_is_a_file_or_unwritable(scene_dir, tmp_path, capsys, no_work):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    code, err = run_cli([scene_dir, "--out", a_file], capsys)
    assert code == 2 and f"--out {a_file}: exists and is not a folder" in err, err
    assert a_file.read_text() == "x"
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        target = locked / "out"
    elif Path("/sys").is_dir():  # root writes anywhere a mode allows; sysfs refuses new folders even to root
        target = Path("/sys/dpgs_ti_test_out")
    else:
        pytest.skip("no unwritable folder for root here")
    code, err = run_cli([scene_dir, "--out", target], capsys)
    assert code == 2 and f"--out {target}: not a writable folder" in err, err


def test_folder_of_another_run_is_refused_unless_resume_or_overwrite(scene_dir, tmp_path, capsys, no_work):
    from dpgs_ti.preflight import check_output_folder
    from dpgs_ti.run_folder import RunFolder

    out = tmp_path / "finished"
    out.mkdir()
    for name in ("mesh.ply", "metrics.json", "config.json"):
        (out / name).write_text("old")
    (out / "run.log").write_text("the benchmark runner's log, written before run_scene starts")
    code, err = run_cli([scene_dir, "--out", out], capsys)
    assert code == 2 and "holds another run's outputs (config.json, metrics.json, mesh.ply)" in err, err
    assert "--overwrite" in err and (out / "mesh.ply").read_text() == "old"  # nothing touched
    assert sorted(check_output_folder(RunFolder(out), resume=False, overwrite=True)) == ["config.json", "mesh.ply", "metrics.json"]
    assert sorted(p.name for p in out.iterdir()) == ["run.log"]  # the old outputs are gone, the log stays
    code, err = run_cli([scene_dir, "--out", out, "--resume", "--overwrite"], capsys)
    assert code == 2 and "give one of them" in err


def test_resume_with_other_settings_names_them(scene_dir, tmp_path, capsys, no_work, store):
    from dpgs_ti.io.checkpoint import save_checkpoint
    from dpgs_ti.pipeline import RunOptions, check_resume, with_defaults
    from dpgs_ti.provenance import run_settings

    out = tmp_path / "run"
    out.mkdir()
    trained = with_defaults(RunOptions(scene=str(scene_dir), out_dir=str(out), views=(22, 25, 28)))
    settings = run_settings(trained, resolve_run("quick", {"iterations": 100}))
    save_checkpoint(out / "checkpoint.npz", store, 40, extra={"settings": settings})
    before = sorted(p.name for p in out.iterdir())
    code, err = run_cli([scene_dir, "--out", out, "--resume", "--iters", "200", "--views", "22,25,29",
                         "--no-dp"], capsys)
    assert code == 2, err
    for changed in ("train.iterations: 100 -> 200", "run.views: [22, 25, 28] -> [22, 25, 29]",
                    "train.loss.use_dp: true -> false"):
        assert changed in err, (changed, err)
    assert "--resume-with-changes" in err and sorted(p.name for p in out.iterdir()) == before
    same = with_defaults(RunOptions(scene=str(scene_dir), out_dir=str(out), views=(22, 25, 28), resume=True))
    assert check_resume(same, out / "checkpoint.npz", settings) is None
    allowed = RunOptions(scene=str(scene_dir), views=(22, 25, 29), resume=True, resume_with_changes=True)
    assert check_resume(with_defaults(allowed), out / "checkpoint.npz",
                        run_settings(with_defaults(allowed), resolve_run("quick", {"iterations": 100}))) == [
        "run.views: [22, 25, 28] -> [22, 25, 29]"]


# -- scene files -------------------------------------------------------------------------------------

def test_nan_in_a_world_mat_rotation_is_named(scene_dir, tmp_path, capsys, no_work):
    scan = copy_scene(scene_dir, tmp_path)
    with np.load(scan / "cameras.npz") as npz:
        cams = dict(npz)
    cams["world_mat_25"][1, 1] = np.nan  # inside the 3x3 part that OpenCV decomposes
    np.savez(scan / "cameras.npz", **cams)
    assert_refused([scan, "--views", "22,25,28"], capsys, tmp_path / "out", f"{scan / 'cameras.npz'} world_mat_25: "
                                                                              f"contains NaN")


def test_all_black_masks_are_named_before_patchmatch(scene_dir, tmp_path, capsys, no_work):
    import cv2

    scan = copy_scene(scene_dir, tmp_path)
    for path in (scan / "mask").iterdir():
        cv2.imwrite(str(path), np.zeros((HEIGHT, WIDTH), np.uint8))
    assert_refused([scan], capsys, tmp_path / "out", "every mask pixel of view 22 is empty")


def test_cameras_facing_away_are_named_before_patchmatch(scene_dir, tmp_path, capsys, no_work):
    import cv2

    scan = copy_scene(scene_dir, tmp_path)
    with np.load(scan / "cameras.npz") as npz:
        cams = dict(npz)
    for key in [k for k in cams if k.startswith("world_mat_")]:
        P = cams[key][:3, :4]
        K = cv2.decomposeProjectionMatrix(P)[0]
        # half a turn about each camera's own y axis: the same centre, looking away from the object
        cams[key][:3, :4] = K @ np.diag([-1.0, 1.0, -1.0]) @ np.linalg.inv(K) @ P
    np.savez(scan / "cameras.npz", **cams)
    assert_refused([scan], capsys, tmp_path / "out", "no camera sees the scene's bounding sphere")


def test_initial_cloud_outside_every_view_is_named_before_patchmatch(scene_dir, tmp_path, capsys, no_work):
    from scenes.load import load_scene

    scene = load_scene(scene_dir, views=[22, 25, 28])
    centres = np.stack([c.center for c in scene.cameras])
    # far beyond the cameras, on the side they look away from: behind every one of them
    behind = scene.unit_center + 20.0 * (centres.mean(axis=0) - scene.unit_center)
    for cam in scene.cameras:
        assert cam.to_camera(behind[None])[0, 2] < 0
    cloud = behind + np.random.default_rng(0).normal(scale=1.0, size=(50, 3))
    trimesh.PointCloud(cloud).export(tmp_path / "far.ply")
    assert_refused([scene_dir, "--init", tmp_path / "far.ply"], capsys, tmp_path / "out",
                   f"initial points {tmp_path / 'far.ply'}: none of the 50 points projects into any view")


@pytest.mark.parametrize("content", [b"", b"this is no ply\n"])
def test_empty_or_garbage_init_ply_is_named(scene_dir, tmp_path, capsys, no_work, content):
    bad = tmp_path / "cloud.ply"
    bad.write_bytes(content)
    assert_refused([scene_dir, "--init", bad], capsys, tmp_path / "out", f"{bad}: not a PLY file")


# -- eval_scene ------------------------------------------------------------------------------------

@pytest.fixture
def eval_cli(monkeypatch, capsys):
    monkeypatch.setenv("DPGS_DTYPE", "f64")

    def run(argv):
        try:
            eval_scene.main([str(a) for a in argv])
            code = 0
        except SystemExit as stop:
            code = stop.code
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run


def _scan(scene_dir):
    return json.loads((scene_dir / "scene.json").read_text())["scan"]


def test_eval_refuses_a_mesh_in_other_units_before_evaluating(scene_dir, tmp_path, eval_cli, monkeypatch):
    import dpgs_ti.evaluation.dtu

    run = eval_cli
    mesh = trimesh.load(scene_dir / "mesh_gt.ply", process=False)
    centre = mesh.vertices.mean(axis=0)
    monkeypatch.setattr(dpgs_ti.evaluation.dtu, "evaluate_dtu",
                        lambda *a, **k: (_ for _ in ()).throw(AssertionError("evaluated")))
    for name, vertices, wanted in (("metres_x1000", centre + (mesh.vertices - centre) * 1000, "factor 1e+03"),
                                   ("shifted", mesh.vertices + [2000.0, 0, 0], "overlap by 0")):
        path = tmp_path / f"{name}.ply"
        trimesh.Trimesh(vertices, mesh.faces, process=False).export(path)
        code, out, err = run(["--mesh", path, "--dtu-gt", scene_dir, "--scan", _scan(scene_dir), "--protocol", "none"])
        message = str(code)
        assert wanted in message and "mesh box" in message and "ground truth box" in message, message
        assert "--no-box-check" in message and out == ""
    # the stated thresholds, on plain boxes
    unit = np.array([[0, 0, 0], [1, 1, 1.0]])
    assert eval_scene.box_mismatch(unit, unit * 9.9) is None and "factor" in eval_scene.box_mismatch(unit, unit * 10.1)
    assert eval_scene.box_mismatch(unit, unit + [0.89, 0, 0]) is None
    assert "overlap" in eval_scene.box_mismatch(unit, unit + [0.91, 0, 0])


def test_eval_nan_result_is_an_error_and_never_json(scene_dir, tmp_path, eval_cli):
    from dpgs_ti.evaluation.dtu import metrics_json

    run = eval_cli
    mesh = trimesh.load(scene_dir / "mesh_gt.ply", process=False)
    piece = trimesh.Trimesh(mesh.vertices, mesh.faces[:200], process=False)
    piece.remove_unreferenced_vertices()
    piece.vertices += [500.0, 0, 0]  # 500 mm off: no sample within max_dist of the ground truth
    path = tmp_path / "shifted.ply"
    piece.export(path)
    code, out, err = run(["--mesh", path, "--dtu-gt", scene_dir, "--scan", _scan(scene_dir), "--protocol", "none",
                          "--no-box-check", "--json"])
    assert out == "" and f"error: {path}: accuracy is nan" in str(code), (code, out)
    with pytest.raises(ValueError):
        metrics_json({"overall": float("nan")})


def test_eval_empty_mesh_file_is_named(scene_dir, tmp_path, eval_cli):
    run = eval_cli
    empty = tmp_path / "mesh.ply"
    empty.write_bytes(b"")
    code, _, _ = run(["--mesh", empty, "--dtu-gt", scene_dir, "--scan", _scan(scene_dir)])
    assert str(code) == f"error: --mesh {empty}: not a PLY file (empty)"


# -- signals, the benchmark runner, file modes --------------------------------------------------------

def test_sigterm_outside_training_exits_143(scene_dir, tmp_path, capsys, monkeypatch):
    import dpgs_ti.pipeline

    def terminated(opts, cfg):
        os.kill(os.getpid(), signal.SIGTERM)  # as a scheduler would, in the middle of the run
        raise AssertionError("SIGTERM did not stop the run")

    monkeypatch.setattr(dpgs_ti.pipeline, "run_scene", terminated)
    monkeypatch.setenv("DPGS_DTYPE", "f64")
    before = signal.getsignal(signal.SIGTERM)
    code, err = run_cli([scene_dir, "--out", tmp_path / "o"], capsys)
    assert code == 143 and "SIGTERM" in err, err
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is removed again


def test_runner_resumes_143_reruns_stale_results_and_checks_the_settings_hash(tmp_path, monkeypatch):
    from dpgs_ti.benchmark import runner
    from dpgs_ti.benchmark.suites import build_plan

    scene = tmp_path / "scene"
    scene.mkdir()
    plan = build_plan(tmp_path / "out", "small", [str(scene)], [0], methods=["full"])
    run = plan.runs[0]
    calls = []

    def fake_call(argv, log_path, threads, outcome):
        calls.append(argv)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        if outcome == "terminated":
            (run.folder / "checkpoint.npz").write_bytes(b"")
            return 143
        (run.folder / "metrics.json").write_text(json.dumps(
            {"provenance": {"settings_hash": runner.command_settings_hash(run.command)}}))
        return 0

    monkeypatch.setattr(runner, "_call", lambda a, l, t: fake_call(a, l, t, "terminated"))
    assert runner.execute_run(run)["status"] == "pending"  # SIGTERM: resumed next time, not failed
    assert "--overwrite" in calls[-1] and not (run.folder / "error.json").exists()
    monkeypatch.setattr(runner, "_call", lambda a, l, t: fake_call(a, l, t, "finished"))
    assert runner.execute_run(run)["status"] == "finished" and "--resume" in calls[-1]
    assert runner.run_state(run.folder, run.command) == "finished"
    assert runner.command_settings_hash(run.command + ("--overwrite",)) == runner.command_settings_hash(run.command)
    assert runner.execute_run(run)["skipped"] and len(calls) == 2
    other = build_plan(tmp_path / "out", "small", [str(scene)], [0], methods=["full"], extra=("--iters", "5"))
    assert runner.run_state(run.folder, other.runs[0].command) == "stale"  # the result of other settings
    (run.folder / "metrics.json").write_text(json.dumps({"overall": 1.0}))  # no provenance: not this code's
    assert runner.run_state(run.folder, run.command) == "stale"


def test_checkpoint_has_the_mode_of_the_other_outputs(tmp_path, store):
    from dpgs_ti.io.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "checkpoint.npz", store, 0)
    (tmp_path / "metrics.json").write_text("{}")
    assert (tmp_path / "checkpoint.npz").stat().st_mode == (tmp_path / "metrics.json").stat().st_mode
