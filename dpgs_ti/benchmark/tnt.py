"""The Tanks and Temples suite (the paper's Table 2): TNT-layout COLMAP scenes trained on 5, 10 and 20
uniformly sampled views, the full method against L_rgb only, scored by run_scene's own TNT F-score.

Stated choices (the paper's TNT protocol is only "MAtCha's": 5/10/20 uniformly sampled views, the
official toolbox, GT poses [eval §1.5]):
* Scenes: the synthetic ``statue_360`` written at 800x600 whatever the preset (each preset trains on
  an integer downscale of it, TrainConfig.resolution), or any user scene folder in TNT layout (a
  COLMAP model with its TNT evaluation files in or beside it).
* Mesh: the TSDF preset ``2dgs_tnt`` (2DGS's settings for Barn, Caterpillar, Ignatius and Truck:
  voxel 0.004, sdf_trunc 0.016, depth_trunc 3.0, largest component) [eval §1.5]. 2DGS applies them in
  its COLMAP units; our TSDF lengths are in the unit sphere of the camera centres, so for statue_360
  (camera sphere radius ~2.7 m) the voxel is ~1.1 cm, about tau.
* Initialisation: ``--init auto``, pycolmap SIFT triangulation on the training views with the known
  poses (the paper's "COLMAP point cloud"; its Table 2 itself used a MASt3R dense cloud, which we
  cannot compute), falling back to random points in the visual hull when triangulation fails; each
  run's metrics.json records which one it got and the report shows it.
* Views: run_scene --n-views N (scenes/colmap.uniform_view_indices, MAtCha's constant spacing).

Layout as the other suites (dpgs_ti/benchmark/suites.py): OUT/scenes/<scene>/ and
OUT/runs/<scene>/<method>_<N>v/seed<S>/; the report is OUT/tnt_results.md and OUT/tnt_results.json.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from dpgs_ti.benchmark.report import _atomic_write, _table, fmt, stats
from dpgs_ti.benchmark.suites import MAKE_SCENE, METHODS, Method, Plan, Run, SceneSource, run_command
from dpgs_ti.config import PAPER_TNT_F1, PRESETS, TSDF_PRESETS
from scenes.synthetic.catalogue import SCENES

TNT_SCENES = ("statue_360",)
TNT_SEEDS = (0,)
TNT_VIEW_COUNTS = tuple(PAPER_TNT_F1)  # 5, 10, 20 [paper Table 2]
TNT_BASES = ("full", "rgb")  # the full method and L_rgb only (the ladder's first row)
TNT_SCENE_RESOLUTION = (800, 600)
TNT_TSDF_PRESET = "2dgs_tnt"
TNT_INIT = "auto"
REPORT_MD, REPORT_JSON = "tnt_results.md", "tnt_results.json"


def tnt_overrides() -> dict:
    """The overrides every TNT run shares: the TSDF preset's values."""
    return {f"tsdf.{key}": value for key, value in TSDF_PRESETS[TNT_TSDF_PRESET].items()}


def tnt_method(base: str, views: int) -> Method:
    """The method ``base`` (a METHODS name) trained on ``views`` uniformly sampled views, initialised
    with TNT_INIT, meshed with the TSDF preset TNT_TSDF_PRESET."""
    if base not in TNT_BASES:
        raise ValueError(f"unknown TNT method {base!r} (known: {', '.join(TNT_BASES)})")
    if views < 2:
        raise ValueError(f"a TNT run needs at least 2 views, got {views}")
    method = METHODS[base]
    return Method(f"{base}_{views}v", f"{method.label}, {views} views", {**method.overrides, **tnt_overrides()},
                  init=TNT_INIT, n_views=views)


def tnt_scene_source(spec: str, out: Path) -> SceneSource:
    """A --scenes entry of the TNT suite: a synthetic TNT-kind scene (generated at TNT_SCENE_RESOLUTION
    under OUT/scenes) or a user folder holding a COLMAP model and its TNT ground truth."""
    if spec in SCENES:
        if SCENES[spec].kind != "tnt":
            tnt = ", ".join(n for n, s in SCENES.items() if s.kind == "tnt")
            raise ValueError(f"--scenes: {spec!r} is a DTU-layout scene; the TNT suite takes {tnt} or a TNT folder")
        width, height = TNT_SCENE_RESOLUTION
        return SceneSource(spec, out / "scenes" / spec, (*MAKE_SCENE, spec, "--out", str(out / "scenes"),
                                                         "--width", str(width), "--height", str(height)))
    from dpgs_ti.evaluation.tnt import find_tnt_ground_truth
    from scenes.colmap import is_colmap_folder

    folder = Path(spec)
    if not folder.is_dir() or not is_colmap_folder(folder):
        raise ValueError(f"--scenes: {spec!r} is neither a synthetic TNT scene nor a COLMAP scene folder")
    if find_tnt_ground_truth(folder) is None:
        raise ValueError(f"--scenes: {spec}: no Tanks and Temples ground truth (<S>.ply, <S>.json, <S>_trans.txt, "
                         f"<S>_COLMAP_SfM.log) in or beside the folder")
    return SceneSource(folder.name, folder.resolve(), None)


