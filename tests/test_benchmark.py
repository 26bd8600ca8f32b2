"""The benchmark suite: plans and commands, resume and failure handling, the report's numbers against
numpy, and one real tiny suite on a local two-worker Dask cluster.

Run subprocesses are real run_scene processes (python -m dpgs_ti.cli.run_scene). The failures use an
empty folder as the scene, which run_scene rejects before any work (a few seconds each).
"""

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

from dpgs_ti.benchmark import criteria, report, runner
from dpgs_ti.benchmark.suites import METHODS, build_plan, methods_of
from dpgs_ti.cli import benchmark, ladder_criteria, run_scene
from dpgs_ti.config import PAPER_ABLATION_CD, dotted_overrides, resolve
from dpgs_ti.error_map import error_map

LADDER = ["rgb", "normal", "decay", "dp", "ds", "full", "pgsr"]


# -- plans ----------------------------------------------------------------------------------------

def test_plan_has_every_run_once_with_its_exact_command(tmp_path):
    plan = build_plan(tmp_path, "small", ["textured_object", "smooth_curves"], [0, 1], ["ladder", "sweeps"])
    sweeps = ["tau0.3", "tau0.5", "tau0.7", "tau0.8", "t0", "t4", "t20"]  # tau0.6 and t10 are the full method
    expected = {f"{s}/{m}/seed{seed}" for s in ("textured_object", "smooth_curves") for m in LADDER + sweeps
                for seed in (0, 1)}
    assert {r.key for r in plan.runs} == expected and len(plan.runs) == len(expected)
    assert [r.key for r in plan.runs[:3]] == ["textured_object/rgb/seed0", "textured_object/rgb/seed1",
                                              "textured_object/normal/seed0"]
    scene = str(tmp_path / "scenes" / "textured_object")
    dp = plan.run_for("textured_object", "dp", 1)
    assert dp.folder == tmp_path / "runs" / "textured_object" / "dp" / "seed1"
    assert dp.command == ("python", "-m", "dpgs_ti.cli.run_scene", scene, "--preset", "small", "--seed", "1",
                          "--out", str(dp.folder), "--no-progress", "--set", "loss.use_ds=false")
    assert plan.run_for("textured_object", "rgb", 0).command[11:] == (
        "--set", "loss.use_normal_prior=false", "--set", "densify.opacity_decay=false", "--set", "loss.use_dp=false",
        "--set", "loss.use_ds=false")
    assert plan.run_for("smooth_curves", "tau0.7", 0).command[-2:] == ("--set", "confidence.tau=0.7")
    assert plan.run_for("smooth_curves", "t4", 0).command[-2:] == ("--set", "propagation.iterations=4")
    assert plan.run_for("textured_object", "pgsr", 0).command[11:] == (
        "--set", "loss.use_dp=false", "--set", "loss.use_pgsr_multiview=true")
    assert [m.components() for m in (METHODS["decay"], METHODS["pgsr"])] == [
        {"L_normal": True, "O.D.": True, "L_dp": False, "L_ds": False},
        {"L_normal": True, "O.D.": True, "L_dp": False, "L_ds": True}]
    # aliases are the full run itself
    assert plan.run_for("textured_object", "tau0.6", 1) is plan.run_for("textured_object", "full", 1)
    assert plan.run_for("textured_object", "t10", 0) is plan.run_for("textured_object", "full", 0)


