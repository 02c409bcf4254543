"""The three baselines on full flow with a known FOE, their kernels against naive twins, and the map's memory."""

import numpy as np
import pytest

from faithpilot.bench.synthetic_flow import NOISE_FREE, FlowNoise, make_field
from faithpilot.camera import CameraModel
from faithpilot.pipeline.foe import HalfplaneMemory, estimate
from faithpilot.pipeline.foe.halfplanes import _vote_kernel
from faithpilot.pipeline.foe.nesw import axis_scores, plateau_centre

CAMERA = CameraModel()
POSITIONS = [(0.0, 0.0), (-18.0, 6.0), (15.0, -10.0), (22.0, 12.0), (-8.0, -14.0)]

#: Stated tolerances, px, on 1000 vectors of full flow (noise-free; 3° direction and 10 % speed noise).
#: The half-plane map's is the widest: on full flow every half-plane edge lies far from the FOE, so the
#: all-votes area around it spans a few pixels and its centroid is off by up to that.
TOLERANCE_PX = {
    "nesw": (1.0, 4.0),
    "intersections": (0.01, 2.5),
    "halfplanes": (4.5, 4.5),
}


def _cols(fld):
    return [fld.flow[k] for k in "xyuv"]


@pytest.mark.parametrize("method", sorted(TOLERANCE_PX))
@pytest.mark.parametrize("noisy", [False, True])
def test_baseline_finds_known_foe_on_full_flow(method, noisy):
    noise = FlowNoise(3.0, 0.1, 0.0) if noisy else NOISE_FREE
    tol_px = TOLERANCE_PX[method][noisy]
    for k, (course_deg, elevation_deg) in enumerate(POSITIONS):
        fld = make_field(np.random.default_rng(21 + k), CAMERA, "dense", course_deg, elevation_deg, 1000, noise,
                         full_flow=True)
        result = estimate(*_cols(fld), method=method, seed=5)
        error_px = np.hypot(result.x_px - fld.foe_x_px, result.y_px - fld.foe_y_px)
        assert error_px < tol_px, (course_deg, elevation_deg, error_px)
        assert result.bounded and result.method == method and not result.low_confidence


def test_nesw_scores_match_naive_count():
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 240, 300).round(1)  # ties on candidate columns included
    flow = rng.normal(size=300)
    flow[::17] = 0.0
    naive = [np.sum(np.sign(pos - x) * np.sign(flow)) for x in range(241)]
    np.testing.assert_array_equal(axis_scores(pos, flow, 241), naive)


def test_nesw_takes_the_middle_of_the_maximal_run():
    assert plateau_centre(np.array([0, 2, 5, 5, 5, 1, 5])) == (3.0, False, False)
    assert plateau_centre(np.array([4, 4, 1])) == (0.5, True, False)


def test_halfplane_votes_match_naive_map():
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0, 60, 40), rng.uniform(0, 40, 40)
    u, v = rng.normal(size=40), rng.normal(size=40)
    u[:3] = 0.0  # vertical flow: whole rows in or out
    cols, rows = np.meshgrid(np.arange(60), np.arange(40))
    naive = sum((u[i] * (cols - x[i]) + v[i] * (rows - y[i]) <= 0).astype(float) for i in range(40))
    np.testing.assert_array_equal(_vote_kernel(x, y, u, v, 60, 40), naive)


def test_halfplane_memory_carries_and_decays():
    first = make_field(np.random.default_rng(5), CAMERA, "dense", -15.0, 0.0, 600, NOISE_FREE, full_flow=True)
    second = make_field(np.random.default_rng(6), CAMERA, "dense", 15.0, 0.0, 600, NOISE_FREE, full_flow=True)
    empty = [np.zeros(0)] * 4
    memory = HalfplaneMemory()
    a = estimate(*_cols(first), method="halfplanes", memory=memory, t_us=0)
    # No new vectors 10 ms later: the remembered map still answers.
    kept = estimate(*empty, method="halfplanes", memory=memory, t_us=10_000)
    assert np.hypot(kept.x_px - a.x_px, kept.y_px - a.y_px) < 1e-9
    # Far later, the old votes have decayed to nothing and the new field wins.
    b = estimate(*_cols(second), method="halfplanes", memory=memory, t_us=5_000_000)
    assert abs(b.x_px - second.foe_x_px) < 4.0
    # Right after the first field, its votes still weigh in and pull the peak towards it.
    recent = HalfplaneMemory()
    estimate(*_cols(first), method="halfplanes", memory=recent, t_us=0)
    both = estimate(*_cols(second), method="halfplanes", memory=recent, t_us=1_000)
    assert both.x_px < b.x_px - 20.0


