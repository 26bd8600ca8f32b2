"""Abnormal depth edges, the L_ds pairs, L_ds and L_normal on analytic scenes, against the numpy
twins in mvs_reference.py and central finite differences."""

import numpy as np
import pytest
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.config import EdgeConfig, GeometryLossConfig
from dpgs_ti.losses import NormalPriorLoss, add_edge_smoothing_loss
from dpgs_ti.mvs import AbnormalEdges, ViewPriors
from dpgs_ti.testing.analytic import fill_frame
import tests.mvs_reference as ref_impl
from tests.mvs_reference import HEIGHT, SPHERE, TILTED_PLANE, WIDTH, TwoViewScene, grey_image

CFG = EdgeConfig(sample_count=256)
WIDE = EdgeConfig(sample_count=256, partner_radius=6)
STEP_COLUMN = WIDTH // 2


@pytest.fixture(scope="module")
def plane():
    return TwoViewScene(TILTED_PLANE, n_views=1)


@pytest.fixture(scope="module")
def loss():
    return ti.field(arch.settings().real, shape=(), needs_grad=True)


def stepped(rendering, factor=1.05):
    """The rendering with the depth (and plane distance) of the columns >= STEP_COLUMN pushed back
    by ``factor``: a fake depth step that the normals do not show."""
    out = dict(rendering)
    scale = np.ones_like(rendering["depth"])
    scale[:, STEP_COLUMN:] = factor
    out["depth"], out["dist"] = rendering["depth"] * scale, rendering["dist"] * scale
    return out


def l_ds(frame, edges, priors, camera, loss, weight=1.0):
    loss[None] = 0.0
    add_edge_smoothing_loss(frame, edges, priors, camera, 0, loss, weight)
    return loss[None]


def test_a_plane_has_no_abnormal_edge_and_zero_smoothing_loss(plane, loss):
    edges = AbnormalEdges(plane.priors, CFG).detect(plane.frame, plane.cams[0], 0)
    assert edges.n_edges[None] == 0
    # every pixel made an edge: pairs all over the plane, and still L_ds = 0
    everywhere = AbnormalEdges(plane.priors, EdgeConfig(depth_relative_step=0.0, sample_count=256))
    everywhere.detect(plane.frame, plane.cams[0], 0).sample_pairs(plane.frame, np.random.default_rng(0))
    assert everywhere.n_edges[None] > 0.9 * HEIGHT * WIDTH and everywhere.n_valid[None] > 200
    assert l_ds(plane.frame, everywhere, plane.priors, plane.cams[0], loss) < 1e-12


def test_a_depth_step_without_a_normal_edge_is_abnormal_and_penalised(plane, loss):
    r = stepped(plane.renders[0])
    fill_frame(plane.frame, 0, r)
    try:
        edges = AbnormalEdges(plane.priors, CFG).detect(plane.frame, plane.cams[0], 0)
        out = edges.sample_pairs(plane.frame, np.random.default_rng(1)).to_numpy()
        expected = np.zeros((HEIGHT, WIDTH), bool)
        expected[:, STEP_COLUMN - 1: STEP_COLUMN + 1] = True
        np.testing.assert_array_equal(out["abnormal"], expected)
        value = l_ds(plane.frame, edges, plane.priors, plane.cams[0], loss)
        twin = ref_impl.edge_smoothing_loss(r["depth"], plane.renders[0]["normal"], plane.cams[0], out["pair_i"],
                                            out["pair_j"], out["pair_valid"])
        assert value > 1e-3 and abs(value - twin) < 1e-12
    finally:
        fill_frame(plane.frame, 0, plane.renders[0])


def test_a_depth_step_on_a_crease_of_the_prior_is_not_abnormal(plane):
    r0 = plane.renders[0]
    prior = r0["normal"].copy()
    tilt = np.radians(30.0)
    rotation = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    prior[:, STEP_COLUMN:] = prior[:, STEP_COLUMN:] @ rotation.T
    priors = ViewPriors([grey_image(r0)], [prior])
    fill_frame(plane.frame, 0, stepped(r0))
    try:
        edges = AbnormalEdges(priors, CFG).detect(plane.frame, plane.cams[0], 0)
        out = edges.to_numpy()
        assert out["depth_edge"].sum() == 2 * HEIGHT and edges.n_edges[None] == 0
        normal_edge = edges.normal_edge.to_numpy()[0]
        assert normal_edge[:, STEP_COLUMN - 3: STEP_COLUMN + 3].all()  # 1 px either side, dilated by 2
        assert not normal_edge[:, : STEP_COLUMN - 3].any() and not normal_edge[:, STEP_COLUMN + 3:].any()
    finally:
        fill_frame(plane.frame, 0, r0)


