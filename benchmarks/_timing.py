"""Timing shared by the benchmark scripts (run as `python benchmarks/bench_*.py`, so this is importable)."""

from __future__ import annotations

import time

import numpy as np


def timed(fn, repeats: int, warmup: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(wall ms, CPU ms) per call. On a loaded machine wall time includes waiting for a core; the process CPU
    time (summed over threads) is the better estimate of what an idle machine with one thread would take."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return np.array(wall) * 1000, np.array(cpu) * 1000
