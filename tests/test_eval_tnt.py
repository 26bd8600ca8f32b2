"""Tanks and Temples F-score and alignment against analytic clouds and known similarities."""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from dpgs_ti.config import TNTConfig
from dpgs_ti.evaluation.tnt import (CropVolume, align, apply, evaluate_tnt, fscore, mesh_points, ransac_similarity,
                                    read_trajectory_log, umeyama, voxel_down_sample)

TAU = 0.01


def plane_lattice(n=40, spacing=TAU / 2, z=0.0):
    x = np.arange(n) * spacing
    xx, yy = np.meshgrid(x, x, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)], axis=1)


def similarity(scale, rotvec, t):
    T = np.eye(4)
    T[:3, :3] = scale * Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_identical_clouds_score_one():
    gt = plane_lattice()
    m = fscore(gt.copy(), gt, TAU)
    assert m["precision"] == m["recall"] == m["fscore"] == 1.0 and m["n_pred"] == m["n_gt"] == len(gt)


def test_shifted_clouds_give_known_scores():
    """Prediction: the GT lattice lifted by 0.5 tau on the left half of the columns and by 1.5 tau on
    the right half. Precision = left share; recall = left share + one column (whose lifted neighbours
    sit at sqrt((tau/2)^2 + (tau/2)^2) < tau)."""
    n = 40
    gt = plane_lattice(n)
    pred = gt.copy()
    left_cols = 17
    left = gt[:, 0] < left_cols * TAU / 2 - 1e-9
    pred[left, 2] = 0.5 * TAU
    pred[~left, 2] = 1.5 * TAU
    m = fscore(pred, gt, TAU)
    p, r = left_cols / n, (left_cols + 1) / n
    assert m["precision"] == pytest.approx(p) and m["recall"] == pytest.approx(r)
    assert m["fscore"] == pytest.approx(2 * p * r / (p + r))
    # everything lifted by more than tau: nothing matches
    assert fscore(gt + [0, 0, 1.2 * TAU], gt, TAU)["fscore"] == 0.0


def test_voxel_down_sample_averages():
    pts = np.array([[0.0, 0, 0], [0.004, 0, 0], [0.012, 0, 0], [0.013, 0.002, 0]])
    out = voxel_down_sample(pts, 0.01)  # grid anchored at min - 0.005: voxels [-0.005, 0.005), [0.005, 0.015)
    np.testing.assert_allclose(np.sort(out, axis=0), [[0.002, 0, 0], [0.0125, 0.001, 0]])


def test_crop_volume_even_odd(tmp_path):
    path = tmp_path / "crop.json"
    # an L-shaped polygon in x-y, z in [0, 1]
    poly = [[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]]
    path.write_text(json.dumps({"class_name": "SelectionPolygonVolume", "orthogonal_axis": "Z", "axis_min": 0.0,
                                "axis_max": 1.0, "bounding_polygon": poly, "version_major": 1, "version_minor": 0}))
    crop = CropVolume.read(path)
    pts = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [1.5, 1.5, 0.5], [0.5, 1.5, 0.5], [0.5, 0.5, 1.5], [-0.1, 0.5, 0.5]])
    np.testing.assert_array_equal(crop.contains(pts), [True, True, False, True, False, False])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"orthogonal_axis": "W", "axis_min": 0, "axis_max": 1, "bounding_polygon": poly}))
    with pytest.raises(ValueError, match="orthogonal_axis"):
        CropVolume.read(bad)


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    T = similarity(1.7, [0.3, -0.2, 0.9], [1.0, -2.0, 0.5])
    np.testing.assert_allclose(umeyama(src, apply(T, src)), T, atol=1e-10)


def test_ransac_ignores_outliers():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(60, 3)) * 3
    T = similarity(0.8, [0.0, 0.5, 0.1], [0.2, 0.3, -1.0])
    dst = apply(T, src)
    dst[:18] += rng.normal(size=(18, 3)) * 2.0  # 30% wrong correspondences
    cfg = TNTConfig(ransac_iterations=3000)
    np.testing.assert_allclose(ransac_similarity(src, dst, cfg), T, atol=1e-9)


def bumpy_surface(n=60):
    """A non-symmetric height field (so that ICP has a unique answer), about 0.6 m across."""
    x = np.linspace(-0.3, 0.3, n)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    zz = 0.05 * np.sin(9 * xx) * np.cos(6 * yy) + 0.08 * xx**2 + 0.03 * yy
    return np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)


def test_alignment_recovers_a_known_similarity():
    gt = bumpy_surface()
    rng = np.random.default_rng(3)
    cams_gt = rng.normal(size=(20, 3)) * 0.5 + [0, 0, 1.0]
    T_true = similarity(1.3, [0.2, 0.1, -0.4], [0.5, -0.2, 0.1])  # prediction frame -> GT frame
    pred = apply(np.linalg.inv(T_true), gt)
    cams_pred = apply(np.linalg.inv(T_true), cams_gt) + rng.normal(size=(20, 3)) * 0.002  # noisy poses
    cfg = TNTConfig(ransac_iterations=2000)
    T = align(pred, gt, TAU, cam_pred=cams_pred, cam_gt=cams_gt, cfg=cfg)
    np.testing.assert_allclose(T, T_true, atol=2e-4)
    traj_pred = np.tile(np.eye(4), (20, 1, 1))
    traj_pred[:, :3, 3] = cams_pred
    traj_gt = np.tile(np.eye(4), (20, 1, 1))
    traj_gt[:, :3, 3] = cams_gt
    m = evaluate_tnt(pred, gt, tau=TAU, trajectory_pred=traj_pred, trajectory_gt=traj_gt, cfg=cfg)
    assert m["fscore"] > 0.99
    unaligned = evaluate_tnt(pred, gt, tau=TAU, align_to_gt=False)
    assert unaligned["fscore"] < 0.2


def test_mesh_points_and_tau_table(tmp_path):
    box = trimesh.creation.box()
    pts = mesh_points(box)
    assert len(pts) == len(box.vertices) + len(box.faces)
    assert TNTConfig().tau_of("Ignatius") == 0.003 and TNTConfig().tau_of("Courthouse") == 0.025
    with pytest.raises(ValueError, match="no Tanks and Temples tau"):
        TNTConfig().tau_of("Nowhere")
    log = tmp_path / "t.log"
    log.write_text("0 0 1\n" + "\n".join(" ".join(map(str, r)) for r in np.eye(4)) + "\n")
    np.testing.assert_array_equal(read_trajectory_log(log), np.eye(4)[None])
