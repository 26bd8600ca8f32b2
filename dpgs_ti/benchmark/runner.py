"""Running a plan: each run is a run_scene subprocess (suites.RUN_SCENE), so that a crash or a Taichi error in
one run cannot take the others down; engines put those subprocesses on this machine (one after
another, or a thread pool) or on a Dask cluster.

A run folder is finished when it holds a metrics.json whose settings hash is the hash of the run's
own command (whoever started the run; run_scene writes metrics.json last, atomically). A metrics.json
of other settings (a stale result) is replaced. A run that ends without it writes error.json
(return code, the end of its log) and the suite goes on; the next invocation retries it with
``--overwrite``. A run interrupted without an error (Ctrl-C or SIGTERM: return code 130 or 143, a
checkpoint.npz but neither file) is continued with ``--resume``. Every run's output goes to its
folder's run.log.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shlex
import socket
import subprocess
import sys
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from dpgs_ti.run_folder import RunFolder

IMPORT_ROOT = Path(__file__).resolve().parents[2]  # the folder holding dpgs_ti and scenes (a checkout, site-packages)
LOG_TAIL_LINES = 20  # lines of the log kept in error.json
INTERRUPTED = (130, 143)  # run_scene's return codes after Ctrl-C and SIGTERM (checkpoint saved)


def _argv(command) -> list:
    """A plan command ("python" = the interpreter running this code) as an argv for this machine."""
    return [sys.executable if part == "python" else part for part in command]


def _env(threads: int | None = None) -> dict:
    """The subprocesses import dpgs_ti and scenes from where this process does (so that a checkout runs
    its own code, installed or not, never another copy's install); ``threads`` caps Taichi's CPU
    threads per run (unless TI_CPU_MAX_NUM_THREADS is set already)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(IMPORT_ROOT), env.get("PYTHONPATH")) if p)
    if threads is not None:
        env.setdefault("TI_CPU_MAX_NUM_THREADS", str(threads))
    return env


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> list:
    if not path.exists():
        return []
    return path.read_text(errors="replace").splitlines()[-lines:]


def command_settings_hash(command) -> str | None:
    """The settings hash (dpgs_ti.provenance) a run_scene ``command`` (a plan argv) records
    in its metrics.json; None when the command does not parse."""
    from dpgs_ti.benchmark.suites import RUN_SCENE
    from dpgs_ti.pipeline import with_defaults
    from dpgs_ti.provenance import run_settings, settings_hash
    from dpgs_ti.run_command import parse_run

    argv = list(command)[len(RUN_SCENE):]
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            _, opts, config = parse_run(argv)
    except SystemExit:
        return None
    return settings_hash(run_settings(with_defaults(opts), config))


def metrics_match(folder: Path, command) -> bool:
    """Whether folder's metrics.json reads and (given ``command``) comes from the command's settings."""
    try:
        metrics = json.loads(RunFolder(folder).metrics.read_text())
        return command is None or metrics["provenance"]["settings_hash"] == command_settings_hash(command)
    except (OSError, ValueError, KeyError, TypeError):
        return False


def run_state(folder: Path, command=None) -> str:
    """'finished' (a metrics.json of ``command``'s settings, any settings when None), 'stale' (a
    metrics.json of other settings), 'failed' (error.json) or 'pending'."""
    run = RunFolder(folder)
    if run.metrics.exists():
        return "finished" if metrics_match(folder, command) else "stale"
    return "failed" if run.error.exists() else "pending"


def read_outcome(folder: Path, command=None, accept_stale: bool = False) -> dict:
    """What a run folder holds now: {"status", "metrics" | "error"}. ``accept_stale``: a metrics.json
    of other settings than ``command``'s counts as finished, marked {"stale": True} (a report of
    runs that older code or other defaults trained; never for deciding what to run)."""
    state, run = run_state(folder, command), RunFolder(folder)
    if state == "finished" or (state == "stale" and accept_stale):
        return {"status": "finished", "metrics": json.loads(run.metrics.read_text()), "stale": state == "stale"}
    if state == "failed":
        return {"status": state, "error": json.loads(run.error.read_text())}
    return {"status": state}


def _call(argv: list, log_path: Path, threads: int | None) -> int:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as log:
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} on {socket.gethostname()}: {shlex.join(argv)}\n")
        log.flush()
        return subprocess.call(_argv(argv), env=_env(threads), stdout=log, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL)


