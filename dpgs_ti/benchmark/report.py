"""The benchmark report: OUT/results.json (every run's key numbers) and OUT/results.md (the tables).

Tables (all DTU Chamfer numbers in mm, computed by the DTU evaluator after the run's culling):
  * per scene: overall CD, mean +- std over seeds, per method; accuracy / completeness beside it; the
    last column is the mean over scenes;
  * the ablation ladder in the shape of the paper's Table 4 (check marks, mean CD over scenes +- std
    over seeds, the paper's numbers as a labelled reference column);
  * whether each component earns its place (the ladder's goals, criteria.py), under the ladder;
  * efficiency (the paper's Table 3 shape): training time, it/s, peak memory, Gaussians;
  * one table per other axis (tau, propagation iterations, priors, initialisation, view sets);
  * failed runs with the end of their logs.
"Mean over scenes +- std over seeds": for every seed that has all the scenes, the mean over the
scenes; then the mean and the sample standard deviation (ddof 1) of those per-seed means. A seed
missing a scene is left out of that column (and the column says how many seeds it used).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from functools import cached_property
from pathlib import Path

import numpy as np

from dpgs_ti.benchmark.criteria import RUNGS, criteria_markdown, ladder_criteria
from dpgs_ti.benchmark.suites import FULL, METHODS, SUITES, Plan, axes_of
from dpgs_ti.config import PAPER_EFFICIENCY
from dpgs_ti.run_folder import RunFolder

CHECK = "✓"


def relative_to(path, out) -> str | None:
    """``path`` relative to the benchmark output folder ``out`` (results files travel between machines)."""
    return None if path is None else os.path.relpath(Path(path), Path(out))


def run_record(run, outcome: dict, out) -> dict:
    """The key numbers of one run (None where the run has no such number); paths relative to ``out``."""
    record = {"scene": run.scene, "method": run.method, "seed": run.seed, "folder": relative_to(run.folder, out),
              "status": outcome["status"]}
    if outcome["status"] == "finished":
        m = outcome["metrics"]
        ev = m.get("evaluation") or {}
        timings = m.get("timings") or {}
        cfg = m.get("config") or {}
        psnr = m.get("psnr_inputs")
        record.update({
            "accuracy": ev.get("accuracy"), "completeness": ev.get("completeness"), "overall": ev.get("overall"),
            "protocol": ev.get("protocol"), "train_s": timings.get("train_s"),
            "run_s": sum(v for v in timings.values() if isinstance(v, (int, float))) if timings else None,
            "iterations": m.get("iterations"), "iterations_per_second": m.get("iterations_per_second"),
            "peak_memory_mb": m.get("peak_memory_mb"), "gaussians": m.get("gaussians"),
            "psnr_inputs_mean": float(np.mean(psnr)) if psnr else None,
            "depth_error_final": (m.get("depth_error_median") or {}).get("final"),
            "normal_prior": m.get("normal_prior"), "init": (m.get("init") or {}).get("method"),
            "views": m.get("views"), "arch": m.get("arch"), "dtype": m.get("dtype"),
            "resolution": cfg.get("resolution"), "configured_iterations": cfg.get("iterations"),
            "commit": ((m.get("provenance") or {}).get("git") or {}).get("commit"),
            "stale": bool(outcome.get("stale")),
        })
    elif outcome["status"] == "failed":
        error = outcome.get("error") or {}
        record.update({"returncode": error.get("returncode"), "exception": error.get("exception"),
                       "log_tail": error.get("log_tail", []), "log": relative_to(error.get("log"), out)})
    return record


def stats(values) -> dict | None:
    """{"mean", "std" (sample, ddof 1; None for one value), "n"} of the finite values, None if none."""
    values = [float(v) for v in values if v is not None and np.isfinite(v)]
    if not values:
        return None
    return {"mean": float(np.mean(values)), "std": float(np.std(values, ddof=1)) if len(values) > 1 else None,
            "n": len(values)}


class Results:
    """The plan's runs with their outcomes, indexed by (scene, canonical method, seed)."""

    def __init__(self, plan: Plan, outcomes: dict):
        self.plan = plan
        self.records = [run_record(run, outcomes.get(run.key, {"status": "pending"}), plan.out) for run in plan.runs]
        self._index = {(r["scene"], r["method"], r["seed"]): r for r in self.records}

    def value(self, scene: str, method: str, seed: int, key: str):
        record = self._index.get((scene, METHODS[method].canonical, seed))
        return record.get(key) if record and record["status"] == "finished" else None

    def scene_stats(self, method: str, scene: str, key: str = "overall"):
        return stats(self.value(scene, method, s, key) for s in self.plan.seeds)

    def mean_over_scenes(self, method: str, key: str = "overall"):
        """Mean over the scenes per complete seed, then stats over seeds (see the module docstring)."""
        scenes = [s.name for s in self.plan.scenes]
        per_seed = []
        for seed in self.plan.seeds:
            values = [self.value(scene, method, seed, key) for scene in scenes]
            if all(v is not None and np.isfinite(v) for v in values):
                per_seed.append(float(np.mean(values)))
        return stats(per_seed)

    def run_stats(self, method: str, key: str):
        """Stats of ``key`` over every finished run of the method (all scenes and seeds)."""
        canonical = METHODS[method].canonical
        return stats(r.get(key) for r in self.records if r["method"] == canonical and r["status"] == "finished")

    @cached_property
    def criteria(self) -> dict:
        """The ladder's criteria (criteria.py) on the plan's finished runs, computed once per report."""
        return ladder_criteria(self.records, [s.name for s in self.plan.scenes])

    def has_runs(self, method: str) -> bool:
        canonical = METHODS[method].canonical
        return any(r["method"] == canonical and r["status"] != "pending" for r in self.records)

    def count(self, status: str) -> int:
        return sum(r["status"] == status for r in self.records)

    def summary(self) -> dict:
        """Per method: per-scene stats of overall / accuracy / completeness and the mean over scenes."""
        out = {}
        for method in self.plan.methods:
            out[method.name] = {"same_as": method.same_as, "scenes": {
                scene.name: {key: self.scene_stats(method.name, scene.name, key)
                             for key in ("overall", "accuracy", "completeness")} for scene in self.plan.scenes},
                "mean_over_scenes": {key: self.mean_over_scenes(method.name, key)
                                     for key in ("overall", "accuracy", "completeness")}}
        return out


