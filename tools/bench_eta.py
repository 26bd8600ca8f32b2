"""How good the training bar's ETA is: finished runs replayed through dpgs_ti.eta.EtaForecast.

    python tools/bench_eta.py RUN_FOLDER [RUN_FOLDER ...] [--json]

Each run folder's checkpoint holds every iteration's wall time and Gaussian count; config.json its
schedule. The replay feeds the iterations one by one, as the bar does (the first one, which compiles,
left out; so is the first iteration of each new loss term), and at a few points of the run compares
the forecast remaining time with the time the rest of the run then took, beside tqdm's estimate
(the mean time of the iterations so far x the iterations left; tqdm smooths its rate, which moves
it further towards the latest iterations). Points: 30 s into training (the first estimate the
first-run issue asks to be sensible; a shorter run has none), and 10, 25, 50 and 75 % of the iterations. A ratio is
forecast / actual: 1.0 is exact. The last line of output is one JSON object (--json: only that line).
"""

import argparse
import dataclasses
import json
import os
import sys
from types import SimpleNamespace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from dpgs_ti.eta import EtaForecast, EtaSchedule  # noqa: E402
from dpgs_ti.io.checkpoint import read_meta  # noqa: E402
from dpgs_ti.resolution import gaussian_budget  # noqa: E402
from dpgs_ti.run_folder import RunFolder  # noqa: E402

FIRST_ESTIMATE_S = 30.0
FRACTIONS = (0.10, 0.25, 0.50, 0.75)


def replay(folder) -> dict:
    run = RunFolder(folder)
    cfg = run.read_config().train
    records = read_meta(run.checkpoint)["extra"]["history"]["records"]
    if len(records) < cfg.iterations:
        raise ValueError(f"{folder}: the checkpoint holds {len(records)} of {cfg.iterations} iterations")
    if cfg.resolution is None:
        raise ValueError(f"{run.config}: train.resolution is not set; the replay needs the training frame's size")
    width, height = cfg.resolution
    cameras = [SimpleNamespace(width=width, height=height)]
    cfg = dataclasses.replace(cfg, densify=dataclasses.replace(cfg.densify,
                                                               max_gaussians=gaussian_budget(cfg.densify, cameras)))
    forecast = EtaForecast(EtaSchedule.of(cfg, cameras))
    seconds = np.array([r["seconds"] for r in records])
    after = np.concatenate([np.cumsum(seconds[::-1])[::-1][1:], [0.0]])  # the time the run took after each iteration
    elapsed = np.cumsum(seconds) - seconds[0]  # training time after the compiling first iteration
    points = {f"{FIRST_ESTIMATE_S:.0f} s": int(np.argmax(elapsed >= FIRST_ESTIMATE_S))} if (
        elapsed[-1] >= FIRST_ESTIMATE_S) else {}  # a run shorter than that has no such point
    points.update({f"{100 * f:.0f} %": int(f * len(records)) - 1 for f in FRACTIONS})
    rows, terms = {}, set()
    for i, record in enumerate(records):
        now = {k for k in record["losses"] if k not in ("total", "psnr")}
        if i > 0:
            forecast.add(record["iteration"], record["seconds"], record["gaussians"], compiling=bool(now - terms))
        terms = now
        for name, at in points.items():
            if at == i:
                naive = float(np.mean(seconds[1:i + 1]) * (len(records) - i - 1))
                rows[name] = {"iteration": record["iteration"], "actual_s": float(after[i]),
                              "forecast_s": forecast.remaining_s(), "lower_bound": forecast.lower_bound,
                              "tqdm_s": naive}
    for row in rows.values():
        row["forecast_ratio"] = row["forecast_s"] / row["actual_s"]
        row["tqdm_ratio"] = row["tqdm_s"] / row["actual_s"]
    return {"run": str(folder), "iterations": len(records), "train_s": float(seconds.sum()),
            "gaussians_final": records[-1]["gaussians"], "points": rows}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="run_scene output folders of finished runs")
    parser.add_argument("--json", action="store_true", help="print only the JSON summary")
    args = parser.parse_args(argv)
    results = [replay(folder) for folder in args.runs]
    if not args.json:
        for result in results:
            print(f"{result['run']}: {result['iterations']} iterations, {result['train_s']:.0f} s, "
                  f"{result['gaussians_final']} Gaussians at the end")
            print(f"  {'point':>6} {'iteration':>9} {'actual s':>9} {'forecast s':>10} {'ratio':>6} "
                  f"{'tqdm s':>8} {'ratio':>6}")
            for name, row in result["points"].items():
                bound = " (lower bound)" if row["lower_bound"] else ""
                print(f"  {name:>6} {row['iteration']:9d} {row['actual_s']:9.0f} {row['forecast_s']:10.0f} "
                      f"{row['forecast_ratio']:6.2f} {row['tqdm_s']:8.0f} {row['tqdm_ratio']:6.2f}{bound}")
    print(json.dumps({"runs": results}))


if __name__ == "__main__":
    main()