def test_other_suites_and_method_overrides(tmp_path):
    plan = build_plan(tmp_path, "paper", ["sharp_planar"], [3], ["priors", "init", "views"], extra=("--iters", "5"))
    scene = tmp_path / "scenes" / "sharp_planar"
    tails = {r.method: r.command[11:] for r in plan.runs}
    assert tails == {"prior_gt": ("--set", f'prior.normals="{scene}/normal_gt"', "--iters", "5"),
                     "prior_medium": ("--set", f'prior.normals="{scene}/normal_medium"', "--iters", "5"),
                     "prior_coarse": ("--set", f'prior.normals="{scene}/normal_coarse"', "--iters", "5"),
                     "prior_patchmatch": ("--set", 'prior.normals="patchmatch"', "--iters", "5"),
                     "full": ("--iters", "5"),  # prior_default, init_dense, views_small
                     "init_sparse": ("--init", "colmap", "--iters", "5"),
                     "init_random": ("--init", "random", "--iters", "5"),
                     "init_gt": ("--init", f"{scene}/points_gt.ply", "--iters", "5"),
                     "views_large": ("--views", "23,24,33", "--iters", "5")}
    assert plan.scenes[0].generate == ("python", "-m", "dpgs_ti.cli.make_scene", "sharp_planar", "--out",
                                       str(tmp_path / "scenes"), "--width", "800", "--height", "600")  # paper: 800x600
    assert build_plan(tmp_path, "small", ["sharp_planar"], [0]).scenes[0].generate[-4:] == (
        "--width", "400", "--height", "300")  # small trains at a downscale of 2
    only_alias = build_plan(tmp_path, "small", ["sharp_planar"], [0], methods=["tau0.6"])
    assert [r.key for r in only_alias.runs] == ["sharp_planar/full/seed0"]
    assert len(methods_of(["all"])) == len(METHODS)
    with pytest.raises(ValueError, match="nope"):
        build_plan(tmp_path, "small", ["sharp_planar"], [0], ["nope"])
    with pytest.raises(ValueError, match="tau9"):
        build_plan(tmp_path, "small", ["sharp_planar"], [0], methods=["tau9"])
    with pytest.raises(ValueError, match="no_such_scene"):
        build_plan(tmp_path, "small", ["no_such_scene"], [0])


# Each method's run_scene flags when methods were flag strings: the reference of the test below.
FLAG_METHODS = {
    "rgb": ("--no-normal-loss", "--no-opacity-decay", "--no-dp", "--no-ds"),
    "normal": ("--no-opacity-decay", "--no-dp", "--no-ds"), "decay": ("--no-dp", "--no-ds"), "dp": ("--no-ds",),
    "ds": ("--no-dp",), "full": (), "pgsr": ("--no-dp", "--pgsr-multiview"),
    **{f"tau{v}": ("--set", f"confidence.tau={v}") for v in (0.3, 0.5, 0.7, 0.8)},
    **{f"t{v}": ("--set", f"propagation.iterations={v}") for v in (0, 4, 20)},
    **{f"prior_{p}": ("--normals", f"{{scene}}/normal_{p}") for p in ("gt", "medium", "coarse")},
    "prior_patchmatch": ("--normals", "patchmatch"),
    "init_sparse": ("--init", "colmap"), "init_random": ("--init", "random"),
    "init_gt": ("--init", "{scene}/points_gt.ply"),
    "pd0.01": ("--set", "densify.percent_dense=0.01"), "source_drawn": ("--set", "neighbours.count=2"),
    "anchors_reaverage": ("--set", "propagation.anchors=reaverage"),
    "views_large": ("--views", "23,24,33"),
}


def test_every_method_keeps_the_settings_hash_of_its_flag_command(tmp_path):
    """Runs finished when methods were flag strings are still recognised: every method's command (of
    every axis, and of the TNT suite) records the settings hash of the flag command it replaced."""
    from dpgs_ti.benchmark.tnt import TNT_INIT, TNT_TSDF_PRESET, build_tnt_plan
    from dpgs_ti.config import TSDF_PRESETS

    tsdf = tuple(arg for key, value in TSDF_PRESETS[TNT_TSDF_PRESET].items()
                 for arg in ("--set", f"tsdf.{key}={json.dumps(value)}"))
    tnt = {f"{base}_{n}v": (*FLAG_METHODS[base], "--n-views", str(n), "--init", TNT_INIT, *tsdf)
           for base in ("full", "rgb") for n in (5, 10, 20)}
    runs = build_plan(tmp_path, "small", ["sharp_planar"], [0], ["all"]).runs + build_tnt_plan(tmp_path, "small").runs
    assert sorted(r.method for r in runs) == sorted({**FLAG_METHODS, **tnt})
    hashes = set()
    for run in runs:
        scene = run.command[3]
        flags = tuple(f.replace("{scene}", scene) for f in {**FLAG_METHODS, **tnt}[run.method])
        new = runner.command_settings_hash(run.command)
        assert new is not None and new == runner.command_settings_hash((*run.command[:11], *flags)), run.method
        hashes.add(new)
    assert len(hashes) == len(runs)  # and every method changes the settings


