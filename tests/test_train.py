"""The training loop on a tiny synthetic scene: it learns, it resumes exactly, its switches work,
and run_scene writes outputs that load again.

Few Trainers are built on purpose: each new set of fields compiles every kernel again.
"""

import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dpgs_ti.config import RunConfig, resolve

WIDTH, HEIGHT = 64, 48
ITERATIONS = 100
PSNR_MIN_DB = 20.0  # stated target on the input views after 100 iterations at 64x48
DEPTH_ERROR_FRACTION = 0.5  # the median relative depth error must at least halve ...
DEPTH_ERROR_MAX = 0.04  # ... and end below 4 % (measured 2.7 % from 9.7 %; a pixel footprint is ~0.9 %)


# The store never grows here: each growth would recompile every kernel that takes the store or the
# renderer's per-Gaussian buffers (minutes of CI); growth has its own test (test_gaussian_store.py).
CAPACITY = 1 << 12


def tiny_config(**overrides):
    base = {"iterations": ITERATIONS, "resolution": (WIDTH, HEIGHT), "gaussians": {"initial_capacity": CAPACITY},
            "densify": {"max_gaussians": CAPACITY}}
    for key, value in overrides.items():
        base[key] = {**base.get(key, {}), **value} if isinstance(value, dict) else value
    return resolve("quick", base)


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory, tiny_scene_folder):
    from scenes.init_points import InitialPoints, ply_points, write_ply
    from scenes.load import load_scene

    root = tmp_path_factory.mktemp("scene")
    folder = tiny_scene_folder  # WIDTH x HEIGHT
    points = ply_points(folder / "points_gt.ply")
    pick = np.random.default_rng(0).choice(len(points), size=400, replace=False)
    init = InitialPoints(points.xyz[pick], np.clip(points.rgb[pick], 0, 1), "ply", "ply")
    init_path = write_ply(root / "init.ply", init)
    return folder, load_scene(folder, views=[22, 25, 28], normals="normal"), init, init_path


@pytest.fixture(scope="module")
def finished_run(tiny_scene, tmp_path_factory):
    from dpgs_ti.pipeline import RunOptions, run_scene

    folder, _, _, init_path = tiny_scene
    out = tmp_path_factory.mktemp("run")
    metrics = run_scene(RunOptions(scene=str(folder), out_dir=str(out), init_method=str(init_path), progress=False),
                        RunConfig(train=tiny_config()))
    return out, metrics


def test_training_learns_colour_and_depth(finished_run):
    _, metrics = finished_run
    assert set(metrics["final_losses"]) >= {"rgb", "scale", "normal", "dp", "ds"}  # every term ran by the end
    assert min(metrics["psnr_inputs"]) > PSNR_MIN_DB, metrics["psnr_inputs"]
    depth = metrics["depth_error_median"]
    assert depth["final"] < DEPTH_ERROR_FRACTION * depth["start"], depth
    assert depth["final"] < DEPTH_ERROR_MAX, depth


def test_run_scene_writes_outputs_that_load(finished_run):
    from dpgs_ti.io.checkpoint import read_meta
    from dpgs_ti.io.ply import read_gaussians_ply
    from dpgs_ti.run_folder import RunFolder

    out, metrics = finished_run
    for name in ("mesh.ply", "gaussians.ply", "metrics.json", "config.json", "loss_curve.png", "checkpoint.npz"):
        assert (out / name).is_file(), name
    assert len(list((out / "previews").glob("view_*.png"))) == 3
    loaded = json.loads((out / "metrics.json").read_text())
    assert loaded["iterations"] == ITERATIONS and loaded["gaussians"] == metrics["gaussians"]
    assert loaded["init"]["method"] == "ply"
    assert loaded["evaluation"]["protocol"] == "fatesgs" and loaded["evaluation"]["overall"] > 0
    gaussians = read_gaussians_ply(out / "gaussians.ply")
    assert len(gaussians["mean"]) == metrics["gaussians"]
    # world frame: the Gaussians sit inside the scene's bounding sphere, in millimetres
    centre = np.median(gaussians["mean"], axis=0)
    assert np.linalg.norm(centre - np.array(loaded["scale_mat_center"])) < loaded["scale_mat_radius"]
    mesh = trimesh.load(out / "mesh.ply")
    assert len(mesh.faces) > 0
    assert np.linalg.norm(mesh.vertices.mean(axis=0) - np.array(loaded["scale_mat_center"])) < loaded["scale_mat_radius"]
    assert read_meta(out / "checkpoint.npz")["iteration"] == ITERATIONS
    assert RunFolder(out).read_config() == RunConfig(train=tiny_config())  # config.json: every section, as run


