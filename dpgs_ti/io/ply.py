"""Gaussians in the standard 3DGS PLY layout (Inria ``save_ply``), which splat viewers open.

One binary little-endian ``vertex`` element with float32 properties, in this order:
``x y z nx ny nz f_dc_0..2 f_rest_0..(3 (n_sh - 1) - 1) opacity scale_0..2 rot_0..3``;
normals are written as zeros, ``f_rest`` is channel-major (all red coefficients of bands >= 1,
then green, then blue), opacity is the logit, scales are logs and ``rot`` is the quaternion
(w, x, y, z), not necessarily normalised -- the store's own parametrisation, so nothing is
converted.
"""

from pathlib import Path

import numpy as np

_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}


def property_names(sh_degree: int) -> list:
    """The vertex property names of a 3DGS PLY for SH degree 0..3 (45 f_rest at degree 3)."""
    if sh_degree not in (0, 1, 2, 3):
        raise ValueError(f"SH degree must be 0..3, got {sh_degree}")
    n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
    return (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{k}" for k in range(3)]
            + [f"f_rest_{k}" for k in range(n_rest)] + ["opacity"] + [f"scale_{k}" for k in range(3)]
            + [f"rot_{k}" for k in range(4)])


def write_gaussians_ply(path, params: dict):
    """Write ``params`` (as ``GaussianStore.get_params()``: mean (N, 3), quat (N, 4) wxyz,
    log_scale (N, 3), opacity (N,) logits, sh (N, n_sh, 3)) to ``path`` as a 3DGS PLY."""
    sh = np.asarray(params["sh"])
    n, n_sh = sh.shape[:2]
    degree = {1: 0, 4: 1, 9: 2, 16: 3}.get(n_sh)
    if degree is None or sh.shape[2] != 3:
        raise ValueError(f"sh has shape {sh.shape}, expected (N, (degree + 1)^2, 3)")
    columns = [
        np.asarray(params["mean"]).reshape(n, 3), np.zeros((n, 3)), sh[:, 0, :],
        sh[:, 1:, :].transpose(0, 2, 1).reshape(n, -1),  # channel-major, as 3DGS transposes (N, 3, K)
        np.asarray(params["opacity"]).reshape(n, 1), np.asarray(params["log_scale"]).reshape(n, 3),
        np.asarray(params["quat"]).reshape(n, 4),
    ]
    data = np.concatenate(columns, axis=1).astype("<f4")
    names = property_names(degree)
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property float {name}\n" for name in names) + "end_header\n"
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())


def _read_header(f, path):
    if f.readline() != b"ply\n":
        raise ValueError(f"{path}: not a PLY file")
    fmt, count, props = None, None, []
    while True:
        line = f.readline()
        if not line:
            raise ValueError(f"{path}: PLY header has no end_header")
        words = line.decode("ascii", errors="replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            return fmt, count, props
        if words[0] == "format":
            fmt = " ".join(words[1:])
        elif words[0] == "element":
            if words[1] != "vertex" or count is not None:
                raise ValueError(f"{path}: element {words[1]!r}; a Gaussian PLY has a single vertex element")
            count = int(words[2])
        elif words[0] == "property":
            if len(words) != 3 or words[1] not in _TYPES:
                raise ValueError(f"{path}: unsupported property line {line.decode().strip()!r}")
            props.append((words[2], _TYPES[words[1]]))


def read_gaussians_ply(path) -> dict:
    """Read a 3DGS PLY written by us or by 3DGS-style trainers; returns the ``get_params`` dict
    (float64 arrays). Properties may come in any order; f_rest must be a full band count."""
    with open(path, "rb") as f:
        fmt, count, props = _read_header(f, path)
        if fmt != "binary_little_endian 1.0":
            raise ValueError(f"{path}: format {fmt!r}; only binary_little_endian 1.0 is read")
        if count is None:
            raise ValueError(f"{path}: no vertex element")
        dtype = np.dtype([(name, t) for name, t in props])
        body = f.read()
    if len(body) != count * dtype.itemsize:
        raise ValueError(f"{path}: header announces {count} vertices of {dtype.itemsize} bytes, "
                         f"the body has {len(body)} bytes")
    data = np.frombuffer(body, dtype=dtype)
    names = set(dtype.names)
    n_rest = sum(1 for name in names if name.startswith("f_rest_"))
    degree = {0: 0, 9: 1, 24: 2, 45: 3}.get(n_rest)
    if degree is None:
        raise ValueError(f"{path}: {n_rest} f_rest properties; expected 0, 9, 24 or 45")
    missing = [name for name in property_names(degree) if name not in names and name not in ("nx", "ny", "nz")]
    if missing:
        raise ValueError(f"{path}: missing properties {', '.join(missing)}")

    def stack(prefix, k):
        return np.stack([data[f"{prefix}{i}"] for i in range(k)], axis=1).astype(np.float64)

    n = len(data)
    rest = stack("f_rest_", n_rest).reshape(n, 3, -1).transpose(0, 2, 1) if n_rest else np.zeros((n, 0, 3))
    return {
        "mean": np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64),
        "quat": stack("rot_", 4),
        "log_scale": stack("scale_", 3),
        "opacity": data["opacity"].astype(np.float64),
        "sh": np.concatenate([stack("f_dc_", 3)[:, None, :], rest], axis=1),
    }