def execute_run(run, threads: int | None = None) -> dict:
    """Train one suites.Run (skipped when finished), Taichi limited to ``threads`` CPU threads when
    given. Returns {"key", "status": "finished" | "failed", "metrics" | "error", "seconds", "host",
    "resumed", "skipped"}; never raises for a failed run."""
    folder = Path(run.folder)
    files = RunFolder(folder)
    result = {"key": run.key, "host": socket.gethostname(), "seconds": 0.0, "resumed": False, "skipped": False}
    state = run_state(folder, run.command)
    if state == "finished":
        return {**result, **read_outcome(folder, run.command), "skipped": True}
    folder.mkdir(parents=True, exist_ok=True)
    if state == "failed":
        files.error.unlink()
    argv = list(run.command)
    if state == "pending" and files.checkpoint.exists():
        argv.append("--resume")
        result["resumed"] = True
    else:  # a new run, a retry or a stale result: the folder may hold a previous attempt's outputs
        argv.append("--overwrite")
    start = time.perf_counter()
    returncode = _call(argv, files.log, threads)
    result["seconds"] = time.perf_counter() - start
    if run_state(folder, run.command) == "finished":
        return {**result, **read_outcome(folder, run.command)}
    if returncode in INTERRUPTED:  # Ctrl-C or SIGTERM: run_scene saved a checkpoint; the next invocation resumes it
        return {**result, "status": "pending", "error": {"returncode": returncode, "exception": "interrupted"}}
    error = {"returncode": returncode, "log_tail": log_tail(files.log), "log": str(files.log),
             "command": argv, "seconds": result["seconds"], "host": result["host"]}
    files.error.write_text(json.dumps(error, indent=2))
    return {**result, "status": "failed", "error": error}


def execute_scene(scene, threads: int | None = None) -> dict:
    """Write one synthetic suites.SceneSource with its make_scene command (skipped when its scene.json
    exists); the output goes to OUT/scenes/<name>.log."""
    result = {"key": f"scene {scene.name}", "host": socket.gethostname(), "seconds": 0.0, "skipped": False}
    if (Path(scene.folder) / "scene.json").exists():
        return {**result, "status": "finished", "skipped": True}
    log = Path(scene.folder).parent / f"{scene.name}.log"
    start = time.perf_counter()
    returncode = _call(list(scene.generate), log, threads)
    result["seconds"] = time.perf_counter() - start
    if (Path(scene.folder) / "scene.json").exists():
        return {**result, "status": "finished"}
    return {**result, "status": "failed", "error": {"returncode": returncode, "log_tail": log_tail(log),
                                                   "log": str(log), "command": list(scene.generate)}}


def _failure(key: str, err: Exception) -> dict:
    """The result of a run that raised (a bug, a full disk, a lost Dask worker), not one that failed."""
    return {"key": key, "status": "failed", "seconds": 0.0, "skipped": False,
            "error": {"returncode": None, "exception": f"{type(err).__name__}: {err}", "log_tail": []}}


def _guarded(fn, item, key: str, threads: int | None = None) -> dict:
    """fn(item, threads), or _failure: one broken run must not stop the suite."""
    try:
        return fn(item, threads)
    except Exception as err:  # noqa: BLE001
        return _failure(key, err)


class LocalEngine:
    """One subprocess after another on this machine."""

    name = "local"

    def __init__(self):
        self.slots = 1

    def map(self, fn, items, keys, on_start, on_done):
        for item, key in zip(items, keys):
            on_start(key)
            on_done(item, _guarded(fn, item, key))

    def close(self):
        pass