def fmt(s: dict | None, digits: int = 3) -> str:
    """'1.234 ± 0.056' (n >= 2), '1.234' (one value) or '—' (none)."""
    if s is None:
        return "—"
    if s["std"] is None:
        return f"{s['mean']:.{digits}f}"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f}"


def _mean_cell(s: dict | None, seeds: int) -> str:
    if s is None:
        return "—"
    return fmt(s) + ("" if s["n"] == seeds else f" ({s['n']} of {seeds} seeds)")


def _table(header: list, rows: list) -> list:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def _name(method) -> str:
    return f"`{method.name}`" + (f" (= `{method.same_as}`)" if method.same_as else "")


def chamfer_table(results: Results, methods, reference: dict | None = None, reference_label: str = "") -> list:
    """Rows = methods; columns = the overall CD per scene (mean ± std over seeds), their mean over
    scenes, and the paper's number when a reference is given."""
    scenes = [s.name for s in results.plan.scenes]
    header = ["method", "setting"] + scenes + ["mean over scenes"]
    if reference:
        header.append("paper (mm)")
    rows = []
    for m in methods:
        row = [_name(m), m.label] + [fmt(results.scene_stats(m.name, s)) for s in scenes]
        row.append(_mean_cell(results.mean_over_scenes(m.name), len(results.plan.seeds)))
        if reference:
            row.append(f"{reference[m.name]:.3f}" if m.name in reference else "—")
        rows.append(row)
    note = [f"Paper column: {reference_label}; a reference only.", ""] if reference else []
    return _table(header, rows) + note


def accuracy_table(results: Results, methods) -> list:
    """Rows = methods; cells = "accuracy / completeness" (means over seeds) per scene and over scenes."""
    scenes = [s.name for s in results.plan.scenes]

    def cell(pair):
        return " / ".join(f"{p['mean']:.3f}" if p else "—" for p in pair)

    rows = []
    for m in methods:
        per_scene = [cell([results.scene_stats(m.name, s, k) for k in ("accuracy", "completeness")]) for s in scenes]
        over = cell([results.mean_over_scenes(m.name, k) for k in ("accuracy", "completeness")])
        rows.append([_name(m)] + per_scene + [over])
    return _table(["method"] + scenes + ["mean over scenes"], rows)


def ablation_table(results: Results, axis, methods) -> list:
    """The paper's Table 4 shape for ``methods`` of the ladder ``axis``: component check marks, our
    mean CD over scenes ± std over seeds, the paper's number as a labelled reference."""
    names = ["L_normal", "O.D.", "L_dp", "L_ds"]
    rows = []
    for m in methods:
        marks = m.components()
        extra = "PGSR C_geo + NCC losses" if m.applies("--pgsr-multiview") else ""
        ref = axis.reference.get(m.name)
        rows.append([_name(m)] + [CHECK if marks[n] else "" for n in names] + [extra] +
                    [_mean_cell(results.mean_over_scenes(m.name), len(results.plan.seeds)),
                     f"{ref:.2f}" if ref is not None else "—"])
    return _table(["method"] + names + ["other", "mean CD, ours (mm)", "paper (mm)"], rows) + [
        f"Paper column: {axis.reference_label}; a reference only.", ""]


