"""dpgs_ti.balance: the round-robin loop visits every item once, and a thread's block of
iterations (Taichi's static split of a CPU loop) holds every T-th item."""

import numpy as np
import pytest
import taichi as ti

from dpgs_ti.balance import loop_threads, spread, spread_count, spread_pixel


@ti.kernel
def spread_items(n: ti.i32, items: ti.types.ndarray()) -> ti.i32:
    """items[i] = the item of iteration i; returns the iterations run."""
    for i in range(spread_count(n)):
        items[i] = spread(i, n)
    return spread_count(n)


@ti.kernel
def spread_pixels(height: ti.i32, width: ti.i32, hits: ti.types.ndarray()):
    for i in range(spread_count(height) * width):
        y, x = spread_pixel(i, height, width)
        if y < height:
            hits[y, x] += 1


@pytest.mark.parametrize("n", [1, 2, 7, 512, 1023, 4097])
def test_spread_is_a_padded_permutation_dealt_round_robin(n):
    threads = loop_threads()
    items = np.full(n + threads, -1, np.int32)
    count = spread_items(n, items)
    assert n <= count < n + threads and count % threads == 0
    # every item in [0, count) exactly once: the real ones and fewer than T padding items
    np.testing.assert_array_equal(np.sort(items[:count]), np.arange(count))
    per = count // threads
    for t in range(threads):  # thread t's block of iterations: items t, t + T, t + 2T, ...
        np.testing.assert_array_equal(items[t * per:(t + 1) * per], np.arange(per) * threads + t)


@pytest.mark.parametrize("height,width", [(1, 5), (7, 3), (300, 41)])
def test_spread_pixel_covers_the_image_once(height, width):
    hits = np.zeros((height, width), np.int32)
    spread_pixels(height, width, hits)
    np.testing.assert_array_equal(hits, 1)
