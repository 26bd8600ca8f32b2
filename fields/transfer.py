"""Host transfers of the first rows of a field (the Gaussian store's snapshot and restore).

Taichi's ``to_numpy``/``from_numpy`` copy a whole field: a store allocated for 262 144 Gaussians
holding 59 000 copied 4.4 times what it had, and its restore read every field once more only to
learn its shape (with numpy's part, a densification step took 1.07-1.09 s there, 0.37-0.38 s with
these: docs/benchmark/speed/README.md, session 16). These kernels copy ``n`` rows, one row per
iteration of a parallel loop.
Kept apart from the layouts: Taichi kernels cannot live in a module with postponed annotations.
"""

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type


def element_shape(field) -> tuple:
    """() for a scalar field, (n,) for a vector field, (n, m) for a matrix field."""
    if isinstance(field, ti.MatrixField):
        return (field.n,) if field.ndim == 1 else (field.n, field.m)
    return ()


def element_indices(field) -> tuple:
    """Every index into one element of ``field`` (() for a scalar field)."""
    return tuple(np.ndindex(*element_shape(field)))


@ti.kernel
def _rows_out(field: ti.template(), n: ti.i32, out: ti.types.ndarray()):
    shape = ti.static(element_shape(field))
    for i in range(n):
        if ti.static(len(shape) == 0):
            out[i] = field[i]
        else:
            for I in ti.static(element_indices(field)):
                out[(i,) + I] = field[i][I]


@ti.kernel
def _rows_in(field: ti.template(), n: ti.i32, clear_until: ti.i32, rows: ti.types.ndarray()):
    shape = ti.static(element_shape(field))
    for i in range(ti.max(n, clear_until)):
        if i < n:
            if ti.static(len(shape) == 0):
                field[i] = rows[i]
            else:
                for I in ti.static(element_indices(field)):
                    field[i][I] = rows[(i,) + I]
        else:
            field[i] = ti.zero(field[i])


def rows_to_numpy(field, n: int) -> np.ndarray:
    """The first ``n`` rows of a 1-D field (shape (capacity,)) as a new array (n,) + element shape."""
    out = np.empty((n,) + element_shape(field), dtype=to_numpy_type(field.dtype))
    if n:
        _rows_out(field, n, out)
    return out


def rows_from_numpy(field, rows: np.ndarray, clear_until: int = 0):
    """field[:len(rows)] = rows, and zero rows len(rows) .. clear_until - 1 (the rows that were
    live before and are not now), leaving the rest untouched."""
    expected = element_shape(field)
    if rows.shape[1:] != expected or len(rows) > field.shape[0]:
        raise ValueError(f"rows of shape {rows.shape} do not fit a field of {field.shape[0]} x {expected}")
    rows = np.ascontiguousarray(rows, dtype=to_numpy_type(field.dtype))
    if max(len(rows), clear_until):
        _rows_in(field, len(rows), min(clear_until, field.shape[0]), rows)