def test_set_option_reaches_the_config_and_names_unknown_keys(capsys):
    cfg = resolve("small", dotted_overrides([("confidence.tau", 0.7), ("propagation.iterations", 4)],
                                            {"loss": {"use_dp": False}}))
    assert cfg.confidence.tau == 0.7 and cfg.propagation.iterations == 4 and cfg.loss.use_dp is False
    assert cfg.loss.use_ds is True and cfg.iterations == 1000
    with pytest.raises(SystemExit):
        run_scene.main(["--set", "confidence.tauu=0.7"])
    assert "tauu" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_scene.main(["--set", "confidence"])
    assert "KEY=VALUE" in capsys.readouterr().err


def test_normals_patchmatch_forces_the_patchmatch_prior(tmp_path):
    from dpgs_ti.config import PriorChoiceConfig
    from dpgs_ti.pipeline import PATCHMATCH_PRIOR, choose_normal_prior, training_downscale

    (tmp_path / "normal").mkdir()  # the scene has its own prior ...
    assert choose_normal_prior(PriorChoiceConfig(), tmp_path) == "scene"
    # ... which prior_patchmatch overrides
    assert choose_normal_prior(PriorChoiceConfig(normals=PATCHMATCH_PRIOR), tmp_path) == "patchmatch"
    assert METHODS["prior_patchmatch"].overrides == {"prior.normals": PATCHMATCH_PRIOR}
    assert training_downscale(400, 200) == 2 and training_downscale(64, 200) == 1  # small on 400x300 / tiny scenes