def test_held_out_views_and_the_report(finished_run):
    """7 views of the DTU test split, never trained on, each rendered well above the PSNR of its
    photo's mean colour (measured 6-9 dB above it: a wrong camera or image would not be); one
    report.html with every figure embedded and no network asset."""
    from scenes.imageio import read_image

    out, metrics = finished_run
    held = metrics["heldout"]
    assert held["views"] == [1, 11, 23, 29, 33, 42, 47] and [v["view"] for v in held["per_view"]] == held["views"]
    for v in held["per_view"]:
        photo = read_image(Path(metrics["scene"]) / "image" / f"{v['view']:06d}.png")
        flat = -10 * np.log10(np.mean((photo - photo.reshape(-1, 3).mean(axis=0)) ** 2))
        assert v["psnr"] > flat + 4.0 and 0.2 < v["ssim"] < 1.0, (v, flat)
    assert held["psnr"] == pytest.approx(np.mean([v["psnr"] for v in held["per_view"]]), rel=1e-12)
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 1 + 1 + 3  # loss curve, error map, 3 previews
    assert not re.search(r'(src|href)="(?!data:)', page) and "<script" not in page  # nothing to fetch
    assert f"{held['psnr']:.2f} dB / {held['ssim']:.3f}" in page
    assert f"{metrics['evaluation']['overall']:.3f} mm" in page
    assert (out / "error_map.png").stat().st_size > 0


def test_bench_eta_replays_the_run(finished_run):
    """tools/bench_eta.py on a finished run: a forecast at each of its points, the last iteration's
    time accounted for (nothing is left after it)."""
    import subprocess
    import sys

    out, _ = finished_run
    done = subprocess.run([sys.executable, "tools/bench_eta.py", str(out), "--json"], capture_output=True, text=True,
                          cwd=Path(__file__).parent.parent, check=True)
    (result,) = json.loads(done.stdout.strip().splitlines()[-1])["runs"]
    assert result["iterations"] == ITERATIONS and set(result["points"]) >= {"10 %", "25 %", "50 %", "75 %"}
    for name, row in result["points"].items():
        assert row["actual_s"] > 0 and np.isfinite(row["forecast_ratio"]) and row["forecast_ratio"] > 0, (name, row)
        assert not row["lower_bound"]  # quick's budget bounds the count


def test_a_scene_with_fewer_maps_has_the_same_maps(tiny_scene, tmp_path):
    """map_views writes depth and normal maps of those views only, identical to the full scene's."""
    from scenes.synthetic import make_scene

    full = tiny_scene[0]
    lean = make_scene("textured_object", tmp_path, width=WIDTH, height=HEIGHT, seed=0, map_views=[22, 25, 28])
    for sub in ("depth", "normal_gt", "normal", "normal_medium", "normal_coarse"):
        names = sorted(f.name for f in (lean / sub).iterdir())
        assert names == ["000022.npy", "000025.npy", "000028.npy"], sub
        for name in names:
            np.testing.assert_array_equal(np.load(lean / sub / name), np.load(full / sub / name))
    assert len(list((lean / "image").iterdir())) == 49
    np.testing.assert_array_equal(trimesh.load(lean / "points_gt.ply").vertices,
                                  trimesh.load(full / "points_gt.ply").vertices)


def test_metrics_carry_the_settings_hash_of_the_same_command(finished_run, tiny_scene):
    import taichi

    from dpgs_ti.benchmark.runner import command_settings_hash, metrics_match

    out, metrics = finished_run
    folder, _, _, init_path = tiny_scene
    command = ["python", "-m", "dpgs_ti.cli.run_scene", str(folder), "--init", str(init_path),
               "--iters", str(ITERATIONS), "--set", f"resolution=[{WIDTH},{HEIGHT}]",
               "--set", f"gaussians.initial_capacity={CAPACITY}", "--set", f"densify.max_gaussians={CAPACITY}",
               "--out", "elsewhere", "--no-progress"]  # the run of finished_run as a command line
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["provenance"]["settings_hash"] == command_settings_hash(command)
    assert metrics_match(out, command) and not metrics_match(out, command + ["--no-ds"])
    assert saved["settings"]["run"]["init"] == str(init_path) and saved["settings"]["train"]["iterations"] == ITERATIONS
    assert saved["provenance"]["packages"]["taichi"] == ".".join(map(str, taichi.__version__))
    commit = saved["provenance"]["git"]["commit"]
    assert commit is None or len(commit) == 40
    assert not list(out.glob(".metrics.json-*"))  # the atomic write left no temporary file


