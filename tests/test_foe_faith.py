"""FAITH against analytic ground truth, against a literal Python twin of the reference, and its border verdict."""

import numpy as np
import pytest

from faithpilot.bench.synthetic_flow import NOISE_FREE, FlowNoise, foe_px, make_field
from faithpilot.camera import CameraModel
from faithpilot.pipeline.foe import estimate, estimate_flow
from faithpilot.pipeline.foe.faith import _faith_kernel, draw_below
from faithpilot.pipeline.foe.geometry import clean_vectors, feasible_region_bbox
from faithpilot.pipeline.settings import FoeSettings

CAMERA = CameraModel()


def _field(seed, course_deg, elevation_deg, n=2000, noise=NOISE_FREE, scene="dense", speed_mps=3.0, full_flow=False):
    return make_field(np.random.default_rng(seed), CAMERA, scene, course_deg, elevation_deg, n, noise, speed_mps,
                      full_flow=full_flow)


def _naive_faith(x, y, u, v, width, height, iterations, max_failures, tol, seed):
    """FAITH_FOE.m transcribed loop by loop (rules as [a, b, c, sign v, sign u], the flip for a < 0, the
    four-way side test), on unit flow so its tolerance means what the kernel's does. Same draw stream."""
    speed = np.hypot(u, v)
    u, v = u / speed, v / speed
    lines = np.stack([u, v, -(u * x + v * y)], axis=1)
    flip = lines[:, 0] < 0
    lines[flip] = -lines[flip]
    rules = [(*lines[i], np.sign(v[i]), np.sign(u[i]), i) for i in range(x.size)]
    bounds = [(0.0, 1.0, 0.0, -1, 0, -1), (1.0, 0.0, 0.0, 0, -1, -1), (0.0, 1.0, -height, 1, 0, -1),
              (1.0, 0.0, -width, 0, 1, -1)]

    def legal(rule, px, py):
        a, b, c, sv, su, _ = rule
        value = a * px + b * py + c
        if (np.sign(b) == 1 and sv == 1) or (np.sign(b) == -1 and sv == -1) or (np.sign(b) == 0 and su == 1) or (np.sign(a) == 0 and sv == 1):
            return value <= tol
        if (np.sign(b) == -1 and sv == 1) or (np.sign(b) == 1 and sv == -1) or (np.sign(b) == 0 and su == -1) or (np.sign(a) == 0 and sv == -1):
            return value >= -tol
        return True

    state = np.array([seed], dtype=np.uint64)
    order = list(range(x.size))
    best_score, best = 0, None
    for _ in range(iterations):
        hull = list(bounds)
        points = [(0.0, 0.0), (0.0, height), (width, height), (width, 0.0)]
        drawn, stop_cnt, stop, empty = 0, 0, False, False
        while not stop:
            pick = drawn + int(draw_below(state, x.size - drawn))
            order[pick], order[drawn] = order[drawn], order[pick]
            new = rules[order[drawn]]
            drawn += 1
            stop = drawn == x.size
            illegal_cnt, added = 0, False
            for line in list(hull):
                det = line[0] * new[1] - line[1] * new[0]
                if abs(det) <= tol:
                    illegal_cnt += 1
                    continue
                px, py = np.linalg.solve([[line[0], line[1]], [new[0], new[1]]], [-line[2], -new[2]])
                bad = sum(not legal(rule, px, py) for rule in hull)
                illegal_cnt += bad
                if bad == 0:
                    if not added:
                        hull.append(new)
                        added = True
                    points.append((px, py))
                if illegal_cnt == len(hull):
                    stop_cnt += 1
                    if stop_cnt == max_failures:
                        stop = True
            points = [p for p in points if legal(hull[-1], *p)]
            hull = [r for r in hull if any(abs(r[0] * px + r[1] * py + r[2]) < tol for px, py in points)]
            if not hull or not points:
                empty = True
                break
        if empty:
            continue
        xs, ys = zip(*points)
        cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
        score = sum(legal(r, cx, cy) for r in rules)
        if score > best_score:
            best_score, best = score, (min(xs), max(xs), min(ys), max(ys))
    return best_score, best


