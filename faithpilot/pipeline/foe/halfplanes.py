"""Half-plane probability map with exponential decay (Clady et al. 2014).

Every vector votes +1 on each pixel of its FOE half-plane; the map keeps the votes of earlier calls, decayed, and
the FOE is the centroid of the pixels holding the maximum.
Fixes of halfplanes_FOE.m (faith_reference.md §5): the map lives in a `HalfplaneMemory` the caller keeps across
calls (the reference re-zeroes it on every call, so it has no memory); the undefined step `k` becomes real time:
the map decays by exp(−Δt/decay_s) between calls with timestamps, or by exp(−1) per call without (the
reference's intended one step per call); y is estimated too (the reference returns 0); and the centroid is taken
over the maximal pixels in both axes, not over whole columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from faithpilot.jit import njit
from faithpilot.pipeline.foe.geometry import NO_ESTIMATE, Estimate, Vectors, side_of_touch

#: Pixels within this fraction of the peak count as the peak (votes are integers; decay makes ties inexact).
_PEAK_RTOL = 1e-9


@dataclass
class HalfplaneMemory:
    """The decayed vote map of earlier calls ([height, width]) and the time of the last call (µs or None)."""

    votes: np.ndarray | None = None
    t_us: int | None = None


@njit
def _vote_kernel(x, y, u, v, width, height):
    """votes[row, col]: how many half-planes u·(X − x) + v·(Y − y) ≤ 0 contain the pixel centre (col, row)."""
    diff = np.zeros((height, width + 1))
    for i in range(x.size):
        for row in range(height):
            rhs = -v[i] * (row - y[i])  # the half-plane in this row: u·(X − x) ≤ rhs
            if u[i] == 0.0:
                if rhs < 0.0:
                    continue
                lo = 0
                hi = width - 1
            else:
                # Clip before rounding: a near-vertical line crosses the row far outside the image.
                edge = min(max(x[i] + rhs / u[i], -1.0), float(width))
                if u[i] > 0.0:
                    lo = 0
                    hi = int(math.floor(edge))
                else:
                    lo = int(math.ceil(edge))
                    hi = width - 1
            lo = max(lo, 0)
            hi = min(hi, width - 1)
            if lo <= hi:
                diff[row, lo] += 1.0
                diff[row, hi + 1] -= 1.0
    out = np.empty((height, width))
    for row in range(height):
        acc = 0.0
        for col in range(width):
            acc += diff[row, col]
            out[row, col] = acc
    return out


def halfplanes(vec: Vectors, width_px: float, height_px: float, *, decay_s: float,
               memory: HalfplaneMemory | None = None, t_us: int | None = None) -> Estimate:
    """Half-plane map estimate; with a `memory`, earlier calls' votes count, decayed. Unbounded when the peak
    touches the image border."""
    width, height = int(round(width_px)), int(round(height_px))
    votes = _vote_kernel(vec.x, vec.y, vec.u, vec.v, width, height) if vec.n else np.zeros((height, width))
    if memory is not None:
        if memory.votes is not None and memory.votes.shape == votes.shape:
            if t_us is not None and memory.t_us is not None:
                decay = math.exp(-max(t_us - memory.t_us, 0) * 1e-6 / decay_s)
            else:
                decay = math.exp(-1.0)
            votes = votes + decay * memory.votes
        memory.votes = votes
        memory.t_us = t_us if t_us is not None else memory.t_us
    peak = votes.max()
    if not peak > 0.0:
        return NO_ESTIMATE
    rows, cols = np.nonzero(votes >= peak * (1.0 - _PEAK_RTOL))
    x_px, y_px = float(cols.mean()), float(rows.mean())
    side = side_of_touch(cols.min() == 0, cols.max() == width - 1, rows.min() == 0, rows.max() == height - 1,
                         x_px, y_px, width_px, height_px)
    return Estimate(x_px, y_px, side is None, side)
