import numpy as np
import pytest
from hypothesis import given, settings as hsettings
from hypothesis import strategies as st

from edges import imu_samples_for_rotation, pixel_rays, rotate_vectors, rotating_camera
from faithpilot.camera import CameraModel
from faithpilot.pipeline.derotation import (
    STALE_GYRO_LIMIT_US,
    camera_from_imu,
    camera_rates_radps,
    derotate,
    rotational_flow,
)
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.pipeline.settings import DerotationSettings, FlowSettings
from faithpilot.types import FLOW_DTYPE, IMU_DTYPE, empty_flow, empty_imu, make_flow

CAMERA = CameraModel()
WHOLE_WINDOW = DerotationSettings(gyro_window_us=0)


def imu(t_us, gx, gy, gz):
    out = np.zeros(len(t_us), dtype=IMU_DTYPE)
    out["t_us"], out["gx_radps"], out["gy_radps"], out["gz_radps"] = t_us, gx, gy, gz
    return out


def test_default_axis_map_flips_the_imu_y_axis():
    assert np.array_equal(camera_from_imu(("+x", "-y", "+z")), np.diag([1.0, -1.0, 1.0]))
    m = camera_from_imu(("-z", "+x", "-y"))
    assert np.array_equal(m @ np.array([1.0, 2.0, 3.0]), [-3.0, 1.0, -2.0])
    with pytest.raises(ValueError, match="exactly once"):
        camera_from_imu(("+x", "+x", "+z"))


def test_rates_are_the_window_mean_in_the_optical_frame():
    t_us = [0, 1000, 2000, 3000, 9000]
    samples = imu(t_us, [1.0, 2.0, 3.0, 4.0, 100.0], [0.5, 0.5, 0.5, 0.5, 0.0], [0.0, 0.0, 0.0, 3.0, 0.0])
    # Samples at 1000..3000 fall in [1000, 3000]: mean (3, 0.5, 1) in the IMU frame; optical x, y = -IMU x, y.
    assert np.allclose(camera_rates_radps(samples, 1000, 3000, WHOLE_WINDOW), [-3.0, -0.5, 1.0])
    # gyro_window_us clips the window to its last 1500 us: samples 2000 and 3000.
    clipped = DerotationSettings(gyro_window_us=1500)
    assert np.allclose(camera_rates_radps(samples, 0, 3000, clipped), [-3.5, -0.5, 1.5])


def test_no_sample_in_window_uses_a_recent_older_one_or_zeros():
    samples = imu([0, 10_000], [1.0, 2.0], [0.0, 0.0], [0.0, 0.0])
    fresh = camera_rates_radps(samples, 10_001 + STALE_GYRO_LIMIT_US - 1, 10_001 + STALE_GYRO_LIMIT_US, WHOLE_WINDOW)
    assert np.allclose(fresh, [-2.0, 0.0, 0.0])  # the newest older sample, not the first
    stale = camera_rates_radps(samples, 10_001 + STALE_GYRO_LIMIT_US, 20_000 + STALE_GYRO_LIMIT_US, WHOLE_WINDOW)
    assert np.array_equal(stale, np.zeros(3))
    assert np.array_equal(camera_rates_radps(empty_imu(), 0, 1000, WHOLE_WINDOW), np.zeros(3))
    assert np.array_equal(camera_rates_radps(samples, 0, 20_000, DerotationSettings(enabled=False)), np.zeros(3))


def test_non_finite_samples_are_dropped():
    samples = imu([0, 100, 200], [1.0, np.nan, 3.0], [0.0, 0.0, np.inf], [0.0, 0.0, 0.0])
    assert np.allclose(camera_rates_radps(samples, 0, 200, WHOLE_WINDOW), [-1.0, 0.0, 0.0])


