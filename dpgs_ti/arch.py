"""The one place that calls ``ti.init``.

The backend and the floating-point type are process-wide settings. ``init`` is idempotent for
the same settings and refuses to switch them later in the process (Taichi fields and compiled
kernels cannot follow such a switch).

Precedence: an explicit argument, then the environment (``DPGS_ARCH``, ``DPGS_DTYPE``), then the
defaults (``auto`` and ``f32``). ``auto`` picks CUDA when Taichi finds it and the CPU otherwise.
The ``auto`` probe is quiet: without a CUDA driver library it starts the CPU directly (Taichi's
"libcuda.so lib not found" and "falling back to CPU" warnings are for a backend that was asked
for, not for a probe); ``Settings.describe()`` is the one line a tool prints about it.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import ctypes.util
import io
import os
import warnings
from dataclasses import dataclass

import taichi as ti

ARCH_ENV = "DPGS_ARCH"
DTYPE_ENV = "DPGS_DTYPE"
ARCHS = ("auto", "cpu", "cuda", "vulkan")
DTYPES = ("f32", "f64")


@dataclass(frozen=True)
class Settings:
    arch: str  # resolved backend: "cpu", "cuda" or "vulkan"
    dtype: str  # "f32" or "f64"
    debug: bool
    requested: str = ""  # the arch asked for ("auto", "cpu", ...)
    reason: str = ""  # why auto chose what it chose

    def describe(self) -> str:
        """One line: the backend in use, and for auto why."""
        how = f"arch={self.requested}: {self.reason}" if self.reason else f"arch={self.requested or self.arch}"
        return f"Taichi {'.'.join(map(str, ti.__version__))} on {self.arch} ({how}), {self.dtype}"

    @property
    def real(self):
        """The Taichi float type of every field and kernel."""
        return ti.f64 if self.dtype == "f64" else ti.f32

    @property
    def np_real(self):
        import numpy as np

        return np.float64 if self.dtype == "f64" else np.float32


_settings: Settings | None = None


def _resolve(value: str | None, env: str, default: str, allowed: tuple) -> str:
    chosen = value if value is not None else os.environ.get(env, default)
    chosen = chosen.strip().lower()
    if chosen not in allowed:
        source = "argument" if value is not None else f"environment variable {env}"
        raise ValueError(f"{source} is {chosen!r}; expected one of {', '.join(allowed)}")
    return chosen


def cuda_driver_present() -> bool:
    """Whether the CUDA driver library (libcuda) can be loaded, without starting Taichi."""
    for name in filter(None, ("libcuda.so.1", "libcuda.so", ctypes.util.find_library("cuda"))):
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def _start(arch: str, real, debug: bool) -> tuple[str, str]:
    """Start Taichi; returns (the backend running, for auto the reason)."""
    def start(backend, log_level=ti.WARN):
        # Taichi prints "[Taichi] Starting on arch=..." on stdout: Settings.describe() says it instead
        with contextlib.redirect_stdout(io.StringIO()):
            ti.init(arch=backend, default_fp=real, debug=debug, offline_cache=True, log_level=log_level,
                    unrolling_limit=0)
        ti.set_logging_level(ti.WARN)
        return ti.lang.impl.current_cfg().arch

    if arch == "auto":
        if not cuda_driver_present():
            start(ti.cpu)
            return "cpu", "no CUDA driver (libcuda) found"
        # a driver but perhaps no device: Taichi falls back to the CPU itself, quietly here
        if start(ti.cuda, log_level=ti.ERROR) == ti.cuda:
            return "cuda", "CUDA found"
        return "cpu", "a CUDA driver is installed but Taichi could not start CUDA (try --arch cuda to see why)"
    backend = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[arch]
    got = start(backend)
    if got != backend:
        raise RuntimeError(f"arch={arch!r} was requested but Taichi could not start it (it chose {got})")
    return arch, ""


_destroyed_trees: set = set()


def _skip_destroyed_trees():
    """Work around Taichi 1.7.4: ti.ad.Tape clears the gradients of *every* SNode tree the program
    ever finalized, destroyed ones included, and crashes on those (the Gaussian store destroys its
    old tree when it grows). Destroyed tree ids are tracked until Taichi hands the id out again,
    and the trees Taichi enumerates skip them."""
    from taichi._snode import fields_builder, snode_tree
    from taichi.lang import impl, snode

    builder, tree = fields_builder.FieldsBuilder, snode_tree.SNodeTree
    if getattr(builder, "_dpgs_patched", False):
        return
    finalize, destroy = builder._finalize, tree.destroy

    def tracked_finalize(self, raise_warning, compile_only):
        new = finalize(self, raise_warning, compile_only)
        _destroyed_trees.discard(new.id)
        return new

    def tracked_destroy(self):
        tree_id = self.id
        destroy(self)
        _destroyed_trees.add(tree_id)

    def live_roots(cls):
        prog = impl.get_runtime().prog
        return [snode.SNode(prog.get_snode_root(i)) for i in range(prog.get_snode_tree_size())
                if i not in _destroyed_trees]

    builder._finalize, tree.destroy = tracked_finalize, tracked_destroy
    builder._finalized_roots = classmethod(live_roots)
    builder._dpgs_patched = True


def clear_gradients_except(tree_ids: set):
    """Zero the gradients of every live field tree but those in ``tree_ids`` (what
    ``ti.ad.Tape(clear_gradients=True)`` does on entry, which also zeroes the unused capacity of
    the large per-Gaussian trees: the caller clears their live part itself)."""
    from taichi._kernels import clear_gradients
    from taichi.lang import impl, snode
    from taichi.lang.enums import SNodeGradType

    prog = impl.get_runtime().prog
    impl.get_runtime().materialize()

    def visit(node):
        places = []
        for i in range(node.ptr.get_num_ch()):
            child = node.ptr.get_ch(i)
            if not child.is_place():
                visit(snode.SNode(child))
            elif child.get_snode_grad_type() == SNodeGradType.ADJOINT:
                places.append(child.get_expr())
        if places:
            clear_gradients(tuple(places))

    for i in range(prog.get_snode_tree_size()):
        if i not in _destroyed_trees and i not in tree_ids:
            visit(snode.SNode(prog.get_snode_root(i)))


def with_reverse(forward, backward):
    """A function that runs kernel ``forward(*args)`` and that ``ti.ad.Tape`` records with
    ``backward(*args)`` as its reverse pass (a hand-written adjoint kernel taking the same arguments,
    used where Taichi's own adjoint is slow: it adds every gradient with an atomic)."""

    @ti.ad.grad_replaced
    def call(*args):
        forward(*args)

    @ti.ad.grad_for(call)
    def reverse(*args):
        backward(*args)

    return call


def init(arch: str | None = None, dtype: str | None = None, debug: bool = False) -> Settings:
    """Start Taichi once for the process and return the settings in force."""
    global _settings
    arch = _resolve(arch, ARCH_ENV, "auto", ARCHS)
    dtype = _resolve(dtype, DTYPE_ENV, "f32", DTYPES)
    if _settings is not None:
        same_arch = arch in ("auto", _settings.arch)
        if not (same_arch and dtype == _settings.dtype and debug == _settings.debug):
            raise RuntimeError(
                f"Taichi already runs with arch={_settings.arch}, dtype={_settings.dtype}, "
                f"debug={_settings.debug}; cannot switch to arch={arch}, dtype={dtype}, debug={debug}"
            )
        return _settings
    real = ti.f64 if dtype == "f64" else ti.f32
    resolved, reason = _start(arch, real, debug)
    # Taichi writes its offline kernel cache when its program is finalized (ti.reset, or the
    # program's destructor). At interpreter exit that destructor did not run in a default
    # run_scene run (measured: an empty cache folder left behind, so every run compiled again),
    # so the process finalizes Taichi itself, after the exit handlers registered later.
    atexit.register(ti.reset)
    _skip_destroyed_trees()
    _settings = Settings(arch=resolved, dtype=dtype, debug=debug, requested=arch, reason=reason)
    return _settings


def settings() -> Settings:
    """The settings in force. Where nothing started Taichi yet (a library caller that skipped
    ``init``), it starts with the defaults and a warning says so and which they are: the entry points
    and the tests call ``init`` first, so a hidden start is a caller's omission made visible."""
    if _settings is not None:
        return _settings
    started = init()
    warnings.warn(f"dpgs_ti.arch.init() was not called: Taichi started with the defaults ({started.describe()}); "
                  f"call arch.init(arch=..., dtype=...) first to choose", RuntimeWarning, stacklevel=2)
    return started
