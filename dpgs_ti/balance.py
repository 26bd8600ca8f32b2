"""Even work for the CPU's threads in a kernel's parallel loop.

Taichi's CPU backend (1.7) splits a kernel's outermost range-for statically: of T threads, thread
t runs iterations [t B, (t + 1) B) in order, B = max(ceil(n / T), 512) (visible in a kernel's LLVM
IR: the loop becomes a range over T threads of min/max-clamped blocks; ``ti.loop_config(block_dim)``
does not change it). Where the work per iteration is uneven along the range (a frame's tile rows
with the object in the middle and empty background above and below it; the confidence's NCC only
where C_geo > 0), one thread finishes early and waits: the rows blend kept 1.4-1.5 of 2 cores
busy, the confidence pass 1.2 (docs/benchmark/speed/README.md, session 15).

``spread`` deals the items round-robin instead: iteration i of ``range(spread_count(n))`` works on
item ``spread(i, n)``, so that thread t's block holds items t, t + T, t + 2 T, ...: neighbouring
rows, which cost about the same, go to different threads. It is a permutation of the items padded
to a multiple of T (padding items are >= n; the loop skips them). Every item is still computed
once by the same code, so results do not change; only which thread computes which item does. On
other backends T = 1 and ``spread`` is the identity (a GPU's neighbouring threads should read
neighbouring items).

A loop of fewer than 2 x 512 iterations runs on one thread whatever its work. ``task_count`` and
``task_of`` run a few long tasks (the binning's chunks) in parallel: each task gets a block of
MIN_THREAD_BLOCK iterations, the first of which runs it, and the blocks are dealt round-robin.
The rule is Taichi's (taichi/transforms/make_cpu_multithreaded_range_for.cpp in the Taichi
repository); were it to change, every task would still run once, only less evenly spread.
"""

import taichi as ti

from dpgs_ti import arch

# the fewest iterations Taichi's CPU backend gives one thread of a parallel loop
MIN_THREAD_BLOCK = 512


def loop_threads() -> int:
    """T: the threads Taichi splits a CPU kernel's parallel loop over; 1 on other backends."""
    if arch.settings().arch != "cpu":
        return 1
    return max(int(ti.lang.impl.current_cfg().cpu_max_num_threads), 1)


@ti.func
def spread_count(n):
    """The iterations a spread loop over ``n`` items runs: n rounded up to a multiple of T."""
    threads = ti.static(loop_threads())
    return (n + threads - 1) // threads * threads


@ti.func
def spread(i, n):
    """The item (of ``n``; >= n for padding) that iteration ``i`` of range(spread_count(n)) works on."""
    threads = ti.static(loop_threads())
    item = i
    if ti.static(threads > 1):
        per = (n + threads - 1) // threads
        item = (i % per) * threads + i // per
    return item


@ti.func
def spread_pixel(i, height, width):
    """(y, x) that iteration ``i`` of range(spread_count(height) * width) works on: rows dealt
    round-robin, a row's pixels in order within a thread (no two threads write one cache line but
    at row ends); y >= height for padding."""
    return spread(i // width, height), i % width


@ti.func
def task_count(n_tasks):
    """The iterations a task loop over ``n_tasks`` tasks runs (``task_of``)."""
    return spread_count(n_tasks) * MIN_THREAD_BLOCK


@ti.func
def task_of(i, n_tasks):
    """The task that iteration ``i`` of range(task_count(n_tasks)) runs, or -1 (most iterations)."""
    task = -1
    if i % MIN_THREAD_BLOCK == 0:
        t = spread(i // MIN_THREAD_BLOCK, n_tasks)
        if t < n_tasks:
            task = t
    return task