def test_rates_equal_numpy_means_bit_for_bit():
    # The kernel sums in sample order as numpy's row mean does: the same float64 bits, stale fallback and drops too.
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(0, 200))
        samples = imu(rng.integers(0, 100_000, n), *(rng.standard_normal((3, n)) * 10.0 ** rng.uniform(-3, 1)))
        samples["gy_radps"][rng.random(n) < 0.05] = np.nan
        t0, t1 = (int(t) for t in np.sort(rng.integers(0, 120_000, 2)))
        gyro = np.stack([samples[f"g{a}_radps"] for a in "xyz"], axis=1)
        finite = np.isfinite(gyro).all(axis=1)
        t_us, gyro = samples["t_us"][finite], gyro[finite]
        inside = (t_us >= t0) & (t_us <= t1)
        older = np.flatnonzero((t_us < t0) & (t_us >= t0 - STALE_GYRO_LIMIT_US))
        if inside.any():
            want = camera_from_imu(WHOLE_WINDOW.camera_from_imu) @ gyro[inside].mean(axis=0)
        elif older.size:
            want = camera_from_imu(WHOLE_WINDOW.camera_from_imu) @ gyro[older[np.argmax(t_us[older])]]
        else:
            want = np.zeros(3)
        assert camera_rates_radps(samples, t0, t1, WHOLE_WINDOW).tobytes() == want.tobytes()


def test_bad_window_and_dtype_raise():
    with pytest.raises(ValueError, match="before it starts"):
        camera_rates_radps(empty_imu(), 10, 5, WHOLE_WINDOW)
    with pytest.raises(ValueError, match="IMU_DTYPE"):
        camera_rates_radps(np.zeros(3), 0, 5, WHOLE_WINDOW)
    with pytest.raises(ValueError, match="FLOW_DTYPE"):
        derotate(np.zeros(3), np.zeros(3), CAMERA)
    with pytest.raises(ValueError, match="3 finite rates"):
        derotate(empty_flow(), [0.0, np.nan, 0.0], CAMERA)


@pytest.mark.parametrize("omega", [(0.7, 0, 0), (0, 0.7, 0), (0, 0, 0.7), (0.3, -0.5, 0.9)])
def test_rotational_flow_matches_a_rendered_rotation(omega):
    # Distant points along the pixel rays; the camera turns by exp(dt [omega]x), so a point seen along r at t=0 is
    # at R(dt)^T r in camera coordinates. Central differences of its projection give the image velocity.
    omega = np.array(omega)
    _, _, rays = pixel_rays(CAMERA)
    rays = rays[::97]
    rate = np.linalg.norm(omega)
    dt = 1e-4

    def project(t):
        p = rotate_vectors(rays, omega / rate, -rate * t)  # R(t)^T r: rotate by minus the camera's angle
        return CAMERA.fx_px * p[:, 0] / p[:, 2] + CAMERA.cx_px, CAMERA.fy_px * p[:, 1] / p[:, 2] + CAMERA.cy_px

    (x1, y1), (x0, y0) = project(dt), project(-dt)
    u_true, v_true = (x1 - x0) / (2 * dt), (y1 - y0) / (2 * dt)
    x, y = project(0.0)
    u, v = rotational_flow(x, y, omega, CAMERA)
    assert np.allclose(u, u_true, rtol=1e-5, atol=1e-3) and np.allclose(v, v_true, rtol=1e-5, atol=1e-3)


def test_rotation_signs():
    cx, cy = CAMERA.cx_px, CAMERA.cy_px
    u, _ = rotational_flow(cx, cy, [0.0, 0.5, 0.0], CAMERA)  # yaw right: the scene slides left
    _, v = rotational_flow(cx, cy, [0.5, 0.0, 0.0], CAMERA)  # optical +x: the view tilts up, the scene slides down
    assert u == pytest.approx(-0.5 * CAMERA.fx_px) and v == pytest.approx(0.5 * CAMERA.fy_px)
    u, v = rotational_flow([cx + 50.0], [cy], [0.0, 0.0, 1.0], CAMERA)  # roll about the lens axis
    assert u[0] == pytest.approx(0.0) and v[0] == pytest.approx(-50.0 * CAMERA.fy_px / CAMERA.fx_px)