def test_dry_run_lists_the_plan_as_json(tmp_path, capsys):
    assert benchmark.main(["--out", str(tmp_path), "--preset", "small", "--suite", "sweeps", "--scenes",
                           "textured_object", "--seeds", "0", "--dry-run", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert [r["run"].split("/")[1] for r in shown["runs"]] == ["tau0.3", "tau0.5", "full", "tau0.7", "tau0.8",
                                                               "t0", "t4", "t20"]
    assert {a["method"] for a in shown["aliases"]} == {"tau0.6", "t10"}
    assert all(r["state"] == "pending" for r in shown["runs"])


# -- running: resume, failures ----------------------------------------------------------------------

def fake_metrics(scene_dir, overall, accuracy, completeness, train_s=100.0, gaussians=1000, seconds=None):
    return {"scene": str(scene_dir), "views": [22, 25, 28], "arch": "cpu", "dtype": "f32", "iterations": 1000,
            "iterations_per_second": 1000 / train_s, "timings": seconds or {"load_s": 1.0, "train_s": train_s},
            "peak_memory_mb": 900.0, "gaussians": gaussians, "psnr_inputs": [30.0, 31.0, 32.0],
            "depth_error_median": {"start": 0.1, "final": 0.01}, "normal_prior": "scene", "init": {"method": "x"},
            "evaluation": {"accuracy": accuracy, "completeness": completeness, "overall": overall,
                           "protocol": "fatesgs", "scan": 201},
            "config": {"resolution": [200, 150], "iterations": 1000}}


def test_resume_skips_finished_runs_retries_failed_ones_and_continues_interrupted(tmp_path):
    broken = tmp_path / "not_a_scene"  # an empty folder: run_scene stops with an error before any work
    broken.mkdir()
    plan = build_plan(tmp_path / "out", "small", [str(broken)], [0], methods=["rgb", "normal", "full"])
    full, rgb, normal = (plan.run_for("not_a_scene", m, 0) for m in ("full", "rgb", "normal"))
    full.folder.mkdir(parents=True)
    finished = {**fake_metrics(broken, 2.0, 1.0, 3.0),  # finished with the settings of full's own command
                "provenance": {"settings_hash": runner.command_settings_hash(full.command)}}
    (full.folder / "metrics.json").write_text(json.dumps(finished))
    normal.folder.mkdir(parents=True)
    (normal.folder / "checkpoint.npz").write_bytes(b"")  # interrupted: continued with --resume
    stream = io.StringIO()
    outcomes = runner.run_suite(plan, runner.LocalEngine(), stream=stream)
    log = stream.getvalue()
    assert "3 runs: 1 finished (skipped), 0 failed before (retried), 2 new" in log
    assert "start  not_a_scene/full" not in log and not (full.folder / "run.log").exists()
    assert outcomes[full.key]["status"] == "finished"
    # rgb fails on the scene; normal's resume first checks its (empty, unreadable) checkpoint
    for run, reason in ((rgb, "neither a DTU layout"), (normal, "not a readable dpgs-ti checkpoint")):
        assert outcomes[run.key]["status"] == "failed", outcomes[run.key]
        error = json.loads((run.folder / "error.json").read_text())
        assert error["returncode"] == 2 and any(reason in line for line in error["log_tail"]), error
        assert re.search(rf"FAILED {run.key} .*return code 2", log)
    assert "--resume" in (normal.folder / "run.log").read_text()
    assert "--resume" not in (rgb.folder / "run.log").read_text()

    stream = io.StringIO()
    outcomes = runner.run_suite(plan, runner.PoolEngine(2), stream=stream)
    assert "3 runs: 1 finished (skipped), 2 failed before (retried), 0 new" in stream.getvalue()
    headers = [line for line in (normal.folder / "run.log").read_text().splitlines() if line.startswith("# ")]
    assert len(headers) == 2 and "--resume" not in headers[1]  # a failed run starts afresh
    assert [outcomes[r.key]["status"] for r in (rgb, normal, full)] == ["failed", "failed", "finished"]
    results = report.write_report(plan, outcomes, plots=False)
    md = (plan.out / "results.md").read_text()
    assert "## Failed runs (2)" in md and "`not_a_scene/rgb/seed0`: return code 2" in md
    assert results.count("finished") == 1


# -- the report ------------------------------------------------------------------------------------

def test_report_numbers_equal_numpy_on_fabricated_runs(tmp_path):
    scenes, seeds = ["textured_object", "smooth_curves"], [0, 1, 2]
    plan = build_plan(tmp_path, "small", scenes, seeds, ["ladder", "sweeps"])
    rng = np.random.default_rng(7)
    truth = {}
    for run in plan.runs:
        if run.key == "smooth_curves/dp/seed2":
            continue  # never ran: dp's mean over scenes uses seeds 0 and 1 only
        run.folder.mkdir(parents=True)
        if run.key == "textured_object/pgsr/seed1":
            (run.folder / "error.json").write_text(json.dumps({"returncode": 1, "log_tail": ["Traceback", "boom"]}))
            continue
        acc, comp = rng.uniform(0.5, 3.0, 2)
        train = float(rng.uniform(50, 150))
        truth[(run.scene, run.method, run.seed)] = (acc, comp, (acc + comp) / 2, train)
        (run.folder / "metrics.json").write_text(json.dumps(fake_metrics(
            "scene", (acc + comp) / 2, acc, comp, train, int(rng.integers(1000, 5000)),
            {"load_s": 2.0, "train_s": train, "eval_s": 3.0})))
    outcomes = {r.key: runner.read_outcome(r.folder) for r in plan.runs}
    report.write_report(plan, outcomes)
    saved = json.loads((tmp_path / "results.json").read_text())
    md = (tmp_path / "results.md").read_text()

    def overall(scene, method):
        return [truth[(scene, method, s)][2] for s in seeds if (scene, method, s) in truth]

    for method in ("rgb", "dp", "full", "pgsr", "tau0.3"):
        for scene in scenes:
            got = saved["summary"][method]["scenes"][scene]["overall"]
            values = overall(scene, method)
            assert got["mean"] == pytest.approx(np.mean(values), abs=1e-12)
            assert got["std"] == pytest.approx(np.std(values, ddof=1), abs=1e-12) and got["n"] == len(values)
    # mean over scenes +- std over the seeds that have every scene
    for method, used in (("full", seeds), ("dp", [0, 1]), ("pgsr", [0, 2])):
        per_seed = [np.mean([truth[(s, method, seed)][2] for s in scenes]) for seed in used]
        got = saved["summary"][method]["mean_over_scenes"]["overall"]
        assert got["mean"] == pytest.approx(np.mean(per_seed), abs=1e-12)
        assert got["std"] == pytest.approx(np.std(per_seed, ddof=1), abs=1e-12)
        cell = f"{np.mean(per_seed):.3f} ± {np.std(per_seed, ddof=1):.3f}"
        assert cell in md
    # Table 1 row of rgb: per-scene cells, then the mean over scenes
    cells = [f"{np.mean(overall(s, 'rgb')):.3f} ± {np.std(overall(s, 'rgb'), ddof=1):.3f}" for s in scenes]
    per_seed = [np.mean([truth[(s, "rgb", seed)][2] for s in scenes]) for seed in seeds]
    row = "| `rgb` | L_rgb only | " + " | ".join(cells) + f" | {np.mean(per_seed):.3f} ± {np.std(per_seed, ddof=1):.3f} |"
    assert row in md
    assert "(2 of 3 seeds)" in md  # dp and pgsr
    # Table 4 shape: check marks and the paper's numbers as a separate column
    dp_mean = np.mean([np.mean([truth[(s, "dp", seed)][2] for s in scenes]) for seed in (0, 1)])
    assert re.search(rf"\| `dp` \| ✓ \| ✓ \| ✓ \|  \|  \| {dp_mean:.3f} ± [0-9.]+ \(2 of 3 seeds\) \| "
                     rf"{PAPER_ABLATION_CD['dp']:.2f} \|", md)
    assert re.search(r"\| `pgsr` \| ✓ \| ✓ \|  \| ✓ \| PGSR", md)
    # under it, the ladder's criteria on the same runs (criteria.py; checked in its own test)
    full_mean = np.mean([np.mean([truth[(s, "full", seed)][2] for s in scenes]) for seed in seeds])
    assert saved["criteria"]["goal"]["value_mm"] == pytest.approx(full_mean, abs=1e-12)
    assert "### Does each component earn its place?" in md and f"| {full_mean:.3f} mm | 0, 1, 2 |" in md
    # the tau sweep shows tau0.6 with the full method's numbers
    full_cells = " | ".join(f"{np.mean(overall(s, 'full')):.3f} ± {np.std(overall(s, 'full'), ddof=1):.3f}"
                            for s in scenes)
    assert f"| `tau0.6` (= `full`) | tau = 0.6 | {full_cells} |" in md
    # efficiency: mean training time over every finished run of the method
    trains = [v[3] for k, v in truth.items() if k[1] == "full"]
    assert re.search(rf"\| `full` \| {len(trains)} \| {np.mean(trains):.0f} ± {np.std(trains, ddof=1):.0f} \|", md)
    assert "## Failed runs (1)" in md and "boom" in md and "`fatesgs`" in md
    assert {r["status"] for r in saved["runs"]} == {"finished", "failed", "pending"}
    # run folders relative to the output folder, so that results.json travels between machines
    assert [tmp_path / r["folder"] for r in saved["runs"]] == [run.folder for run in plan.runs]
    assert all(not Path(r["folder"]).is_absolute() for r in saved["runs"])
    for scene in scenes:
        assert (tmp_path / "plots" / f"chamfer_{scene}.png").stat().st_size > 0
    best_worst = report.best_and_worst(report.Results(plan, outcomes))
    full_means = {s: np.mean(overall(s, "full")) for s in scenes}
    assert best_worst == {"best": min(full_means, key=full_means.get), "worst": max(full_means, key=full_means.get)}
    logged = []
    assert report.write_error_maps(report.Results(plan, outcomes), log=logged.append) == {}
    assert len(logged) == 2 and all("no error map" in line for line in logged)  # no mesh, no scene: logged


def test_report_only_names_the_commits_and_reports_stale_runs_only_when_asked(tmp_path, capsys):
    scene = tmp_path / "scenes" / "textured_object"
    scene.mkdir(parents=True)
    plan = build_plan(tmp_path, "small", ["textured_object"], [0], methods=["rgb", "full"])
    for run, settings_hash in ((plan.run_for("textured_object", "full", 0), None), (plan.runs[0], "other settings")):
        run.folder.mkdir(parents=True)
        metrics = {**fake_metrics(scene, 1.5, 1.0, 2.0), "provenance": {
            "settings_hash": settings_hash or runner.command_settings_hash(run.command),
            "git": {"commit": "0123456789abcdef", "dirty": False}}}
        (run.folder / "metrics.json").write_text(json.dumps(metrics))
    stale = plan.run_for("textured_object", "rgb", 0)
    assert stale is plan.runs[0] and runner.run_state(stale.folder, stale.command) == "stale"
    assert runner.read_outcome(stale.folder, stale.command)["status"] == "stale"
    accepted = runner.read_outcome(stale.folder, stale.command, accept_stale=True)
    assert accepted["status"] == "finished" and accepted["stale"] is True
    argv = ["--out", str(tmp_path), "--preset", "small", "--scenes", "textured_object", "--methods", "rgb,full",
            "--seeds", "0", "--report-only"]
    assert benchmark.main(argv) == 0
    md = (tmp_path / "results.md").read_text()
    assert "Runs: 1 finished, 0 failed, 0 not run yet, 1 of other settings (stale" in md
    assert "Trained at commit 0123456 (1 runs)." in md and "carry settings other" not in md
    assert benchmark.main(argv + ["--accept-stale"]) == 0
    md = (tmp_path / "results.md").read_text()
    assert "Runs: 2 finished" in md and "Trained at commit 0123456 (2 runs)." in md
    assert "1 of them carry settings other than this code's commands" in md
    saved = json.loads((tmp_path / "results.json").read_text())
    assert [(r["method"], r["stale"], r["commit"]) for r in saved["runs"]] == [
        ("rgb", True, "0123456789abcdef"), ("full", False, "0123456789abcdef")]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        benchmark.main(argv[:-1] + ["--accept-stale"])  # a suite never skips a run of other settings
    assert "--accept-stale only with --report-only" in capsys.readouterr().err


def test_ladder_criteria_pair_the_seeds_and_pool_the_spread(tmp_path, capsys):
    scenes = ["a", "b"]
    # overall CD per (method, seed): [scene a, scene b]; seed 1 only for normal, full and pgsr, and
    # pgsr's seed 1 lacks scene b (left out of every pgsr comparison)
    cd = {("rgb", 0): [2.0, 2.4], ("normal", 0): [1.0, 1.2], ("normal", 1): [1.1, 1.5], ("decay", 0): [1.6, 1.4],
          ("dp", 0): [0.8, 0.9], ("full", 0): [0.85, 0.95], ("full", 1): [0.9, 1.2], ("pgsr", 0): [1.5, 1.7],
          ("pgsr", 1): [1.0]}
    records = [{"scene": s, "method": m, "seed": seed, "status": "finished", "overall": v}
               for (m, seed), values in cd.items() for s, v in zip(scenes, values)]
    records.append({"scene": "a", "method": "dp", "seed": 1, "status": "failed"})
    got = criteria.ladder_criteria(records, scenes)
    mean = {k: np.mean(v) for k, v in cd.items() if len(v) == 2}  # 1.1, 1.3 for normal; 0.9, 1.05 for full
    # two methods with two complete seeds: sd^2 = (x0 - x1)^2 / 2 each, pooled with one dof each
    variances = [(mean[m, 0] - mean[m, 1]) ** 2 / 2 for m in ("normal", "full")]
    sd = np.sqrt(np.mean(variances))
    assert got["pooled_seed_sd"] == pytest.approx(sd, abs=1e-12) and got["pooled_from"] == ["full", "normal"]
    full = (mean["full", 0] + mean["full", 1]) / 2
    assert got["goal"]["value_mm"] == pytest.approx(full) and got["goal"]["met"] is True  # 0.975 <= 1.0
    margins = {m["against"]: m for m in got["margins"]}
    normal = (mean["normal", 0] + mean["normal", 1]) / 2
    assert margins["normal"]["reduction"] == pytest.approx(1 - full / normal) and margins["normal"]["met"] is True
    assert margins["pgsr"]["seeds"] == [0]  # paired on seed 0: 0.9 against 1.6
    assert margins["pgsr"]["reduction"] == pytest.approx(1 - mean["full", 0] / mean["pgsr", 0])
    steps = {s["rung"]: s for s in got["steps"]}
    assert steps["decay"]["seeds"] == [0]  # paired with normal's seed 0: 1.1 -> 1.5
    assert steps["decay"]["change_mm"] == pytest.approx(mean["decay", 0] - mean["normal", 0])
    assert steps["decay"]["met"] is False  # +0.4 mm against a spread of about 0.11
    assert steps["dp"]["met"] is True and steps["full"]["met"] is True  # full: +0.05 < sd
    assert steps["full"]["change_mm"] == pytest.approx(mean["full", 0] - mean["dp", 0])
    # without repeated seeds the steps are not measurable, never met
    single = criteria.ladder_criteria([r for r in records if r["seed"] == 0], scenes)
    assert single["pooled_seed_sd"] is None and all(s["met"] is None for s in single["steps"])
    lines = "\n".join(criteria.criteria_markdown(got))
    assert "| `decay` no worse than `normal`" in lines and "**not met**" in lines
    assert f"{100 * (1 - full / normal):.1f} % below" in lines
    # the command reads a results.json and names a file that is not one
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"scenes": scenes, "runs": records}))
    assert ladder_criteria.main([str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pooled_seed_sd"] == pytest.approx(sd)
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(SystemExit) as stop:
        ladder_criteria.main([str(tmp_path / "other.json")])
    assert stop.value.code == 2 and "other.json" in capsys.readouterr().err


# -- a real tiny suite on a local two-worker Dask cluster -----------------------------------------

def test_tiny_suite_on_a_two_worker_dask_cluster(tmp_path):
    """rgb and full on a 64x48 scene, 20 iterations each, as tasks of a LocalCluster of two worker
    processes. full goes first on its own: Taichi writes its offline cache when a process ends, so two
    cold runs at once would both compile every kernel, while rgb after full finds them cached (this
    halves the test's CPU time on a cold cache). Then the suite of both skips full and trains rgb, and
    a third invocation does nothing."""
    pytest.importorskip("distributed")
    from scenes.synthetic import make_scene

    make_scene("textured_object", tmp_path / "scenes", width=64, height=48, seed=0)  # the plan's scene folder
    args = (tmp_path, "small", ["textured_object"], [0])
    # capped: densifying every iteration of so short a run grows 400 Gaussians to 28 000 (70 s of training)
    extra = ("--iters", "20", "--set", "densify.max_gaussians=4096")
    first = build_plan(*args, methods=["full"], extra=extra)
    plan = build_plan(*args, methods=["rgb", "full"], extra=extra)
    # as on a GPU cluster, every run asks for the resource GPU=1, which each of the two workers offers
    # once (the runs themselves use the CPU here): one run per worker at a time
    engine = runner.DaskEngine(workers=2, gpu=True)
    try:
        assert engine.slots == 2 and engine.resources == {"GPU": 1}
        logs = []
        for stage in (first, plan, plan):
            stream = io.StringIO()
            outcomes = runner.run_suite(stage, engine, on_result=lambda o: report.write_report(plan, o, plots=False),
                                        stream=stream)
            logs.append(stream.getvalue())
            if stage is first:
                stamps = {r.key: (r.folder / "metrics.json").stat().st_mtime_ns for r in first.runs}
        assert "1 runs: 0 finished (skipped), 0 failed before (retried), 1 new" in logs[0]
        assert "2 runs: 1 finished (skipped), 0 failed before (retried), 1 new" in logs[1]
        assert "2 runs: 2 finished (skipped), 0 failed before (retried), 0 new" in logs[2]
        # the start lines come from the workers (Dask events), one per trained run
        assert [log.count("start  textured_object/") for log in logs] == [1, 1, 0]
        assert {r.key: (r.folder / "metrics.json").stat().st_mtime_ns for r in first.runs} == stamps
        for run in plan.runs:
            assert outcomes[run.key]["status"] == "finished", (run.key, logs)
            assert (run.folder / "metrics.json").is_file()
            assert (run.folder / "run.log").read_text().count("\n# ") == 1  # trained exactly once
        saved = json.loads((tmp_path / "results.json").read_text())
        assert {r["method"] for r in saved["runs"]} == {"rgb", "full"}
        # the error map re-evaluates the run's mesh.ply as run_scene did: the same numbers, since
        # run_scene evaluates the float32 vertices it writes
        full = plan.run_for("textured_object", "full", 0)
        again = error_map(full.folder, tmp_path / "map.png")
        evaluation = json.loads((full.folder / "metrics.json").read_text())["evaluation"]
        for key in ("accuracy", "completeness", "overall"):
            assert again[key] == pytest.approx(evaluation[key], rel=1e-12), key
        assert (tmp_path / "map.png").stat().st_size > 0
        for record in saved["runs"]:
            assert record["status"] == "finished" and record["iterations"] == 20
            for key in ("overall", "accuracy", "completeness", "train_s", "peak_memory_mb"):
                assert np.isfinite(record[key]) and record[key] > 0, (key, record)
    finally:
        engine.close()
