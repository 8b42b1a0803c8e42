"""Shared timing for the benchmarks: the best of several repeats after a warm-up call.

The minimum is the least noisy estimate of what code costs on a shared machine; the
warm-up takes compilation, tracing and allocator effects out of the measured calls.
"""

from __future__ import annotations

import time


def best_of(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)
