"""The DTU evaluator against hand-made SampleSet folders and twins of the reference's steps."""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from dpgs_ti.camera import Camera
from dpgs_ti.config import CullConfig, DTUEvalConfig
from dpgs_ti.evaluation import culling
from dpgs_ti.evaluation.dtu import (DTUGroundTruth, chamfer, evaluate_dtu, load_ground_truth, sample_mesh,
                                    thin_points)
from tests.dtu_fixtures import sphere_points, write_gt

R = 10.0  # mm
SCAN = 7


def reference_sample_single_tri(n1, n2, v1, v2, corner):
    """The reference's per-triangle sampler, verbatim in behaviour (twin of sample_mesh)."""
    c = np.mgrid[: n1 + 1, : n2 + 1].astype(np.float64)
    c += 0.5
    c[0] /= max(n1, 1e-7)
    c[1] /= max(n2, 1e-7)
    c = np.transpose(c, (1, 2, 0))
    k = c[c.sum(axis=-1) < 1]
    return v1 * k[:, :1] + v2 * k[:, 1:] + corner


def reference_thinning(points, radius):
    """The reference's walk: an alive point kills its radius neighbours, then revives itself."""
    idxs = cKDTree(points).query_ball_point(points, r=radius)
    mask = np.ones(len(points), dtype=bool)
    for curr, nbrs in enumerate(idxs):
        if mask[curr]:
            mask[nbrs] = False
            mask[curr] = True
    return mask


def sphere_mesh(radius):
    mesh = trimesh.creation.icosphere(subdivisions=4)
    mesh.vertices *= radius
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)


@pytest.fixture(scope="module")
def gt_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("dtu_gt")
    obs = np.ones((17, 17, 17), dtype=bool)  # 2 mm cells over [-16, 16]^3
    write_gt(root, SCAN, sphere_points(R, 0.1), obs, [-16, -16, -16], 2.0, [0, 0, 1, 100.0])
    return root


def test_sampler_matches_reference_per_triangle():
    rng = np.random.default_rng(1)
    verts = rng.normal(size=(30, 3)) * 2.0
    faces = rng.integers(0, 30, size=(40, 3))
    faces[0] = [3, 3, 4]  # zero area: contributes nothing
    ours = sample_mesh(verts, faces, 0.2)
    tri = verts[faces]
    expected = [verts]
    for a, b, c in tri:
        v1, v2 = b - a, c - a
        l1, l2, area2 = np.linalg.norm(v1), np.linalg.norm(v2), np.linalg.norm(np.cross(v1, v2))
        if area2 > 0:
            thr = 0.2 * np.sqrt(l1 * l2 / area2)
            expected.append(reference_sample_single_tri(np.floor(l1 / thr), np.floor(l2 / thr), v1[None], v2[None], a[None]))
    expected = np.concatenate(expected)
    assert len(ours) == len(expected) > 1000
    np.testing.assert_allclose(np.unique(ours, axis=0), np.unique(expected, axis=0), atol=1e-12)


def test_thinning_matches_reference_walk():
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 3.0, size=(4000, 3))
    points[:, 2] *= 0.1  # a slab, so that many points have neighbours
    ours = thin_points(points, 0.2)
    assert 0.05 < ours.mean() < 0.9
    np.testing.assert_array_equal(ours, reference_thinning(points, 0.2))
    kept = points[ours]
    assert cKDTree(kept).query(kept, k=2)[0][:, 1].min() > 0.2


def test_same_sphere_gives_near_zero(gt_dir):
    m = evaluate_dtu(sphere_mesh(R), gt_dir, SCAN, cull="none")
    assert m["protocol"] == "none" and m["n_gt"] == m["n_gt_above"] > 40000
    assert m["accuracy"] < 0.06 and m["completeness"] < 0.16 and m["overall"] < 0.1  # thinning floor
    assert m["n_thinned"] < m["n_sampled"] and m["n_in_obs"] == m["n_thinned"]


def test_sphere_one_mm_larger(gt_dir):
    m = evaluate_dtu(sphere_mesh(R - 1.0), gt_dir, SCAN, cull="none")
    assert m["accuracy"] == pytest.approx(1.0, abs=0.03)
    assert m["completeness"] == pytest.approx(1.0, abs=0.06)
    assert m["overall"] == pytest.approx(1.0, abs=0.04)


