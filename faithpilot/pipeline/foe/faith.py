"""FAITH: focus of expansion by RANSAC over the negative half-planes of the flow vectors (paper Algorithm 1).

Follows the authors' MATLAB FAITH_FOE.m as specified in faith_reference.md §3, with these deliberate changes:
- lines have unit normals, so `tolerance` is in pixels (the reference scales it with the flow speed);
- the `_it_center` typo of the score is fixed (x_it_center is meant);
- an iteration whose lines are all pruned ends without a score instead of indexing an empty rule list, and no
  iteration with a positive score gives "no estimate" instead of an undefined result;
- the vector draw is a partial Fisher-Yates shuffle: uniform over the untried vectors like the reference's
  re-draw loop, without its unbounded retries; the generator is a splitmix64 stream owned by the call (no global
  RNG state shared between threads, and a Python twin can replay it exactly);
- `bounded` is judged on the feasible region of all vectors consistent with the estimate (see `faith`);
- optionally (`region_centre`, off by default) the answer is that region's bounding-box centre rather than the best
  hull's: the hull holds only the ~5 vectors of one iteration, the region every vector that agrees with it.
Ties keep the first iteration with the top score, as the reference does. When the FOE is near the image centre that is
often a hull still spanning the image (its centre agrees with every vector), so the answer is the image centre: on
the analytic approach of tests/test_app_e2e.py, 42 of 80 batches. Answering the region's centre on a spanned axis
removed that but raised the rendered-flight error (arena, one pole: 7.48 deg to 8.4-8.7 deg); breaking ties by the
tighter hull scattered the x on that approach (its first decision rolled the short way in 27 of 40 batch phases
against 34). The decision allows for it instead (pipeline.decision, roll_min_offset).
The cumulative stop rule, the line order (boundaries first, then insertion order), the "latest rule" point prune,
the on-line line prune and the bounding-box-centre score are the reference's.
"""

from __future__ import annotations

import secrets

import numpy as np

from faithpilot.jit import njit
from faithpilot.pipeline.foe.geometry import NO_ESTIMATE, Estimate, Vectors, feasible_region_bbox, side_of_region


