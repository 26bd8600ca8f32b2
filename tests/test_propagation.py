"""Normal-guided depth propagation and L_dp on analytic scenes, against the numpy twin in
mvs_reference.py and central finite differences."""

import dataclasses

import numpy as np
import pytest
import taichi as ti
from scipy.ndimage import binary_dilation

from dpgs_ti import arch
from dpgs_ti.config import PropagationConfig
from dpgs_ti.losses import add_depth_propagation_loss
from dpgs_ti.mvs import DepthPropagation, ViewPriors
from dpgs_ti.mvs.propagation import BLOCK
from dpgs_ti.testing.analytic import fill_frame
import tests.mvs_reference as ref_impl
from tests.mvs_reference import HEIGHT, SPHERE, TILTED_PLANE, WIDTH, TwoViewScene, grey_image

CFG = PropagationConfig()


@pytest.fixture(scope="module")
def prop():
    return DepthPropagation(HEIGHT, WIDTH, CFG)


@pytest.fixture(scope="module")
def anchors():
    """An (H, W) int32 field for the anchor masks the tests set."""
    return ti.field(ti.i32, shape=(HEIGHT, WIDTH))


@pytest.fixture(scope="module")
def plane():
    return TwoViewScene(TILTED_PLANE, n_views=1)


def sparse_anchors(step=12, phase=5):
    grid = np.zeros((HEIGHT, WIDTH), bool)
    grid[phase::step, phase::step] = True
    return grid


def test_propagation_on_a_plane_is_exact_and_grows_one_ring_per_iteration(prop, anchors, plane):
    seeds = sparse_anchors()
    anchors.from_numpy(seeds.astype(np.int32))
    exact = plane.renders[0]["depth"]
    assert (exact > 0).all()  # the plane fills the image
    for t in (0, 1, 2, 3, 10):
        out = prop.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=t).to_numpy()
        expected = binary_dilation(seeds, np.ones((3, 3), bool), iterations=t) if t else seeds
        np.testing.assert_array_equal(out["mask"], expected, err_msg=f"iteration {t}")
        relative = np.abs(out["depth"] - exact)[out["mask"]] / exact[out["mask"]]
        assert relative.max() < 1e-4, f"iteration {t}: relative error {relative.max()}"
    assert prop.n_masked[None] == expected.sum() and expected.all()  # 10 rings cover the 12 px grid


