"""Training checkpoints: the whole Gaussian store, the iteration, the RNG, the optimizer, extras.

A checkpoint is one ``.npz`` file: every live row of the store's fields (parameters, gradients,
Adam moments, densification statistics) as arrays named ``param/mean``, ``m/sh``, ``stat/...``,
plus a JSON document (iteration, numpy bit-generator state, optimizer state, caller's extras).
It is written to a temporary file in the target's directory and renamed over the target, so an
interrupted save never leaves a truncated checkpoint behind.
"""

import json
import os
import tempfile
import zipfile

import numpy as np

FORMAT = "dpgs-ti checkpoint 1"


def created_file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file under the process's umask."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


def save_checkpoint(path, store, iteration: int, rng: np.random.Generator | None = None,
                    optimizer=None, extra: dict | None = None):
    """Atomically write ``store`` and the run state to ``path``.

    optimizer: anything with ``state_dict()`` returning JSON-able data (e.g. optim.Adam);
    extra: a JSON-able dict (losses so far, config, ...)."""
    meta = {
        "format": FORMAT,
        "iteration": int(iteration),
        "count": int(store.count),
        "sh_degree": int(store.sh_degree),
        "rng": None if rng is None else rng.bit_generator.state,
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "extra": extra or {},
    }
    try:
        document = json.dumps(meta)
    except TypeError as error:
        raise ValueError(f"checkpoint extras must be JSON-serialisable: {error}") from None
    arrays = {f"{kind}/{name}": a for (kind, name), a in store.snapshot().items()}
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint-", suffix=".tmp", dir=directory)
    try:
        os.chmod(tmp, created_file_mode())  # mkstemp makes 0600; the checkpoint is an output like the others
        with os.fdopen(fd, "wb") as f:
            np.savez(f, meta=np.array(document), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _read(path, with_arrays: bool):
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {tuple(key.split("/", 1)): data[key] for key in data.files if key != "meta" and with_arrays}
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, ValueError) as error:  # EOFError: an empty file
        raise ValueError(f"{path}: not a readable dpgs-ti checkpoint ({error})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format') if isinstance(meta, dict) else None!r}, "
                         f"expected {FORMAT!r}")
    return meta, arrays


def read_meta(path) -> dict:
    """The checkpoint's JSON document (format, iteration, count, sh_degree, rng, optimizer, extra)
    without loading the arrays, e.g. to size a store before ``load_checkpoint``."""
    return _read(path, with_arrays=False)[0]


def read_centres(path) -> np.ndarray:
    """The checkpoint's Gaussian centres (count, 3), in the training (unit-sphere) frame, read
    without the other arrays, e.g. to build a Trainer of the right size before ``load_checkpoint``."""
    count = read_meta(path)["count"]
    try:
        with np.load(path, allow_pickle=False) as data:
            return data["param/mean"][:count]
    except (OSError, KeyError, ValueError) as error:
        raise ValueError(f"{path}: not a readable dpgs-ti checkpoint ({error})") from None


def load_checkpoint(path, store) -> dict:
    """Restore ``store`` from ``path``; returns {"iteration", "rng" (a numpy Generator in the saved
    state, or None), "optimizer" (the saved state dict, or None), "extra"}."""
    meta, arrays = _read(path, with_arrays=True)
    if meta["sh_degree"] != store.sh_degree:
        raise ValueError(f"{path}: holds SH degree {meta['sh_degree']}, the store has {store.sh_degree}")
    store.restore(arrays, meta["count"])
    rng = None
    if meta["rng"] is not None:
        bit_generator = getattr(np.random, meta["rng"]["bit_generator"])()
        bit_generator.state = meta["rng"]
        rng = np.random.Generator(bit_generator)
    return {"iteration": meta["iteration"], "rng": rng, "optimizer": meta["optimizer"], "extra": meta["extra"]}