def _naive_intersections(x, y, dx, dy, first, second, threshold_px):
    """The RANSAC of intersections.py in plain numpy: best pair by inlier count, then least squares on its inliers."""
    best_mask = None
    for i, j in zip(first, second):
        cross = dx[i] * dy[j] - dy[i] * dx[j]
        if abs(cross) < 1e-6:
            continue
        t_i, t_j = np.linalg.solve([[dx[i], -dx[j]], [dy[i], -dy[j]]], [x[j] - x[i], y[j] - y[i]])
        if t_i > 0 or t_j > 0:
            continue
        ox, oy = x - (x[i] + t_i * dx[i]), y - (y[i] + t_i * dy[i])
        mask = (np.abs(ox * dy - oy * dx) < threshold_px) & (ox * dx + oy * dy > 0)
        if best_mask is None or mask.sum() > best_mask.sum():
            best_mask = mask
    normals = np.stack([-dy[best_mask], dx[best_mask]], axis=1)
    offsets = normals[:, 0] * x[best_mask] + normals[:, 1] * y[best_mask]
    return np.linalg.lstsq(normals, offsets, rcond=None)[0]


def test_intersection_kernel_matches_naive_twin():
    from faithpilot.pipeline.foe.geometry import clean_vectors
    from faithpilot.pipeline.foe.intersections import _intersections_kernel

    fld = make_field(np.random.default_rng(8), CAMERA, "dense", 12.0, -3.0, 300, FlowNoise(4.0, 0.1, 0.1),
                     full_flow=True)
    vec = clean_vectors(*_cols(fld))
    rng = np.random.default_rng(9)
    first = rng.integers(0, vec.n, 60)
    second = (first + rng.integers(1, vec.n, 60)) % vec.n
    ok, fx, fy, _ = _intersections_kernel(vec.x, vec.y, vec.a, vec.b, first, second, 5.0)
    assert ok
    np.testing.assert_allclose([fx, fy], _naive_intersections(vec.x, vec.y, vec.a, vec.b, first, second, 5.0),
                               atol=1e-6)


def test_feasible_region_matches_a_fine_grid():
    from faithpilot.pipeline.foe.geometry import feasible_region_bbox

    rng = np.random.default_rng(10)
    point = np.array([70.0, 60.0])
    angle = rng.uniform(0, 2 * np.pi, 25)
    a, b = np.cos(angle), np.sin(angle)
    c = -(a * point[0] + b * point[1]) - rng.uniform(2, 40, 25)  # every half-plane holds the point
    a[:3], b[:3], c[:3] = 1.0, 0.0, -10.0  # three that do not (X ≤ 10): they must be ignored
    gx, gy = np.meshgrid(np.arange(0, 240.01, 0.25), np.arange(0, 180.01, 0.25))
    holds = a[:, None, None] * gx + b[:, None, None] * gy + c[:, None, None] <= 0
    inside = holds[3:].all(axis=0)
    expected = (gx[inside].min(), gx[inside].max(), gy[inside].min(), gy[inside].max())
    np.testing.assert_allclose(feasible_region_bbox(a, b, c, *point, 1e-9, 240.0, 180.0), expected, atol=0.3)


@pytest.mark.parametrize("method", sorted(TOLERANCE_PX))
@pytest.mark.parametrize("course_deg, elevation_deg, side", [(42.0, 0.0, "right"), (-42.0, 5.0, "left"),
                                                              (0.0, -38.0, "up"), (5.0, 38.0, "down")])
def test_baseline_flags_foe_outside_the_image(method, course_deg, elevation_deg, side):
    fld = make_field(np.random.default_rng(14), CAMERA, "dense", course_deg, elevation_deg, 1000, NOISE_FREE,
                     full_flow=True)
    result = estimate(*_cols(fld), method=method, seed=1)
    assert not result.bounded and result.side == side
