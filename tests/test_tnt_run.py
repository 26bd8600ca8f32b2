"""Tanks and Temples end to end: run_scene finds the ground truth of a tiny TNT-layout scene and writes
its F-score, which eval_scene reproduces exactly from mesh.ply; tau and the scene name come
from the scene; the TNT benchmark suite's plan and report."""

import argparse
import json
import shutil
import sys
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from dpgs_ti.cli import eval_scene
from dpgs_ti.config import PAPER_TNT_F1, TSDF_PRESETS, SyntheticTntConfig, TNTConfig, resolve_run
from dpgs_ti.evaluation.tnt import find_tnt_ground_truth, scene_tau, tnt_scene_name

WIDTH, HEIGHT = 64, 48
SCENE_TAU = 0.05  # m: the tiny scene's own tau (scene.json), coarse enough for a 64x48, 60-iteration run
RIG = replace(SyntheticTntConfig(), point_spacing_m=0.02, colmap_points=300, tau_m=SCENE_TAU,
              rings=((0.9, 2.4, 8), (1.8, 2.2, 6)))


@pytest.fixture(scope="module")
def tnt_scene(tmp_path_factory):
    from scenes.synthetic.write_tnt import write_tnt_scene

    return write_tnt_scene("statue_360", tmp_path_factory.mktemp("tnt"), WIDTH, HEIGHT, seed=1, rig=RIG)


@pytest.fixture(scope="module")
def tnt_run(tnt_scene, tmp_path_factory):
    """run_scene on 5 of the 14 views, initialised from GT points (no COLMAP, no PatchMatch), with the
    TNT suite's TSDF preset."""
    from dpgs_ti.pipeline import RunOptions, run_scene
    from scenes.init_points import InitialPoints, write_ply

    gt_from_colmap = np.loadtxt(tnt_scene / "Statue360_trans.txt")
    gt = np.asarray(trimesh.load(tnt_scene / "Statue360.ply", process=False).vertices)
    pick = np.random.default_rng(0).choice(len(gt), size=600, replace=False)
    colmap = (gt[pick] - gt_from_colmap[:3, 3]) @ np.linalg.inv(gt_from_colmap[:3, :3]).T
    out = tmp_path_factory.mktemp("tnt_run")
    init = write_ply(out / "init.ply", InitialPoints(colmap, np.full((len(pick), 3), 0.5, np.float32), "ply", "ply"))
    config = resolve_run("quick", {"iterations": 60, "resolution": (WIDTH, HEIGHT),
                                   "gaussians": {"initial_capacity": 1 << 12},
                                   "densify": {"max_gaussians": 1 << 12},  # no growth: each recompiles (test_train.py)
                                   "tsdf": TSDF_PRESETS["2dgs_tnt"]})
    metrics = run_scene(RunOptions(scene=str(tnt_scene), out_dir=str(out / "run"), n_views=5, init_method=str(init),
                                   progress=False), config)
    return out / "run", metrics


def test_run_scene_writes_the_f_score_that_eval_scene_reproduces(tnt_scene, tnt_run, monkeypatch, capsys):
    run, metrics = tnt_run
    ev = json.loads((run / "metrics.json").read_text())["evaluation"]
    assert ev == json.loads(json.dumps(metrics["evaluation"]))
    assert ev["kind"] == "tnt" and ev["scene"] == "Statue360" and ev["tau"] == SCENE_TAU
    assert ev["tau_source"] == "scene.json" and "RANSAC" in ev["alignment"] and len(ev["transformation"]) == 4
    assert 0.0 < ev["fscore"] < 1.0  # a real, imperfect reconstruction, not a degenerate 0 or 1
    assert 0.0 < ev["trajectory_only"]["fscore"] < 1.0 and abs(ev["icp_scale"] - 1.0) < 0.1  # ICP refined, no collapse
    assert ev["fscore"] == pytest.approx(2 * ev["precision"] * ev["recall"] / (ev["precision"] + ev["recall"]))
    # eval_scene without --tnt-scene or --tau: the name and tau come from the scene folder
    run_eval_scene(monkeypatch, "--mesh", run / "mesh.ply", "--tnt-gt", tnt_scene, "--json")
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("precision", "recall", "fscore"):
        assert again[key] == round(ev[key], 6), key  # --json rounds to 6 decimals
    # unrounded: eval_scene's TNT path on the file is bit-identical to run_scene's in-memory evaluation
    args = argparse.Namespace(tnt_gt=str(tnt_scene), tnt_scene=None, tau=None, tnt_log=None, no_align=False)
    unrounded = eval_scene.run_tnt(args, eval_scene.load_mesh(str(run / "mesh.ply")))
    assert (unrounded["precision"], unrounded["recall"], unrounded["fscore"]) == \
        (ev["precision"], ev["recall"], ev["fscore"])


