"""Tile lists: the culling rules (the exact tile test, the bounding box) against brute-force pixel
tests, and the device depth sort against the host one. The images themselves are checked against the float64
reference in test_render_forward.py / test_render_rows.py with the default binning."""

import contextlib
import math

import numpy as np
import pytest
import taichi as ti

from dpgs_ti.config import RasterConfig
from dpgs_ti.render.binning import SCATTER_CHUNKS, binning_kernels, box_reached
from dpgs_ti.testing.reference_render import project_ref
from tests.test_render_forward import CHANNELS, odd_camera, random_gaussians, render
from tests.test_render_rows import grazing_flat_gaussians, parameter_gradients


@ti.kernel
def box_reached_batch(mean: ti.types.ndarray(), conic: ti.types.ndarray(), floor: ti.types.ndarray(),
                      box: ti.types.ndarray(), out: ti.types.ndarray()):
    for i in range(out.shape[0]):
        m = ti.Vector([mean[i, 0], mean[i, 1]])
        c = ti.Vector([conic[i, 0], conic[i, 1], conic[i, 2]])
        out[i] = ti.select(box_reached(m, c, floor[i], box[i, 0], box[i, 1], box[i, 2], box[i, 3]), 1, 0)


def random_conics(rng, n):
    """Positive-definite conics of ellipses 0.5-20 px across at any angle."""
    angle = rng.uniform(0, np.pi, n)
    s1, s2 = rng.uniform(0.5, 20.0, n), rng.uniform(0.5, 20.0, n)
    c, s = np.cos(angle), np.sin(angle)
    # conic = R diag(1/s1^2, 1/s2^2) R^T
    a = c * c / s1**2 + s * s / s2**2
    b = c * s * (1 / s1**2 - 1 / s2**2)
    cc = s * s / s1**2 + c * c / s2**2
    return np.stack([a, b, cc], 1)


def test_box_test_is_the_minimum_over_the_box():
    """Against a dense grid of the box (1/64 px): the test says 'reached' whenever a grid point is
    inside the ellipse, and never when the box's true minimum stays above it by more than the grid
    can hide (the grid's own error bound)."""
    rng = np.random.default_rng(0)
    n = 400
    mean = rng.uniform(-40, 56, (n, 2))
    conic = random_conics(rng, n)
    floor = -rng.uniform(0.1, 6.0, n)
    box = np.stack([np.zeros(n), np.full(n, 15.0), np.zeros(n), np.full(n, 15.0)], 1)
    out = np.zeros(n, np.int32)
    box_reached_batch(mean, conic, floor, box, out)
    g = np.linspace(0.0, 15.0, 15 * 64 + 1)
    gx, gy = np.meshgrid(g, g)
    reached_grid = np.zeros(n, bool)
    margin = np.zeros(n)
    for i in range(n):
        u, v = gx - mean[i, 0], gy - mean[i, 1]
        a, b, c = conic[i]
        q = a * u * u + 2 * b * u * v + c * v * v
        reached_grid[i] = (-0.5 * q).max() >= floor[i]
        # between grid points the power can rise by at most |grad| h / 2 + curvature h^2 / 8
        h = g[1] - g[0]
        grad = np.hypot(a * u + b * v, b * u + c * v).max()
        margin[i] = grad * h / 2 + max(a, c) * h * h / 8
        if not reached_grid[i]:
            assert (out[i] == 0) or (-0.5 * q).max() >= floor[i] - margin[i], i
    assert np.all(out[reached_grid] == 1)
    assert 50 < reached_grid.sum() < n - 50  # both outcomes exercised


def listed_tiles(renderer, slot=0):
    """{tile: [ids front to back]} of the slot's last render."""
    ranges = renderer.tiles.ranges.to_numpy()[slot]
    ids = renderer.tiles.ids.to_numpy()[slot]
    return {t: list(ids[r0:r1]) for t, (r0, r1) in enumerate(ranges) if r1 > r0}


@contextlib.contextmanager
def binning(renderer, tile_cull=None, sort=None):
    """Switch the session renderer's binning kernels or sort path for the block."""
    before = (renderer._count, renderer._scatter, renderer._emit_keys, renderer.sort)
    if tile_cull is not None:
        cfg = renderer.cfg
        renderer._count, renderer._scatter, renderer._emit_keys = binning_kernels(
            cfg.tile_size, tile_cull, math.log(cfg.alpha_min))
    if sort is not None:
        renderer.sort = sort
    try:
        yield
    finally:
        renderer._count, renderer._scatter, renderer._emit_keys, renderer.sort = before


def pixel_reached_tiles(params, cam, cfg):
    """Brute force: (gaussian, tile) pairs where some pixel centre of a 3-sigma-rectangle tile has
    o G >= 1/255 (the pairs a blend can ever use), in float64."""
    g = project_ref(params, cam, cfg)
    t = cfg.tile_size
    tiles_x = (cam.width + t - 1) // t
    py, px = np.mgrid[: cam.height, : cam.width].astype(np.float64)
    pairs = set()
    for i in np.flatnonzero(g["visible"]):
        dx, dy = g["mean2d"][i, 0] - px, g["mean2d"][i, 1] - py
        a, b, c = g["conic"][i]
        power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
        ok = g["opacity"][i] * np.exp(np.minimum(power, 0)) >= cfg.alpha_min
        x0, y0, x1, y1 = g["rect"][i]
        for ty in range(y0, y1 + 1):
            for tx in range(x0, x1 + 1):
                if ok[ty * t: (ty + 1) * t, tx * t: (tx + 1) * t].any():
                    pairs.add((i, ty * tiles_x + tx))
    return pairs


