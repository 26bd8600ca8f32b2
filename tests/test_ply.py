"""3DGS-layout PLY export/import and checkpoints: layout, round trips, atomic writes, bad files."""

import os

import numpy as np
import pytest
import trimesh

from dpgs_ti.io.checkpoint import load_checkpoint, read_centres, save_checkpoint
from dpgs_ti.io.ply import property_names, read_gaussians_ply, to_world, write_gaussians_ply
from dpgs_ti.optim import Adam
from dpgs_ti.config import OptimConfig
from fields.gaussians import GaussianStore

INRIA_DEGREE_3 = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
                  + [f"f_rest_{i}" for i in range(45)]
                  + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])


def random_params(rng, n, n_sh):
    return {"mean": rng.normal(size=(n, 3)), "quat": rng.normal(size=(n, 4)), "log_scale": rng.normal(size=(n, 3)),
            "opacity": rng.normal(size=n), "sh": rng.normal(size=(n, n_sh, 3))}


def header_lines(path):
    with open(path, "rb") as f:
        raw = f.read()
    return raw[: raw.index(b"end_header\n")].decode().splitlines(), raw


def test_property_names_and_order_are_the_inria_layout(tmp_path):
    assert property_names(3) == INRIA_DEGREE_3
    assert len(property_names(0)) == 17 and "f_rest_0" not in property_names(0)
    path = tmp_path / "g.ply"
    rng = np.random.default_rng(0)
    params = random_params(rng, 5, 16)
    write_gaussians_ply(path, params)
    lines, raw = header_lines(path)
    assert lines[:3] == ["ply", "format binary_little_endian 1.0", "element vertex 5"]
    assert lines[3:] == [f"property float {name}" for name in INRIA_DEGREE_3]
    # the body, decoded independently: float32 rows in header order, f_rest channel-major
    body = np.frombuffer(raw[raw.index(b"end_header\n") + 11:], dtype="<f4").reshape(5, len(INRIA_DEGREE_3))
    col = {name: body[:, i] for i, name in enumerate(INRIA_DEGREE_3)}
    sh = params["sh"].astype(np.float32)
    for channel in range(3):
        for band_coefficient in range(1, 16):
            np.testing.assert_array_equal(col[f"f_rest_{channel * 15 + band_coefficient - 1}"],
                                          sh[:, band_coefficient, channel])
        np.testing.assert_array_equal(col[f"f_dc_{channel}"], sh[:, 0, channel])
    np.testing.assert_array_equal(col["rot_0"], params["quat"][:, 0].astype(np.float32))
    assert np.all(col["nx"] == 0)
    # a third-party reader sees the centres
    cloud = trimesh.load(path)
    np.testing.assert_allclose(cloud.vertices, params["mean"], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("n_sh", [1, 4, 16])
def test_ply_round_trip(tmp_path, n_sh):
    rng = np.random.default_rng(n_sh)
    params = random_params(rng, 7, n_sh)
    write_gaussians_ply(tmp_path / "g.ply", params)
    back = read_gaussians_ply(tmp_path / "g.ply")
    for k, a in params.items():
        np.testing.assert_array_equal(back[k], a.astype(np.float32).astype(np.float64), err_msg=k)


def test_ply_bad_files_are_named(tmp_path):
    bad = tmp_path / "notply.ply"
    bad.write_bytes(b"hello\n")
    with pytest.raises(ValueError, match="notply.ply: not a PLY"):
        read_gaussians_ply(bad)
    good = tmp_path / "g.ply"
    write_gaussians_ply(good, random_params(np.random.default_rng(1), 3, 4))
    truncated = tmp_path / "cut.ply"
    truncated.write_bytes(good.read_bytes()[:-5])
    with pytest.raises(ValueError, match="cut.ply: header announces 3"):
        read_gaussians_ply(truncated)
    ascii_ply = tmp_path / "ascii.ply"
    ascii_ply.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nend_header\n")
    with pytest.raises(ValueError, match="ascii.ply: format"):
        read_gaussians_ply(ascii_ply)
    mesh_ply = tmp_path / "mesh.ply"
    mesh_ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n"
                         b"element face 0\nend_header\n")
    with pytest.raises(ValueError, match="mesh.ply: element 'face'"):
        read_gaussians_ply(mesh_ply)