@pytest.fixture(scope="module")
def trainer(tiny_scene):
    from dpgs_ti.train import Trainer

    _, scene, init, _ = tiny_scene
    # every term from the first iteration, so that a few steps exercise all of them; densification
    # and opacity decay to the end (quick ends them at half the run), so that the resumed half has them
    return Trainer(scene, init.xyz, init.rgb, tiny_config(iterations=40, loss={"dp_from_iter": 1, "ds_from_iter": 1},
                                                          densify={"until_iter": 40, "opacity_decay_until_iter": 40}))


HALF = 10  # iterations before and after the SIGTERM
WARM_ITERATIONS = 20  # steps before a test that needs the views to agree


def test_run_stopped_by_sigterm_resumes_to_the_same_gaussians(trainer, tmp_path, monkeypatch):
    """SIGTERM (a scheduler, timeout) half-way through training: the loop checkpoints and raises
    Interrupted; training on from that checkpoint ends with the Gaussians of an uninterrupted run."""
    import os
    import signal

    from dpgs_ti import arch
    from dpgs_ti.io.checkpoint import load_checkpoint, read_meta, save_checkpoint
    from dpgs_ti.pipeline import Interrupted, train_with_checkpoints

    start = tmp_path / "start.npz"
    save_checkpoint(start, trainer.store, trainer.iteration, trainer.rng, trainer.optimizer, trainer.state_extra())
    first = trainer.iteration
    for _ in range(2 * HALF):
        trainer.step()
    straight = trainer.store.get_params()
    assert trainer.history.densify_events  # densification ran in the second half, so it is covered too

    state = load_checkpoint(start, trainer.store)
    trainer.load_state(state["iteration"], state["rng"], state["optimizer"], state["extra"])
    step = trainer.step

    def step_then_terminate():
        record = step()
        if trainer.iteration == first + HALF:
            os.kill(os.getpid(), signal.SIGTERM)  # delivered to this process, as a scheduler sends it
        return record

    monkeypatch.setattr(trainer, "step", step_then_terminate)
    cfg = dataclasses.replace(trainer.cfg, iterations=first + 2 * HALF)
    path = tmp_path / "checkpoint.npz"
    settings = {"train": {"iterations": cfg.iterations}}
    with pytest.raises(Interrupted, match="SIGTERM") as stopped:
        train_with_checkpoints(trainer, cfg, path, progress=False, settings=settings)
    assert stopped.value.signum == signal.SIGTERM and signal.getsignal(signal.SIGTERM) is not None
    meta = read_meta(path)
    assert meta["iteration"] == first + HALF and meta["extra"]["settings"] == settings
    monkeypatch.setattr(trainer, "step", step)

    state = load_checkpoint(path, trainer.store)  # the resume, as run_scene --resume does it
    trainer.load_state(state["iteration"], state["rng"], state["optimizer"], state["extra"])
    assert trainer.iteration == first + HALF and len(trainer.history.records) == first + HALF
    train_with_checkpoints(trainer, cfg, path, progress=False, settings=settings)
    resumed = trainer.store.get_params()
    assert trainer.iteration == first + 2 * HALF and len(resumed["mean"]) == len(straight["mean"])
    for key in straight:
        if arch.settings().arch == "cpu":  # the same seed twice is bit-identical on the CPU (README "Determinism")
            np.testing.assert_array_equal(resumed[key], straight[key], err_msg=key)
        else:  # GPU float atomics add in thread order
            np.testing.assert_allclose(resumed[key], straight[key], rtol=1e-7, atol=1e-9, err_msg=key)


