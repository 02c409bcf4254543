"""The horizon from the accelerometer, and the floor left out of clustering, against analytic scenes."""

import math

import numpy as np
import pytest

from faithpilot.camera import CameraModel, CameraSettings
from faithpilot.pipeline.clustering import NOISE, cluster
from faithpilot.pipeline.horizon import HorizonState, camera_down, under_flight_level
from faithpilot.pipeline.settings import ClusteringSettings, HorizonSettings, TtcSettings
from faithpilot.pipeline.ttc import time_to_contact
from faithpilot.queues import DROPS
from faithpilot.types import G_MPS2, IMU_DTYPE, make_flow

#: The DVS240's IMU axes: x left, y up, z along the lens (pipeline.derotation.camera_from_imu's default).
AXES = ("-x", "-y", "+z")
CAMERA = CameraModel.from_settings(CameraSettings())
#: A cut of pipeline.horizon.max_below_deg (the default, 90, keeps every vector).
CUT_DEG = 12.0


def imu_at_pitch(pitch_down_rad: float, n: int = 20, t0_us: int = 0, magnitude_mps2: float = G_MPS2) -> np.ndarray:
    """A still camera pitched down: the specific force points up, i.e. along IMU +y tilted towards the lens."""
    imu = np.zeros(n, IMU_DTYPE)
    imu["t_us"] = t0_us + np.arange(n) * 1000
    imu["ay_mps2"] = magnitude_mps2 * math.cos(pitch_down_rad)
    imu["az_mps2"] = -magnitude_mps2 * math.sin(pitch_down_rad)
    return imu


def horizon_row_px(down: np.ndarray) -> float:
    """The image row of the horizon at the centre column: the ray (0, yn, 1) perpendicular to down."""
    return CAMERA.cy_px + CAMERA.fy_px * (-down[2] / down[1])


@pytest.mark.parametrize("pitch_deg", [0.0, 6.0, 20.0])
def test_down_and_horizon_row_of_a_pitched_camera(pitch_deg):
    state = HorizonState()
    state.update(imu_at_pitch(math.radians(pitch_deg)), AXES, 200.0)
    down = camera_down(state, HorizonSettings())
    assert down == pytest.approx([0.0, math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))], abs=1e-9)
    # Pitched down, the camera sees the horizon above its centre row.
    assert horizon_row_px(down) == pytest.approx(CAMERA.cy_px - CAMERA.fy_px * math.tan(math.radians(pitch_deg)))


def test_under_flight_level_at_the_angle_below_the_horizon():
    down = np.array([0.0, 1.0, 0.0])  # level
    rows_deg = np.array([-10.0, 0.0, CUT_DEG - 0.5, CUT_DEG + 0.5, 30.0])
    y = CAMERA.cy_px + CAMERA.fy_px * np.tan(np.radians(rows_deg))
    flow = make_flow(np.full(y.size, CAMERA.cx_px), y, np.ones(y.size), np.zeros(y.size))
    assert under_flight_level(flow, down, CAMERA, CUT_DEG).tolist() == [False, False, False, True, True]
    assert not under_flight_level(flow, down, CAMERA, 90.0).any()


def test_accelerating_gives_no_horizon_and_is_counted():
    state = HorizonState()
    state.update(imu_at_pitch(0.0, magnitude_mps2=G_MPS2 + 3.0), AXES, 0.0)
    before = DROPS["horizon.no_gravity"]
    assert camera_down(state, HorizonSettings(accel_tolerance_mps2=2.0)) is None
    assert DROPS["horizon.no_gravity"] == before + 1
    assert camera_down(HorizonState(), HorizonSettings()) is None  # no sample yet
    assert DROPS["horizon.no_gravity"] == before + 2


def test_low_pass_weighs_a_change_by_the_time_it_spans():
    state = HorizonState()
    state.update(imu_at_pitch(0.0, n=1, t0_us=0), AXES, 100.0)
    tilted = imu_at_pitch(math.radians(30.0), n=1, t0_us=50_000)
    state.update(tilted, AXES, 100.0)
    keep = math.exp(-0.5)
    level_cam = np.array([0.0, -G_MPS2, 0.0])
    tilted_cam = np.array([0.0, -G_MPS2 * math.cos(math.radians(30.0)), -G_MPS2 * math.sin(math.radians(30.0))])
    assert state.specific_force_cam_mps2 == pytest.approx(keep * level_cam + (1 - keep) * tilted_cam)
    state.update(imu_at_pitch(0.0, n=1, t0_us=10_000), AXES, 100.0)  # older than the newest: ignored
    assert state.t_us == 50_000



