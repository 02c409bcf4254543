"""A fixed reference workload, timed in the same run as a benchmark, so that figures taken on different days (or
machines, or under another load) can be compared: a figure over the reference time moves less with the machine
than the figure alone. It uses none of faithpilot's code, so a change of the pipeline does not move it: numpy work
(a sort and a cumulative sum of 2^20 seeded random numbers) and interpreter work (a Python loop over 2^18
integers), the two kinds the pipeline's time is made of.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

REPEATS = 5


def _workload() -> float:
    values = np.random.default_rng(0).random(1 << 20)
    total = float(np.cumsum(np.sort(values))[-1])
    acc = 0
    for i in range(1 << 18):
        acc += i * i % 7
    return total + acc


def reference_ms(repeats: int = REPEATS) -> float:
    """Median wall time of the reference workload, ms."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _workload()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def reference_line(label: str = "") -> str:
    """The line benchmarks print: the reference workload's time now."""
    where = f" ({label})" if label else ""
    return f"reference workload{where}: {reference_ms():.1f} ms (median of {REPEATS}; faithpilot.bench.reference)"