def efficiency_table(results: Results, methods) -> list:
    rows = []
    for m in methods:
        cells = [results.run_stats(m.name, k) for k in ("train_s", "run_s", "iterations_per_second",
                                                        "peak_memory_mb", "gaussians")]
        n = cells[0]["n"] if cells[0] else 0
        rows.append([_name(m), n] + [fmt(c, d) for c, d in zip(cells, (0, 0, 2, 0, 0))])
    return _table(["method", "runs", "training time (s)", "all stages (s)", "it/s", "peak memory (MB)",
                   "Gaussians"], rows)


def _protocols(results: Results) -> list:
    return sorted({r["protocol"] for r in results.records if r.get("protocol")})


def _presets(results: Results) -> str:
    seen = sorted({(tuple(r["resolution"]), r["configured_iterations"], r["arch"], r["dtype"])
                   for r in results.records if r["status"] == "finished" and r.get("resolution")})
    return "; ".join(f"{it} iterations at {w}x{h}, arch {arch}, {dtype}" for (w, h), it, arch, dtype in seen) or "—"


def _run_counts(results: Results) -> str:
    """'3 finished, 0 failed, 1 not run yet[, 2 of other settings (stale ...)], of 6'."""
    stale = results.count("stale")
    other = f", {stale} of other settings (stale: rerun, or see --accept-stale)" if stale else ""
    return (f"{results.count('finished')} finished, {results.count('failed')} failed, {results.count('pending')} "
            f"not run yet{other}, of {len(results.records)}")


def _provenance(results: Results) -> list:
    """Lines naming the commits the finished runs were trained at and the runs of other settings."""
    finished = [r for r in results.records if r["status"] == "finished"]
    commits = Counter((r.get("commit") or "unknown")[:7] for r in finished)
    lines = ["Trained at commit " + ", ".join(f"{c} ({n} runs)" for c, n in sorted(commits.items())) + "."] \
        if finished else []
    stale = [r for r in finished if r.get("stale")]
    if stale:
        lines.append(f"{len(stale)} of them carry settings other than this code's commands (reported with "
                     "`--accept-stale`: older code or other defaults; `--dry-run` lists them as stale).")
    return lines


def markdown(results: Results, error_maps: dict | None = None, wall_s: float | None = None) -> str:
    plan = results.plan
    total_s = sum(r.get("run_s") or 0.0 for r in results.records)
    lines = [f"# Benchmark results ({time.strftime('%Y-%m-%d %H:%M')})", "",
             f"Preset `{plan.preset}` ({_presets(results)}); scenes {', '.join(s.name for s in plan.scenes)}; "
             f"seeds {', '.join(map(str, plan.seeds))}.",
             f"Runs: {_run_counts(results)}. Sum of the finished runs' "
             f"stage times {total_s / 3600:.2f} h" + (f"; this invocation's wall time {wall_s / 3600:.2f} h." if wall_s
                                                else "."), *_provenance(results), "",
             f"DTU Chamfer distances in mm (DTUeval-python procedure) after culling with the protocol(s) "
             f"{', '.join(f'`{p}`' for p in _protocols(results)) or '—'} (dpgs_ti/evaluation/culling.py); cells are "
             f"mean ± sample standard deviation over seeds (a number without ± is one seed). The paper's "
             f"numbers are real DTU scans with learned priors: a labelled reference, not a target.", ""]
    shown = [m for m in plan.methods if not m.same_as and results.has_runs(m.name)]
    lines += ["## Overall Chamfer distance per scene (the paper's Table 1 shape)", ""] + chamfer_table(results, shown)
    lines += ["## Accuracy / completeness per scene", ""] + accuracy_table(results, shown)
    axes = axes_of([s for s in SUITES if s != "all"])
    for axis in axes:
        methods = [m for m in axis.methods if m in plan.methods]
        if not methods or not any(results.has_runs(m.name) for m in methods):
            continue
        if axis.name == "ladder":
            lines += [f"## {axis.title}", "", "Mean CD over scenes ± std over seeds.", ""]
            lines += ablation_table(results, axis, methods)
            lines += ["### Does each component earn its place?", ""] + criteria_markdown(results.criteria)
        else:
            lines += [f"## {axis.title}", ""] + chamfer_table(results, methods, axis.reference, axis.reference_label)
    lines += ["## Efficiency (the paper's Table 3 shape)", "",
              "Mean ± std over every finished run of a method; all stages = load, initialisation, training, "
              "mesh, evaluation and report (metrics.json timings). Peak memory is the run process's peak resident "
              f"host memory. Paper: {PAPER_EFFICIENCY['gpu_memory_gb']:.0f} GB GPU memory, "
              f"{PAPER_EFFICIENCY['training_min']:.0f} min training on an {PAPER_EFFICIENCY['gpu']} at 10K iterations "
              "(Table 3).", ""] + efficiency_table(results, shown)
    if error_maps:
        lines += ["## Error maps of the full method", "",
                  "Top-down view (world x, y in mm) of the best and the worst scene by the full method's mean CD: "
                  "left, the evaluated mesh samples coloured by their distance to the ground-truth points "
                  "(accuracy); right, the ground-truth points above the table coloured by their distance to the "
                  "mesh samples (completeness); colours clipped at the evaluator's visualisation threshold.", ""]
        lines += [f"* {which}: `{scene}` — ![{which} {scene}]({path})" for which, (scene, path) in error_maps.items()]
        lines.append("")
    failed = [r for r in results.records if r["status"] == "failed"]
    lines += [f"## Failed runs ({len(failed)})", ""]
    for r in failed:
        reason = r.get("exception") or f"return code {r.get('returncode')}"
        where = f"; log `{r['log']}`" if r.get("log") else ""
        lines += [f"* `{r['scene']}/{r['method']}/seed{r['seed']}`: {reason}{where}", "",
                  "  ```", *[f"  {line}" for line in (r.get("log_tail") or [])[-5:]], "  ```", ""]
    if not failed:
        lines += ["None.", ""]
    return "\n".join(lines)