def run_eval_scene(monkeypatch, *args):
    """eval_scene's main() in this process (Taichi already runs here: its settings, via the
    environment that arch.init reads), as the command line would run it."""
    from dpgs_ti import arch

    monkeypatch.setenv(arch.ARCH_ENV, arch.settings().arch)
    monkeypatch.setenv(arch.DTYPE_ENV, arch.settings().dtype)
    monkeypatch.setattr(sys, "argv", ["eval_scene.py", *map(str, args)])
    eval_scene.main()


def test_tau_and_scene_name_come_from_the_scene(tnt_scene, tmp_path):
    assert tnt_scene_name(tnt_scene) == "Statue360"  # scene.json's tnt_name, not the folder name statue_360
    assert scene_tau("Statue360", tnt_scene) == (SCENE_TAU, "scene.json")
    assert scene_tau("Statue360", tnt_scene, tau=0.02) == (0.02, "--tau")
    assert scene_tau("Barn", tnt_scene) == (dict(TNTConfig().tau)["Barn"], "table")  # the table wins over scene.json
    # an official-style folder: no scene.json, files named after the folder, found beside a COLMAP scene folder
    barn = tmp_path / "Barn"
    barn.mkdir()
    for suffix in (".ply", ".json", "_trans.txt", "_COLMAP_SfM.log"):
        shutil.copy(tnt_scene / f"Statue360{suffix}", tmp_path / f"Barn{suffix}")
    found = find_tnt_ground_truth(barn)
    assert (found.gt_dir, found.scene, found.tau, found.tau_source) == (tmp_path, "Barn", 0.01, "table")
    assert find_tnt_ground_truth(tmp_path / "nothing_here") is None
    with pytest.raises(FileNotFoundError, match="Barn_trans.txt"):
        find_tnt_ground_truth(barn, gt_dir=barn, scene="Barn")


def test_eval_scene_without_a_tau_is_an_error_line_naming_the_three_ways(tnt_scene, tmp_path, monkeypatch):
    gt = tmp_path / "Unknown"
    gt.mkdir()
    for suffix in (".ply", ".json", "_trans.txt", "_COLMAP_SfM.log"):
        shutil.copy(tnt_scene / f"Statue360{suffix}", gt / f"Unknown{suffix}")
    mesh = tmp_path / "mesh.ply"
    trimesh.creation.box().export(mesh)
    with pytest.raises(SystemExit) as stop:
        run_eval_scene(monkeypatch, "--mesh", mesh, "--tnt-gt", gt)
    message = str(stop.value.code)
    assert message.startswith("error: no Tanks and Temples tau for scene 'Unknown'")
    for way in ("--tau", "table", "scene.json"):
        assert way in message


def test_tnt_suite_plan_and_report(tmp_path, tnt_scene):
    from dpgs_ti.benchmark.tnt import REPORT_MD, build_tnt_plan, write_tnt_report

    plan = build_tnt_plan(tmp_path, "small")
    assert [r.method for r in plan.runs] == ["full_5v", "rgb_5v", "full_10v", "rgb_10v", "full_20v", "rgb_20v"]
    command = plan.runs[1].command
    assert command[command.index("--n-views") + 1] == "5" and "loss.use_dp=false" in command and "--init" in command
    assert "tsdf.voxel_size=0.004" in command
    assert plan.scenes[0].generate[-4:] == ("--width", "800", "--height", "600")
    with pytest.raises(ValueError, match="DTU-layout"):
        build_tnt_plan(tmp_path, "small", scenes=("textured_object",))
    # fabricated outcomes: the table is the mean F over scenes, next to the paper's row
    outcomes = {}
    for k, run in enumerate(plan.runs[:4]):
        f = 0.1 * (k + 1)
        outcomes[run.key] = {"status": "finished", "metrics": {
            "evaluation": {"kind": "tnt", "fscore": f, "precision": f, "recall": f, "tau": 0.01,
                           "tau_source": "scene.json"},
            "timings": {"load_s": 1.0, "train_s": 10.0 * (k + 1)}, "iterations": 1000, "gaussians": 100,
            "iterations_per_second": 5.0, "init": {"method": "colmap", "points": 50}, "config": {"resolution": [200, 150]},
            "arch": "cpu", "views": [0, 1]}}
    records = write_tnt_report(plan, outcomes)
    assert [r["status"] for r in records] == ["finished"] * 4 + ["pending"] * 2
    text = (tmp_path / REPORT_MD).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| `full`"))
    assert row.split("|")[2:5] == [" 0.100 ", " 0.300 ", " — "]
    paper = next(line for line in text.splitlines() if line.startswith("| paper"))
    assert [c.strip() for c in paper.split("|")[2:5]] == [f"{PAPER_TNT_F1[n]:.3f}" for n in (5, 10, 20)]
    assert str(tmp_path) not in (tmp_path / "tnt_results.json").read_text()  # paths relative to OUT