@pytest.fixture(scope="module")
def rough_sphere():
    """A sphere with depth noise (many depth edges) and a noisy prior (some normal edges)."""
    rng = np.random.default_rng(11)
    scene = TwoViewScene(SPHERE, n_views=1)
    r0 = scene.renders[0]
    prior = r0["normal"] + 0.02 * rng.standard_normal(r0["normal"].shape)
    prior /= np.linalg.norm(prior, axis=-1, keepdims=True)
    prior *= r0["alpha"][..., None]
    priors = ViewPriors([grey_image(r0)], [prior])
    depth = r0["depth"] * (1 + 0.01 * rng.standard_normal(r0["depth"].shape))
    fill_frame(scene.frame, 0, dict(r0, depth=depth))
    return scene, priors, prior, depth


def test_kernels_match_twins_on_a_rough_sphere(rough_sphere, loss):
    # partners up to 6 px away: some fall off the sphere (invalid pairs)
    scene, priors, prior, depth = rough_sphere
    r0 = scene.renders[0]
    edges = AbnormalEdges(priors, WIDE).detect(scene.frame, scene.cams[0], 0)
    out = edges.sample_pairs(scene.frame, np.random.default_rng(5)).to_numpy()
    normal_edge = ref_impl.normal_edges(prior, WIDE)
    depth_edge, abnormal = ref_impl.abnormal_edges(depth, r0["alpha"], normal_edge, WIDE)
    np.testing.assert_array_equal(edges.normal_edge.to_numpy()[0], normal_edge)
    np.testing.assert_array_equal(out["depth_edge"], depth_edge)
    np.testing.assert_array_equal(out["abnormal"], abnormal)
    assert abnormal.sum() > WIDE.sample_count and (depth_edge & normal_edge).sum() > 0 and normal_edge.mean() < 0.9
    pi, pj, valid = ref_impl.sample_pairs(abnormal, depth, r0["alpha"], np.random.default_rng(5), WIDE)
    np.testing.assert_array_equal(out["pair_i"], pi)
    np.testing.assert_array_equal(out["pair_j"], pj)
    np.testing.assert_array_equal(out["pair_valid"], valid)
    assert len(np.unique(pi, axis=0)) == WIDE.sample_count and not valid.all() and valid.sum() > 100
    offsets = np.abs(out["pair_j"] - out["pair_i"])[out["pair_valid"]]
    assert offsets.max() <= WIDE.partner_radius and (offsets.max(axis=1) > 0).all()
    twin = ref_impl.edge_smoothing_loss(depth, prior, scene.cams[0], pi, pj, valid)
    assert abs(l_ds(scene.frame, edges, priors, scene.cams[0], loss) - twin) < 1e-12


