"""The CPU row-lane blend (blend_rows.py) against the float64 reference and against the
pixel-parallel blend (blend.py), plus its inline exponential."""

import contextlib

import numpy as np
import pytest
import taichi as ti

from dpgs_ti.camera import Camera
from dpgs_ti.config import RasterConfig
from dpgs_ti.render import Renderer
from dpgs_ti.render.blend_rows import backward_bands, fast_exp_func
from dpgs_ti.testing.reference_render import render_ref
from tests.test_render_forward import assert_matches_reference, odd_camera, random_gaussians, render


@ti.kernel
def exp_of(x: ti.types.ndarray(), out: ti.types.ndarray()):
    fast_exp = ti.static(fast_exp_func())
    for i in range(x.shape[0]):
        out[i] = fast_exp(x[i])


def test_fast_exp_is_accurate_on_the_blend_range():
    x = np.concatenate([np.linspace(-16.0, 0.0, 100_000), -np.log(np.arange(1, 257)), [0.0, -1e-12, -0.5 * np.log(2)]])
    out = np.empty_like(x)
    exp_of(x, out)
    assert np.max(np.abs(out / np.exp(x) - 1.0)) < 4e-9
    # below the clamp the result is e^-16, never a wrapped exponent
    out = np.empty(4)
    exp_of(np.full(4, -1e4), out)
    np.testing.assert_allclose(out, np.exp(-16.0), rtol=4e-9)


@contextlib.contextmanager
def renderer_choice(renderer, name, value):
    """Switch one of the session renderer's kernel choices (blend_variant, backward_bands); a second
    Renderer would recompile the projection."""
    before = getattr(renderer, name)
    setattr(renderer, name, value)
    try:
        yield
    finally:
        setattr(renderer, name, before)


def grazing_flat_gaussians(rng, n):
    """Flat, strongly anisotropic Gaussians at all tilts, opacities from invisible to saturated: the
    row test and its margin decide for many thin ellipses."""
    params = random_gaussians(rng, n, spread=0.5, log_scale=(-2.0, -0.7))
    params["log_scale"][:, 2] = -9.0
    params["opacity"] = rng.uniform(-7.0, 5.0, size=n)
    return params


def test_rows_blend_matches_reference_on_thin_tilted_gaussians(renderer, store):
    assert renderer.blend_variant == "rows"  # the CPU default
    rng = np.random.default_rng(21)
    params = grazing_flat_gaussians(rng, 60)
    cam = odd_camera(width=53, height=41)
    out = render(renderer, store, params, cam, background=(0.3, 0.1, 0.2))
    ref = render_ref(params, cam, renderer.cfg, background=(0.3, 0.1, 0.2))
    assert ref["alpha"].max() > 0.9
    assert_matches_reference(out, ref)


def test_pixels_blend_matches_reference(renderer, store):
    rng = np.random.default_rng(22)
    params = random_gaussians(rng, 50)
    cam = odd_camera()
    with renderer_choice(renderer, "blend_variant", "pixels"):
        out = render(renderer, store, params, cam, background=(0.2, 0.4, 0.6))
    assert_matches_reference(out, render_ref(params, cam, renderer.cfg, background=(0.2, 0.4, 0.6)))


@ti.kernel
def weighted_outputs(loss: ti.template(), w: ti.types.ndarray(), color: ti.template(), alpha: ti.template(),
                     normal: ti.template(), dist: ti.template(), depth: ti.template()):
    for y, x in ti.ndrange(w.shape[0], w.shape[1]):
        loss[None] += (w[y, x, 0] * color[0, y, x].sum() + w[y, x, 1] * alpha[0, y, x]
                       + w[y, x, 2] * normal[0, y, x].sum() + w[y, x, 3] * dist[0, y, x] + w[y, x, 4] * depth[0, y, x])


def parameter_gradients(renderer, store, cam, weights, loss):
    f = renderer.frames
    with ti.ad.Tape(loss):
        renderer.render(store, cam, 0, background=(0.1, 0.2, 0.3))
        weighted_outputs(loss, weights, f.color, f.alpha, f.normal, f.dist, f.depth)
    grads = {k: v.grad.to_numpy()[: store.count] for k, v in store.params.items()}
    grads["absgrad2d"] = renderer.proj.absgrad2d.to_numpy()[0, : store.count]
    return grads