class PoolEngine:
    """``workers`` subprocesses at a time on this machine, the CPU cores split between them (each
    run's Taichi would otherwise start a thread per core)."""

    name = "pool"

    def __init__(self, workers: int):
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.slots = workers
        self.threads = max(1, (os.cpu_count() or 1) // workers)

    def map(self, fn, items, keys, on_start, on_done):
        def task(item, key):
            on_start(key)
            return _guarded(fn, item, key, self.threads)

        with ThreadPoolExecutor(self.slots) as pool:
            futures = {pool.submit(task, item, key): item for item, key in zip(items, keys)}
            for future in as_completed(futures):
                on_done(futures[future], future.result())

    def close(self):
        pass


def _on_worker(fn, item, key: str, topic: str, threads: int | None):
    from distributed import get_worker

    get_worker().log_event(topic, key)  # the client prints the start line
    return _guarded(fn, item, key, threads)


class DaskEngine:
    """Each run a Dask task on an existing cluster (``scheduler`` address) or on a LocalCluster of
    ``workers`` single-threaded worker processes. With ``gpu`` every task asks for the resource
    {"GPU": 1}: workers must offer it (``dask worker ADDRESS --resources GPU=1``). The scene folders
    and OUT must be on a filesystem every worker sees at the same paths."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int = 1, gpu: bool = False):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise RuntimeError('--engine dask needs Dask distributed, the "cluster" extra: '
                               'pip install "dpgs-ti[cluster]"') from None
        self.resources = {"GPU": 1} if gpu else None
        self.cluster = None
        self.threads = None  # a cluster's machines: each run's Taichi takes its machine's cores
        if scheduler:
            self.client = Client(scheduler)
        else:
            self.threads = max(1, (os.cpu_count() or 1) // workers)  # this machine, split between the workers
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, resources=self.resources)
            self.client = Client(self.cluster)
        workers_info = self.client.scheduler_info()["workers"].values()
        if gpu:
            self.slots = int(sum(w.get("resources", {}).get("GPU", 0) for w in workers_info))
        else:
            self.slots = int(sum(w["nthreads"] for w in workers_info))
        self.idle = self.slots == 0  # no worker offers what the runs ask for (yet): they wait for one
        self.slots = max(self.slots, 1)
        self.address = self.client.scheduler.address

    def map(self, fn, items, keys, on_start, on_done):
        from distributed import as_completed as dask_completed

        topic = f"dpgs-benchmark-{uuid.uuid4().hex}"
        self.client.subscribe_topic(topic, lambda event: on_start(event[1]))
        try:
            futures = {}
            for item, key in zip(items, keys):
                future = self.client.submit(_on_worker, fn, item, key, topic, self.threads, pure=False,
                                            resources=self.resources,
                                            key=f"{key}-{uuid.uuid4().hex[:8]}")
                futures[future] = (item, key)
            for future in dask_completed(futures):
                item, key = futures[future]
                try:
                    result = future.result()
                except Exception as err:  # noqa: BLE001 -- e.g. KilledWorker: the run is recorded as failed
                    result = _failure(key, err)
                on_done(item, result)
        finally:
            self.client.unsubscribe_topic(topic)

    def close(self):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_engine(name: str, workers: int = 2, scheduler: str | None = None, gpu: bool = False):
    if name == "local":
        return LocalEngine()
    if name == "pool":
        return PoolEngine(workers)
    if name == "dask":
        return DaskEngine(scheduler, workers, gpu)
    raise ValueError(f"unknown engine {name!r} (known: local, pool, dask)")


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


class Progress:
    """One line per start and per finish: elapsed time and an ETA (mean run time so far x runs
    left / parallel slots)."""

    def __init__(self, total: int, slots: int, stream=None):
        self.total, self.slots, self.done = total, slots, 0
        self.durations = []
        self.start = time.perf_counter()
        self.stream = stream or sys.stderr
        self.lock = threading.Lock()

    def _print(self, text: str):
        with self.lock:
            print(f"[{_clock(time.perf_counter() - self.start)}] {text}", file=self.stream, flush=True)

    def started(self, key: str):
        self._print(f"start  {key}")

    def finished(self, key: str, result: dict):
        self.done += 1
        if result.get("seconds"):
            self.durations.append(result["seconds"])
        left = self.total - self.done
        eta = (f"ETA {_clock(left * sum(self.durations) / len(self.durations) / self.slots)}"
               if self.durations and left else ("ETA 0:00:00" if not left else "ETA ?"))
        took = f"in {_clock(result.get('seconds', 0.0))}" + (" (resumed from its checkpoint)" if result.get("resumed") else "")
        if result["status"] == "finished":
            ev = (result.get("metrics") or {}).get("evaluation") or {}
            what = f"done   {key} {took}" + (f", overall {ev['overall']:.3f} mm" if ev.get("overall") is not None else "")
        elif result["status"] == "pending":
            what = f"STOPPED {key} {took} (interrupted; continued with --resume next time)"
        else:
            error = result.get("error", {})
            reason = error.get("exception") or (error.get("log_tail") or ["(no output)"])[-1]
            what = f"FAILED {key} {took} (return code {error.get('returncode')}: {reason})"
        self._print(f"{what} [{self.done}/{self.total}, {eta}]")


def run_suite(plan, engine, on_result=None, stream=None) -> dict:
    """Generate the missing scenes, then train every run of ``plan`` that is not finished.

    on_result(outcomes) is called after every finished or failed run (the report is written there).
    Returns {run key: outcome} for every run of the plan."""
    stream = stream or sys.stderr
    outcomes = {run.key: read_outcome(run.folder, run.command) for run in plan.runs}
    states = [o["status"] for o in outcomes.values()]
    todo = [run for run in plan.runs if outcomes[run.key]["status"] != "finished"]
    stale = f", {states.count('stale')} stale (other settings: rerun)" if "stale" in states else ""
    print(f"{len(plan.runs)} runs: {states.count('finished')} finished (skipped), {states.count('failed')} failed "
          f"before (retried), {states.count('pending')} new{stale}; engine {engine.name}, {engine.slots} at a time",
          file=stream, flush=True)
    scenes = [s for s in plan.scenes if s.generate is not None and not (Path(s.folder) / "scene.json").exists()
              and any(run.scene == s.name for run in todo)]
    if scenes:
        progress = Progress(len(scenes), engine.slots, stream)

        def scene_done(scene, result):
            progress.finished(result["key"], result)

        engine.map(execute_scene, scenes, [f"scene {s.name}" for s in scenes], progress.started, scene_done)
    progress = Progress(len(todo), engine.slots, stream)

    def run_done(run, result):
        outcomes[run.key] = {k: v for k, v in result.items() if k in ("status", "metrics", "error")}
        progress.finished(run.key, result)
        if on_result is not None:
            on_result(outcomes)

    engine.map(execute_run, todo, [run.key for run in todo], progress.started, run_done)
    return outcomes
