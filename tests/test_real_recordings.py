"""The plane fit, derotation and FOE on real DAVIS240C recordings (../shared/data/real, gyro truth), the IMU-axes
calibration on analytic rotation, and the FOE side of a sideways course.

Bounds on the roll recording are loose enough for run-to-run noise (the pipeline is deterministic, so they only
move when the code does) and tight enough that the previous plane fit (15 ms burst cap, no R^2 test, 5 ms
background window: speeds 1.35-1.9x too fast) fails them; test_the_bounds_catch_the_old_fit checks exactly that.
"""

import numpy as np
import pytest

from faithpilot.bench.flow_real import rotation_figures, with_overrides, without_gyro_bias
from faithpilot.calibrate_axes import proper_axis_maps, rank_axis_maps
from faithpilot.camera import CameraModel
from faithpilot.config import load_config
from faithpilot.event_io import EcdCalib, read_any
from faithpilot.pipeline.derotation import camera_from_imu
from faithpilot.pipeline.foe.geometry import side_of_region
from faithpilot.replay import dataset_config, replay_dataset

from edges import imu_samples_for_rotation, rotating_camera

#: The roll recording's principal point, fitted from its events (data/real/README.md); f does not matter for a roll.
ROLL_CALIB = EcdCalib(200.0, 200.0, 133.7, 89.1)
#: The roll recording's x and y gyro means, deg/s: it turns about z only, and those axes vary by 0.25-0.3 deg/s
#: around them, so they are the gyro's bias (the recording has no still stretch to estimate it from).
ROLL_GYRO_BIAS_DPS = "3.08,1.10,0"
OLD_FIT = ["pipeline.flow.burst_gap_us=15000", "pipeline.flow.burst_sweeps=2.0", "pipeline.flow.min_plane_r2=0",
           "pipeline.noise.background_window_us=5000", "pipeline.flow.outlier_refits=1"]


@pytest.fixture(scope="module")
def roll(shared_data):
    events, imu, _ = read_any(shared_data / "real" / "davis240c_roll_disk")
    config, _ = dataset_config(load_config(None), ROLL_CALIB, "test", None)
    return events, without_gyro_bias(imu, ROLL_GYRO_BIAS_DPS), config


def _meets_the_goals(figures) -> list[str]:
    misses = []
    if figures.yield_per_event < 0.06:
        misses.append(f"yield {figures.yield_per_event:.3f}")
    if figures.against > 0.01:
        misses.append(f"against {figures.against:.3f}")
    for ratio in figures.ratios:
        if not 0.85 <= ratio <= 1.15:
            misses.append(f"speed ratio {ratio:.2f}")
    if figures.endpoint_error > 0.25:
        misses.append(f"endpoint error {figures.endpoint_error:.2f}")
    return misses


def test_plane_fit_matches_the_gyro_truth_on_the_roll(roll):
    events, imu, config = roll
    figures = rotation_figures(events, imu, config)
    assert _meets_the_goals(figures) == []
    assert min(figures.bin_counts) > 100  # every speed bin is populated, so its median means something
    assert figures.direction_error_deg < 10.0


def test_the_bounds_catch_the_old_fit(roll):
    events, imu, config = roll
    old = rotation_figures(events, imu, with_overrides(config, OLD_FIT))
    misses = _meets_the_goals(old)
    assert any(m.startswith("speed ratio") for m in misses) and any(m.startswith("yield") for m in misses)


def test_derotation_cancels_the_roll(roll):
    events, imu, config = roll
    assert rotation_figures(events, imu, config).derotated_over_raw <= 0.15
    # Axes that turn the roll the wrong way double it instead of cancelling it.
    flipped = with_overrides(config, ['pipeline.derotation.camera_from_imu=["+x", "-y", "-z"]'])
    assert rotation_figures(events, imu, flipped).derotated_over_raw > 1.0


def test_calibrate_finds_the_roll_axis(roll):
    events, imu, config = roll
    ranked = rank_axis_maps(events, imu, config)
    assert len(ranked) == 24
    # Only the optical axis turns, so every map with camera z = +IMU z cancels the flow and no other does.
    assert {axes[2] for _, axes in ranked[:4]} == {"+z"}
    assert ranked[3][0] < 0.15 < 0.5 < ranked[4][0]