def pairs_of(lists):
    return {(g, t) for t, ids in lists.items() for g in ids}


@pytest.mark.parametrize("scene", ["random", "grazing"])
def test_culled_lists_hold_every_reached_tile_and_change_no_image(renderer, store, scene):
    """snug (the exact tile test) within box (the ellipse's bounding box) within rect (3 sigma),
    each holding every tile a pixel test reaches, in the rect list's depth order, and the same
    images from all three."""
    rng = np.random.default_rng(31)
    params = random_gaussians(rng, 60) if scene == "random" else grazing_flat_gaussians(rng, 60)
    params["opacity"][:10] = -6.5  # nearly transparent: their ellipse is far inside 3 sigma
    cam = odd_camera(width=61, height=45)
    lists, images = {}, {}
    for cull in ("rect", "box", "snug"):
        with binning(renderer, tile_cull=cull):
            images[cull] = render(renderer, store, params, cam, background=(0.3, 0.1, 0.2))
            lists[cull] = listed_tiles(renderer)
    needed = pixel_reached_tiles(params, cam, renderer.cfg)
    snug, box, rect = (pairs_of(lists[cull]) for cull in ("snug", "box", "rect"))
    assert needed <= snug <= box <= rect
    assert len(snug) < len(box) < len(rect)  # each rule does cut
    for cull in ("box", "snug"):
        for t, ids in lists[cull].items():  # each list stays the rect list's depth order
            assert ids == [g for g in lists["rect"][t] if (g, t) in pairs_of(lists[cull])]
        for k in CHANNELS:
            np.testing.assert_array_equal(images[cull][k], images["rect"][k], err_msg=(cull, k))


@pytest.mark.parametrize("cull", ["box", "snug"])
def test_culled_lists_give_the_same_gradients(renderer, store, cull):
    rng = np.random.default_rng(32)
    params = grazing_flat_gaussians(rng, 40)
    store.set_params(**params)
    cam = odd_camera()
    weights = rng.normal(size=(cam.height, cam.width, 5))
    loss = ti.field(float, shape=(), needs_grad=True)
    with binning(renderer, tile_cull=cull):
        culled = parameter_gradients(renderer, store, cam, weights, loss)
    with binning(renderer, tile_cull="rect"):
        rect = parameter_gradients(renderer, store, cam, weights, loss)
    for kind in culled:
        scale = np.abs(rect[kind]).max()
        assert scale > 0, kind
        # same pairs, but per-intersection sums are added in another grouping: rounding only
        np.testing.assert_allclose(culled[kind], rect[kind], atol=1e-12 * scale, rtol=0, err_msg=kind)


def test_auto_culling_is_box_for_the_rows_blend_and_snug_for_the_pixels_blend():
    from dpgs_ti.render import Renderer
    assert Renderer(16, 16, cfg=RasterConfig(blend_variant="rows")).tile_cull == "box"
    assert Renderer(16, 16, cfg=RasterConfig(blend_variant="pixels")).tile_cull == "snug"
    assert Renderer(16, 16, cfg=RasterConfig(blend_variant="pixels", tile_cull="rect")).tile_cull == "rect"
    with pytest.raises(ValueError, match="tile_cull"):
        Renderer(16, 16, cfg=RasterConfig(tile_cull="tight"))


def test_device_sort_gives_the_host_lists(renderer, store):
    """The bitonic (depth, id) and (tile, rank) sorts of the GPU path, run on the CPU, lay out the
    same lists as numpy's stable argsort plus the chunked scatter, ties in depth included; both are
    each tile's Gaussians in (depth, id) order, chunk boundaries inside the lists included."""
    rng = np.random.default_rng(33)
    params = random_gaussians(rng, 64)
    params["mean"][40:48] = params["mean"][32:40]  # equal depths: ties broken by id
    cam = odd_camera(width=61, height=45)
    render(renderer, store, params, cam)
    host = listed_tiles(renderer)
    host_order = renderer.proj.order.to_numpy()[0, : renderer.last_counts[0]["visible"]]
    with binning(renderer, sort="device"):
        out = render(renderer, store, params, cam)
        device = listed_tiles(renderer)
        device_order = renderer.proj.order.to_numpy()[0, : renderer.last_counts[0]["visible"]]
    assert device == host
    np.testing.assert_array_equal(device_order, host_order)
    assert out["alpha"].max() > 0.5
    assert sum(len(v) for v in host.values()) > 200
    depth = renderer.proj.depth.to_numpy()[0]
    for ids in host.values():  # front to back, ties by id: what neither path may break
        assert ids == sorted(ids, key=lambda g: (depth[g], g))
    # lists long enough to hold several of the host path's chunks (64 visible Gaussians, 4 a chunk)
    assert max(len(v) for v in host.values()) > 4 * 64 // SCATTER_CHUNKS