def test_derotate_by_hand():
    # At the principal point yaw rate 0.1 rad/s gives rot = (-0.1 fx, 0) = (-21.291, 0) px/s.
    cx, cy = CAMERA.cx_px, CAMERA.cy_px
    flow = make_flow([cx] * 4, [cy] * 4, [10.0, -10.0, 0.0, 0.0], [0.0, 0.0, 5.0, 0.0], t_us=[1, 2, 3, 4])
    out = derotate(flow, [0.0, 0.1, 0.0], CAMERA)
    assert out.dtype == FLOW_DTYPE and out["t_us"].tolist() == [1, 2, 3, 4]
    rot = 0.1 * CAMERA.fx_px
    # (10, 0): normal magnitude 10 - rot.n = 10 + 21.291. (-10, 0): 10 - 21.291 < 0, so the vector reverses.
    assert np.allclose(out["u"], [10 + rot, rot - 10, 0.0, 0.0], atol=1e-4)
    # (0, 5) is perpendicular to the rotational flow: unchanged. The zero vector has no normal: stays zero.
    assert np.allclose(out["v"], [0.0, 0.0, 5.0, 0.0])
    assert np.array_equal(flow["u"], [10.0, -10.0, 0.0, 0.0])  # input untouched


def _rotation_flow(omega_cam, seed):
    events = rotating_camera(CAMERA, omega_cam, 150_000, n_edges=40, jitter_us=10, seed=seed)
    return normal_flow(events, FlowState.create(240, 180), FlowSettings(), CAMERA)


@pytest.mark.parametrize("omega_cam", [(0.4, -0.6, 1.0), (-0.8, 0.3, -0.2)])
def test_pure_rotation_derotates_to_near_zero(omega_cam):
    omega_cam = np.array(omega_cam)
    settings = DerotationSettings(gyro_window_us=0)
    samples = imu_samples_for_rotation(omega_cam, camera_from_imu(settings.camera_from_imu), 0, 150_000)
    flow = _rotation_flow(omega_cam, seed=11)
    assert len(flow) > 20_000
    omega = camera_rates_radps(samples, 0, 150_000, settings)
    assert np.allclose(omega, omega_cam)
    before = np.hypot(flow["u"], flow["v"])
    out = derotate(flow, omega, CAMERA)
    after = np.hypot(out["u"], out["v"])
    assert np.median(after) < 0.02 * np.median(before)
    assert np.mean(after < 0.05 * before) > 0.9
    # The same gyro read with the IMU's y axis taken as optical y (the libcaer frame unmapped) does not cancel.
    unmapped = DerotationSettings(gyro_window_us=0, camera_from_imu=("+x", "+y", "+z"))
    wrong = camera_rates_radps(samples, 0, 150_000, unmapped)
    assert np.median(np.hypot(*[derotate(flow, wrong, CAMERA)[c] for c in ("u", "v")])) > 0.3 * np.median(before)


finite = st.floats(-1e4, 1e4, allow_nan=False)


@hsettings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, finite), max_size=30), st.tuples(finite, finite, finite))
def test_derotate_never_raises_and_keeps_vectors(rows, omega):
    flow = make_flow(*zip(*rows)) if rows else empty_flow()
    out = derotate(flow, omega, CAMERA)
    assert out.dtype == FLOW_DTYPE and len(out) == len(flow)
    # Every output vector is parallel (or antiparallel) to its input.
    cross = out["u"].astype(float) * flow["v"] - out["v"].astype(float) * flow["u"]
    scale = np.hypot(out["u"], out["v"]).astype(float) * np.hypot(flow["u"], flow["v"]) + 1.0
    assert np.all(np.abs(cross) <= 1e-5 * scale)


@hsettings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-10**6, 10**6), finite, finite, finite), max_size=20),
    st.integers(-10**6, 10**6),
    st.integers(0, 10**6),
)
def test_camera_rates_never_raise(rows, t0, length):
    samples = imu(*zip(*rows)) if rows else empty_imu()
    omega = camera_rates_radps(samples, t0, t0 + length, DerotationSettings())
    assert omega.shape == (3,) and np.isfinite(omega).all()


def test_a_mirror_image_axis_map_is_refused():
    from faithpilot.config import ConfigError, parse_config

    with pytest.raises(ConfigError, match="mirror image"):
        parse_config({"pipeline": {"derotation": {"camera_from_imu": ["+x", "-y", "+z"]}}})
    DerotationSettings(camera_from_imu=("-x", "-y", "+z"))  # a 180° turn about the lens: fine
    DerotationSettings(camera_from_imu=("-z", "+x", "-y"))