def test_clearing_only_live_gradients_matches_the_tapes_full_clearing(trainer, tmp_path, monkeypatch):
    """Trainer.clear_gradients zeroes the store's and projections' gradients of the live Gaussians
    only, and the frames' with its own kernel: with garbage in every one of those gradients
    beforehand, a step updates the Gaussians exactly as a step after Taichi's own clearing of every
    gradient (ti.ad.clear_all_gradients) does."""
    import taichi as ti

    from dpgs_ti.io.checkpoint import load_checkpoint, save_checkpoint

    start = tmp_path / "start.npz"
    save_checkpoint(start, trainer.store, trainer.iteration, trainer.rng, trainer.optimizer, trainer.state_extra())

    def step_from_start():
        state = load_checkpoint(start, trainer.store)
        trainer.load_state(state["iteration"], state["rng"], state["optimizer"], state["extra"])
        grads = [*(f.grad for f in trainer.store.params.values()),
                 *(f.grad for f in trainer.renderer.proj.splats()), *trainer.frames.gradients()]
        for g in grads:
            g.from_numpy(np.full(g.to_numpy().shape, 1e3))
        trainer.step()
        return trainer.store.get_params()

    live_only = step_from_start()
    with monkeypatch.context() as m:
        m.setattr(trainer, "clear_gradients", ti.ad.clear_all_gradients)
        full = step_from_start()
    for key in full:
        np.testing.assert_array_equal(live_only[key], full[key], err_msg=key)


@pytest.mark.parametrize("switch,term", [("use_dp", "dp"), ("use_ds", "ds"), ("use_normal_prior", "normal")])
def test_ablation_switches_remove_their_loss_term(trainer, switch, term):
    full = trainer.cfg
    try:
        trainer.cfg = dataclasses.replace(full, loss=dataclasses.replace(full.loss, **{switch: False}))
        record = trainer.step()
    finally:
        trainer.cfg = full
    assert term not in record.losses
    assert {"dp", "ds", "normal"} - {term} <= set(record.losses)
    parts = sum(v for k, v in record.losses.items() if k not in ("total", "psnr"))
    assert record.losses["total"] == pytest.approx(parts, rel=1e-9)


def test_pgsr_switch_adds_the_geo_and_ncc_terms(trainer):
    """The benchmark's PGSR-style baseline: L_dp off, PGSR's L_geo and L_ncc on (off by default)."""
    # two views agree on depth only once the Gaussians fit them a little: 60 px (2.0 %) pass L_geo's
    # test at the first step, 117-447 px from iteration 17 on; under pytest -n this test may be the
    # shared trainer's first
    while trainer.iteration < WARM_ITERATIONS:
        trainer.step()
    full = trainer.cfg
    assert not any(trainer.active_terms(10**6)[k] for k in ("geo", "ncc"))
    try:
        baseline = dataclasses.replace(full.loss, use_dp=False, use_pgsr_multiview=True, pgsr_from_iter=1)
        trainer.cfg = dataclasses.replace(full, loss=baseline)
        record = trainer.step()
    finally:
        trainer.cfg = full
    assert {"geo", "ncc", "ds", "normal"} <= set(record.losses) and "dp" not in record.losses
    assert record.neighbour is not None
    # the counters the losses divide by are the pixels the work fields mark valid (counted here in numpy)
    counts = {"geo": int(trainer.multiview.count[0]), "ncc": int(trainer.multiview.count[1])}
    assert counts == {"geo": int((trainer.multiview.error.to_numpy() >= 0).sum()),
                      "ncc": int(trainer.multiview.ncc_valid.to_numpy().sum())}
    assert counts["geo"] > 0.02 * WIDTH * HEIGHT and counts["ncc"] > 0, counts
    geometry = full.loss.geometry
    assert 0 < record.losses["geo"] < geometry.lambda_geo * np.exp(-1.0)  # e exp(-e) < 1/e for e < 1 px
    assert 0 < record.losses["ncc"] < geometry.lambda_ncc * geometry.ncc_max_cost
    parts = sum(v for k, v in record.losses.items() if k not in ("total", "psnr"))
    assert record.losses["total"] == pytest.approx(parts, rel=1e-9)


