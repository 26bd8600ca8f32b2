"""Renderer gradients (projection autodiff + hand-written blend backward under one ti.ad.Tape)
against central finite differences in float64."""

import numpy as np
import pytest
import taichi as ti

from dpgs_ti.camera import Camera

H, W = 21, 35  # 3 x 2 tiles, the last row and column partial


@pytest.fixture(scope="module")
def cotangents():
    rng = np.random.default_rng(11)
    fields = dict(color=ti.Vector.field(3, float, shape=(H, W)), normal=ti.Vector.field(3, float, shape=(H, W)),
                  alpha=ti.field(float, shape=(H, W)), dist=ti.field(float, shape=(H, W)),
                  depth=ti.field(float, shape=(H, W)))
    for f in fields.values():
        f.from_numpy(rng.normal(size=f.shape + ((f.n,) if isinstance(f, ti.MatrixField) else ())))
    return fields


@ti.kernel
def weighted_sum(loss: ti.template(), geometry: ti.template(), w_color: ti.template(), w_alpha: ti.template(),
                 w_normal: ti.template(), w_dist: ti.template(), w_depth: ti.template(), color: ti.template(),
                 alpha: ti.template(), normal: ti.template(), dist: ti.template(), depth: ti.template()):
    for y, x in ti.ndrange(H, W):
        v = w_color[y, x].dot(color[0, y, x]) + w_alpha[y, x] * alpha[0, y, x]
        if ti.static(geometry):
            v += w_normal[y, x].dot(normal[0, y, x]) + w_dist[y, x] * dist[0, y, x] + w_depth[y, x] * depth[0, y, x]
        loss[None] += v


def make_scene(seed, n=12):
    rng = np.random.default_rng(seed)
    params = dict(mean=rng.normal(size=(n, 3)) * 0.4, quat=rng.normal(size=(n, 4)),
                  log_scale=rng.uniform(-2.0, -1.0, size=(n, 3)), opacity=rng.normal(size=n),
                  sh=rng.normal(size=(n, 16, 3)) * 0.3)
    cam = Camera.look_at([0.1, 0.2, -3], [0, 0, 0], [0, -1, 0], 50.0, 52.0, 17.3, 10.1, W, H)
    return params, cam


def beyond_the_clamped_field_of_view(seed, n=12):
    """Gaussians whose centres lie outside the projection's clamp (|x/z| > 1.3 * 17.5 / 50 or
    |y/z| > 1.3 * 10.5 / 52: the Jacobian uses the clamped ratio), wide enough to reach the image."""
    params, cam = make_scene(seed, n)
    rng = np.random.default_rng(seed + 50)
    z = rng.uniform(2.5, 3.5, n)
    side = rng.choice([-1.0, 1.0], n)
    u = np.where(np.arange(n) % 2 == 0, side * rng.uniform(0.5, 0.6, n), rng.uniform(-0.3, 0.3, n))
    v = np.where(np.arange(n) % 2 == 1, side * rng.uniform(0.3, 0.35, n), rng.uniform(-0.15, 0.15, n))
    pc = np.stack([u * z, v * z, z], axis=1)
    params["mean"] = (pc - cam.t) @ cam.R  # world = R^T (pc - t)
    params["log_scale"] = rng.uniform(-1.3, -1.0, size=(n, 3))
    return params, cam


def check_gradients(renderer, store, cotangents, seed, geometry, entries_per_kind=10, scene=make_scene):
    params, cam = scene(seed)
    store.set_params(**params)
    loss = ti.field(float, shape=(), needs_grad=True)
    f = renderer.frames
    c = cotangents
    args = (c["color"], c["alpha"], c["normal"], c["dist"], c["depth"], f.color, f.alpha, f.normal, f.dist, f.depth)

    def value():
        renderer.render(store, cam, 0, background=(0.1, 0.2, 0.3), geometry=geometry)
        loss[None] = 0.0
        weighted_sum(loss, geometry, *args)
        return loss[None]

    with ti.ad.Tape(loss):
        renderer.render(store, cam, 0, background=(0.1, 0.2, 0.3), geometry=geometry)
        weighted_sum(loss, geometry, *args)
    rng = np.random.default_rng(seed + 100)
    eps = 1e-6
    for kind, fld in store.params.items():
        analytic = fld.grad.to_numpy()[: store.count]
        base = fld.to_numpy()
        flat = np.array(list(np.ndindex(analytic.shape)))
        picks = flat[rng.choice(len(flat), size=min(entries_per_kind, len(flat)), replace=False)]
        numeric, expect = [], []
        for idx in map(tuple, picks):
            for sign in (1, -1):
                moved = base.copy()
                moved[idx] += sign * eps
                fld.from_numpy(moved)
                numeric.append(value())
            expect.append(analytic[idx])
        fld.from_numpy(base)
        fd = (np.array(numeric[0::2]) - np.array(numeric[1::2])) / (2 * eps)
        err = np.linalg.norm(np.array(expect) - fd) / max(np.linalg.norm(fd), 1e-12)
        assert np.linalg.norm(fd) > 1e-6, f"{kind}: the sampled entries have no gradient; the test would be empty"
        assert err < 1e-4, f"{kind}: relative error {err:.2e}\nanalytic {np.array(expect)}\nnumeric  {fd}"