def test_passes_skip_only_blocks_no_anchor_reaches(prop, anchors, plane):
    """One anchor cluster near a block corner: after t passes, for t around and past the block
    side, the mask is the t-fold dilation and the depth exact on it and 0 elsewhere (the blocks the
    passes skip hold no leftovers of the dense run before), while most blocks are skipped."""
    exact = plane.renders[0]["depth"]
    side = BLOCK
    seeds = np.zeros((HEIGHT, WIDTH), bool)
    seeds[2 * side + 1, 3 * side - 1] = seeds[2 * side + 2, 3 * side - 2] = True
    for t in (side - 1, side, side + 1, 2 * side + 1):
        anchors.from_numpy(sparse_anchors().astype(np.int32))
        prop.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=t)  # fills every block
        anchors.from_numpy(seeds.astype(np.int32))
        out = prop.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=t).to_numpy()
        expected = binary_dilation(seeds, np.ones((3, 3), bool), iterations=t)
        np.testing.assert_array_equal(out["mask"], expected, err_msg=f"iteration {t}")
        assert (out["depth"][~expected] == 0).all()
        relative = np.abs(out["depth"] - exact)[expected] / exact[expected]
        assert relative.max() < 1e-4, f"iteration {t}: relative error {relative.max()}"
        visited = prop.active.to_numpy().astype(bool)
        reach = -(-t // side)  # blocks within ceil(t / side) of the seeds' block (2, 2)
        rows, cols = np.indices(visited.shape)
        np.testing.assert_array_equal(visited, (np.abs(rows - 2) <= reach) & (np.abs(cols - 2) <= reach))
        assert visited.mean() < 0.85


def test_kernel_matches_twin_on_a_sphere_with_noisy_depth_and_prior(prop, anchors):
    rng = np.random.default_rng(7)
    scene = TwoViewScene(SPHERE, n_views=1)
    r0 = scene.renders[0]
    noisy = r0["normal"] + 0.15 * rng.standard_normal(r0["normal"].shape) * r0["alpha"][..., None]
    noisy /= np.maximum(np.linalg.norm(noisy, axis=-1, keepdims=True), 1e-12)
    noisy *= r0["alpha"][..., None]
    priors = ViewPriors([grey_image(r0)], [noisy])
    depth = r0["depth"] * (1 + 0.02 * rng.standard_normal(r0["depth"].shape))
    fill_frame(scene.frame, 0, dict(r0, depth=depth))
    seeds = (rng.random((HEIGHT, WIDTH)) < 0.03) & (r0["alpha"] > 0)
    anchors.from_numpy(seeds.astype(np.int32))
    out = prop.run(scene.frame, anchors, priors, scene.cams[0], 0).to_numpy()
    d_twin, m_twin = ref_impl.propagate(depth, seeds, noisy, scene.cams[0], CFG.iterations, CFG)
    np.testing.assert_array_equal(out["mask"], m_twin)
    np.testing.assert_allclose(out["depth"], d_twin, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out["depth"][seeds], depth[seeds])  # anchors keep their depth
    # the rejections matter here: without them the region would differ
    loose = PropagationConfig(grazing_cos=0.0, normal_agreement_cos=-1.0)
    _, m_loose = ref_impl.propagate(depth, seeds, noisy, scene.cams[0], CFG.iterations, loose)
    assert m_loose.sum() > m_twin.sum() > 5 * seeds.sum()


def test_propagation_does_not_cross_a_crease_of_the_prior(prop, anchors, plane):
    r0 = plane.renders[0]
    prior = r0["normal"].copy()
    tilt = np.radians(40.0)
    rotation = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    prior[:, WIDTH // 2:] = prior[:, WIDTH // 2:] @ rotation.T  # the right half turns by 40 deg
    priors = ViewPriors([grey_image(r0)], [prior])
    seeds = np.zeros((HEIGHT, WIDTH), bool)
    seeds[HEIGHT // 2, WIDTH // 2 - 3] = True
    anchors.from_numpy(seeds.astype(np.int32))
    out = prop.run(plane.frame, anchors, priors, plane.cams[0], 0).to_numpy()
    assert out["mask"][:, : WIDTH // 2].sum() == 21 * 13  # the 21 x 21 square of 10 rings, cut at the crease
    assert not out["mask"][:, WIDTH // 2:].any()


def test_other_priors_or_camera_give_what_a_fresh_propagation_gives(prop, anchors, plane):
    """The factors a view's passes share are kept between runs: a run with other priors of the
    same shape, or with the same view seen by another camera, must not reuse them."""
    r0 = plane.renders[0]
    tilted = r0["normal"] @ np.array([[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]]).T
    other_priors = ViewPriors([grey_image(r0)], [tilted])
    wider = dataclasses.replace(plane.cams[0], fx=0.7 * plane.cams[0].fx)
    anchors.from_numpy(sparse_anchors(step=6, phase=2).astype(np.int32))
    for priors, cam in ((plane.priors, plane.cams[0]), (other_priors, plane.cams[0]), (other_priors, wider),
                        (plane.priors, plane.cams[0])):
        out = prop.run(plane.frame, anchors, priors, cam, 0, iterations=3).to_numpy()
        fresh = DepthPropagation(HEIGHT, WIDTH, CFG).run(plane.frame, anchors, priors, cam, 0, iterations=3).to_numpy()
        np.testing.assert_array_equal(out["mask"], fresh["mask"])
        np.testing.assert_array_equal(out["depth"], fresh["depth"])
    assert np.abs(out["depth"] - prop.run(plane.frame, anchors, other_priors, wider, 0, iterations=3)
                  .to_numpy()["depth"]).max() > 1e-3  # the three inputs propagate differently


def test_depth_propagation_loss_value_and_gradient(prop, anchors, plane):
    rng = np.random.default_rng(3)
    r0 = plane.renders[0]
    seeds = sparse_anchors(step=6, phase=2)
    anchors.from_numpy(seeds.astype(np.int32))
    prop.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=2)
    target = prop.to_numpy()
    rendered = r0["depth"] * (1 + 0.05 * rng.standard_normal(r0["depth"].shape))
    fill_frame(plane.frame, 0, dict(r0, depth=rendered))
    loss = ti.field(arch.settings().real, shape=(), needs_grad=True)
    weight = 0.5

    def evaluate():
        loss[None] = 0.0
        add_depth_propagation_loss(plane.frame, prop, loss, weight)
        return loss[None]

    try:
        expected = weight * ref_impl.depth_propagation_loss(rendered, target["depth"], target["mask"])
        assert abs(evaluate() - expected) < 1e-12 and expected > 1e-3
        loss[None] = 0.0
        with ti.ad.Tape(loss=loss):
            add_depth_propagation_loss(plane.frame, prop, loss, weight)
        grad = plane.frame.depth.grad.to_numpy()[0, :HEIGHT, :WIDTH]
        grown = np.argwhere(target["mask"] & ~seeds)[:6]
        outside = np.argwhere(~target["mask"])[:3]
        for y, x in np.concatenate([grown, outside]):
            fd = ref_impl.central_difference(evaluate, plane.frame.depth, (0, int(y), int(x)), 1e-6)
            assert abs(grad[y, x] - fd) < 1e-7, (y, x, grad[y, x], fd)
        assert np.abs(grad[target["mask"] & ~seeds]).min() > 0
        assert (grad[~target["mask"]] == 0).all()
    finally:
        fill_frame(plane.frame, 0, r0)


REAVERAGE = PropagationConfig(anchors="reaverage")


def test_anchor_variants_on_an_analytic_plane(anchors, plane):
    """Both readings of the anchors' update are exact on a plane with exact depth and prior; with
    noisy anchor depths "keep" leaves the anchors' noise in the L_dp target (their L_dp term is 0)
    while "reaverage" re-estimates them from their neighbours (the twin in mvs_reference.py), which
    averages the noise down on the plane."""
    prop_keep, prop_re = DepthPropagation(HEIGHT, WIDTH, CFG), DepthPropagation(HEIGHT, WIDTH, REAVERAGE)
    exact = plane.renders[0]["depth"]
    seeds = np.zeros((HEIGHT, WIDTH), bool)
    seeds[20:40, 20:44] = True  # a dense confident block: every anchor has anchor neighbours
    anchors.from_numpy(seeds.astype(np.int32))
    for prop in (prop_keep, prop_re):
        out = prop.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=4).to_numpy()
        assert np.abs(out["depth"] - exact)[out["mask"]].max() / exact.max() < 1e-4
        np.testing.assert_array_equal(out["mask"], binary_dilation(seeds, np.ones((3, 3), bool), iterations=4))
    rng = np.random.default_rng(12)
    noisy = exact * (1 + 0.01 * rng.standard_normal(exact.shape))
    r0 = plane.renders[0]
    fill_frame(plane.frame, 0, dict(r0, depth=noisy))
    try:
        keep = prop_keep.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=4).to_numpy()
        re = prop_re.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=4).to_numpy()
    finally:
        fill_frame(plane.frame, 0, r0)
    np.testing.assert_array_equal(keep["depth"][seeds], noisy[seeds])
    d_twin, m_twin = ref_impl.propagate(noisy, seeds, r0["normal"], plane.cams[0], 4, REAVERAGE)
    np.testing.assert_array_equal(re["mask"], m_twin)
    np.testing.assert_allclose(re["depth"], d_twin, rtol=1e-9, atol=1e-12)
    inner = binary_dilation(~seeds, np.ones((3, 3), bool), iterations=5)  # away from the block's edge
    inner = seeds & ~inner
    err_keep = np.abs(keep["depth"] - exact)[inner].std()
    err_re = np.abs(re["depth"] - exact)[inner].std()
    assert inner.sum() > 50 and err_re < 0.5 * err_keep


def test_depth_propagation_loss_alpha_mask(prop, anchors, plane):
    """With min_alpha, L_dp averages over the masked pixels whose alpha exceeds it (twin), and the
    faint ones get no gradient."""
    rng = np.random.default_rng(8)
    r0 = plane.renders[0]
    seeds = sparse_anchors(step=6, phase=2)
    anchors.from_numpy(seeds.astype(np.int32))
    target = prop.run(plane.frame, anchors, plane.priors, plane.cams[0], 0, iterations=2).to_numpy()
    rendered = r0["depth"] * (1 + 0.05 * rng.standard_normal(r0["depth"].shape))
    alpha = rng.uniform(0.0, 1.0, r0["depth"].shape)
    fill_frame(plane.frame, 0, dict(r0, depth=rendered, alpha=alpha))
    loss = ti.field(arch.settings().real, shape=(), needs_grad=True)
    try:
        expected = ref_impl.depth_propagation_loss(rendered, target["depth"], target["mask"], alpha, 0.5)
        unmasked = ref_impl.depth_propagation_loss(rendered, target["depth"], target["mask"])
        assert abs(expected - unmasked) > 1e-4 * unmasked
        loss[None] = 0.0
        with ti.ad.Tape(loss=loss):
            add_depth_propagation_loss(plane.frame, prop, loss, 1.0, min_alpha=0.5)
        assert abs(loss[None] - expected) < 1e-12
        grad = plane.frame.depth.grad.to_numpy()[0, :HEIGHT, :WIDTH]
        assert (grad[alpha <= 0.5] == 0).all()
        assert (np.abs(grad[target["mask"] & (alpha > 0.5) & ~seeds]) > 0).mean() > 0.9
    finally:
        fill_frame(plane.frame, 0, r0)