def test_calibrate_recovers_known_axes_from_analytic_rotation():
    camera = CameraModel()
    truth = ("+y", "-z", "-x")
    omega_cam = np.array([0.6, -0.9, 0.7])
    events = rotating_camera(camera, omega_cam, 150_000, n_edges=60, jitter_us=20.0, seed=3)
    imu = imu_samples_for_rotation(omega_cam, camera_from_imu(truth), 0, 150_000)
    ranked = rank_axis_maps(events, imu, load_config(None))
    assert ranked[0][1] == truth
    assert ranked[0][0] < 0.5 * ranked[1][0]  # not a near tie: every axis turns


def test_proper_axis_maps_are_the_24_rotations():
    maps = proper_axis_maps()
    assert len(maps) == len(set(maps)) == 24
    for axes in maps:
        assert np.isclose(np.linalg.det(camera_from_imu(axes)), 1.0)


def test_side_of_region_is_the_border_the_region_lies_along():
    w, h = 240.0, 180.0
    # A band along the left border that also reaches the top and bottom: left, wherever the estimate's y is.
    assert side_of_region(0.0, 40.0, 0.0, h, 20.0, 5.0, w, h) == "left"
    assert side_of_region(0.0, 40.0, 0.0, h, 20.0, 175.0, w, h) == "left"
    # A band along the bottom: down.
    assert side_of_region(0.0, w, 150.0, h, 200.0, 165.0, w, h) == "down"
    # A corner square (equal fractions would be 30/240 along x against 30/180 along y): left.
    assert side_of_region(0.0, 30.0, 0.0, 30.0, 15.0, 15.0, w, h) == "left"
    # Inside the view: no side.
    assert side_of_region(50.0, 90.0, 40.0, 80.0, 70.0, 60.0, w, h) is None


def test_no_false_obstacle_on_the_sideways_slide(shared_data):
    events, imu, _ = read_any(shared_data / "real" / "davis240c_lateral_boxes")
    config, _ = dataset_config(load_config(None), None, None, None)
    result = replay_dataset(events, imu, config)
    batches = result.batches
    assert len(batches) > 100
    assert not batches["collision"].any()
    sides = result.foe_sides
    outside = [s for s in sides if s in ("left", "right", "up", "down")]
    assert len(outside) >= 0.9 * len(sides)
    assert max(outside.count(s) for s in set(outside)) >= 0.9 * len(sides)


@pytest.fixture(scope="module")
def roll_twin(roll):  # about 40 s of CPU: the tests using it are marked slow, so they start first under -n 2
    """The sector disk fitted from the roll recording, and its first 0.8 s simulated with the default pixels."""
    from faithpilot.bench import sim_vs_real
    from faithpilot.sim.settings import EventSimSettings

    events, imu, config = roll
    disk = sim_vs_real.fit_sector_disk(events, imu, config)
    t_end_us = 800_000
    real = events[: np.searchsorted(events["t_us"], t_end_us)]
    simulated = sim_vs_real.simulate_roll(disk, imu, config, EventSimSettings(), seed=1, t_end_us=t_end_us)
    return real, simulated, imu, config, disk


@pytest.mark.slow
def test_simulated_pixels_match_the_real_sensor_within_20_percent(roll_twin):
    """Issue 13's goal on the first half of the roll recording: every compared figure within 20 % of the real."""
    from faithpilot.bench.sim_vs_real import compare

    rows = compare(*roll_twin)
    misses = [f"{name}: real {real:.4g}, simulated {sim:.4g}" for name, real, sim in rows
              if not abs(sim / real - 1.0) <= 0.20]
    assert misses == []


@pytest.mark.slow
def test_clean_pixels_miss_the_real_burst_intervals(roll_twin):
    """The comparison can fail: the ideal pixel (sharp image, settled levels) fires an edge's events at once."""
    from faithpilot.bench.sim_vs_real import pixel_figures, simulate_roll
    from faithpilot.sim.settings import EventSimSettings

    real, _, imu, config, disk = roll_twin
    clean = simulate_roll(disk, imu, config, EventSimSettings().clean_pixels(), seed=1, t_end_us=400_000)
    real_p50 = pixel_figures(real, imu, config, disk).burst_interval_crossings[1]
    assert pixel_figures(clean, imu, config, disk).burst_interval_crossings[1] < 0.5 * real_p50
