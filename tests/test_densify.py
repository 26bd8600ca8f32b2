"""Densification on hand-built stores: statistics, clone/split/AbsGS split/prune, decay, init."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dpgs_ti.config import DensifyConfig, PointInitConfig
from dpgs_ti.densify import (SH_C0, accumulate_stats, decay_due, decay_opacity, densify_and_prune, densify_due,
                             init_from_points, stats_due)
from fields.frame import ProjectedBuffers
from fields.gaussians import GaussianStore

CFG = DensifyConfig()
EXTENT = 1.0
SMALL, LARGE = np.log(0.0005), np.log(0.01)  # max scale vs percent_dense * extent = 0.001


def logit(p):
    return np.log(p / (1 - p))


_STORE = []


def shared_store():
    """One store for the whole module: every new store compiles its own field transfers."""
    if not _STORE:
        _STORE.append(GaussianStore(capacity=32, sh_degree=1))
    return _STORE[0]


def build_store(rows):
    """rows: list of (max log scale, opacity, mean grad, mean abs grad, max radius, views seen)."""
    n = len(rows)
    rng = np.random.default_rng(11)
    store = shared_store()
    log_scale = np.stack([[r[0], r[0] - 0.3, r[0] - 1.0] for r in rows])
    store.set_params(mean=rng.normal(size=(n, 3)), quat=rng.normal(size=(n, 4)), log_scale=log_scale,
                     opacity=logit(np.array([r[1] for r in rows])), sh=rng.normal(size=(n, store.n_sh, 3)))
    state = store.snapshot()
    count = np.array([r[5] for r in rows], dtype=np.int32)
    state[("stat", "grad2d_accum")] = np.array([r[2] for r in rows]) * count
    state[("stat", "absgrad2d_accum")] = np.array([r[3] for r in rows]) * count
    state[("stat", "grad2d_count")] = count
    state[("stat", "max_radius2d")] = np.array([r[4] for r in rows], dtype=np.float64)
    for kind in ("m", "v"):  # distinct moments per Gaussian, to check they stay aligned
        for k in store.params:
            state[(kind, k)] = rng.normal(size=state[(kind, k)].shape)
    store.restore(state, n)
    return store


ROWS = [
    # log scale, opacity, grad,  abs grad, radius, views
    (SMALL, 0.5, 5e-4, 0.0, 5, 2),  # 0 small with a large mean gradient: cloned
    (SMALL, 0.5, 1e-4, 9e-3, 50, 2),  # 1 small, low gradient: kept as it is (AbsGS needs a large one)
    (LARGE, 0.5, 3e-4, 0.0, 5, 3),  # 2 large with a large mean gradient: split
    (LARGE, 0.5, 1e-4, 9e-4, 30, 1),  # 3 large, AbsGS: abs grad >= 8e-4 and radius > 20 px: split
    (LARGE, 0.5, 1e-4, 9e-4, 10, 1),  # 4 large, abs grad but radius <= 20 px: kept
    (LARGE, 0.001, 0.0, 0.0, 0, 0),  # 5 transparent: pruned
    (LARGE, 0.004, 4e-4, 0.0, 5, 1),  # 6 split, and its children inherit opacity 0.004: pruned
    (SMALL, 0.5, 0.0, 0.0, 0, 0),  # 7 never seen: kept
]


def test_densify_and_prune_selects_counts_and_aligns():
    store = build_store(ROWS)
    before = store.snapshot()
    result = densify_and_prune(store, CFG, EXTENT, np.random.default_rng(99), iteration=600)
    assert result == {"cloned": 1, "split": 3, "abs_split": 1, "pruned": 3, "count": 9}
    assert store.count == 9

    # Expected layout: survivors 0, 1, 4, 7 in order, the clone of 0, then children of 2, 3 (first
    # child of every parent, then the second); the children of 6 are pruned.
    source = [0, 1, 4, 7, 0, 2, 3, 2, 3]
    after = store.snapshot()
    for k in ("quat", "opacity", "sh"):
        np.testing.assert_array_equal(after[("param", k)], before[("param", k)][source], err_msg=k)
    expected_log_scale = before[("param", "log_scale")][source].copy()
    expected_log_scale[5:] -= np.log(1.6)
    np.testing.assert_allclose(after[("param", "log_scale")], expected_log_scale, rtol=0, atol=1e-15)

    # Centres: survivors unchanged; new ones mean + R diag(s) z with z ~ N(0, 1) drawn in the order
    # clone(s), then split children [2, 3, 6, 2, 3, 6].
    z = np.random.default_rng(99).normal(size=(7, 3))
    drawn_from = [0, 2, 3, 6, 2, 3, 6]
    q = before[("param", "quat")][drawn_from]
    rot = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy wants (x, y, z, w)
    offsets = np.einsum("nij,nj->ni", rot, z * np.exp(before[("param", "log_scale")][drawn_from]))
    new_means = before[("param", "mean")][drawn_from] + offsets
    np.testing.assert_allclose(after[("param", "mean")][:4], before[("param", "mean")][[0, 1, 4, 7]], rtol=0, atol=0)
    np.testing.assert_allclose(after[("param", "mean")][4:], new_means[[0, 1, 2, 4, 5]], rtol=1e-12, atol=1e-14)

    # Moments: survivors keep theirs, new Gaussians start at zero; statistics are all reset.
    for kind in ("m", "v"):
        for k in store.params:
            np.testing.assert_array_equal(after[(kind, k)][:4], before[(kind, k)][[0, 1, 4, 7]])
            assert np.all(after[(kind, k)][4:] == 0)
    for k in store.stats:
        assert np.all(after[("stat", k)] == 0), k


def test_densify_is_deterministic_given_the_generator():
    results = []
    for _ in range(2):
        store = build_store(ROWS)
        densify_and_prune(store, CFG, EXTENT, np.random.default_rng(5), iteration=600)
        results.append(store.get_params())
    for k in results[0]:
        np.testing.assert_array_equal(results[0][k], results[1][k])


def test_abs_split_cap_keeps_the_largest_absolute_gradients():
    # 10 Gaussians; 5 AbsGS candidates with abs grads 1..5e-3, cap 2 per step: quantile(0.8) of the
    # 10 padded values is 3.2e-3, so exactly the two largest (4e-3, 5e-3) split.
    rows = [(LARGE, 0.5, 0.0, a * 1e-3, 30, 1) for a in (1, 2, 3, 4, 5)] + [(SMALL, 0.5, 0.0, 0.0, 0, 0)] * 5
    store = build_store(rows)
    before = store.get_params()
    cfg = DensifyConfig(max_abs_split_points=2)
    result = densify_and_prune(store, cfg, EXTENT, np.random.default_rng(0), iteration=600)
    assert (result["split"], result["abs_split"], store.count) == (2, 2, 12)
    parents = [3, 4, 3, 4]
    np.testing.assert_array_equal(store.get_params()["sh"][8:], before["sh"][parents])


def test_total_cap_limits_the_split_by_quantile():
    # 3 split candidates (grads 3, 4, 5e-4) but room for 1 more Gaussian: only the largest splits.
    rows = [(LARGE, 0.5, g, 0.0, 5, 1) for g in (3e-4, 4e-4, 5e-4)] + [(SMALL, 0.5, 0.0, 0.0, 0, 0)] * 7
    store = build_store(rows)
    result = densify_and_prune(store, DensifyConfig(max_gaussians=11), EXTENT, np.random.default_rng(0), 600)
    assert (result["split"], result["abs_split"], store.count) == (1, 0, 11)


def test_total_cap_limits_the_clones_to_the_largest_gradients():
    # 5 clone candidates (grads 3..7e-4) but room for 2 more Gaussians: the two largest are cloned,
    # none is split, and the store ends at the budget
    grads = (5e-4, 3e-4, 7e-4, 4e-4, 6e-4)
    rows = [(SMALL, 0.5, g, 0.0, 5, 1) for g in grads] + [(SMALL, 0.5, 0.0, 0.0, 0, 0)] * 5
    store = build_store(rows)
    before = store.get_params()
    result = densify_and_prune(store, DensifyConfig(max_gaussians=12), EXTENT, np.random.default_rng(0), 600)
    assert (result["cloned"], result["split"], store.count) == (2, 0, 12)
    np.testing.assert_array_equal(store.get_params()["sh"][10:], before["sh"][[2, 4]])  # 7e-4 and 6e-4


def test_size_pruning_when_enabled():
    rows = [(LARGE, 0.5, 0.0, 0.0, 25, 1),  # screen radius above 20 px
            (np.log(0.2), 0.5, 0.0, 0.0, 5, 1),  # world size above 0.1 * extent
            (LARGE, 0.5, 0.0, 0.0, 5, 1)]
    cfg = DensifyConfig(size_prune=True)
    store = build_store(rows)
    assert densify_and_prune(store, cfg, EXTENT, np.random.default_rng(0), iteration=3001)["pruned"] == 2
    store = build_store(rows)  # before size_prune_from_iter only opacity prunes
    assert densify_and_prune(store, cfg, EXTENT, np.random.default_rng(0), iteration=3000)["pruned"] == 0
    store = build_store(rows)
    assert densify_and_prune(store, CFG, EXTENT, np.random.default_rng(0), iteration=3001)["pruned"] == 0


def test_accumulate_stats_against_numpy():
    rng = np.random.default_rng(2)
    n, capacity = 6, 8
    store = shared_store()
    store.set_params(mean=np.zeros((n, 3)), quat=np.tile([1.0, 0, 0, 0], (n, 1)), log_scale=np.zeros((n, 3)),
                     opacity=np.zeros(n), sh=np.zeros((n, 4, 3)))
    projected = ProjectedBuffers(capacity=capacity, slots=2)
    width, height = 40, 30
    expected = {"grad": np.zeros(n), "abs": np.zeros(n), "count": np.zeros(n), "radius": np.zeros(n)}
    for radius_row in ([3, 0, 7, 1, 0, 2], [5, 4, 0, 1, 0, 9]):
        grad = rng.normal(size=(2, capacity, 2))
        absgrad = np.abs(rng.normal(size=(2, capacity, 2)))
        radius = np.zeros((2, capacity), dtype=np.int32)
        radius[1, :n] = radius_row
        radius[0] = 8  # slot 0 is not the one accumulated
        projected.mean2d.grad.from_numpy(grad)
        projected.absgrad2d.from_numpy(absgrad)
        projected.radius.from_numpy(radius)
        accumulate_stats(store, projected, slot=1, width=width, height=height)
        visible = np.array(radius_row) > 0
        scale = np.array([width / 2, height / 2])
        expected["grad"] += visible * np.linalg.norm(grad[1, :n] * scale, axis=1)
        expected["abs"] += visible * np.linalg.norm(absgrad[1, :n] * scale, axis=1)
        expected["count"] += visible
        expected["radius"] = np.maximum(expected["radius"], radius_row)
    stats = store.snapshot()
    np.testing.assert_allclose(stats[("stat", "grad2d_accum")], expected["grad"], rtol=1e-13)
    np.testing.assert_allclose(stats[("stat", "absgrad2d_accum")], expected["abs"], rtol=1e-13)
    np.testing.assert_array_equal(stats[("stat", "grad2d_count")], expected["count"])
    np.testing.assert_array_equal(stats[("stat", "max_radius2d")], expected["radius"])


def test_opacity_decay_is_exact():
    n = 5
    store = shared_store()
    logits = np.array([-60.0, -1.0, 0.0, 2.0, 60.0])  # e^60 overflows float32: the kernel avoids it
    store.set_params(mean=np.zeros((n, 3)), quat=np.tile([1.0, 0, 0, 0], (n, 1)), log_scale=np.zeros((n, 3)),
                     opacity=logits, sh=np.zeros((n, 4, 3)))
    for _ in range(3):
        decay_opacity(store, 0.995)
    expected = 1 / (1 + np.exp(-logits)) * 0.995**3
    got_logits = store.get_params()["opacity"]
    np.testing.assert_allclose(1 / (1 + np.exp(-got_logits)), expected, rtol=1e-13)
    np.testing.assert_allclose(got_logits, np.log(expected / (1 - expected)), rtol=1e-12)
    with pytest.raises(ValueError, match="decay factor"):
        decay_opacity(store, 1.5)


def test_schedule_predicates():
    assert [densify_due(it, CFG) for it in (100, 500, 600, 650, 9900, 10000)] == [False, False, True, False, True,
                                                                                 False]
    assert stats_due(9999, CFG) and not stats_due(10000, CFG)
    assert [decay_due(it, CFG) for it in (500, 501)] == [False, True]
    assert not decay_due(5000, DensifyConfig(opacity_decay=False))


def test_init_from_points_matches_brute_force_neighbours():
    rng = np.random.default_rng(4)
    grid = np.stack(np.meshgrid(*[np.arange(3) * 0.1] * 3, indexing="ij"), -1).reshape(-1, 3)
    points = np.concatenate([grid, grid[:1]])  # one duplicate point: distance clamped, not log(0)
    points = points + rng.normal(size=points.shape) * 1e-3 * (np.arange(len(points)) < len(grid))[:, None]
    colors = rng.uniform(size=points.shape)
    store = shared_store()
    init_from_points(store, points, colors, PointInitConfig())
    params = store.get_params()
    d2 = ((points[:, None] - points[None]) ** 2).sum(-1)
    np.fill_diagonal(d2, np.inf)
    mean3 = np.maximum(np.sort(d2, axis=1)[:, :3].mean(axis=1), 1e-7)
    np.testing.assert_allclose(params["log_scale"], np.repeat(0.5 * np.log(mean3)[:, None], 3, 1), rtol=1e-12)
    assert 0.09 < np.exp(params["log_scale"][13, 0]) < 0.11  # an interior grid point: spacing 0.1
    np.testing.assert_allclose(SH_C0 * params["sh"][:, 0] + 0.5, colors, rtol=1e-12)
    assert np.all(params["sh"][:, 1:] == 0)
    np.testing.assert_allclose(1 / (1 + np.exp(-params["opacity"])), 0.1, rtol=1e-12)
    np.testing.assert_array_equal(params["quat"], np.tile([1.0, 0, 0, 0], (len(points), 1)))
    np.testing.assert_array_equal(params["mean"], points)
    assert store.count == len(points)


def test_init_from_points_rejects_bad_input():
    store = shared_store()
    with pytest.raises(ValueError, match="points have shape"):
        init_from_points(store, np.zeros((5, 2)), np.zeros((5, 2)), PointInitConfig())
    with pytest.raises(ValueError, match="need more than 3"):
        init_from_points(store, np.zeros((3, 3)), np.zeros((3, 3)), PointInitConfig())
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        init_from_points(store, np.random.rand(6, 3), np.full((6, 3), 255.0), PointInitConfig())


def test_opacity_decay_ends_at_its_until_iteration():
    cfg = DensifyConfig(opacity_decay_until_iter=1000)
    assert [decay_due(it, cfg) for it in (501, 1000, 1001)] == [True, True, False]


def test_unseen_gaussians_are_the_ones_no_camera_sees():
    """A Gaussian is unseen when for every camera its centre is behind the near plane or its
    3-sigma disc projects wholly outside the image (brute force per camera below)."""
    from dpgs_ti.camera import Camera
    from dpgs_ti.densify import unseen_by_every_view

    cams = [Camera.look_at(eye, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 100.0, 100.0, 32.0, 24.0, 64, 48, near=0.1)
            for eye in ([0.0, -3.0, 0.5], [3.0, 0.0, 0.5])]
    rng = np.random.default_rng(2)
    mean = rng.uniform(-6, 6, (4000, 3))
    scale = np.exp(rng.uniform(np.log(1e-3), np.log(0.5), 4000))
    unseen = unseen_by_every_view(mean, scale, cams)
    seen = np.zeros(4000, bool)
    for cam in cams:
        for i in range(4000):
            X = cam.R @ mean[i] + cam.t
            if X[2] <= cam.near:
                continue
            u, v = 100.0 * X[0] / X[2] + 32.0, 100.0 * X[1] / X[2] + 24.0
            r = 3.0 * scale[i] * 100.0 / X[2]
            seen[i] |= (-r < u < 64 + r) and (-r < v < 48 + r)
    np.testing.assert_array_equal(unseen, ~seen)
    assert 100 < seen.sum() < 3900
    assert not unseen[np.linalg.norm(mean, axis=1) < 0.3].any()  # the scene centre is seen


def test_prune_unseen_removes_only_unseen_gaussians():
    from dpgs_ti.camera import Camera

    cam = Camera.look_at([0.0, -3.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 100.0, 100.0, 32.0, 24.0, 64, 48)
    store = build_store([(SMALL, 0.5, 0.0, 0.0, 0, 0)] * 4)
    params = store.get_params()
    params["mean"][:] = [[0, 0, 0], [0.1, 0, 0.1], [0, -10, 0], [40, 0, 0]]  # seen, seen, behind, aside
    store.set_params(**params)
    cfg = DensifyConfig(prune_unseen=True)
    with pytest.raises(ValueError, match="cameras"):
        densify_and_prune(store, cfg, EXTENT, np.random.default_rng(0), 600)
    result = densify_and_prune(store, cfg, EXTENT, np.random.default_rng(0), 600, [cam])
    assert (result["pruned"], store.count) == (2, 2)
    np.testing.assert_allclose(store.get_params()["mean"], [[0, 0, 0], [0.1, 0, 0.1]], atol=1e-6)


def test_prune_unseen_keeps_all_of_a_360_degree_scene():
    """statue_360: every surface point of the scene (statue, plinth, the whole 2.6 m ground) is
    seen by some camera of the two rings, so none of it would be pruned; a point high above the
    rings, which no camera looks at, would be."""
    from dpgs_ti.densify import unseen_by_every_view
    from scenes.synthetic.catalogue import build_geometry
    from scenes.synthetic.rig import ring_cameras

    cams = ring_cameras(400, 300, np.random.default_rng(0))
    vertices = build_geometry("statue_360").vertices
    points = vertices[np.random.default_rng(1).choice(len(vertices), min(len(vertices), 20000), replace=False)]
    assert np.ptp(points[:, 0]) > 2.5  # the ground's corners are in the sample
    assert not unseen_by_every_view(points, np.full(len(points), 1e-3), cams).any()
    assert unseen_by_every_view(np.array([[0.0, 0.0, 12.0]]), np.array([1e-3]), cams).all()