def grid_gt(obs_mask, plane=(0, 0, 1, 100.0)):
    """GT: 11 x 11 points 1 mm apart on z = 0; obs cells of 1 mm from BB_min = (-5, -5, -5)."""
    x = np.arange(-5, 6, dtype=np.float64)
    xx, yy = np.meshgrid(x, x)
    pts = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    return DTUGroundTruth(scan=1, points=pts, obs_mask=obs_mask, bb=np.array([[-5.0] * 3, [5.0] * 3]),
                          res=1.0, plane=np.asarray(plane, dtype=np.float64))


def test_points_outside_obs_mask_do_not_count_for_accuracy():
    obs = np.ones((11, 11, 11), dtype=bool)
    obs[:, :, 8:] = False  # cells with z >= 3 mm unobserved
    gt = grid_gt(obs)
    data = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 2.0], [0.0, 0.0, 4.0]])  # the last is unobserved
    m = chamfer(data, gt, DTUEvalConfig())
    assert m["n_in_bbox"] == 3 and m["n_in_obs"] == 2
    assert m["accuracy"] == pytest.approx(1.5)
    # completeness uses the bbox-cropped points, the unobserved one included: GT (0,0,0) -> (0,0,1)
    d = cKDTree(data).query(gt.points)[0]
    assert m["completeness"] == pytest.approx(d.mean())


def test_points_below_plane_do_not_count_for_completeness():
    gt = grid_gt(np.ones((11, 11, 11), dtype=bool), plane=(1.0, 0, 0, -0.5))  # above: x > 0.5
    data = np.array([[3.0, 0.0, 0.0]])
    m = chamfer(data, gt, DTUEvalConfig())
    above = gt.points[:, 0] > 0.5
    assert m["n_gt_above"] == above.sum() == 55
    assert m["completeness"] == pytest.approx(np.linalg.norm(gt.points[above] - data[0], axis=1).mean())


def test_distances_beyond_20mm_are_dropped():
    gt = grid_gt(np.ones((100, 100, 100), dtype=bool))
    data = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 25.0], [0.0, 0.0, 19.5]])
    m = chamfer(data, gt, DTUEvalConfig())
    assert m["n_in_obs"] == 3 and m["n_accuracy_used"] == 2
    assert m["accuracy"] == pytest.approx((2.0 + 19.5) / 2)


def test_bbox_patch_and_upper_margin_quirk():
    gt = grid_gt(np.ones((11, 11, 11), dtype=bool))
    cfg = DTUEvalConfig()
    # BB = [-5, 5]: lower side widened by 60 mm, upper side by 120 mm (the reference's quirk)
    data = np.array([[0.0, 0.0, -5 - 59.0], [0.0, 0.0, -5 - 61.0], [0.0, 0.0, 5 + 119.0], [0.0, 0.0, 5 + 121.0]])
    m = chamfer(data, gt, cfg)
    assert m["n_in_bbox"] == 2 and m["n_in_obs"] == 0
    assert np.isnan(m["accuracy"])


def test_visualisations_are_written(gt_dir, tmp_path):
    gt = load_ground_truth(gt_dir, SCAN)
    m = evaluate_dtu(sphere_mesh(R - 1.0), gt_dir, SCAN, cull="none", vis_dir=tmp_path, gt=gt)
    d2s = trimesh.load(tmp_path / f"vis_{SCAN:03}_d2s.ply")
    assert len(d2s.vertices) == m["n_thinned"]
    assert (tmp_path / f"hist_{SCAN:03}.png").stat().st_size > 1000