def write_report(plan: Plan, outcomes: dict, plots: bool = True, error_maps: dict | None = None,
                 wall_s: float | None = None) -> Results:
    """Write OUT/results.json, OUT/results.md and (plots) OUT/plots/chamfer_<scene>.png."""
    results = Results(plan, outcomes)
    out = Path(plan.out)
    out.mkdir(parents=True, exist_ok=True)
    payload = {"preset": plan.preset, "scenes": [s.name for s in plan.scenes], "seeds": plan.seeds,
               "methods": {m.name: m.document() for m in plan.methods},
               "protocols": _protocols(results), "runs": results.records, "summary": results.summary(),
               "criteria": results.criteria if any(results.has_runs(m) for m in RUNGS) else None,
               "error_maps": error_maps or {}, "wall_s": wall_s, "written": time.strftime("%Y-%m-%dT%H:%M:%S")}
    _atomic_write(out / "results.json", json.dumps(payload, indent=2, default=str))
    _atomic_write(out / "results.md", markdown(results, error_maps, wall_s))
    if plots:
        from dpgs_ti.benchmark.plots import chamfer_bars

        for scene in plan.scenes:
            chamfer_bars(results, scene.name, out / "plots" / f"chamfer_{scene.name}.png")
    return results


def _atomic_write(path: Path, text: str):
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def best_and_worst(results: Results, method: str = FULL) -> dict:
    """{"best": scene, "worst": scene} by the method's mean overall CD over seeds (finished scenes);
    {"best and worst": scene} when one scene has finished."""
    means = {s.name: results.scene_stats(method, s.name) for s in results.plan.scenes}
    means = {k: v["mean"] for k, v in means.items() if v is not None}
    if not means:
        return {}
    best, worst = min(means, key=means.get), max(means, key=means.get)
    return {"best": best, "worst": worst} if best != worst else {"best and worst": best}


def write_error_maps(results: Results, method: str = FULL, log=print) -> dict:
    """The error maps of the best and the worst scene of ``method`` (its lowest finished seed) as
    OUT/plots/error_map_<best|worst>_<scene>.png, redrawn only when the run is newer than the figure.
    Returns {"best" | "worst": (scene, path relative to OUT)}; a map that cannot be drawn is logged."""
    from dpgs_ti.error_map import error_map

    out = Path(results.plan.out)
    maps = {}
    for which, scene in best_and_worst(results, method).items():
        seed = next(s for s in results.plan.seeds if results.value(scene, method, s, "overall") is not None)
        run = results.plan.run_for(scene, method, seed)
        path = out / "plots" / f"error_map_{which.replace(' ', '_')}_{scene}.png"
        if not path.exists() or path.stat().st_mtime < RunFolder(run.folder).metrics.stat().st_mtime:
            try:
                error_map(run.folder, path)
            except (OSError, ValueError, KeyError) as err:
                log(f"no error map for {run.key}: {type(err).__name__}: {err}")
                continue
        maps[which] = (scene, str(path.relative_to(out)))
    return maps