@pytest.mark.parametrize("seed, scene, course_deg, max_failures", [(1, "dense", 8.0, 1), (2, "dense", -25.0, 1),
                                                                  (3, "sparse-edge", 5.0, 1), (4, "dense", 40.0, 1),
                                                                  (5, "dense", 0.0, 3)])
def test_kernel_matches_literal_reference_twin(seed, scene, course_deg, max_failures):
    fld = _field(seed, course_deg, -4.0, n=60, noise=FlowNoise(3.0, 0.1, 0.05), scene=scene)
    vec = clean_vectors(*(fld.flow[k] for k in "xyuv"))
    ok, score, *bbox = _faith_kernel(vec.a, vec.b, vec.c, 240.0, 180.0, 30, max_failures, 2.2e-12, seed)
    twin_score, twin_bbox = _naive_faith(vec.x, vec.y, vec.u, vec.v, 240.0, 180.0, 30, max_failures, 2.2e-12, seed)
    assert ok and score == twin_score
    np.testing.assert_allclose(bbox, twin_bbox, atol=1e-6)


@pytest.mark.parametrize("course_deg, elevation_deg", [(0.0, 0.0), (-18.0, 6.0), (15.0, -10.0), (22.0, 12.0), (-8.0, -14.0)])
def test_noise_free_foe_within_2_px(course_deg, elevation_deg):
    # Fast flight: the slow-vector cut (1 px/s) then leaves a void of under a pixel around the FOE, so the area
    # every half-plane admits is that small and any point of it is a correct answer.
    fld = _field(11, course_deg, elevation_deg, speed_mps=20.0)
    result = estimate(*(fld.flow[k] for k in "xyuv"), seed=5, iterations=2000)
    assert np.hypot(result.x_px - fld.foe_x_px, result.y_px - fld.foe_y_px) < 2.0
    assert result.bounded and result.side is None and not result.low_confidence
    assert result.method == "faith" and result.score > 0.99 and result.n_vectors == fld.flow.size


def test_noisy_field_at_paper_settings_is_within_a_few_degrees():
    fld = _field(12, 10.0, 0.0, n=1000, noise=FlowNoise())
    result = estimate(*(fld.flow[k] for k in "xyuv"), seed=0)
    assert np.hypot(result.x_px - fld.foe_x_px, result.y_px - fld.foe_y_px) < 15.0


def test_same_seed_same_answer_and_the_seed_matters():
    fld = _field(13, 5.0, 3.0, n=800, noise=FlowNoise())
    cols = [fld.flow[k] for k in "xyuv"]
    first = estimate(*cols, seed=42)
    assert estimate(*cols, seed=42) == first
    others = {(estimate(*cols, seed=s).x_px, estimate(*cols, seed=s).y_px) for s in range(5)}
    assert len(others) > 1


@pytest.mark.parametrize("course_deg, elevation_deg, side", [(42.0, 0.0, "right"), (-42.0, 5.0, "left"),
                                                              (0.0, -38.0, "up"), (5.0, 38.0, "down")])
def test_foe_outside_the_image_is_unbounded_on_its_side(course_deg, elevation_deg, side):
    fld = _field(14, course_deg, elevation_deg, n=1000)
    x, y = foe_px(CAMERA, course_deg, elevation_deg)
    assert not (0 <= x <= 240 and 0 <= y <= 180)
    cols = [fld.flow[k] for k in "xyuv"]
    plain = estimate(*cols, seed=1)
    assert not plain.bounded and plain.side == side and plain.method == "faith" and not plain.low_confidence
    fallback = estimate(*cols, seed=1, fallback_when_unbounded=True)
    assert fallback.method == "faith+fallback" and fallback.low_confidence
    assert not fallback.bounded and fallback.side == side


