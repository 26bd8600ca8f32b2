"""PGSR's L_geo and L_ncc (dpgs_ti.losses.pgsr_multiview) on the analytic tilted plane seen by two
cameras: values against the float64 numpy twin (tests/mvs_reference.py), gradients against central
differences of the twin with the forward pass's masks and detached weights held fixed, and a few
gradient steps on the frame buffers that bring a displaced plane back."""

import numpy as np
import pytest
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.config import ConfidenceConfig, GeometryLossConfig
from dpgs_ti.losses.pgsr_multiview import MultiViewLosses
from dpgs_ti.testing.analytic import fill_frame
import tests.mvs_reference as ref_impl
from tests.mvs_reference import HEIGHT, TILTED_PLANE, WIDTH, TwoViewScene

CFG, GEO = ConfidenceConfig(), GeometryLossConfig()


@pytest.fixture(scope="module")
def plane():
    return TwoViewScene(TILTED_PLANE)


@pytest.fixture(scope="module")
def losses():
    return MultiViewLosses(HEIGHT, WIDTH, CFG, GEO), ti.field(arch.settings().real, shape=(), needs_grad=True)


def run(plane, losses, rendering):
    """Reference slot 0 = ``rendering``; (L_geo, L_ncc, counts) from one Tape (weights 1); the
    frame's gradients are left in place."""
    mv, loss = losses
    fill_frame(plane.frame, 0, rendering)
    with ti.ad.Tape(loss):
        counts = mv.prepare(plane.frame, plane.priors, plane.cams[0], 0, plane.cams[1], 1, src_slot=1)
        mv.add_geo(loss)
        geo = loss[None]
        mv.add_ncc(loss)
    return geo, loss[None] - geo, counts


def twin(plane, rendering, masks=None):
    src = plane.renders[1]
    return ref_impl.pgsr_multiview(rendering["depth"], rendering["normal"], rendering["dist"], plane.renders[0]["grey"],
                                   src["depth"], src["grey"], plane.cams[0], plane.cams[1], CFG, GEO, masks)


def displaced(plane, depth_scale=1.0, dist_scale=1.0, noise=0.0, seed=0):
    """The exact reference rendering with depth and plane distance scaled, plus relative noise on
    depth and plane (normal and distance) when ``noise`` > 0."""
    r = dict(plane.renders[0])
    rng = np.random.default_rng(seed)
    on = r["alpha"][..., None] > 0
    r["depth"] = r["depth"] * depth_scale * (1.0 + noise * rng.standard_normal(r["depth"].shape))
    r["dist"] = r["dist"] * dist_scale * (1.0 + noise * rng.standard_normal(r["dist"].shape))
    r["normal"] = r["normal"] + 5.0 * noise * rng.standard_normal(r["normal"].shape) * on
    return r


@pytest.fixture(scope="module")
def noisy(plane, losses):
    """A reference rendering with ~0.1-1 px reprojection noise and a wobbling plane: the kernel's
    outputs (values, counts, gradients) and the twin's, computed once."""
    r = displaced(plane, noise=0.01)
    geo, ncc, counts = run(plane, losses, r)
    f, mv = plane.frame, losses[0]
    grads = {k: getattr(f, k).grad.to_numpy()[0] for k in ("depth", "normal", "dist")}
    stored = {"error": mv.error.to_numpy(), "ncc_valid": mv.ncc_valid.to_numpy() != 0}
    return r, geo, ncc, counts, grads, stored, twin(plane, r)


def test_values_and_masks_match_the_twin(noisy):
    r, geo, ncc, counts, _, stored, (t_geo, t_ncc, masks) = noisy
    assert geo == pytest.approx(t_geo, rel=1e-10) and ncc == pytest.approx(t_ncc, rel=1e-10)
    assert counts == {"geo": masks["geo_valid"].sum(), "ncc": masks["ncc_valid"].sum()}
    valid = stored["error"] >= 0
    np.testing.assert_array_equal(valid, masks["geo_valid"])
    np.testing.assert_allclose(np.exp(-stored["error"][valid]), masks["weight"][valid], rtol=1e-12)
    np.testing.assert_array_equal(stored["ncc_valid"], masks["ncc_valid"])
    # every case is covered: pixels over the 1 px threshold, and NCC costs over 0.9
    on = r["alpha"] > 0
    assert 0.02 < 1 - masks["geo_valid"][on].mean() < 0.5
    assert 0.02 < (masks["geo_valid"] & ~masks["ncc_valid"])[on].mean() < 0.5
    assert 0.05 < geo < 0.5 and 0.05 < ncc < 0.5


