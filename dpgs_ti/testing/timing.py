"""Timing helpers shared by the benchmark tools (tools/bench_*.py)."""

import statistics
import time


def timed(fn, runs: int) -> tuple:
    """Run ``fn`` once to warm up (compile), then ``runs`` times.

    Returns (median wall seconds, median process CPU seconds -- all threads, robust to other load --,
    compile seconds = first run minus the median)."""
    import taichi as ti

    start = time.perf_counter()
    fn()
    ti.sync()
    first = time.perf_counter() - start
    wall, cpu = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        ti.sync()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    median = statistics.median(wall)
    return median, statistics.median(cpu), max(first - median, 0.0)