def test_rows_and_pixels_backwards_agree(renderer, store):
    """Same gradients (every parameter kind, all channels, and the AbsGS statistic) from both blends,
    on a scene with saturated pixels and thin Gaussians; the rows blend's exp differs by 2.5e-9."""
    rng = np.random.default_rng(23)
    params = grazing_flat_gaussians(rng, 40)
    params["mean"] *= 0.5
    store.set_params(**params)
    cam = odd_camera()
    weights = rng.normal(size=(cam.height, cam.width, 5))
    loss = ti.field(float, shape=(), needs_grad=True)
    assert renderer.backward_bands == 16  # 12 tiles: one row per band
    rows = {16: parameter_gradients(renderer, store, cam, weights, loss)}
    for bands in (1, 4):
        with renderer_choice(renderer, "backward_bands", bands):
            rows[bands] = parameter_gradients(renderer, store, cam, weights, loss)
    with renderer_choice(renderer, "blend_variant", "pixels"):
        pixels = parameter_gradients(renderer, store, cam, weights, loss)
    assert renderer.frames.final_T.to_numpy()[0, : cam.height, : cam.width].min() < 1e-3  # saturation exercised
    for bands, grads in rows.items():
        for kind in grads:
            scale = np.abs(pixels[kind]).max()
            assert scale > 0, kind
            np.testing.assert_allclose(grads[kind], pixels[kind], atol=1e-6 * scale, rtol=0,
                                       err_msg=f"{kind}, {bands} bands")


def test_backward_bands_give_a_frame_enough_tasks():
    cfg = RasterConfig()
    assert [backward_bands(cfg, tiles) for tiles in (1900, 800, 475, 130, 12)] == [1, 1, 2, 8, 16]
    assert backward_bands(RasterConfig(backward_row_bands=4), 1900) == 4
    with pytest.raises(ValueError, match="backward_row_bands"):
        Renderer(16, 16, cfg=RasterConfig(backward_row_bands=3))


def test_unknown_blend_variant_is_refused():
    with pytest.raises(ValueError, match="blend_variant"):
        Renderer(16, 16, cfg=RasterConfig(blend_variant="simd"))


def test_gaussian_spanning_many_tiles_is_skipped_by_rows_it_misses(renderer, store):
    """A long thin diagonal streak: most of its listed tile rows miss it; the image still matches."""
    cam = Camera(60.0, 60.0, 31.5, 23.5, 64, 48, np.eye(3), np.zeros(3))
    angle = 0.6
    c, s = np.cos(angle / 2), np.sin(angle / 2)
    params = dict(mean=np.array([[0.0, 0.0, 2.0]]), quat=np.array([[c, 0.0, 0.0, s]]),
                  log_scale=np.log([[1.5, 0.01, 0.01]]), opacity=np.array([2.0]), sh=np.zeros((1, 16, 3)))
    out = render(renderer, store, params, cam)
    ref = render_ref(params, cam, renderer.cfg)
    covered = ref["alpha"] > 0
    assert 100 < covered.sum() < 0.5 * covered.size
    assert_matches_reference(out, ref)