def test_command_line_gives_the_library_numbers(gt_dir, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    mesh_path = tmp_path / "sphere.ply"
    sphere_mesh(R - 1.0).export(mesh_path)
    out = subprocess.run([sys.executable, str(root / "tools" / "eval_scene.py"), "--mesh", str(mesh_path),
                          "--dtu-gt", str(gt_dir), "--scan", str(SCAN), "--protocol", "none", "--arch", "cpu",
                          "--json"], capture_output=True, text=True, check=True, cwd=root)
    line = json.loads(out.stdout.strip().splitlines()[-1])
    ref = evaluate_dtu(trimesh.load(mesh_path, process=False), gt_dir, SCAN, cull="none")
    assert line["protocol"] == "none" and line["n_thinned"] == ref["n_thinned"]
    assert line["overall"] == pytest.approx(ref["overall"], abs=2e-6)
    failed = subprocess.run([sys.executable, str(root / "tools" / "eval_scene.py"), "--mesh", str(mesh_path),
                             "--dtu-gt", str(gt_dir), "--scan", str(SCAN), "--arch", "cpu"],
                            capture_output=True, text=True, cwd=root)
    assert failed.returncode != 0 and "needs --data" in failed.stderr


def test_missing_gt_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="stl003_total.ply"):
        load_ground_truth(tmp_path, 3)


# -- culling ------------------------------------------------------------------------------------

def frontal_camera(width=64, height=48, f=60.0, distance=40.0):
    return Camera.look_at([0, 0, -distance], [0, 0, 0], [0, -1, 0], f, f, (width - 1) / 2, (height - 1) / 2,
                          width, height, near=1.0, far=1000.0)


def plane_mesh(z, half=12.0, n=40):
    x = np.linspace(-half, half, n)
    xx, yy = np.meshgrid(x, x)
    verts = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return trimesh.Trimesh(verts, faces, process=False)


def test_fatesgs_dilation_is_skimage_binary_dilation():
    from skimage.morphology import disk, dilation

    rng = np.random.default_rng(4)
    mask = rng.random((60, 80)) > 0.995
    cam = Camera.look_at([0, 0, -40], [0, 0, 0], [0, -1, 0], 60.0, 60.0, 39.5, 29.5, 80, 60)
    # one vertex a quarter pixel off each pixel centre (off the image border), on the plane z = 0
    jj, ii = np.mgrid[0:60, 0:80]
    pix = np.stack([ii.ravel(), jj.ravel()], axis=1) + 0.25
    verts = np.column_stack([(pix - [39.5, 29.5]) / 60.0 * 40.0, np.zeros(len(pix))])
    mesh = trimesh.Trimesh(verts, np.zeros((0, 3), dtype=np.int64), process=False)
    kept = culling.cull_fatesgs(mesh, [cam], [mask], cfg=CullConfig(fatesgs_disk_radius=6))
    inside = (pix[:, 0] < 79) & (pix[:, 1] < 59)
    expected = ~inside | dilation(mask, disk(6)).ravel()
    assert 0 < expected.sum() < len(expected) and len(kept.vertices) == expected.sum()


def test_fatesgs_rule():
    cam = frontal_camera()
    mesh = plane_mesh(0.0, half=30.0)  # wider than the view: its rim projects outside the image
    mask = np.zeros((cam.height, cam.width), dtype=bool)
    mask[:, :10] = True
    cfg = CullConfig(fatesgs_disk_radius=5)
    out = culling.cull_fatesgs(mesh, [cam], [mask], cfg=cfg)
    uv, _ = cam.project(mesh.vertices)
    inside = (uv[:, 0] > 0) & (uv[:, 0] < cam.width - 1) & (uv[:, 1] > 0) & (uv[:, 1] < cam.height - 1)
    expected = ~inside | (np.rint(uv[:, 0]) <= 14)  # mask columns 0..9 dilated by 5 px
    assert 0 < expected.sum() < len(expected)
    assert len(out.vertices) == expected.sum()
    np.testing.assert_allclose(out.vertices, mesh.vertices[expected])
    assert len(out.faces) == expected[mesh.faces].all(axis=1).sum()