def test_edge_smoothing_gradient_matches_finite_differences(rough_sphere, loss):
    scene, priors, _, _ = rough_sphere
    edges = AbnormalEdges(priors, CFG).detect(scene.frame, scene.cams[0], 0)
    out = edges.sample_pairs(scene.frame, np.random.default_rng(2)).to_numpy()
    weight = 0.03
    loss[None] = 0.0
    with ti.ad.Tape(loss=loss):
        add_edge_smoothing_loss(scene.frame, edges, priors, scene.cams[0], 0, loss, weight)
    grad = scene.frame.depth.grad.to_numpy()[0]
    used = np.concatenate([out["pair_i"][out["pair_valid"]], out["pair_j"][out["pair_valid"]]])
    for x, y in used[::max(len(used) // 8, 1)][:8]:
        fd = ref_impl.central_difference(lambda: l_ds(scene.frame, edges, priors, scene.cams[0], loss, weight),
                                         scene.frame.depth, (0, int(y), int(x)), 1e-6)
        assert abs(grad[y, x] - fd) < 1e-8, (x, y, grad[y, x], fd)
        assert fd != 0
    unused = np.ones(grad.shape, bool)
    unused[used[:, 1], used[:, 0]] = False
    assert (grad[unused] == 0).all()


def test_normal_prior_loss_value_and_gradient(rough_sphere, loss):
    scene, priors, prior, _ = rough_sphere
    r0 = scene.renders[0]
    rng = np.random.default_rng(9)
    alpha = r0["alpha"] * rng.uniform(0.3, 1.0, r0["alpha"].shape)  # some pixels below min_alpha
    rendered = (r0["normal"] + 0.1 * rng.standard_normal(r0["normal"].shape)) * alpha[..., None]
    fill_frame(scene.frame, 0, dict(r0, normal=rendered, alpha=alpha))
    cfg = GeometryLossConfig()
    l_normal = NormalPriorLoss(cfg.normal_min_alpha)

    def evaluate():
        loss[None] = 0.0
        l_normal.add(scene.frame, priors, scene.cams[0], 0, loss, cfg.lambda_normal)
        return loss[None]

    try:
        twin = cfg.lambda_normal * ref_impl.normal_prior_loss(rendered, alpha, prior, cfg.normal_min_alpha)
        assert twin > 1e-3 and abs(evaluate() - twin) < 1e-12
        loss[None] = 0.0
        with ti.ad.Tape(loss=loss):
            l_normal.add(scene.frame, priors, scene.cams[0], 0, loss, cfg.lambda_normal)
        grad = scene.frame.normal.grad.to_numpy()[0]
        supported = np.argwhere(alpha > cfg.normal_min_alpha)
        for k, (y, x) in enumerate(supported[:: len(supported) // 6][:6]):
            fd = ref_impl.central_difference(evaluate, scene.frame.normal, (0, int(y), int(x), k % 3), 1e-6)
            assert abs(grad[y, x, k % 3] - fd) < 1e-8, (y, x, grad[y, x], fd)
        assert (grad[alpha <= cfg.normal_min_alpha] == 0).all()
    finally:
        fill_frame(scene.frame, 0, dict(r0, depth=rough_sphere[3]))


def test_normal_prior_loss_skips_pixels_without_a_prior(rough_sphere, loss):
    """A pixel whose prior is the zero vector ("no prior", e.g. zero prior confidence) carries no
    L_normal: neither in the sum nor in the normaliser, and it receives no gradient."""
    scene, _, prior, _ = rough_sphere
    r0 = scene.renders[0]
    rng = np.random.default_rng(5)
    rendered = (r0["normal"] + 0.1 * rng.standard_normal(r0["normal"].shape)) * r0["alpha"][..., None]
    fill_frame(scene.frame, 0, dict(r0, normal=rendered))
    holed = prior.copy()
    hole = np.zeros(prior.shape[:2], bool)
    hole[:, : WIDTH // 2] = True  # half the sphere has no prior
    holed[hole] = 0.0
    priors = ViewPriors([grey_image(r0)], [holed])
    cfg = GeometryLossConfig()
    l_normal = NormalPriorLoss(cfg.normal_min_alpha)
    try:
        supported = r0["alpha"] > cfg.normal_min_alpha
        assert (hole & supported).sum() > 100 and (~hole & supported).sum() > 100
        # float64 twin restricted by hand to the pixels that have a prior
        length = np.linalg.norm(rendered, axis=-1)
        keep = supported & ~hole & (length > 1e-10)
        twin = np.abs(rendered[keep] / length[keep, None] - holed[keep]).sum() / (3 * keep.sum())
        # counting the hole (penalising |N/|N| - 0| = 1-norm of a unit vector) would give a larger value
        unmasked = keep | (supported & hole & (length > 1e-10))
        wrong = np.abs(rendered[unmasked] / length[unmasked, None] - holed[unmasked]).sum() / (3 * unmasked.sum())
        assert wrong > twin + 0.05
        loss[None] = 0.0
        with ti.ad.Tape(loss=loss):
            l_normal.add(scene.frame, priors, scene.cams[0], 0, loss, 1.0)
        assert abs(loss[None] - twin) < 1e-12
        grad = scene.frame.normal.grad.to_numpy()[0]
        assert (grad[hole] == 0).all()
        assert np.abs(grad[keep]).sum(axis=-1).min() > 0
    finally:
        fill_frame(scene.frame, 0, dict(r0, depth=rough_sphere[3]))
