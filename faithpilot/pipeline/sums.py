"""Sums in numba kernels with the same float64 bits as numpy's: its pairwise summation (np.sum, np.mean, np.std,
np.add.reduceat), so that a sequence of numpy calls moved into one kernel changes no output."""

from __future__ import annotations

import numpy as np

from faithpilot.jit import njit


@njit
def block_sum(a, lo, n):
    """Sum of a[lo:lo + n], n <= 128, in numpy's order: one running sum below 8, else 8 interleaved ones."""
    if n < 8:
        total = 0.0
        for i in range(lo, lo + n):
            total += a[i]
        return total
    r0, r1, r2, r3, r4, r5, r6, r7 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3], a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    for i in range(lo + 8, lo + n - n % 8, 8):
        r0, r1, r2, r3 = r0 + a[i], r1 + a[i + 1], r2 + a[i + 2], r3 + a[i + 3]
        r4, r5, r6, r7 = r4 + a[i + 4], r5 + a[i + 5], r6 + a[i + 6], r7 + a[i + 7]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(lo + n - n % 8, lo + n):
        total += a[i]
    return total


@njit
def pairwise_sum(a, lo, n):
    """Sum of a[lo:lo + n] in numpy's order, its pairwise summation: a range over 128 splits at a multiple of 8
    near its middle, the halves summed alike and added. Without recursion (numba's cache cannot load a recursive
    kernel): ranges to split and sums to add on explicit stacks."""
    if n <= 128:
        return block_sum(a, lo, n)
    todo_lo = np.empty(128, dtype=np.int64)
    todo_n = np.empty(128, dtype=np.int64)  # -1: add the last two sums
    sums = np.empty(64)
    todo_lo[0], todo_n[0] = lo, n
    pending, n_sums = 1, 0
    while pending:
        pending -= 1
        start, count = todo_lo[pending], todo_n[pending]
        if count < 0:
            n_sums -= 1
            sums[n_sums - 1] += sums[n_sums]
        elif count <= 128:
            sums[n_sums] = block_sum(a, start, count)
            n_sums += 1
        else:
            half = count // 2
            half -= half % 8
            todo_n[pending] = -1  # after both halves
            todo_lo[pending + 1], todo_n[pending + 1] = start + half, count - half
            todo_lo[pending + 2], todo_n[pending + 2] = start, half  # the left half first
            pending += 3
    return sums[0]


@njit
def mean_std(a, scratch):
    """(a.mean(), a.std()) of a 1-D float64 array, the same bits as numpy's; scratch: a float64 array as long."""
    n = a.shape[0]
    mean = (0.0 + pairwise_sum(a, 0, n)) / n
    for i in range(n):
        scratch[i] = (a[i] - mean) * (a[i] - mean)
    return mean, np.sqrt((0.0 + pairwise_sum(scratch, 0, n)) / n)


@njit
def median(a):
    """np.median of a non-empty 1-D float64 array, the same bits: the middle value, or the two middle ones summed,
    divided by their count as numpy's mean does (so a -0.0 comes out 0.0); NaN if any value is NaN."""
    ordered = np.sort(a)  # NaNs last
    n = ordered.shape[0]
    if np.isnan(ordered[n - 1]):
        return np.nan
    half = n // 2
    if n % 2:
        return (0.0 + ordered[half]) / 1.0
    return ((0.0 + ordered[half - 1]) + ordered[half]) / 2.0