def test_first_hit_faces_matches_brute_force():
    cam = frontal_camera(width=24, height=18, f=20.0)
    mesh = trimesh.util.concatenate([plane_mesh(0.0, half=10.0, n=5), plane_mesh(5.0, half=14.0, n=4)])
    ids = culling.first_hit_faces(mesh.vertices, mesh.faces, cam)
    uv, z = cam.project(mesh.vertices)
    expected = np.full(ids.shape, -1)
    best = np.full(ids.shape, np.inf)
    def cross(p, q):
        return p[0] * q[1] - p[1] * q[0]

    for f, (a, b, c) in enumerate(mesh.faces):
        pa, pb, pc = uv[a], uv[b], uv[c]
        area = cross(pb - pa, pc - pa)
        for y in range(cam.height):
            for x in range(cam.width):
                p = np.array([x, y], dtype=float)
                w = np.array([cross(pb - p, pc - p), cross(pc - p, pa - p), cross(pa - p, pb - p)]) / area
                if (w >= 0).all():
                    depth = 1 / (w[0] / z[a] + w[1] / z[b] + w[2] / z[c])
                    if depth < best[y, x] or (depth == best[y, x] and f > expected[y, x]):
                        best[y, x], expected[y, x] = depth, f
    assert (expected >= 0).sum() > 100 and (expected >= len(mesh.faces) // 2).sum() > 0
    np.testing.assert_array_equal(ids, expected)


def test_sparserecon_rule_drops_hidden_and_small_parts():
    def cam_at(x):
        return Camera.look_at([x, 0, -40], [0, 0, 0], [0, -1, 0], 240.0, 240.0, 127.5, 95.5, 256, 192, near=1.0)

    cams = [cam_at(0.0), cam_at(8.0), cam_at(-8.0)]
    front = plane_mesh(0.0, half=8.0, n=30)  # 1682 faces, seen
    back = plane_mesh(4.0, half=6.0, n=30)  # hidden behind the front plate
    island = plane_mesh(-3.0, half=0.5, n=5)  # 32 faces, visible, but a small component
    island.apply_translation([6.0, 6.0, 0.0])
    mesh = trimesh.util.concatenate([front, back, island])
    masks = [np.ones((192, 256), dtype=bool)] * 3
    out = culling.cull_sparserecon(mesh, cams, masks)
    assert len(out.faces) > 0.9 * len(front.faces)
    assert np.abs(out.vertices[:, 2]).max() < 1e-9  # only the front plate survives
    # a vertex inside the masks of fewer than 2 views goes
    one_view = [masks[0], np.zeros((192, 256), bool), np.zeros((192, 256), bool)]
    assert len(culling.cull_sparserecon(mesh, cams, one_view).faces) == 0


def test_sparserecon_mask_lookup_border_quirk():
    cam = frontal_camera(width=64, height=48, f=60.0, distance=40.0)
    mask = np.zeros((48, 64), dtype=bool)
    mask[:, 63] = True  # only the last column is in the mask
    cols = np.array([-2.0, -1.0, 0.0, 62.0, 63.0, 64.0])  # pixel columns on row 20
    verts = np.column_stack([(cols - cam.cx) / cam.fx * 40.0, np.full(6, (20 - cam.cy) / cam.fy * 40.0), np.zeros(6)])
    # -1 lands on the padding ring of ones; 63 is in the mask; 64 and -2 are outside the counted range
    np.testing.assert_array_equal(culling.sparserecon_inside(verts, cam, mask), [False, True, False, False, True, False])


def test_protocols_need_views():
    with pytest.raises(ValueError, match="needs the input views"):
        culling.cull(plane_mesh(0.0), "fatesgs")
    with pytest.raises(ValueError, match="unknown culling protocol"):
        culling.cull(plane_mesh(0.0), "nope")


# -- a synthetic scene written by scenes.synthetic in the DTU release + SampleSet layout ----------

def test_ground_truth_mesh_of_a_synthetic_scene_scores_below_the_floor(tmp_path):
    """Our evaluator on the scene's own GT mesh: overall < 0.15 mm (the 0.2 mm sampling and thinning
    floor), with the default culling protocol from the scene's views 22, 25, 28 (cameras and masks)."""
    from scenes.dtu import load_dtu
    from scenes.synthetic.write_dtu import write_dtu_scene

    folder = write_dtu_scene("textured_object", tmp_path, width=240, height=180, seed=0)
    scan = int(json.loads((folder / "scene.json").read_text())["scan"])
    scene = load_dtu(folder, views=[22, 25, 28])
    mesh = trimesh.load(folder / "mesh_gt.ply", process=False)
    m = evaluate_dtu(mesh, folder, scan, cameras=scene.cameras, masks=[v.mask for v in scene.views])
    assert m["protocol"] == "fatesgs" and m["n_in_obs"] > 100_000 and m["n_gt_above"] > 100_000
    assert m["overall"] < 0.15 and m["accuracy"] < 0.2 and m["completeness"] < 0.2