def test_previews_of_an_rgb_only_run_show_the_masks(trainer, tiny_scene):
    """A Trainer of an rgb-only run still builds the confidence, propagation and edge stages when the
    scene has priors, and its previews show their masks (the shared trainer with that run's
    configuration shows them: a second Trainer would compile every kernel again)."""
    from dpgs_ti.train import Trainer

    _, scene, init, _ = tiny_scene
    rgb_only = tiny_config(loss={"use_dp": False, "use_ds": False, "use_normal_prior": False})
    built = Trainer(scene, init.xyz, init.rgb, rgb_only)
    assert built.has_priors and all(hasattr(built, stage) for stage in ("confidence", "propagation", "edges"))
    full = trainer.cfg
    try:
        trainer.cfg = built.cfg
        shown = trainer.diagnostics(0)
    finally:
        trainer.cfg = full
    assert {"confidence_mask", "propagated_mask", "abnormal_edges"} <= set(shown)
    assert np.all(shown["propagated_mask"][shown["confidence_mask"].astype(bool)])  # propagation keeps its anchors


def test_previews_show_the_pair_that_training_drew(trainer, monkeypatch):
    """diagnostics computes a view's confidence against the neighbour that view's latest step drew,
    not a fixed one (with several neighbours per view, step draws among them)."""
    drawn = next(v for v in range(trainer.n_views) if v not in (0, trainer.neighbours[0][0]))
    monkeypatch.setattr(trainer, "last_neighbour", {0: drawn})
    sources = []
    compute = trainer.confidence.compute

    def recording(frames, priors, camera, view, neighbours, **kwargs):
        sources.append((view, [index for _, index, _ in neighbours]))
        return compute(frames, priors, camera, view, neighbours, **kwargs)

    monkeypatch.setattr(trainer.confidence, "compute", recording)
    trainer.diagnostics(0)
    assert sources == [(0, [drawn])]


def test_opacity_decay_switch_changes_the_update(trainer, tmp_path):
    from dpgs_ti.io.checkpoint import load_checkpoint, save_checkpoint

    path = tmp_path / "before.npz"
    save_checkpoint(path, trainer.store, trainer.iteration, trainer.rng, trainer.optimizer, trainer.state_extra())
    full = trainer.cfg
    results = {}
    for decay in (True, False):
        state = load_checkpoint(path, trainer.store)
        trainer.load_state(state["iteration"], state["rng"], state["optimizer"], state["extra"])
        trainer.cfg = dataclasses.replace(full, densify=dataclasses.replace(
            full.densify, opacity_decay=decay, opacity_decay_from_iter=0, opacity_decay_until_iter=10**6,
            from_iter=10**6))  # decay at whatever iteration earlier tests left the shared trainer in
        trainer.step()
        results[decay] = 1 / (1 + np.exp(-trainer.store.get_params()["opacity"]))
    trainer.cfg = full
    # same gradients and Adam step; the decayed run lost exactly a factor ~0.995 before the step
    assert np.all(results[True] < results[False])


def test_densification_statistics_hold_the_screen_space_gradient(trainer):
    """3DGS densifies by the mean |dL/d mean2d|: after a whole step (the reverse pass of the
    projection included) the statistics must have grown by exactly the norm of that gradient, and
    it must not be zero. Taichi's autodiff of a kernel that stores mean2d clears mean2d.grad once it
    has consumed it, which once left every statistic at zero and densification by gradient dead."""
    from dpgs_ti.densify import stats_due
    from dpgs_ti.train import REF_SLOT

    full = trainer.cfg
    trainer.cfg = dataclasses.replace(full, densify=dataclasses.replace(full.densify, until_iter=10**6, from_iter=10**6))
    try:
        assert stats_due(trainer.iteration + 1, trainer.cfg.densify)
        n = trainer.store.count
        before = trainer.store.stats["grad2d_accum"].to_numpy()[:n].astype(np.float64)
        trainer.step()
        grown = trainer.store.stats["grad2d_accum"].to_numpy()[:n] - before
    finally:
        trainer.cfg = full
    proj = trainer.renderer.proj
    visible = proj.radius.to_numpy()[REF_SLOT, :n] > 0
    screen = proj.mean2d.grad.to_numpy()[REF_SLOT, :n].astype(np.float64) * [0.5 * WIDTH, 0.5 * HEIGHT]
    expected = np.where(visible, np.linalg.norm(screen, axis=1), 0.0)
    assert np.count_nonzero(expected > 0) > 0.5 * visible.sum()
    np.testing.assert_allclose(grown, expected, rtol=1e-4, atol=1e-9 * expected.max())


