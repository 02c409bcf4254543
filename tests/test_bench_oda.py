"""`faithpilot bench oda`: the course scoring against analytic truth, the replay's batches without an estimate, and
a short rendered stretch of the vendored trial 3 (tests/data, so no ../shared is needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from faithpilot.bench.oda import CourseScore, course_angles_deg, rendered_events, score_course, score_replay, trial_imu
from faithpilot.camera import CameraModel
from faithpilot.config import FaithpilotConfig
from faithpilot.sim.settings import EventSimSettings
from faithpilot.sim.trajectory import OdaTrajectory
from faithpilot.types import EVENT_DTYPE

CAMERA = CameraModel()


def _pixel_at(azimuth_deg, elevation_deg):
    """The undistorted pixel whose ray has this azimuth and elevation (camera frame, x right, y down)."""
    xn = np.tan(np.radians(azimuth_deg))
    yn = np.tan(np.radians(elevation_deg)) * np.hypot(xn, 1.0)
    return CAMERA.cx_px + CAMERA.fx_px * xn, CAMERA.cy_px + CAMERA.fy_px * yn


def test_course_angles_of_known_rays():
    az = np.array([-25.0, 0.0, 10.0, 40.0])
    el = np.array([5.0, -20.0, 0.0, 12.0])
    got_az, got_el = course_angles_deg(*_pixel_at(az, el), CAMERA)
    np.testing.assert_allclose(got_az, az, atol=1e-9)
    np.testing.assert_allclose(got_el, el, atol=1e-9)
    # The principal point is straight ahead; fx px to the right of it is 45°.
    np.testing.assert_allclose(course_angles_deg(CAMERA.cx_px + CAMERA.fx_px, CAMERA.cy_px, CAMERA), (45.0, 0.0))


def test_score_course_against_known_errors():
    true_az, true_el = np.array([5.0, -10.0, 20.0, 0.0, 3.0, 8.0]), np.array([2.0, -4.0, 10.0, 0.0, 1.0, 1.0])
    d_az, d_el = np.array([3.0, -4.0, 1.0, 9.0, 50.0, 50.0]), np.array([-1.0, 6.0, 2.0, -3.0, 50.0, 50.0])
    est_x, est_y = _pixel_at(true_az + d_az, true_el + d_el)
    true_x, true_y = _pixel_at(true_az, true_el)
    est_x[4] = np.nan  # no estimate in batch 4
    speed = np.array([1.0, 0.8, 0.5, 0.31, 1.0, 0.1])  # batch 5: hovering, its course is not scored
    score = score_course(est_x, est_y, true_x, true_y, CAMERA, speed, min_speed_mps=0.3)
    assert score.n_batches == 6 and score.n_scored == 4
    np.testing.assert_allclose(score.horizontal_deg, [3.0, 4.0, 1.0, 9.0], atol=1e-9)
    np.testing.assert_allclose(score.vertical_deg, [1.0, 6.0, 2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(score.horizontal, (4.25, np.std([3.0, 4.0, 1.0, 9.0]), 3.5), atol=1e-9)
    # A truth without a forward course (NaN) is not scored either; without speeds every finite pair is.
    true_x[0] = np.nan
    assert score_course(est_x, est_y, true_x, true_y, CAMERA).n_scored == 4
    merged = CourseScore.merge([score, score])
    assert merged.n_batches == 12 and merged.n_scored == 8 and merged.horizontal[0] == pytest.approx(4.25)
    assert all(math.isnan(v) for v in CourseScore(np.zeros(0), np.zeros(0), 3).vertical)


def test_replay_scores_no_batch_without_an_estimate(oda_data):
    """A batch without events has no FOE: the estimator's placeholder (the view's centre) is neither reported nor
    scored against the mocap course."""
    from faithpilot.replay import replay_dataset

    mocap = OdaTrajectory.from_csv(oda_data / "oda_sample_3" / "optitrack.csv")
    imu = trial_imu(oda_data / "oda_sample_3", "render", mocap, 3.0, seed=0)
    rng = np.random.default_rng(3)
    t_us = np.sort(np.concatenate([rng.integers(2_000_000, 2_060_000, 3000), rng.integers(2_200_000, 2_260_000, 3000)]))
    events = np.zeros(t_us.size, dtype=EVENT_DTYPE)
    events["t_us"], events["x"], events["y"] = t_us, rng.integers(0, 240, t_us.size), rng.integers(0, 180, t_us.size)
    events["p"] = rng.choice([-1, 1], t_us.size)
    result = replay_dataset(events, imu, FaithpilotConfig(), mocap)
    empty = result.batches["events_stop"] == result.batches["events_start"]
    assert empty.sum() >= 5 and np.isfinite(result.true_foe_px[empty]).all()
    assert np.isnan(result.batches["foe_x_px"][empty]).all() and np.isnan(result.course_error_deg[empty]).all()
    assert all(result.foe_sides[i] == "none" for i in np.flatnonzero(empty))


def test_rendered_stretch_is_scored_and_cached(oda_data, tmp_path):
    """0.5 s of trial 3 in full flight, rendered with the default pixels, through the pipeline with the rendered
    path's IMU: most batches are scored, the horizontal course is found within a loose bound, and the render is
    read back from the cache (a different pixel model is not)."""
    trial, overview = oda_data / "oda_sample_3", oda_data / "oda_trial_overview.csv"
    mocap = OdaTrajectory.from_csv(trial / "optitrack.csv")
    settings = EventSimSettings()
    events, cached = rendered_events(trial, overview, 3, 2.5, 1, settings, tmp_path, start_s=2.0)
    assert not cached and events.size > 10_000
    assert events["t_us"].min() >= 2_000_000 and events["t_us"].max() <= 2_500_000
    again, cached = rendered_events(trial, overview, 3, 2.5, 1, settings, tmp_path, start_s=2.0)
    assert cached and np.array_equal(again, events)
    assert not rendered_events(trial, overview, 3, 2.02, 1, settings.clean_pixels(), tmp_path, start_s=2.0)[1]
    scores, replay = score_replay(events, trial_imu(trial, "render", mocap, 2.5, seed=1), mocap, FaithpilotConfig())
    score = scores["batch"]
    assert score.n_batches == 25 and score.n_scored >= 18
    # The paper's schedule: one estimate per 200 ms of flow, 2 whole windows in 0.5 s.
    assert scores["5 Hz"].n_batches == 2 and scores["5 Hz"].n_scored == 2
    # The scored truth is the mocap course in view (trial 3 at 2.0-2.5 s: from 8° right to 3° left of the axis).
    true_az, _ = course_angles_deg(replay.true_foe_px[:, 0], replay.true_foe_px[:, 1], CAMERA)
    assert true_az[0] > 6.0 and true_az[-1] < -2.0 and np.all(np.diff(true_az) < 0)
    assert score.horizontal[2] < 15.0
    # With a flow window the stages see earlier batches' vectors again; the schedule still takes each vector once,
    # so its estimates are those of the same flow without the window.
    windowed = FaithpilotConfig.model_validate({"pipeline": {"flow_window_ms": 100.0}})
    windowed_scores, _ = score_replay(events, trial_imu(trial, "render", mocap, 2.5, seed=1), mocap, windowed)
    assert windowed_scores["5 Hz"].horizontal == scores["5 Hz"].horizontal


def test_windowed_foe_estimates_once_per_window_on_all_its_flow():
    """Radial flow from a known FOE in the first 4 batches of a window of 5 (its last batch empty): one estimate per
    window, at its last batch, from all the window's flow, near the truth; a window without flow has no estimate;
    a trailing partial window none either."""
    from faithpilot.bench.oda import windowed_foe
    from faithpilot.pipeline.settings import FoeSettings
    from faithpilot.types import FLOW_DTYPE

    rng = np.random.default_rng(7)
    foe = np.array([150.0, 70.0])

    def radial(n):
        flow = np.zeros(n, dtype=FLOW_DTYPE)
        flow["x"], flow["y"] = rng.uniform(0, 240, n), rng.uniform(0, 180, n)
        flow["u"], flow["v"] = (flow["x"] - foe[0]) * 0.5, (flow["y"] - foe[1]) * 0.5
        return flow

    flows = [radial(60) for _ in range(4)] + [radial(0) for _ in range(6)] + [radial(60) for _ in range(3)]
    ends, x, y = windowed_foe(flows, FoeSettings(), CAMERA, 5)
    np.testing.assert_array_equal(ends, [4, 9])
    assert abs(x[0] - foe[0]) < 10.0 and abs(y[0] - foe[1]) < 10.0
    assert np.isnan(x[1]) and np.isnan(y[1])


def test_simulated_trial_folder_carries_the_imu_of_the_rendered_path(oda_data, tmp_path):
    """`python -m faithpilot.sim.oda` pairs the rendered events with an IMU along the same (smoothed) mocap path, so a
    replay derotates what the events hold; the recorded imu.csv, which does not follow that path, is kept beside."""
    from faithpilot.oda_io import read_imu_csv
    from faithpilot.sim.imu_sim import simulate_imu
    from faithpilot.sim.oda import simulate_trial
    from faithpilot.sim.settings import ImuSimSettings

    trial = oda_data / "oda_sample_3"
    simulate_trial(trial, oda_data / "oda_trial_overview.csv", 3, tmp_path, 0.2, seed=4)
    imu = read_imu_csv(tmp_path / "imu.csv")
    exact = simulate_imu(OdaTrajectory.from_csv(trial / "optitrack.csv"), 0, 300_000, ImuSimSettings(), None)
    gyro = np.stack([imu[f"g{a}_radps"] for a in "xyz"], axis=1)
    np.testing.assert_array_equal(imu["t_us"], exact["t_us"])
    rms = np.sqrt(np.mean((gyro - np.stack([exact[f"g{a}_radps"] for a in "xyz"], axis=1)) ** 2))
    assert rms < 0.02  # sim.toml's gyro noise 0.005, bias 0.002 rad/s; the recorded one is 0.13 rad/s rms off in flight
    assert (tmp_path / "imu_recorded.csv").read_bytes() == (trial / "imu.csv").read_bytes()


def test_cache_key_follows_the_renderer_source(oda_data, tmp_path, monkeypatch):
    """A cached render is not reused once the simulator's code (or the base scene) changes."""
    from faithpilot.bench import oda

    source = tmp_path / "event_sim.py"
    source.write_text("a = 1\n")
    monkeypatch.setattr(oda, "SIM_SOURCES", (source,))
    args = (oda_data / "oda_sample_3", oda_data / "oda_trial_overview.csv", 3, 1.0, 1, EventSimSettings(), 0.0)
    before = oda._cache_key(*args)
    assert oda._cache_key(*args) == before
    source.write_text("a = 2\n")
    assert oda._cache_key(*args) != before
