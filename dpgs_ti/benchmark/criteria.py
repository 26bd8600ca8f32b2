"""Does each component earn its place? The ladder's goals (docs/benchmark/README.md, "What the
ladder must show") checked on a benchmark's run records (report.Results.records, or the "runs" of
any results.json), overall DTU Chamfer in mm:

* goal: full DP-GS at most GOAL_MM, mean over the scenes (then over the seeds);
* margins: full at least MARGIN below each of MARGIN_AGAINST (L_normal only, the PGSR-style
  baseline), relative to the other method;
* steps: no cumulative rung of RUNGS worse than the rung before it by more than the pooled seed
  standard deviation.

A comparison of two methods uses the seeds for which both have every scene (paired: same seeds,
same scenes), so a rung run at seed 0 only is compared with its predecessor's seed 0. The pooled
seed sd is that of the per-seed means over scenes, pooled over every method with at least two such
seeds: sqrt(sum (n_i - 1) s_i^2 / sum (n_i - 1)). A criterion without the runs it needs is
reported as not measurable (``met`` None), never as met.
"""

from __future__ import annotations

import numpy as np

GOAL_MM = 1.0
MARGIN = 0.10
MARGIN_AGAINST = ("normal", "pgsr")
RUNGS = ("rgb", "normal", "decay", "dp", "full")  # the cumulative ladder, each adding one component
FULL = RUNGS[-1]


def per_seed_means(records, scenes) -> dict:
    """{method: {seed: mean overall CD over ``scenes``}} for the seeds with every scene finished."""
    values = {}
    for r in records:
        if r.get("status") == "finished" and r.get("overall") is not None and np.isfinite(r["overall"]):
            values.setdefault(r["method"], {}).setdefault(r["seed"], {})[r["scene"]] = float(r["overall"])
    return {method: {seed: float(np.mean([by_scene[s] for s in scenes]))
                     for seed, by_scene in sorted(seeds.items()) if all(s in by_scene for s in scenes)}
            for method, seeds in values.items()}


def pooled_seed_sd(means: dict) -> tuple[float | None, list]:
    """(pooled sample sd of the per-seed means, the methods it pools); (None, []) without repeats."""
    pooled = [(m, list(by_seed.values())) for m, by_seed in sorted(means.items()) if len(by_seed) >= 2]
    if not pooled:
        return None, []
    dof = sum(len(v) - 1 for _, v in pooled)
    variance = sum((len(v) - 1) * float(np.var(v, ddof=1)) for _, v in pooled) / dof
    return float(np.sqrt(variance)), [m for m, _ in pooled]


def _paired(means: dict, a: str, b: str):
    """(mean of a, mean of b, seeds) over the seeds both have; None if they share none."""
    seeds = sorted(set(means.get(a, {})) & set(means.get(b, {})))
    if not seeds:
        return None
    return float(np.mean([means[a][s] for s in seeds])), float(np.mean([means[b][s] for s in seeds])), seeds


def ladder_criteria(records, scenes) -> dict:
    """The three criteria of the module docstring as plain data: {"goal", "margins", "steps",
    "pooled_seed_sd", "pooled_from", "per_seed_means"}; each criterion holds its numbers, the seeds
    it used and ``met`` (True / False / None = not measurable)."""
    means = per_seed_means(records, scenes)
    sd, pooled_from = pooled_seed_sd(means)
    full = means.get(FULL, {})
    goal_value = float(np.mean(list(full.values()))) if full else None
    goal = {"method": FULL, "value_mm": goal_value, "limit_mm": GOAL_MM, "seeds": sorted(full),
            "met": None if goal_value is None else goal_value <= GOAL_MM}
    margins = []
    for other in MARGIN_AGAINST:
        pair = _paired(means, FULL, other)
        if pair is None:
            margins.append({"against": other, "full_mm": None, "other_mm": None, "reduction": None,
                            "required": MARGIN, "seeds": [], "met": None})
            continue
        mine, theirs, seeds = pair
        reduction = 1.0 - mine / theirs
        margins.append({"against": other, "full_mm": mine, "other_mm": theirs, "reduction": reduction,
                        "required": MARGIN, "seeds": seeds, "met": reduction >= MARGIN})
    steps = []
    for previous, rung in zip(RUNGS, RUNGS[1:]):
        pair = _paired(means, rung, previous)
        step = {"rung": rung, "previous": previous, "rung_mm": None, "previous_mm": None, "change_mm": None,
                "limit_mm": sd, "seeds": [], "met": None}
        if pair is not None:
            mine, before, seeds = pair
            step.update(rung_mm=mine, previous_mm=before, change_mm=mine - before, seeds=seeds,
                        met=None if sd is None else mine - before <= sd)
        steps.append(step)
    return {"goal": goal, "margins": margins, "steps": steps, "pooled_seed_sd": sd, "pooled_from": pooled_from,
            "per_seed_means": means}


def _verdict(met) -> str:
    return {True: "met", False: "**not met**", None: "not measurable"}[met]


def _mm(value) -> str:
    return "—" if value is None else f"{value:.3f}"


def _seeds(seeds) -> str:
    return ", ".join(map(str, seeds)) or "—"


def criteria_markdown(criteria: dict) -> list:
    """The criteria as markdown lines: one table, then how the seed spread was pooled."""
    goal = criteria["goal"]
    rows = [f"| full DP-GS mean CD <= {goal['limit_mm']:.1f} mm | {_mm(goal['value_mm'])} mm | "
            f"{_seeds(goal['seeds'])} | {_verdict(goal['met'])} |"]
    for m in criteria["margins"]:
        measured = "—" if m["reduction"] is None else \
            f"{_mm(m['full_mm'])} vs {_mm(m['other_mm'])} mm: {100 * m['reduction']:.1f} % below"
        rows.append(f"| full at least {100 * m['required']:.0f} % below `{m['against']}` | {measured} | "
                    f"{_seeds(m['seeds'])} | {_verdict(m['met'])} |")
    sd = criteria["pooled_seed_sd"]
    for s in criteria["steps"]:
        measured = "—" if s["change_mm"] is None else \
            f"{_mm(s['previous_mm'])} -> {_mm(s['rung_mm'])} mm ({s['change_mm']:+.3f})"
        rows.append(f"| `{s['rung']}` no worse than `{s['previous']}` by more than the seed sd ({_mm(sd)} mm) | "
                    f"{measured} | {_seeds(s['seeds'])} | {_verdict(s['met'])} |")
    pooled = (f"Seed sd pooled over {', '.join(f'`{m}`' for m in criteria['pooled_from'])} (the per-seed means "
              f"over scenes): {_mm(sd)} mm." if sd is not None else
              "No method has two seeds with every scene: the seed spread, and so the steps, are not measurable.")
    return ["| criterion | measured | seeds | verdict |", "|---|---|---|---|", *rows, "",
            "Each comparison uses the seeds both methods have for every scene (dpgs_ti/benchmark/criteria.py). "
            + pooled, ""]
