"""The benchmark suite: scenes x methods x seeds, each run a run_scene subprocess, then the
paper's tables from the runs (OUT/results.md, OUT/results.json, OUT/plots/).

    python tools/benchmark.py --out out/bench                        # the ablation ladder, 4 scenes, seeds 0,1
    python tools/benchmark.py --out out/bench --suite sweeps,priors --dry-run
    python tools/benchmark.py --out out/bench --suite all --engine dask --scheduler tcp://host:8786
    python tools/benchmark.py --out out/bench --report-only
    python tools/benchmark.py --out out/tnt --suite tnt                 # Table 2: statue_360, 5/10/20 views

Layout: OUT/scenes/<scene>/ (generated when missing), OUT/runs/<scene>/<method>/seed<S>/ (a run is
finished when its metrics.json exists, whoever started it). A re-run skips finished runs, retries
failed ones (error.json) and continues interrupted ones (--resume from their checkpoint).
The tnt suite (dpgs_ti/benchmark/tnt.py) trains TNT-layout scenes at --tnt-views views, full method
and L_rgb only, and writes OUT/tnt_results.md and OUT/tnt_results.json.
"""

import argparse
import json
import os
import shlex
import subprocess
import sys
import time

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")  # stdout is the plan / the JSON, not Taichi's banner

from dpgs_ti.benchmark.suites import DEFAULT_SCENES, DEFAULT_SEEDS, METHODS, SUITES  # noqa: E402
from dpgs_ti.benchmark.tnt import TNT_BASES, TNT_SCENES, TNT_SEEDS, TNT_VIEW_COUNTS  # noqa: E402
from dpgs_ti.config import PRESETS  # noqa: E402
from dpgs_ti.run_folder import RunFolder  # noqa: E402

GPU_PRESET, CPU_PRESET = "paper", "small"
TNT_SUITE = "tnt"


def comma_list(text):
    return [t for t in text.split(",") if t]