def build_tnt_plan(out, preset: str, scenes=TNT_SCENES, seeds=TNT_SEEDS, view_counts=TNT_VIEW_COUNTS,
                   bases=TNT_BASES, extra=()) -> Plan:
    """The runs of scenes x view counts x bases x seeds under ``out``, fewest views first, so that a
    suite cut short has whole columns (suites.Plan; ``extra`` is appended to every run_scene command)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    out = Path(out).resolve()
    methods = [tnt_method(base, int(n)) for n in dict.fromkeys(view_counts) for base in dict.fromkeys(bases)]
    sources = [tnt_scene_source(s, out) for s in scenes]
    if len({s.name for s in sources}) != len(sources):
        raise ValueError(f"--scenes: two scenes share a name ({', '.join(s.name for s in sources)})")
    runs = [Run(scene.name, method.name, int(seed), folder, run_command(scene, method, seed, folder, preset, extra))
            for scene in sources for method in methods for seed in seeds
            for folder in [out / "runs" / scene.name / method.name / f"seed{seed}"]]
    return Plan(out, preset, sources, methods, [int(s) for s in seeds], runs)


# -- the report -----------------------------------------------------------------------------------
def tnt_record(run: Run, outcome: dict, out: Path) -> dict:
    """The key numbers of one TNT run (None where it has none); the folder relative to ``out``."""
    base, views = run.method.rsplit("_", 1)
    record = {"scene": run.scene, "method": base, "views": int(views.rstrip("v")), "seed": run.seed,
              "folder": str(Path(run.folder).relative_to(out)), "status": outcome["status"]}
    if outcome["status"] == "finished":
        m = outcome["metrics"]
        ev = m.get("evaluation") or {}
        timings = m.get("timings") or {}
        cfg = m.get("config") or {}
        init = m.get("init") or {}
        record.update({key: ev.get(key) for key in ("fscore", "precision", "recall", "tau", "tau_source", "icp_scale")})
        record["fscore_trajectory_only"] = (ev.get("trajectory_only") or {}).get("fscore")
        record.update({"run_s": sum(v for v in timings.values() if isinstance(v, (int, float))),
                       "train_s": timings.get("train_s"), "iterations": m.get("iterations"),
                       "iterations_per_second": m.get("iterations_per_second"), "gaussians": m.get("gaussians"),
                       "init": init.get("method"), "init_fallback": init.get("fallback_reason"),
                       "init_points": init.get("points"), "resolution": cfg.get("resolution"),
                       "arch": m.get("arch"), "view_indices": m.get("views")})
    elif outcome["status"] == "failed":
        error = outcome.get("error") or {}
        record.update({"returncode": error.get("returncode"), "log_tail": (error.get("log_tail") or [])[-5:]})
    return record


def _cell(records, scene, base, views, key):
    return stats(r.get(key) for r in records if r["status"] == "finished" and r["method"] == base
                 and r["views"] == views and (scene is None or r["scene"] == scene))


def _scene_mean(records, scenes, seeds, base, views, key="fscore"):
    """Per seed with every scene finished, the mean over scenes; then stats over those seeds."""
    per_seed = []
    for seed in seeds:
        values = [r.get(key) for r in records if r["status"] == "finished" and r["method"] == base
                  and r["views"] == views and r["seed"] == seed]
        if len(values) == len(scenes) and all(v is not None for v in values):
            per_seed.append(sum(values) / len(values))
    return stats(per_seed)


def tnt_markdown(plan: Plan, records: list, wall_s: float | None = None) -> str:
    views = list(dict.fromkeys(r["views"] for r in records))
    bases = list(dict.fromkeys(r["method"] for r in records))
    scenes = [s.name for s in plan.scenes]
    finished = [r for r in records if r["status"] == "finished"]
    setups = sorted({(tuple(r["resolution"]), r["iterations"], r["arch"]) for r in finished if r.get("resolution")})
    label = {b: METHODS[b].label for b in bases}
    lines = [f"# Tanks and Temples suite ({time.strftime('%Y-%m-%d %H:%M')})", "",
             f"Preset `{plan.preset}` ({'; '.join(f'{it} iterations at {w}x{h}, arch {a}' for (w, h), it, a in setups) or '—'}); "
             f"scenes {', '.join(scenes)}; seeds {', '.join(map(str, plan.seeds))}; TSDF preset `{TNT_TSDF_PRESET}` "
             f"(in the unit sphere of the camera centres); `--init {TNT_INIT}`.",
             f"Runs: {len(finished)} finished, {sum(r['status'] == 'failed' for r in records)} failed, "
             f"{sum(r['status'] == 'pending' for r in records)} not run yet, of {len(records)}."
             + (f" This invocation's wall time {wall_s / 60:.1f} min." if wall_s else ""), "",
             "F-score at tau by the Tanks and Temples toolbox's procedure (dpgs_ti/evaluation/tnt.py: trajectory "
             "RANSAC + scaled ICP alignment, crop, tau/2 voxel averages) as run_scene wrote it into metrics.json. "
             "The paper's row is real TNT (Barn, Caterpillar, Ignatius, Truck) with a MASt3R initialisation: a "
             "reference only, not a target.", "",
             "## F-score (the paper's Table 2 shape)", ""]
    header = ["method"] + [f"{n} views" for n in views]
    rows = [[f"`{b}` {label[b]}"] + [fmt(_scene_mean(records, scenes, plan.seeds, b, n)) for n in views] for b in bases]
    rows.append(["paper: DP-GS (real TNT, reference only)"] + [f"{PAPER_TNT_F1[n]:.3f}" if n in PAPER_TNT_F1 else "—"
                                                               for n in views])
    lines += _table(header, rows)
    lines += ["Cells: mean over scenes, ± std over seeds when there are several.", "",
              "## Alignment check", "",
              "F-score with the camera-centre similarity alone (before the toolbox's scaled ICP) and the scale ICP "
              "applied on top of it: a scale far from 1 means ICP shrank or grew a poor reconstruction onto the "
              "ground truth instead of refining it, and the F-score above is then not a measure of the surface.", ""]
    rows = [[r["scene"], f"`{r['method']}`", r["views"], r["seed"],
             f"{r['fscore']:.4f}" if r.get("fscore") is not None else "—",
             f"{r['fscore_trajectory_only']:.4f}" if r.get("fscore_trajectory_only") is not None else "—",
             f"{r['icp_scale']:.4f}" if r.get("icp_scale") is not None else "—"] for r in finished]
    lines += _table(["scene", "method", "views", "seed", "F (toolbox alignment)", "F (trajectory only)", "ICP scale"],
                    rows)
    lines += ["## Precision / recall / F-score per scene", ""]
    rows = []
    for scene in scenes:
        for b in bases:
            cells = []
            for n in views:
                p, r, f = (_cell(records, scene, b, n, k) for k in ("precision", "recall", "fscore"))
                cells.append(f"{fmt(p)} / {fmt(r)} / {fmt(f)}" if f else "—")
            rows.append([scene, f"`{b}`"] + cells)
    lines += _table(["scene", "method"] + [f"{n} views: P / R / F" for n in views], rows)
    taus = sorted({(r["scene"], r["tau"], r["tau_source"]) for r in finished if r.get("tau") is not None})
    lines += ["tau: " + ", ".join(f"{s} {t:g} m (from {src})" for s, t, src in taus) + "." if taus else "tau: —", "",
              "## Wall times and runs", "",
              "All stages = load, PatchMatch/initialisation, training, mesh, evaluation and report (metrics.json "
              "timings), one run at a time.", ""]
    rows = [[r["scene"], f"`{r['method']}`", r["views"], r["seed"], r["status"],
             f"{r['train_s']:.0f}" if r.get("train_s") is not None else "—",
             f"{r['run_s']:.0f}" if r.get("run_s") is not None else "—",
             f"{r['iterations_per_second']:.2f}" if r.get("iterations_per_second") else "—",
             r.get("gaussians", "—"),
             (f"{r['init']} ({r['init_points']} points)" + (" after a fallback" if r.get("init_fallback") else ""))
             if r.get("init") else "—", f"`{r['folder']}`"] for r in records]
    lines += _table(["scene", "method", "views", "seed", "status", "training (s)", "all stages (s)", "it/s",
                     "Gaussians", "initialisation", "run folder"], rows)
    fallbacks = [r for r in finished if r.get("init_fallback")]
    if fallbacks:
        lines += ["Initialisation fallbacks:", ""] + [f"* `{r['folder']}`: {r['init_fallback']}" for r in fallbacks] + [""]
    failed = [r for r in records if r["status"] == "failed"]
    for r in failed:
        lines += [f"* failed `{r['folder']}` (return code {r.get('returncode')}):", "", "  ```",
                  *[f"  {line}" for line in r.get("log_tail") or []], "  ```", ""]
    return "\n".join(lines)


def write_tnt_report(plan: Plan, outcomes: dict, wall_s: float | None = None) -> list:
    """Write OUT/tnt_results.md and OUT/tnt_results.json (run folders relative to OUT). Returns the
    records."""
    out = Path(plan.out)
    records = [tnt_record(run, outcomes.get(run.key, {"status": "pending"}), out) for run in plan.runs]
    out.mkdir(parents=True, exist_ok=True)
    payload = {"preset": plan.preset, "scenes": [s.name for s in plan.scenes], "seeds": plan.seeds,
               "tsdf_preset": TNT_TSDF_PRESET, "init": TNT_INIT,
               "methods": {m.name: m.document() for m in plan.methods},
               "paper_f1": {str(k): v for k, v in PAPER_TNT_F1.items()}, "runs": records, "wall_s": wall_s,
               "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    _atomic_write(out / REPORT_JSON, json.dumps(payload, indent=2, default=str))
    _atomic_write(out / REPORT_MD, tnt_markdown(plan, records, wall_s))
    return records
