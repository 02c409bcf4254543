"""RANSAC over pairwise intersections of the flow lines (Buczko & Willert 2017).

Each pair of vectors proposes the point where the lines *along* their flows cross; the proposal with the most
inliers (flow line within `threshold_px` of it, flow pointing away from it) wins, and is refined by least squares
over its inliers. The method assumes full flow: a normal-flow vector's line misses the FOE unless the edge is
perpendicular to the radial direction.
Fixes of VecIntersections_FOE.m (faith_reference.md §5): the pair draw covers every vector (the reference never
draws the first one); the pair test is (F − s_i)·flow_i ≤ 0 for both vectors, i.e. F lies behind both flows (the
reference projects both flows on s2 − s1, which rejects valid divergent pairs); the undefined threshold and
initial best are explicit; the inlier least-squares refinement is added.
"""

from __future__ import annotations

import numpy as np

from faithpilot.jit import njit
from faithpilot.pipeline.foe.geometry import NO_ESTIMATE, Estimate, Vectors, side_of_point

#: Pairs closer than this to parallel (|sin| of the angle between the flows) propose no point.
_MIN_SIN = 1e-6


@njit
def _count_inliers(x, y, dx, dy, fx, fy, threshold_px, mask):
    count = 0
    for k in range(x.size):
        ox = x[k] - fx
        oy = y[k] - fy
        # Orthogonal distance of F from the flow line, and the flow must point away from F.
        inlier = abs(ox * dy[k] - oy * dx[k]) < threshold_px and ox * dx[k] + oy * dy[k] > 0.0
        mask[k] = inlier
        if inlier:
            count += 1
    return count


@njit
def _intersections_kernel(x, y, dx, dy, first, second, threshold_px):
    """Returns (ok, x, y, inliers) of the best refined proposal; dx, dy are unit flow directions."""
    n = x.size
    mask = np.zeros(n, dtype=np.bool_)
    best_mask = np.zeros(n, dtype=np.bool_)
    best_count = 0
    best_x = 0.0
    best_y = 0.0
    for it in range(first.size):
        i = first[it]
        j = second[it]
        cross = dx[i] * dy[j] - dy[i] * dx[j]
        if abs(cross) < _MIN_SIN:
            continue
        # F = s_i + t_i·d_i = s_j + t_j·d_j; behind both flows means t_i ≤ 0 and t_j ≤ 0.
        ex = x[j] - x[i]
        ey = y[j] - y[i]
        t_i = (ex * dy[j] - ey * dx[j]) / cross
        t_j = (ex * dy[i] - ey * dx[i]) / cross
        if t_i > 0.0 or t_j > 0.0:
            continue
        fx = x[i] + t_i * dx[i]
        fy = y[i] + t_i * dy[i]
        count = _count_inliers(x, y, dx, dy, fx, fy, threshold_px, mask)
        if count > best_count:
            best_count = count
            best_x = fx
            best_y = fy
            best_mask[:] = mask
    if best_count == 0:
        return False, 0.0, 0.0, 0
    # Least squares: the point nearest (in orthogonal distance) to every inlier line, normal n = (-dy, dx).
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    bx = 0.0
    by = 0.0
    for k in range(n):
        if best_mask[k]:
            nx = -dy[k]
            ny = dx[k]
            d = nx * x[k] + ny * y[k]
            sxx += nx * nx
            sxy += nx * ny
            syy += ny * ny
            bx += nx * d
            by += ny * d
    det = sxx * syy - sxy * sxy
    if det > 1e-9 * (sxx + syy) ** 2:
        best_x = (syy * bx - sxy * by) / det
        best_y = (sxx * by - sxy * bx) / det
    return True, best_x, best_y, best_count


def intersections(vec: Vectors, seed: int | None, width_px: float, height_px: float, *, iterations: int,
                  threshold_px: float) -> Estimate:
    """Vector-intersection RANSAC; not clamped to the image, so an FOE outside it comes back outside."""
    if vec.n < 2:
        return NO_ESTIMATE
    rng = np.random.default_rng(seed)
    first = rng.integers(0, vec.n, size=iterations)
    second = (first + rng.integers(1, vec.n, size=iterations)) % vec.n  # a different vector
    ok, x_px, y_px, _ = _intersections_kernel(vec.x, vec.y, vec.a, vec.b, first, second,
                                              float(threshold_px))
    if not ok:
        return NO_ESTIMATE
    side = side_of_point(x_px, y_px, width_px, height_px)
    return Estimate(float(x_px), float(y_px), side is None, side)