def test_to_world_scales_centres_and_sizes():
    params = random_params(np.random.default_rng(2), 4, 1)
    scale_mat = np.diag([250.0, 250.0, 250.0, 1.0])
    scale_mat[:3, 3] = [10.0, -5.0, 600.0]
    world = to_world(params, scale_mat)
    np.testing.assert_allclose(world["mean"], params["mean"] * 250 + [10.0, -5.0, 600.0])
    np.testing.assert_allclose(np.exp(world["log_scale"]), np.exp(params["log_scale"]) * 250)
    np.testing.assert_array_equal(world["quat"], params["quat"])
    with pytest.raises(ValueError, match="uniform scale"):
        to_world(params, np.diag([1.0, 2.0, 1.0, 1.0]))


def test_checkpoint_round_trip(tmp_path):
    rng_data = np.random.default_rng(3)
    store = GaussianStore(capacity=16, sh_degree=1)
    state = store.snapshot()
    n = 10
    for key in state:
        shape = (n,) + state[key].shape[1:]
        state[key] = (rng_data.integers(0, 5, size=shape).astype(np.int32) if key == ("stat", "grad2d_count")
                      else rng_data.normal(size=shape))
    store.restore(state, n)
    rng = np.random.default_rng(42)
    rng.normal(size=17)  # a generator part-way through its stream
    adam = Adam(OptimConfig(), extent=1.7)
    adam.step_count = 321
    path = tmp_path / "ckpt.npz"
    save_checkpoint(path, store, iteration=1234, rng=rng, optimizer=adam, extra={"losses": [0.5, 0.25]})

    other = GaussianStore(capacity=2, sh_degree=1)  # smaller: loading grows it
    loaded = load_checkpoint(path, other)
    assert other.count == n and loaded["iteration"] == 1234
    after = other.snapshot()
    for key, a in state.items():
        np.testing.assert_array_equal(after[key], a, err_msg=str(key))
    np.testing.assert_array_equal(loaded["rng"].normal(size=5), rng.normal(size=5))
    resumed = Adam(OptimConfig(), extent=1.0)
    resumed.load_state_dict(loaded["optimizer"])
    assert (resumed.step_count, resumed.extent) == (321, 1.7)
    assert loaded["extra"] == {"losses": [0.5, 0.25]}
    np.testing.assert_array_equal(read_centres(path), state[("param", "mean")][:n])


def test_checkpoint_writes_atomically_and_rejects_bad_files(tmp_path):
    store = GaussianStore(capacity=4, sh_degree=0)
    store.set_params(mean=np.ones((2, 3)), quat=np.tile([1.0, 0, 0, 0], (2, 1)), log_scale=np.zeros((2, 3)),
                     opacity=np.zeros(2), sh=np.zeros((2, 1, 3)))
    path = tmp_path / "ckpt.npz"
    save_checkpoint(path, store, iteration=1)
    first = path.read_bytes()
    with pytest.raises(ValueError, match="JSON"):
        save_checkpoint(path, store, iteration=2, extra={"bad": object()})
    assert path.read_bytes() == first  # a failed save leaves the previous checkpoint intact
    save_checkpoint(path, store, iteration=3)
    assert sorted(os.listdir(tmp_path)) == ["ckpt.npz"]  # no temporary files left behind
    assert load_checkpoint(path, store)["iteration"] == 3 and load_checkpoint(path, store)["rng"] is None

    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="garbage.npz: not a readable"):
        load_checkpoint(garbage, store)
    with pytest.raises(ValueError, match="SH degree 0"):
        load_checkpoint(path, GaussianStore(capacity=4, sh_degree=1))


def test_summary_and_inspect_tool(tmp_path):
    import json
    import subprocess
    import sys

    from dpgs_ti.io.ply import summarize

    rng = np.random.default_rng(8)
    params = random_params(rng, 50, 4)
    params["opacity"] = np.zeros(50)  # opacity 0.5 everywhere
    params["log_scale"] = np.log(np.tile([0.1, 0.2, 0.3], (50, 1)))
    summary = summarize(params)
    assert summary["count"] == 50 and summary["sh_degree"] == 1
    assert summary["opacity_q05_q50_q95"] == pytest.approx([0.5] * 3)
    assert summary["max_scale_q05_q50_q95"] == pytest.approx([0.3] * 3)
    assert summary["min_scale_q05_q50_q95"] == pytest.approx([0.1] * 3)
    assert summary["bbox_min"] == pytest.approx(list(params["mean"].min(axis=0)))
    write_gaussians_ply(tmp_path / "g.ply", params)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, os.path.join(root, "tools", "inspect_gaussians.py"),
                          str(tmp_path / "g.ply"), "--json"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1])["count"] == 50