@pytest.mark.parametrize("seed", [0, 1])
def test_all_channels_gradients_match_finite_differences(renderer, store, cotangents, seed):
    check_gradients(renderer, store, cotangents, seed, geometry=True)


def test_colour_only_gradients_match_finite_differences(renderer, store, cotangents):
    check_gradients(renderer, store, cotangents, 2, geometry=False)


def test_gradients_beyond_the_clamped_field_of_view_match_finite_differences(renderer, store, cotangents):
    """The clamped branch of the projection's hand-written reverse pass (render/project.py)."""
    params, cam = beyond_the_clamped_field_of_view(3)
    pc = params["mean"] @ cam.R.T + cam.t
    ratios = np.abs(pc[:, :2] / pc[:, 2:])
    assert np.all((ratios[:, 0] > 1.3 * 0.5 * W / cam.fx) | (ratios[:, 1] > 1.3 * 0.5 * H / cam.fy))
    store.set_params(**params)
    renderer.render(store, cam, 0)
    assert renderer.frames.to_numpy(0)["alpha"].max() > 0.1  # they do reach the image
    check_gradients(renderer, store, cotangents, 3, geometry=True, scene=beyond_the_clamped_field_of_view)


def test_depth_gradient_reaches_the_plane_parameters(renderer, store, cotangents):
    """d(sum depth)/d(mean) of a flat Gaussian moves the plane along its normal."""
    from tests.test_render_forward import flat_gaussian_on_plane

    params = flat_gaussian_on_plane([0.0, 0.0, -1.0], [0.0, 0.0, 0.0], size=0.5)
    cam = Camera.look_at([0, 0, -3], [0, 0, 0], [0, -1, 0], 50.0, 50.0, 17.0, 10.0, W, H)
    store.set_params(**params)
    loss = ti.field(float, shape=(), needs_grad=True)
    ones = ti.field(float, shape=(H, W))
    ones.fill(1.0)
    zeros3 = ti.Vector.field(3, float, shape=(H, W))
    zeros = ti.field(float, shape=(H, W))
    f = renderer.frames
    with ti.ad.Tape(loss):
        renderer.render(store, cam, 0)
        weighted_sum(loss, True, zeros3, zeros, zeros3, zeros, ones, f.color, f.alpha, f.normal, f.dist, f.depth)
    g = store.mean.grad.to_numpy()[0]
    covered = (f.to_numpy(0)["alpha"] > 0).sum()
    # moving the plane away from the camera (+z) deepens every covered pixel by the same amount
    assert g[2] == pytest.approx(covered, rel=1e-6)
    assert abs(g[0]) < 1e-6 * covered and abs(g[1]) < 1e-6 * covered


@pytest.mark.parametrize("sh_active", [0, 1, 3])
def test_sh_colour_reverse_pass_matches_taichis_autodiff(renderer, store, sh_active):
    """The hand-written SH colour backward against Taichi's reverse-mode autodiff of the same
    forward kernel: every coefficient's gradient and the mean's (through the viewing direction),
    with some colour channels clamped at 0 and Gaussians behind the camera."""
    from dpgs_ti.render.project import projection_kernel

    params, cam = make_scene(7, n=40)
    params["sh"][:10, 0] -= 2.0  # rgb < 0: clamped, no gradient
    params["mean"][-5:] = np.array(cam.center) - 2.0 * np.array(cam.R[2])  # behind the camera
    store.set_params(**params)
    project = projection_kernel(renderer.cfg, store.n_sh)
    proj, n = renderer.proj, store.count
    camera = (ti.math.mat3(cam.R), ti.math.vec3(cam.t), ti.math.vec3(cam.center), cam.near, cam.far, sh_active)
    project.sh_colour(n, 0, store.mean, store.sh, proj.color, *camera)
    g_colour = np.random.default_rng(8).normal(size=proj.color.grad.shape + (3,))

    def reverse(run):
        store.clear_gradients()
        proj.color.grad.from_numpy(g_colour)  # Taichi's reverse pass zeroes it (an overwritten output)
        run()
        return store.mean.grad.to_numpy()[:n], store.sh.grad.to_numpy()[:n]

    taichi_mean, taichi_sh = reverse(lambda: project.sh_colour.grad(n, 0, store.mean, store.sh, proj.color, *camera))
    mean, sh = reverse(lambda: project.sh_colour_backward(n, 0, store.mean, store.sh, proj.color, store.mean.grad,
                                                          store.sh.grad, *camera))
    colour = proj.color.to_numpy()[0, :n]
    assert (colour[:35] == 0).any() and (colour[:35] > 0).any()
    assert (taichi_mean[35:] == 0).all()
    # degree 0 is constant over directions; above it the visible means with an unclamped channel
    # have a gradient
    with_gradient = (np.abs(taichi_mean[:35]).max(axis=1) > 0).sum()
    assert with_gradient >= 25 if sh_active else with_gradient == 0
    used = (sh_active + 1) ** 2
    assert (taichi_sh[:, used:] == 0).all() and np.abs(taichi_sh[:35, :used]).max() > 0
    np.testing.assert_allclose(mean, taichi_mean, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(sh, taichi_sh, rtol=1e-10, atol=1e-13)
