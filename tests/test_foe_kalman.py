"""The FoeTracker on synthetic measurement streams with known truth."""

import copy
import math

import numpy as np

from faithpilot.pipeline.foe import FoeResult, FoeTracker
from faithpilot.pipeline.settings import FoeSettings

PERIOD_US = 20_000


def _measurement(x_px, y_px, low_confidence=False):
    return FoeResult(x_px, y_px, 1.0, True, None, "faith", low_confidence, 100)


def _track(tracker, xs, ys, flags=None):
    flags = flags if flags is not None else [False] * len(xs)
    out = [tracker.update(_measurement(x, y, f), k * PERIOD_US) for k, (x, y, f) in enumerate(zip(xs, ys, flags))]
    return np.array([r.x_px for r in out]), np.array([r.y_px for r in out])


def test_kalman_reduces_jitter_on_a_constant_course():
    rng = np.random.default_rng(0)
    xs = 150.0 + rng.normal(0.0, 10.0, 400)
    ys = 80.0 + rng.normal(0.0, 10.0, 400)
    fx, fy = _track(FoeTracker(FoeSettings()), xs, ys)
    settled = slice(100, None)
    # Default tuning (2000 px/s² process noise) keeps the track agile for dodges: spread halves, while the
    # batch-to-batch jitter the decision logic sees drops about four times.
    for raw, filtered in ((xs, fx), (ys, fy)):
        assert np.std(filtered[settled]) < 0.6 * np.std(raw[settled])
        assert np.std(np.diff(filtered[settled])) < 0.35 * np.std(np.diff(raw[settled]))
    assert abs(np.mean(fx[settled]) - 150.0) < 3.0 and abs(np.mean(fy[settled]) - 80.0) < 3.0


def test_kalman_follows_a_moving_course_without_lag_bias():
    t_s = np.arange(300) * PERIOD_US * 1e-6
    truth = 120.0 + 30.0 * t_s  # 30 px/s drift
    rng = np.random.default_rng(1)
    fx, _ = _track(FoeTracker(FoeSettings()), truth + rng.normal(0, 5.0, truth.size), np.full(truth.size, 80.0))
    assert abs(np.mean(fx[100:] - truth[100:])) < 2.0


def test_low_confidence_and_non_finite_measurements_move_the_track_less():
    settings = FoeSettings()
    steady = [150.0] * 50
    normal, low = FoeTracker(settings), FoeTracker(settings)
    _track(normal, steady, [80.0] * 50)
    _track(low, steady, [80.0] * 50)
    t_us = 50 * PERIOD_US
    jump_normal = normal.update(_measurement(200.0, 80.0), t_us).x_px - 150.0
    jump_low = low.update(_measurement(200.0, 80.0, low_confidence=True), t_us).x_px - 150.0
    assert 0.0 < jump_low < 0.5 * jump_normal
    nan = normal.update(_measurement(math.nan, math.nan), t_us + PERIOD_US)
    assert math.isfinite(nan.x_px) and math.isfinite(nan.y_px)
    # The placeholder of an empty batch (image centre, no vectors) does not pull the track to the centre.
    placeholder = FoeResult(120.0, 90.0, 0.0, False, None, "faith", True, 0)
    twin = copy.deepcopy(normal)
    predicted = twin.update(_measurement(math.nan, math.nan), t_us + 2 * PERIOD_US)
    assert normal.update(placeholder, t_us + 2 * PERIOD_US).x_px == predicted.x_px


def test_first_estimate_passes_through_and_nan_before_it_is_returned_unchanged():
    tracker = FoeTracker(FoeSettings())
    first_nan = tracker.update(_measurement(math.nan, 1.0), 0)
    assert math.isnan(first_nan.x_px)
    assert tracker.update(_measurement(100.0, 90.0), 1000) == _measurement(100.0, 90.0)