def to_world(params: dict, scale_mat: np.ndarray) -> dict:
    """``params`` in the unit-sphere training frame mapped to the world by ``scale_mat`` (4x4, a
    uniform scale s and a translation t, as DTU's): mean -> s mean + t, log_scale -> log_scale +
    log s; rotations and colours are unchanged."""
    scale_mat = np.asarray(scale_mat, dtype=np.float64)
    s = scale_mat[0, 0]
    if scale_mat.shape != (4, 4) or not s > 0 or not np.allclose(scale_mat[:3, :3], s * np.eye(3), rtol=0,
                                                                 atol=1e-9 * s):
        raise ValueError(f"scale_mat must be a uniform scale plus a translation, got\n{scale_mat}")
    out = dict(params)
    out["mean"] = np.asarray(params["mean"]) * s + scale_mat[:3, 3]
    out["log_scale"] = np.asarray(params["log_scale"]) + np.log(s)
    return out


def summarize(params: dict) -> dict:
    """Plain numbers describing a set of Gaussians (``get_params`` layout): count, SH degree, the
    centres' bounding box, and quantiles (5 %, 50 %, 95 %) of opacity, largest and smallest scale."""
    n = len(params["mean"])
    if n == 0:
        return {"count": 0}
    scales = np.exp(np.asarray(params["log_scale"]))
    opacity = 1.0 / (1.0 + np.exp(-np.asarray(params["opacity"])))

    def quantiles(a):
        return [float(q) for q in np.quantile(a, [0.05, 0.5, 0.95])]

    return {
        "count": n,
        "sh_degree": {1: 0, 4: 1, 9: 2, 16: 3}[np.asarray(params["sh"]).shape[1]],
        "bbox_min": [float(v) for v in np.min(params["mean"], axis=0)],
        "bbox_max": [float(v) for v in np.max(params["mean"], axis=0)],
        "opacity_q05_q50_q95": quantiles(opacity),
        "max_scale_q05_q50_q95": quantiles(scales.max(axis=1)),
        "min_scale_q05_q50_q95": quantiles(scales.min(axis=1)),
    }


def load_ply(path):
    """The mesh or point cloud of the PLY file ``path`` as trimesh reads it (``process=False``).
    Errors name the file: a missing file raises FileNotFoundError, an empty, truncated or non-PLY
    file ValueError "PATH: not a PLY file (...)" instead of the reader's own traceback."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path, "rb") as f:
        magic = f.read(3)
    if magic != b"ply":
        raise ValueError(f"{path}: not a PLY file ({'empty' if not magic else 'no ply header'})")
    try:
        return trimesh.load(str(path), file_type="ply", process=False)
    except Exception as err:  # noqa: BLE001 -- trimesh raises anything from a damaged body
        raise ValueError(f"{path}: not a PLY file ({type(err).__name__}: {err})") from None