def seeds(text):
    try:
        return [int(s) for s in comma_list(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds expects comma-separated integers, got {text!r}") from None


def detect_arch(requested):
    """The backend a run would get ('cpu', 'cuda', 'vulkan'), asked of a separate process so that this
    one holds no GPU memory."""
    code = "from dpgs_ti import arch; import sys; print(arch.init(arch=sys.argv[1] or None).arch)"
    from dpgs_ti.benchmark.runner import _env

    env = {**_env(), "ENABLE_TAICHI_HEADER_PRINT": "false"}
    done = subprocess.run([sys.executable, "-c", code, requested or ""], capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"could not start Taichi to detect the arch: {done.stderr.strip()[-500:]}")
    return done.stdout.strip().splitlines()[-1]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/benchmark", help="benchmark folder (scenes/, runs/, results.*, plots/)")
    p.add_argument("--suite", type=comma_list, default=None,
                   help=f"comma list of {', '.join(SUITES)} (default ladder; all with --report-only), or "
                        f"{TNT_SUITE} alone (Tanks and Temples F-score)")
    p.add_argument("--scenes", type=comma_list, default=None,
                   help=f"synthetic scene names or scene folders (default: {','.join(DEFAULT_SCENES)}; "
                        f"{TNT_SUITE}: {','.join(TNT_SCENES)})")
    p.add_argument("--methods", type=comma_list, help=f"exactly these methods instead of the suites' ({', '.join(METHODS)}; "
                                                      f"{TNT_SUITE}: {', '.join(TNT_BASES)})")
    p.add_argument("--seeds", type=seeds, default=None, help=f"comma list (default {','.join(map(str, DEFAULT_SEEDS))}; "
                                                            f"{TNT_SUITE}: {','.join(map(str, TNT_SEEDS))})")
    p.add_argument("--tnt-views", type=seeds, default=list(TNT_VIEW_COUNTS),
                   help=f"{TNT_SUITE}: view counts (default {','.join(map(str, TNT_VIEW_COUNTS))})")
    p.add_argument("--preset", choices=sorted(PRESETS),
                   help=f"training preset (default: {CPU_PRESET} on the CPU, {GPU_PRESET} when a GPU arch is available)")
    p.add_argument("--arch", help="passed to every run (auto|cpu|cuda|vulkan); also decides the default preset")
    p.add_argument("--run-args", default="", help="extra run_scene.py arguments for every run, e.g. '--iters 20'")
    p.add_argument("--engine", default="local", choices=["local", "pool", "dask"],
                   help="local: one run after another; pool: --workers at a time; dask: a Dask cluster")
    p.add_argument("--workers", type=int, default=2, help="pool size, and the size of the default Dask LocalCluster")
    p.add_argument("--scheduler", help="Dask scheduler address (default: a LocalCluster of --workers processes)")
    p.add_argument("--dry-run", action="store_true", help="print the plan (every run and its command) and stop")
    p.add_argument("--report-only", action="store_true", help="rebuild results.* and plots/ from the finished runs")
    p.add_argument("--accept-stale", action="store_true",
                   help="with --report-only: report runs whose metrics.json carries other settings than this "
                        "code's commands (older code, other defaults), each marked with the commit it was trained at")
    p.add_argument("--json", action="store_true", help="print the plan (--dry-run) or the summary as JSON")
    args = p.parse_args(argv)

    from dpgs_ti.benchmark.report import Results, write_error_maps, write_report
    from dpgs_ti.benchmark.runner import make_engine, read_outcome, run_state, run_suite
    from dpgs_ti.benchmark.suites import build_plan
    from dpgs_ti.benchmark.tnt import build_tnt_plan, write_tnt_report

    def log(text):
        print(text, file=sys.stderr, flush=True)

    if args.accept_stale and not args.report_only:
        p.error("--accept-stale only with --report-only (a suite never skips a run of other settings)")
    suites = args.suite or (["all"] if args.report_only else ["ladder"])
    tnt = TNT_SUITE in suites
    if tnt and len(suites) > 1:
        p.error(f"--suite {TNT_SUITE} runs alone (its runs and report differ from the DTU suites')")
    # the runs' backend: as given, else detected here (it decides the preset and the Dask GPU resource)
    arch = args.arch if args.arch in ("cpu", "cuda", "vulkan") else None
    preset = args.preset
    if arch is None and (preset is None or args.engine == "dask"):
        arch = detect_arch(args.arch)
    if preset is None:
        preset = GPU_PRESET if arch in ("cuda", "vulkan") else CPU_PRESET
        log(f"preset {preset}: arch {arch} ({'a GPU' if arch in ('cuda', 'vulkan') else 'no GPU'} on this machine)")
    extra = shlex.split(args.run_args) + (["--arch", args.arch] if args.arch else [])
    try:
        if tnt:
            plan = build_tnt_plan(args.out, preset, args.scenes or TNT_SCENES, args.seeds or TNT_SEEDS,
                                  args.tnt_views, args.methods or TNT_BASES, extra)
        else:
            plan = build_plan(args.out, preset, args.scenes or DEFAULT_SCENES, args.seeds or DEFAULT_SEEDS, suites,
                              args.methods, extra)
    except ValueError as err:
        p.error(str(err))

    if args.dry_run:
        rows = [{"run": r.key, "state": run_state(r.folder, r.command), "command": shlex.join(r.command),
                 "resume": run_state(r.folder, r.command) == "pending" and RunFolder(r.folder).checkpoint.exists()}
                for r in plan.runs]
        aliases = [{"method": m.name, "same_as": m.same_as} for m in plan.methods if m.same_as]
        if args.json:
            print(json.dumps({"preset": preset, "out": str(plan.out), "runs": rows, "aliases": aliases}, indent=2))
        else:
            for row in rows:
                resume = " (has a checkpoint: continued with --resume)" if row["resume"] else ""
                print(f"{row['state']:<9} {row['run']}{resume}\n          {row['command']}")
            for a in aliases:
                print(f"alias     {a['method']} = {a['same_as']} (its runs are reused, not trained again)")
            print(f"{len(rows)} runs, preset {preset}, results in {plan.out}")
        return 0

    start = time.perf_counter()
    if args.report_only:
        outcomes = {r.key: read_outcome(r.folder, r.command, accept_stale=args.accept_stale) for r in plan.runs}
    else:
        try:
            engine = make_engine(args.engine, args.workers, args.scheduler, gpu=arch in ("cuda", "vulkan"))
        except (RuntimeError, ValueError) as err:
            p.error(str(err))
        if args.engine == "dask":
            log(f"Dask scheduler {engine.address}, {engine.slots} task slot(s)"
                + (", each run asks for the resource GPU=1" if engine.resources else "")
                + (" (no worker offers it yet: the runs wait for one)" if engine.idle else ""))
        try:
            outcomes = run_suite(plan, engine, on_result=lambda o: (write_tnt_report if tnt else write_report)(plan, o))
        finally:
            engine.close()
    if tnt:
        records = write_tnt_report(plan, outcomes, wall_s=time.perf_counter() - start)
        counts = {state: sum(r["status"] == state for r in records) for state in ("finished", "failed", "pending")}
        written = ["tnt_results.md", "tnt_results.json"]
    else:
        maps = write_error_maps(Results(plan, outcomes), log=log)
        results = write_report(plan, outcomes, error_maps=maps, wall_s=time.perf_counter() - start)
        counts = {state: results.count(state) for state in ("finished", "failed", "pending")}
        written = ["results.md", "results.json"]
    summary = {"out": str(plan.out), "preset": preset, **counts, "results": [str(plan.out / w) for w in written]}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{summary['finished']} finished, {summary['failed']} failed, {summary['pending']} not run; "
              f"tables in {summary['results'][0]}")
    return 1 if summary["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