def test_gradients_match_central_differences(plane, noisy):
    r, _, _, _, grads, _, (_, _, masks) = noisy
    rng = np.random.default_rng(1)
    step = 1e-5  # the loss divides by ~2000 pixels: a smaller step drowns in round-off

    def central(name, y, x, comp, term):
        values = []
        for sign in (1.0, -1.0):
            moved = {k: v.copy() for k, v in r.items()}
            if comp is None:
                moved[name][y, x] += sign * step
            else:
                moved[name][y, x, comp] += sign * step
            values.append(twin(plane, moved, {k: v.copy() for k, v in masks.items()})[term])
        return (values[0] - values[1]) / (2 * step)

    geo_pixels = np.argwhere(masks["geo_valid"] & (masks["weight"] < 0.95))
    for y, x in geo_pixels[rng.choice(len(geo_pixels), 4, replace=False)]:
        assert grads["depth"][y, x] == pytest.approx(central("depth", y, x, None, 0), rel=1e-6, abs=1e-12)
    ncc_pixels = np.argwhere(masks["ncc_valid"])
    for y, x in ncc_pixels[rng.choice(len(ncc_pixels), 3, replace=False)]:
        for comp in range(3):
            fd = central("normal", y, x, comp, 1)
            assert grads["normal"][y, x, comp] == pytest.approx(fd, rel=1e-6, abs=1e-12), (y, x, comp)
        assert grads["dist"][y, x] == pytest.approx(central("dist", y, x, None, 1), rel=1e-6, abs=1e-12)
    # gradients only where the terms are valid: depth from L_geo, the plane from L_ncc
    assert not grads["depth"][~masks["geo_valid"]].any()
    assert not grads["normal"][~masks["ncc_valid"]].any() and not grads["dist"][~masks["ncc_valid"]].any()
    assert np.count_nonzero(grads["dist"]) == masks["ncc_valid"].sum()


def test_true_geometry_costs_almost_nothing_and_displaced_geometry_costs(plane, losses):
    geo, ncc, counts = run(plane, losses, plane.renders[0])
    assert counts["geo"] > 0.5 * HEIGHT * WIDTH and counts["ncc"] > 0.7 * counts["geo"]
    # not exactly 0: bilinear interpolation of the source depth (1/z, not z, is affine on a plane)
    # and of the source texture
    assert geo < 1e-4 and ncc < 5e-3
    geo_off, _, _ = run(plane, losses, displaced(plane, depth_scale=1.03))  # ~0.3 px of reprojection
    _, ncc_off, _ = run(plane, losses, displaced(plane, dist_scale=1.1))  # exact depth, plane 10 % too far
    assert geo_off > 1000 * geo and ncc_off > 10 * ncc


def test_gradient_steps_bring_the_plane_back(plane, losses):
    """Gradient descent on the frame buffers (steps scaled by the valid-pixel counts, which the
    means divide by): depth 3 % too far and plane 10 % too far come back to within 1 %."""
    truth = plane.renders[0]
    on = truth["alpha"] > 0
    rays = plane.cams[0].pixel_rays()

    def errors(r):
        plane_depth = -r["dist"] / np.einsum("hwk,hwk->hw", r["normal"], rays)  # the plane's depth on the ray
        return (np.median(np.abs(r["depth"][on] / truth["depth"][on] - 1)),
                np.median(np.abs(plane_depth[on] / truth["depth"][on] - 1)))

    r = displaced(plane, depth_scale=1.03, dist_scale=1.1)
    start = errors(r)
    for _ in range(10):
        _, _, counts = run(plane, losses, r)
        f = plane.frame
        r = dict(r)
        r["depth"] = r["depth"] - 0.005 * counts["geo"] * f.depth.grad.to_numpy()[0]
        r["dist"] = r["dist"] - 0.01 * counts["ncc"] * f.dist.grad.to_numpy()[0]
        r["normal"] = r["normal"] - 0.01 * counts["ncc"] * f.normal.grad.to_numpy()[0]
    end = errors(r)
    assert start[0] > 0.029 and start[1] > 0.09
    assert end[0] < 0.01 and end[1] < 0.01, (start, end)


def test_bad_calls_are_refused(plane):
    mv = MultiViewLosses(HEIGHT // 2, WIDTH // 2, CFG, GEO)
    loss = ti.field(arch.settings().real, shape=(), needs_grad=True)
    with pytest.raises(RuntimeError, match="before prepare"):
        mv.add_geo(loss)
    with pytest.raises(ValueError, match="exceeds the work fields"):
        mv.prepare(plane.frame, plane.priors, plane.cams[0], 0, plane.cams[1], 1, src_slot=1)
    with pytest.raises(ValueError, match="view 2 is not one of the 2 views"):
        MultiViewLosses(HEIGHT, WIDTH).prepare(plane.frame, plane.priors, plane.cams[0], 0, plane.cams[1], 2,
                                               src_slot=1)