def test_bad_scene_inputs_fail_before_any_work(tmp_path, tiny_scene):
    from dpgs_ti.pipeline import RunOptions, run_scene

    with pytest.raises(FileNotFoundError, match="does_not_exist"):
        run_scene(RunOptions(scene=str(tmp_path / "does_not_exist"), out_dir=str(tmp_path / "o1")),
                  RunConfig(train=tiny_config()))
    folder = tiny_scene[0]
    with pytest.raises(ValueError, match="at least 2"):
        run_scene(RunOptions(scene=str(folder), views=(22,), out_dir=str(tmp_path / "o2")),
                  RunConfig(train=tiny_config()))
    assert not (tmp_path / "o2" / "checkpoint.npz").exists()


def test_remesh_reproduces_the_run_then_changes_only_the_mesh(finished_run, tmp_path):
    from dpgs_ti.cli.remesh_run import summary
    from dpgs_ti.remesh import remesh_run

    out, metrics = finished_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    cache = {}
    same = remesh_run(run, {}, cache=cache)  # the run's own settings: its mesh and numbers again
    assert same["mesh"] == metrics["mesh"]
    for key in ("accuracy", "completeness", "overall"):
        assert same["evaluation"][key] == pytest.approx(metrics["evaluation"][key], rel=1e-9)
    largest = remesh_run(run, {"keep_components": 1, "min_component_faces": 1}, cache=cache)
    mesh = trimesh.load(run / "mesh.ply")
    assert len(mesh.split(only_watertight=False)) == 1 and len(mesh.faces) == largest["mesh"]["faces"]
    assert largest["mesh"]["faces"] <= metrics["mesh"]["faces"]
    assert largest["remeshed"]["previous"]["evaluation"]["overall"] == metrics["evaluation"]["overall"]
    assert largest["config"]["tsdf"]["keep_components"] == 1
    assert json.loads((run / "metrics.json").read_text())["remeshed"]["changes"] == {"keep_components": 1,
                                                                                    "min_component_faces": 1}
    # a run whose metrics.json has no evaluation (no ground truth, or GT given only to remesh): new figures only
    metrics = json.loads((run / "metrics.json").read_text())
    metrics["evaluation"] = None
    metrics.pop("remeshed")
    (run / "metrics.json").write_text(json.dumps(metrics))
    again = remesh_run(run, {}, cache=cache)
    assert summary(again) == (f"{again['mesh']['faces']} faces: overall {again['evaluation']['overall']:.3f} mm "
                                   f"(accuracy {again['evaluation']['accuracy']:.3f}, completeness "
                                   f"{again['evaluation']['completeness']:.3f})")
    (run / "checkpoint.npz").unlink()
    with pytest.raises(FileNotFoundError, match="checkpoint.npz"):
        remesh_run(run, {}, cache=cache)


def test_a_run_folder_loads_the_scene_it_trained_on(finished_run, tiny_scene, tmp_path):
    """pipeline.load_run_scene (remesh_run's and bench_train --run's reading of a run folder): the
    views, image size and normal prior of the training, and a clear refusal of a prior that has no
    files to read again."""
    from dpgs_ti.pipeline import load_run_scene
    from dpgs_ti.run_folder import RunFolder

    out, metrics = finished_run
    _, trained_on, _, _ = tiny_scene
    scene, read_metrics, config = load_run_scene(RunFolder(out), with_prior=True)
    assert read_metrics["views"] == metrics["views"] == [v.index for v in scene.views]
    assert tuple(config.train.resolution) == (WIDTH, HEIGHT) == (scene.views[0].camera.width, scene.views[0].camera.height)
    for view, reference in zip(scene.views, trained_on.views):
        np.testing.assert_array_equal(view.image, reference.image)
        np.testing.assert_array_equal(view.normal_prior, reference.normal_prior)
    assert all(v.normal_prior is None for v in load_run_scene(RunFolder(out), with_prior=False)[0].views)
    run = tmp_path / "run"
    shutil.copytree(out, run)
    (run / "metrics.json").write_text(json.dumps({**metrics, "normal_prior": "patchmatch"}))
    assert load_run_scene(RunFolder(run), with_prior=False)[0].views[0].normal_prior is None
    with pytest.raises(ValueError, match="'patchmatch', not from files"):
        load_run_scene(RunFolder(run), with_prior=True)
