"""The Gaussian store: structure-of-arrays Taichi fields with a capacity and a live count.

Attributes (per Gaussian, first ``count`` entries live):
    mean (3)            world position, scene (training-frame) units
    quat (4)            rotation quaternion (w, x, y, z), not necessarily unit
    log_scale (3)       log of the standard deviations along the rotated axes
    opacity (1)         opacity logit (opacity = sigmoid)
    sh (n_sh, 3)        colour SH coefficients, n_sh = (degree + 1)^2; sh[0] is the DC term

Each attribute has a gradient (its Taichi ``.grad`` field, filled by the renderer's backward) and
two Adam moments of the same shape. Densification statistics live here too, so that growth and
compaction keep everything aligned:
    grad2d_accum, absgrad2d_accum  sums of |dL/dmean2d| and of the AbsGS absolute gradient
    grad2d_count                   number of renders in which the Gaussian was visible
    max_radius2d                   largest screen radius seen (pixels)

Growth doubles the capacity in a fresh field tree and destroys the old one (Taichi's LLVM backends
allow at most 512 trees); kernels that take these fields as template arguments recompile once.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

from dpgs_ti import arch
from fields.transfer import element_shape, rows_from_numpy, rows_to_numpy
from fields.zeroing import zero_first

PARAMS = ("mean", "quat", "log_scale", "opacity", "sh")
STATS = ("grad2d_accum", "absgrad2d_accum", "grad2d_count", "max_radius2d")


def sh_count(degree: int) -> int:
    if degree not in (0, 1, 2, 3):
        raise ValueError(f"SH degree must be 0..3, got {degree}")
    return (degree + 1) ** 2


class GaussianStore:
    def __init__(self, capacity: int = 4096, sh_degree: int = 3):
        arch.settings()
        self.sh_degree = sh_degree
        self.n_sh = sh_count(sh_degree)
        self.count = 0
        self._tree = None
        self._allocate(max(int(capacity), 1))

    # -- layout ---------------------------------------------------------------------------------
    def _shapes(self) -> dict:
        """Element shape of every per-Gaussian field: () scalar, (k,) vector, (k, m) matrix."""
        return {"mean": (3,), "quat": (4,), "log_scale": (3,), "opacity": (), "sh": (self.n_sh, 3)}

    def _allocate(self, capacity: int):
        real = arch.settings().real
        builder = ti.FieldsBuilder()

        def make(shape, needs_grad=False, dtype=real):
            if shape == ():
                f = ti.field(dtype, needs_grad=needs_grad)
            elif len(shape) == 1:
                f = ti.Vector.field(shape[0], dtype, needs_grad=needs_grad)
            else:
                f = ti.Matrix.field(shape[0], shape[1], dtype, needs_grad=needs_grad)
            builder.dense(ti.i, capacity).place(f)
            if needs_grad:
                builder.dense(ti.i, capacity).place(f.grad)
            return f

        shapes = self._shapes()
        self.params = {k: make(s, needs_grad=True) for k, s in shapes.items()}
        self.exp_avg = {k: make(s) for k, s in shapes.items()}
        self.exp_avg_sq = {k: make(s) for k, s in shapes.items()}
        self.stats = {
            "grad2d_accum": make(()),
            "absgrad2d_accum": make(()),
            "grad2d_count": make((), dtype=ti.i32),
            "max_radius2d": make(()),
        }
        old = self._tree
        self._tree = builder.finalize()
        self.capacity = capacity
        return old

    @property
    def tree_id(self) -> int:
        return self._tree.id

    def clear_gradients(self):
        """Zero the parameters' gradients of the live Gaussians (the rest is never read)."""
        zero_first(tuple(f.grad for f in self.params.values()), self.count)

    def footprint_parameters(self) -> tuple:
        """What the projection's footprint kernel reads, in its parameters' order (mean, quat,
        log_scale, opacity)."""
        return self.mean, self.quat, self.log_scale, self.opacity

    def __getattr__(self, name):
        # store.mean, store.quat, ... are the parameter fields
        params = self.__dict__.get("params")
        if params is not None and name in params:
            return params[name]
        raise AttributeError(name)

    # -- host transfers -------------------------------------------------------------------------
    def _all_fields(self):
        for k, f in self.params.items():
            yield ("param", k), f
            yield ("grad", k), f.grad
            yield ("m", k), self.exp_avg[k]
            yield ("v", k), self.exp_avg_sq[k]
        for k, f in self.stats.items():
            yield ("stat", k), f

    def snapshot(self) -> dict:
        """All live state as numpy arrays (first ``count`` rows), keyed like ``("param", "mean")``."""
        return {key: rows_to_numpy(f, self.count) for key, f in self._all_fields()}

    def _restore(self, arrays: dict, count: int):
        """Rows [0, count) from ``arrays``; the rows live before and not now are zeroed, so that
        every row past ``count`` stays zero (as allocated)."""
        if count > self.capacity:
            raise ValueError(f"{count} Gaussians exceed capacity {self.capacity}")
        for key, f in self._all_fields():
            rows_from_numpy(f, np.asarray(arrays[key])[:count], clear_until=self.count)
        self.count = count

    def restore(self, arrays: dict, count: int):
        """Replace all state by ``arrays`` as ``snapshot()`` returns them (at least ``count`` rows
        each), growing the capacity when needed."""
        shapes = self._shapes()
        for key, _ in self._all_fields():
            if key not in arrays:
                raise ValueError(f"state has no entry {key}")
            expected = () if key[0] == "stat" else shapes[key[1]]
            if np.shape(arrays[key])[1:] != expected or len(arrays[key]) < count:
                raise ValueError(f"{key}: shape {np.shape(arrays[key])}, expected ({count}, ...) + {expected}")
        if count > self.capacity:
            self._grow_to(count)
        self._restore(arrays, count)

    def set_params(self, mean, quat, log_scale, opacity, sh):
        """Replace the whole store with new Gaussians; gradients, moments and statistics are zeroed.

        mean (N, 3), quat (N, 4) wxyz, log_scale (N, 3), opacity (N,) logits, sh (N, n_sh, 3).
        """
        n = len(mean)
        arrays = {"mean": mean, "quat": quat, "log_scale": log_scale, "opacity": opacity, "sh": sh}
        shapes = self._shapes()
        for k, a in arrays.items():
            a = np.asarray(a)
            if a.shape != (n,) + shapes[k]:
                raise ValueError(f"{k}: shape {a.shape}, expected {(n,) + shapes[k]}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{k}: contains NaN or inf")
        if n > self.capacity:
            self._grow_to(n)
        state = {}
        for key, f in self._all_fields():
            kind, name = key
            state[key] = np.asarray(arrays[name]) if kind == "param" else np.zeros((n,) + element_shape(f))
        self._restore(state, n)

    def get_params(self) -> dict:
        """The live parameters as numpy arrays, keyed by attribute name."""
        return {k: rows_to_numpy(f, self.count) for k, f in self.params.items()}

    # -- growth and compaction ------------------------------------------------------------------
    def _grow_to(self, n: int):
        state = self.snapshot()
        count = self.count
        capacity = self.capacity
        while capacity < n:
            capacity *= 2
        old = self._allocate(capacity)
        if old is not None:
            old.destroy()
        self._restore(state, count)

    def append(self, arrays: dict):
        """Append Gaussians given as ``{("param", name): array}`` (missing entries start at zero)."""
        add = len(arrays[("param", "mean")])
        if self.count + add > self.capacity:
            self._grow_to(self.count + add)
        state = self.snapshot()
        for key in state:
            extra = arrays.get(key)
            if extra is None:
                extra = np.zeros((add,) + state[key].shape[1:], dtype=state[key].dtype)
            state[key] = np.concatenate([state[key], np.asarray(extra, dtype=state[key].dtype)])
        self._restore(state, self.count + add)

    def compact(self, keep: np.ndarray):
        """Keep the Gaussians where ``keep`` (count,) bool is True, preserving order."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (self.count,):
            raise ValueError(f"keep mask has shape {keep.shape}, expected ({self.count},)")
        state = {k: v[keep] for k, v in self.snapshot().items()}
        self._restore(state, int(keep.sum()))
