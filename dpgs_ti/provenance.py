"""What a run's outputs depend on, so that a result is never taken for another run's: every setting
that shapes them (the training configuration, the command-line choices of scene, views, prior and
initialisation, and the loader, PatchMatch, fusion and initialisation settings they use), a hash of
those settings, the git commit and the package versions; and the JSON writer that puts
metrics.json in place atomically.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path

from dpgs_ti.config import RunConfig, as_dict, normal_model_preset
from dpgs_ti.io.checkpoint import created_file_mode

PACKAGES = ("dpgs-ti", "taichi", "numpy", "opencv-python-headless", "trimesh", "scikit-image", "pycolmap", "scipy")
# RunOptions fields that do not change what a run computes
NOT_SETTINGS = ("out_dir", "progress", "resume", "overwrite", "resume_with_changes")
# The RunConfig sections that older code put in the settings document, at their defaults, before they
# were settable; the prior choice and the normal model have their older places ("run", "normal_model").
SETTINGS_SECTIONS = ("scene_load", "normal_prior", "patchmatch", "fusion", "colmap_init", "random_init")
# Sections older code did not record: in the document only where they differ from their defaults.
LATER_SECTIONS = ("heldout", "tnt_eval")


def _plain(document):
    """JSON's view of ``document`` (tuples become lists), so that a document read back compares equal."""
    return json.loads(json.dumps(document, default=str))


def prior_choice_settings(config) -> dict:
    """config.prior (RunConfig) under the names the command-line options had in older code's "run"
    mapping, the normal_model settings that differ from its preset's as "normal_model_overrides"."""
    preset = as_dict(normal_model_preset(config.prior.model_preset))
    return {"normals": config.prior.normals, "normal_model": config.prior.model,
            "normal_model_preset": config.prior.model_preset,
            "normal_model_overrides": {k: v for k, v in as_dict(config.normal_model).items() if v != preset[k]}}


def run_settings(opts, config) -> dict:
    """Every setting that shapes the outputs of a run of ``opts`` (pipeline.RunOptions, its
    defaults already applied) with ``config`` (config.RunConfig), as plain JSON data. Each section
    stands where older code put it before it was settable (SETTINGS_SECTIONS, LATER_SECTIONS,
    prior_choice_settings): a run at the defaults has the document, and so the settings hash, that
    older code gave the same run, which the benchmark's finished-run check and --resume compare."""
    run = {k: v for k, v in dataclasses.asdict(opts).items() if k not in NOT_SETTINGS}
    run["init"] = run.pop("init_method")  # the name older code recorded (RunOptions.init)
    later = {name: as_dict(getattr(config, name)) for name in LATER_SECTIONS
             if getattr(config, name) != getattr(RunConfig(), name)}
    return _plain({
        "train": as_dict(config.train), "run": {**run, **prior_choice_settings(config)},
        "normal_model": as_dict(config.normal_model) if config.prior.model else None,
        **{name: as_dict(getattr(config, name)) for name in SETTINGS_SECTIONS}, **later,
    })


def settings_hash(settings: dict) -> str:
    """SHA-256 of the settings document (keys sorted)."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def _flat(document, prefix="") -> dict:
    if not isinstance(document, dict):
        return {prefix[:-1]: document}
    out = {}
    for key, value in document.items():
        out.update(_flat(value, f"{prefix}{key}."))
    return out


def settings_changes(before: dict, after: dict) -> list:
    """["train.iterations: 100 -> 200", ...] for every setting that differs (dotted names)."""
    a, b = _flat(before), _flat(after)
    return [f"{key}: {json.dumps(a.get(key))} -> {json.dumps(b.get(key))}"
            for key in sorted(set(a) | set(b)) if a.get(key) != b.get(key)]


def git_commit() -> dict:
    """{"commit": HEAD of the checkout this code runs from (None outside git), "dirty": uncommitted changes}."""
    root = Path(__file__).resolve().parents[1]

    def git(*args):
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)

    try:
        head = git("rev-parse", "HEAD")
        if head.returncode != 0:
            return {"commit": None, "dirty": None}
        status = git("status", "--porcelain", "--untracked-files=no")
        return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip())}
    except (OSError, subprocess.TimeoutExpired):
        return {"commit": None, "dirty": None}


def package_versions() -> dict:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def provenance(settings: dict) -> dict:
    """The block metrics.json carries: settings hash, git commit, package versions."""
    return {"settings_hash": settings_hash(settings), "git": git_commit(), "packages": package_versions()}


def finite_or_none(value):
    """``value`` with every NaN or infinite float replaced by None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def write_json_atomically(path, document):
    """Write ``document`` as JSON (no NaN: ValueError) to a temporary file beside ``path``, then
    rename it over ``path``: a reader sees the old file or the whole new one, never a part."""
    path = Path(path)
    text = json.dumps(document, indent=2, default=str, allow_nan=False)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, created_file_mode())  # mkstemp makes 0600; metrics.json is read by others
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