@njit
def splitmix64(state: np.ndarray) -> np.uint64:
    """Next output of the splitmix64 generator whose 64-bit state is state[0] (advanced in place)."""
    z = state[0] + np.uint64(0x9E3779B97F4A7C15)
    state[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit
def draw_below(state: np.ndarray, bound: int) -> int:
    """A draw in [0, bound) from the high 32 bits of the next splitmix64 output by multiply-shift (no division;
    the bias is below bound / 2**32)."""
    return np.int64(((splitmix64(state) >> np.uint64(32)) * np.uint64(bound)) >> np.uint64(32))


@njit
def _faith_kernel(a, b, c, width_px, height_px, iterations, max_failures, tol_px, seed):
    """Returns (ok, score, x_min, x_max, y_min, y_max) of the best iteration's hull points."""
    n = a.size
    state = np.array([seed], dtype=np.uint64)
    # The image boundaries in the reference's order: Y≥0, X≥0, Y≤H, X≤W.
    bound_a = np.array([0.0, -1.0, 0.0, 1.0])
    bound_b = np.array([-1.0, 0.0, 1.0, 0.0])
    bound_c = np.array([0.0, 0.0, -height_px, -width_px])
    corners_x = np.array([0.0, 0.0, width_px, width_px])
    corners_y = np.array([0.0, height_px, height_px, 0.0])

    order = np.arange(n)  # untried vectors are order[drawn:]
    # The hull's lines in order (boundaries first, then as added), their coefficients copied for contiguous access.
    la = np.empty(n + 4)
    lb = np.empty(n + 4)
    lc = np.empty(n + 4)
    # Hull points stay feasible, so they are vertices of the hull polygon: at most one per line unless many
    # lines meet in one point (a rotational field). Beyond this capacity points are dropped, as the C++
    # reference drops them beyond its 1000; a fixed buffer also keeps the hot loop free of reallocation.
    cap = 2 * (n + 4) + 64
    px = np.empty(cap)
    py = np.empty(cap)

    best_score = 0
    best = (0.0, 0.0, 0.0, 0.0)
    for _ in range(iterations):
        n_lines = 4
        la[:4] = bound_a
        lb[:4] = bound_b
        lc[:4] = bound_c
        n_pts = 4
        px[:4] = corners_x
        py[:4] = corners_y
        drawn = 0
        stop_cnt = 0
        stop = False
        pruned_empty = False
        while not stop:
            pick = drawn + draw_below(state, n - drawn)
            k = order[pick]
            order[pick] = order[drawn]
            order[drawn] = k
            drawn += 1
            if drawn == n:
                stop = True
            ka, kb, kc = a[k], b[k], c[k]

            # Intersect with every line that existed before this pass; count violations cumulatively.
            illegal_cnt = 0
            added = False
            for o in range(n_lines):
                det = la[o] * kb - lb[o] * ka
                if abs(det) <= tol_px:
                    illegal_cnt += 1
                    continue
                inv_det = 1.0 / det
                ix = (lb[o] * kc - lc[o] * kb) * inv_det
                iy = (lc[o] * ka - la[o] * kc) * inv_det
                violations = 0
                for w in range(n_lines):
                    if la[w] * ix + lb[w] * iy + lc[w] > tol_px:
                        violations += 1
                illegal_cnt += violations
                if violations == 0:
                    if not added:
                        la[n_lines] = ka
                        lb[n_lines] = kb
                        lc[n_lines] = kc
                        n_lines += 1
                        added = True
                    if n_pts < cap:
                        px[n_pts] = ix
                        py[n_pts] = iy
                        n_pts += 1
                # The reference's rule, kept as is: the count is cumulative over this pass's intersections.
                if illegal_cnt == n_lines:
                    stop_cnt += 1
                    if stop_cnt == max_failures:
                        stop = True

            # Both prunes can only act on a pass that added a line: otherwise no point was added either, every
            # point already satisfies every rule, and the last pass left no line without a point.
            if not added:
                continue
            # Drop the points outside the newest surviving rule.
            na, nb, nc = la[n_lines - 1], lb[n_lines - 1], lc[n_lines - 1]
            kept = 0
            for p in range(n_pts):
                if na * px[p] + nb * py[p] + nc <= tol_px:
                    px[kept] = px[p]
                    py[kept] = py[p]
                    kept += 1
            n_pts = kept

            # Drop the lines (boundaries included) with no hull point on them, keeping the order of the rest.
            kept = 0
            for w in range(n_lines):
                on_line = False
                for p in range(n_pts):
                    if abs(la[w] * px[p] + lb[w] * py[p] + lc[w]) < tol_px:
                        on_line = True
                        break
                if on_line:
                    la[kept] = la[w]
                    lb[kept] = lb[w]
                    lc[kept] = lc[w]
                    kept += 1
            n_lines = kept
            if n_lines == 0 or n_pts == 0:
                pruned_empty = True
                break

        if pruned_empty:
            continue
        x_min = px[:n_pts].min()
        x_max = px[:n_pts].max()
        y_min = py[:n_pts].min()
        y_max = py[:n_pts].max()
        cx = 0.5 * (x_min + x_max)
        cy = 0.5 * (y_min + y_max)
        score = 0
        for i in range(n):
            if a[i] * cx + b[i] * cy + c[i] <= tol_px:
                score += 1
        if score > best_score:
            best_score = score
            best = (x_min, x_max, y_min, y_max)
    return best_score > 0, best_score, best[0], best[1], best[2], best[3]


def faith(vec: Vectors, seed: int | None, width_px: float, height_px: float, *, iterations: int,
          max_failures: int, tolerance: float, region_centre: bool = False) -> Estimate:
    """FAITH on validated vectors; the estimate is the centre of the best hull's bounding box, or with
    region_centre the centre of the feasible region's bounding box (see below).

    `bounded` is False when the feasible area (the image rectangle cut by every half-plane that holds the
    estimate) reaches the image border: by Appendix II an area left open by the vectors means the course lies
    outside the field of view; `side` names the border nearest the estimate among those reached. That area's
    bounding box is returned as `region`: where the FOE can be, given the vectors that agree with the estimate.
    """
    if vec.n == 0:
        return NO_ESTIMATE
    a, b, c = vec.a, vec.b, vec.c
    # splitmix64 decorrelates consecutive seeds itself, so the caller's seed is the stream's state.
    state = np.uint64((secrets.randbits(64) if seed is None else seed) % 2**64)
    ok, score, x_min, x_max, y_min, y_max = _faith_kernel(a, b, c, float(width_px), float(height_px), int(iterations),
                                                      int(max_failures), float(tolerance), state)
    if not ok:
        return NO_ESTIMATE
    x_px = 0.5 * (x_min + x_max)
    y_px = 0.5 * (y_min + y_max)
    # Boundedness from all vectors consistent with the estimate, not from the best hull alone: the stop rule
    # ends an iteration after about five vectors, whose hull is open towards some border wherever the FOE is.
    region = feasible_region_bbox(a, b, c, x_px, y_px, float(tolerance), float(width_px), float(height_px))
    support = score / vec.n
    if region_centre:
        # The support is counted afresh at the new point.
        x_px = 0.5 * (region[0] + region[1])
        y_px = 0.5 * (region[2] + region[3])
        support = None
    side = side_of_region(*region, x_px, y_px, width_px, height_px)
    return Estimate(x_px, y_px, side is None, side, support=support, region=tuple(float(r) for r in region))