def test_fallback_answers_with_the_intersection_estimate():
    # Full flow, so the intersection method (which assumes it) finds the FOE exactly, outside the image too.
    fld = _field(16, 40.0, 4.0, n=500, full_flow=True)
    result = estimate(*(fld.flow[k] for k in "xyuv"), seed=2, fallback_when_unbounded=True)
    assert result.method == "faith+fallback" and result.low_confidence and result.side == "right"
    assert np.hypot(result.x_px - fld.foe_x_px, result.y_px - fld.foe_y_px) < 0.5


def test_estimate_flow_subsamples_to_max_vectors_deterministically():
    fld = _field(15, 0.0, 0.0, n=3000, noise=FlowNoise())
    settings = FoeSettings(max_vectors=500)
    result = estimate_flow(fld.flow, settings, 3, 240, 180)
    assert result.n_vectors == 500
    assert estimate_flow(fld.flow, settings, 3, 240, 180) == result


def test_feasible_region_of_two_half_planes():
    # X ≤ 100 (flow to +x at x=100) and Y ≥ 50 (flow to -y at y=50): the region left of and below them.
    a, b, c = np.array([1.0, 0.0]), np.array([0.0, -1.0]), np.array([-100.0, 50.0])
    assert feasible_region_bbox(a, b, c, 20.0, 120.0, 1e-9, 240.0, 180.0) == (0.0, 100.0, 50.0, 180.0)


@pytest.mark.parametrize("course_deg, elevation_deg", [(0.0, 0.0), (-18.0, 6.0), (15.0, -10.0)])
def test_region_holds_the_true_foe_and_the_estimate(course_deg, elevation_deg):
    fld = _field(21, course_deg, elevation_deg, n=1000, noise=FlowNoise())
    result = estimate(*(fld.flow[k] for k in "xyuv"), seed=3)
    x0, x1, y0, y1 = result.region_px
    assert x0 <= result.x_px <= x1 and y0 <= result.y_px <= y1
    # Noisy vectors (FlowNoise: ~2° of direction noise) can cut the true FOE off by a few pixels, not more.
    assert x0 - 5.0 <= fld.foe_x_px <= x1 + 5.0 and y0 - 5.0 <= fld.foe_y_px <= y1 + 5.0
    # The region is the feasible area of the vectors that hold the estimate: recomputed, it is the same box.
    vec = clean_vectors(*(fld.flow[k] for k in "xyuv"))
    assert result.region_px == feasible_region_bbox(vec.a, vec.b, vec.c, result.x_px, result.y_px, 2.2e-12, 240.0, 180.0)


def test_region_centre_answers_the_centre_of_the_region():
    fld = _field(22, 8.0, -4.0, n=1000, noise=FlowNoise())
    cols = [fld.flow[k] for k in "xyuv"]
    hull = estimate(*cols, seed=4)
    centred = estimate(*cols, seed=4, region_centre=True)
    x0, x1, y0, y1 = hull.region_px
    assert (centred.x_px, centred.y_px) == (0.5 * (x0 + x1), 0.5 * (y0 + y1))
    assert np.hypot(centred.x_px - fld.foe_x_px, centred.y_px - fld.foe_y_px) < 15.0


def test_only_faith_has_a_region():
    fld = _field(23, 0.0, 0.0, n=300)
    cols = [fld.flow[k] for k in "xyuv"]
    assert estimate(*cols, method="nesw").region_px is None
    assert estimate(*cols, method="intersections").region_px is None
    # The fallback keeps FAITH's region (its own answer has none).
    wide = _field(24, 42.0, 0.0, n=500)
    fallback = estimate(*(wide.flow[k] for k in "xyuv"), seed=1, fallback_when_unbounded=True)
    assert fallback.method == "faith+fallback" and fallback.region_px is not None and fallback.region_px[1] == 240.0
    assert estimate(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)).region_px is None
