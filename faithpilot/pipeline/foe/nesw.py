"""NESW counting (Huang & Ericson 2018): per axis, the FOE column is where most vectors point away from it.

score(X) = Σ sign(x_i − X)·sign(u_i): vectors right of the FOE move right, vectors left of it move left. Same for
rows with v. Fixes of the reference NESW_FOE.m (faith_reference.md §5): the candidate grids it leaves undefined are
the pixel columns 0..W and rows 0..H; the y score uses the same formula as x (the square on #agree there is a
typo); and the answer is the middle of the first plateau of maxima, not its first (left or top) index.
Sign counting trusts sign(u) to follow the divergence, which normal flow of slanted edges often breaks.
"""

from __future__ import annotations

import numpy as np

from faithpilot.pipeline.foe.geometry import NO_ESTIMATE, Estimate, Vectors, side_of_touch


def axis_scores(pos: np.ndarray, flow: np.ndarray, n_candidates: int) -> np.ndarray:
    """score at candidates 0..n_candidates-1 of Σ sign(pos − X)·sign(flow), from sorted cumulative sums."""
    sign = np.sign(flow)
    order = np.argsort(pos, kind="stable")
    pos_sorted = pos[order]
    cum = np.concatenate(([0.0], np.cumsum(sign[order])))
    candidates = np.arange(n_candidates, dtype=np.float64)
    below = cum[np.searchsorted(pos_sorted, candidates, side="left")]   # Σ sign over pos < X
    not_above = cum[np.searchsorted(pos_sorted, candidates, side="right")]  # Σ sign over pos ≤ X
    return (cum[-1] - not_above) - below


def plateau_centre(scores: np.ndarray) -> tuple[float, bool, bool]:
    """(centre index of the first run of maxima, run touches index 0, run touches the last index)."""
    top = scores.max()
    start = int(np.argmax(scores == top))
    stop = start
    while stop + 1 < scores.size and scores[stop + 1] == top:
        stop += 1
    return 0.5 * (start + stop), start == 0, stop == scores.size - 1


def nesw(vec: Vectors, width_px: float, height_px: float) -> Estimate:
    """NESW estimate; unbounded when the best column or row run reaches the image border."""
    if vec.n == 0:
        return NO_ESTIMATE
    x_px, left, right = plateau_centre(axis_scores(vec.x, vec.u, int(round(width_px)) + 1))
    y_px, up, down = plateau_centre(axis_scores(vec.y, vec.v, int(round(height_px)) + 1))
    side = side_of_touch(left, right, up, down, x_px, y_px, width_px, height_px)
    return Estimate(x_px, y_px, side is None, side)