def test_row_masks_hold_every_row_a_pair_blends_in_and_little_more(renderer, store):
    """Each intersection's row mask against float64 on the projected Gaussians: every row where a
    pixel passes alpha >= 1/255 has its bit (the blend skips the others), a set bit has the
    ellipse's continuous peak along the row within the cut-off margin, rows below the image are
    clear."""
    from dpgs_ti.render.binning import CUTOFF_MARGIN
    rng = np.random.default_rng(23)
    params = grazing_flat_gaussians(rng, 60)
    cam = odd_camera(width=53, height=41)
    render(renderer, store, params, cam)
    t, n = renderer.cfg.tile_size, renderer.last_counts[0]["intersections"]
    ids = renderer.tiles.ids.to_numpy()[0, :n]
    masks = renderer.tiles.row_masks.to_numpy()[0, :n]
    ranges = renderer.tiles.ranges.to_numpy()[0]
    p = renderer.proj
    mean = p.mean2d.to_numpy()[0].astype(np.float64)
    conic = p.conic.to_numpy()[0].astype(np.float64)
    opacity = p.opacity.to_numpy()[0].astype(np.float64)
    tiles_x = (cam.width + t - 1) // t
    blended_rows = skipped = 0
    for tile, (start, end) in enumerate(ranges[: tiles_x * ((cam.height + t - 1) // t)]):
        x0, y0 = (tile % tiles_x) * t, (tile // tiles_x) * t
        xs = np.arange(x0, x0 + t, dtype=np.float64)  # the lanes, in the image or not, as the blend
        for k in range(start, end):
            g = ids[k]
            (a, b, c), o = conic[g], opacity[g]
            floor = np.log(renderer.cfg.alpha_min) - np.log(o)
            for row in range(t):
                bit = (masks[k] >> row) & 1
                y = y0 + row
                if y >= cam.height:
                    assert bit == 0
                    continue
                dx, dy = mean[g, 0] - xs, mean[g, 1] - y
                power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
                if np.any((power >= floor) & (power <= 0)):
                    blended_rows += 1
                    assert bit == 1, (k, row)
                # the power along the whole row segment [x0, x0 + t - 1] peaks at its clamped stationary point
                x_peak = np.clip(mean[g, 0] + b * dy / a, x0, x0 + t - 1)
                peak = -0.5 * (a * (mean[g, 0] - x_peak) ** 2 + c * dy * dy) - b * (mean[g, 0] - x_peak) * dy
                if bit:
                    assert peak >= floor - CUTOFF_MARGIN - 1e-3, (k, row)
                else:
                    skipped += 1
    assert blended_rows > 100 and skipped > 100


def test_pair_counts_follow_a_walk_of_every_tile_row(renderer, store):
    """bench_render's counters (dpgs_ti.testing.pair_counts) against an explicit walk of each tile
    row as the rows blend makes it: a pixel visits its tile's list up to and with the pair at which
    it stops; a row evaluates its in-image lanes at each listed pair whose row bit is set, until
    every lane has stopped. Then blended (float64 reference) <= evaluated <= visited."""
    from dpgs_ti.testing.pair_counts import pairs_evaluated, pairs_visited
    rng = np.random.default_rng(29)
    params = grazing_flat_gaussians(rng, 60)
    params["opacity"][:30] = 6.0  # opaque enough that many pixels stop before their list's end
    cam = odd_camera(width=53, height=41)
    render(renderer, store, params, cam)
    t = renderer.cfg.tile_size
    masks = renderer.tiles.row_masks.to_numpy()[0]
    ranges = renderer.tiles.ranges.to_numpy()[0]
    walked = renderer.frames.n_walked.to_numpy()[0]
    tiles_x = (cam.width + t - 1) // t
    visited = evaluated = stopped_pixels = 0
    for tile, (start, end) in enumerate(ranges[: tiles_x * ((cam.height + t - 1) // t)]):
        x0, y0 = (tile % tiles_x) * t, (tile // tiles_x) * t
        for y in range(y0, min(y0 + t, cam.height)):
            lanes = range(x0, min(x0 + t, cam.width))
            stops = [walked[y, x] for x in lanes if walked[y, x] < end]
            stopped_pixels += len(stops)
            visited += sum(walked[y, x] - start + (walked[y, x] < end) for x in lanes)
            for k in range(start, end):
                if (masks[k] >> (y - y0)) & 1:
                    evaluated += len(lanes)
                if len(stops) == len(lanes) and k == max(stops):
                    break
    assert stopped_pixels > 50
    assert pairs_visited(renderer, cam) == visited
    assert pairs_evaluated(renderer, cam) == evaluated
    blended = render_ref(params, cam, renderer.cfg, count_pairs=True)["pairs_blended"]
    assert 0 < blended <= evaluated < visited
    with renderer_choice(renderer, "blend_variant", "pixels"):
        assert pairs_evaluated(renderer, cam) is None