def test_samples_already_blended_are_not_blended_again():
    """A batch in flight carries the batches before it as gyro history: those samples count once."""
    first = imu_at_pitch(0.0, n=10, t0_us=0)
    tilted = imu_at_pitch(math.radians(30.0), n=10, t0_us=10_000)
    once, overlapping = HorizonState(), HorizonState()
    once.update(first, AXES, 100.0)
    once.update(tilted, AXES, 100.0)
    overlapping.update(first, AXES, 100.0)
    overlapping.update(np.concatenate([first, tilted]), AXES, 100.0)  # the new batch with its history
    assert overlapping.specific_force_cam_mps2 == pytest.approx(once.specific_force_cam_mps2, abs=1e-12)
    assert overlapping.t_us == once.t_us == 19_000
    before = overlapping.specific_force_cam_mps2.copy()
    overlapping.update(tilted, AXES, 100.0)  # nothing new
    assert overlapping.specific_force_cam_mps2 == pytest.approx(before, abs=1e-12)

def floor_pole_and_wall(speed_mps=1.5, height_m=1.0, pole_x_m=(0.1, 0.5), pole_depth_m=3.0, wall_depth_m=10.0):
    """Full flow of a level camera flying forward over a textured floor, towards a pole, before a wall: every
    pixel on a 3 px grid sees the nearest of the three; the FOE is the image centre. -> (flow, which: 0 floor,
    1 pole, 2 wall, depth along the optical axis, m)."""
    xs, ys = np.meshgrid(np.arange(0.0, 240.0, 3.0), np.arange(0.0, 180.0, 3.0))
    xn, yn = CAMERA.rays(xs.ravel(), ys.ravel())
    depth = np.full(xn.shape, wall_depth_m)
    which = np.full(xn.shape, 2)
    on_pole = (xn * pole_depth_m >= pole_x_m[0]) & (xn * pole_depth_m <= pole_x_m[1]) & (yn * pole_depth_m <= height_m)
    depth[on_pole], which[on_pole] = pole_depth_m, 1
    with np.errstate(divide="ignore"):
        floor_depth = np.where(yn > 0, height_m / yn, np.inf)
    on_floor = floor_depth < depth
    depth[on_floor], which[on_floor] = floor_depth[on_floor], 0
    ttc_s = depth / speed_mps
    x, y = xs.ravel(), ys.ravel()
    flow = make_flow(x, y, (x - CAMERA.cx_px) / ttc_s, (y - CAMERA.cy_px) / ttc_s)
    return flow, which, depth


def test_the_floor_chains_the_pole_into_the_view_unless_left_out():
    flow, which, depth_m = floor_pole_and_wall()
    ttc_s = time_to_contact(flow, CAMERA.cx_px, CAMERA.cy_px, TtcSettings())
    settings = ClusteringSettings(max_points=100_000)
    pole_columns = flow["x"][which == 1]

    def pole_cluster_width_px(labels):
        label = np.bincount(labels[(which == 1) & (labels >= 0)]).argmax()
        return float(np.ptp(flow["x"][labels == label]))

    everything = cluster(flow, ttc_s, settings, 240, 180)
    # The floor at the pole's foot has the pole's TTC, and its TTC runs on to the horizon: one cluster.
    assert pole_cluster_width_px(everything) > 0.9 * 240
    under = under_flight_level(flow, np.array([0.0, 1.0, 0.0]), CAMERA, CUT_DEG)
    # The floor (1 m below) nearer along the ray than where it is seen CUT_DEG below the horizon, none beyond.
    xn, yn = CAMERA.rays(flow["x"], flow["y"])
    range_m = depth_m * np.sqrt(xn ** 2 + yn ** 2 + 1.0)
    near_floor = (which == 0) & (range_m < 1.0 / math.sin(math.radians(CUT_DEG)))
    assert under[near_floor].all() and not under[(which == 0) & ~near_floor].any()
    assert not under[(which == 1) & (flow["y"] <= CAMERA.cy_px)].any()
    above = cluster(flow, ttc_s, settings, 240, 180, eligible=~under)
    assert (above[under] == NOISE).all()
    assert pole_cluster_width_px(above) <= np.ptp(pole_columns) + 6.0


def test_eligible_of_the_wrong_shape_is_refused():
    flow, _, _ = floor_pole_and_wall()
    with pytest.raises(ValueError, match="eligible"):
        cluster(flow, np.ones(flow.size), ClusteringSettings(), 240, 180, eligible=np.ones(3, dtype=bool))
