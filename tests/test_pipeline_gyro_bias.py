"""faithpilot.pipeline.gyro_bias: the bias estimated while disarmed and still, against a known truth; held while
armed; subtracted before derotation; on the real DAVIS240C recordings (read from ../shared only)."""

import logging
import math
from contextlib import contextmanager

import numpy as np
import pytest
import structlog
from structlog.testing import capture_logs

from edges import imu_samples_for_rotation, rotating_camera
from faithpilot.analytic_scene import still_imu
from faithpilot.camera import CameraModel
from faithpilot.config import ConfigError, parse_config
from faithpilot.event_io import read_ecd_folder
from faithpilot.pipeline.derotation import camera_from_imu, camera_rates_radps, derotate
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.pipeline.gyro_bias import GyroBiasEstimator, estimate_bias
from faithpilot.pipeline.settings import DerotationSettings, FlowSettings, GyroBiasSettings
from faithpilot.queues import DROPS

from conftest import SHARED_DATA

REAL = SHARED_DATA / "real"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"licence not stated; read from ../shared only ({REAL} "
                                                          "is absent)")
GYRO = ("gx_radps", "gy_radps", "gz_radps")
ACCEL = ("ax_mps2", "ay_mps2", "az_mps2")
BIAS = np.array([0.05, -0.08, 0.02])  # rad/s: 2.9, -4.6, 1.1 °/s, the size of the real DAVIS240C's
NOISE_RADPS = 0.003
SETTINGS = GyroBiasSettings()


@contextmanager
def captured_logs():
    """capture_logs at every level: an earlier test may have left structlog filtering out info (replay's CLI
    configures it at warning)."""
    saved = structlog.get_config()
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.DEBUG))
    try:
        with capture_logs() as logs:
            yield logs
    finally:
        structlog.configure(**saved)


def gyro(imu):
    return np.stack([imu[name] for name in GYRO], axis=1)


def noisy_imu(t0_us, t1_us, bias=BIAS, seed=0, rate_hz=1000.0):
    """Still samples (gravity on the IMU's -y) with a gyro bias and white noise on every axis."""
    imu = still_imu(t0_us, t1_us, rate_hz)
    rng = np.random.default_rng(seed)
    for i, name in enumerate(GYRO):
        imu[name] = bias[i] + rng.normal(0.0, NOISE_RADPS, imu.size)
    for name in ACCEL:
        imu[name] += rng.normal(0.0, 0.05, imu.size)
    return imu


def moving_imu(t0_us, t1_us, bias=BIAS, seed=1):
    """The same IMU turning: 0.3 rad/s sinusoids at 1.5 Hz on every axis, and a swing of 1 m/s² of acceleration."""
    imu = noisy_imu(t0_us, t1_us, bias, seed)
    t_s = imu["t_us"] * 1e-6
    for i, name in enumerate(GYRO):
        imu[name] += 0.3 * np.sin(2 * np.pi * 1.5 * t_s + i)
    imu["ax_mps2"] += np.sin(2 * np.pi * 0.7 * t_s)
    return imu


def disarmed(settings=SETTINGS):
    return GyroBiasEstimator(settings, armed=False)


def test_still_then_moving_estimates_the_bias_and_ignores_the_motion():
    est = disarmed()
    assert not est.estimated and np.array_equal(est.bias_radps, np.zeros(3))
    assert est.describe().startswith("gyro bias not yet estimated")
    est.update(noisy_imu(0, 3_000_000))
    # Windows close on the first sample past their end: [0, 1) s and [1, 2) s are still; [2, 3) s is still open.
    assert est.estimated and est.still_windows == 2 and est.moving_windows == 0
    # 2000 samples of 3 mrad/s noise: the mean is good to 0.07 mrad/s (1 sigma).
    assert np.abs(est.bias_radps - BIAS).max() < 4e-4
    still_estimate = est.bias_radps.copy()
    est.update(moving_imu(3_000_000, 8_000_000))
    assert est.still_windows == 3  # the window [2, 3) s closed on the first moving sample
    assert est.moving_windows == 4  # [3, 4) ... [6, 7) s; [7, 8) s is open
    assert np.abs(est.bias_radps - BIAS).max() < 4e-4
    assert np.abs(est.bias_radps - still_estimate).max() < 1e-4  # the third still window, not the motion
    before_more_motion = est.bias_radps.copy()
    est.update(moving_imu(8_000_000, 12_000_000))
    assert np.array_equal(est.bias_radps, before_more_motion)
    assert "3 still window(s) of 1000 ms between 0.000 and 3.000 s" in est.describe()


def test_the_corrected_samples_read_zero_at_rest():
    est = disarmed()
    samples = noisy_imu(0, 2_500_000)
    est.update(samples)
    corrected = est.correct(samples)
    assert np.abs(gyro(corrected).mean(axis=0)).max() < 4e-4
    assert np.allclose(gyro(samples) - gyro(corrected), est.bias_radps, rtol=0, atol=1e-15)
    assert np.array_equal(corrected["ay_mps2"], samples["ay_mps2"]) and np.array_equal(corrected["t_us"], samples["t_us"])
    assert np.array_equal(samples["gx_radps"], noisy_imu(0, 2_500_000)["gx_radps"])  # the input is untouched


def test_a_wobble_within_inavs_limit_is_not_taken_for_rest():
    # 1 °/s of wobble (std 0.012 rad/s) passes iNav's 0.034 rad/s limit and would pull the mean; 0.01 refuses it.
    samples = noisy_imu(0, 3_000_000)
    samples["gy_radps"] += 0.0175 * np.sin(2 * np.pi * 0.8 * samples["t_us"] * 1e-6)
    assert not estimate_bias(samples, SETTINGS).estimated
    assert estimate_bias(samples, SETTINGS.model_copy(update={"max_gyro_std_radps": 0.034})).estimated


def test_frozen_while_armed_and_refined_while_disarmed():
    settings = GyroBiasSettings(time_constant_s=0.0)  # the newest still window replaces the estimate
    est = disarmed(settings)
    est.update(noisy_imu(0, 1_500_000))
    first = est.bias_radps.copy()
    assert np.abs(first - BIAS).max() < 6e-4
    drifted = BIAS + 0.01
    with captured_logs() as logs:
        est.set_armed(True)
    assert [e["event"] for e in logs] == ["gyro_bias_held"]
    # Still, but armed (on the ground with the motors spinning up): nothing changes, however long.
    est.update(noisy_imu(1_500_000, 6_000_000, bias=drifted, seed=5))
    assert np.array_equal(est.bias_radps, first) and est.still_windows == 1
    assert est.describe().endswith("held while armed")
    est.set_armed(False)
    est.update(noisy_imu(6_000_000, 8_500_000, bias=drifted, seed=6))
    assert est.still_windows == 3 and np.abs(est.bias_radps - drifted).max() < 6e-4


def test_later_windows_average_then_forget():
    est = disarmed(GyroBiasSettings(time_constant_s=2.0))
    est.update(noisy_imu(0, 2_000_001, bias=np.zeros(3), seed=2))  # two still windows at zero bias
    assert est.still_windows == 2
    est.update(noisy_imu(2_000_001, 3_000_002, bias=np.full(3, 0.03), seed=3))
    # The third window weighs max(1/3, 1 - exp(-1 s / 2 s) = 0.39): the estimate moves 39 % of the way.
    assert est.bias_radps == pytest.approx(np.full(3, 0.03 * -math.expm1(-0.5)), abs=4e-4)


def test_nothing_is_gathered_until_the_armed_state_is_known():
    est = GyroBiasEstimator(SETTINGS)
    est.update(noisy_imu(0, 3_000_000))
    assert not est.estimated and est.still_windows == est.moving_windows == 0
    assert "no telemetry" in est.describe()


def test_arming_without_having_been_still_warns():
    est = disarmed()
    est.update(moving_imu(0, 3_000_000))
    assert not est.estimated and est.moving_windows == 2
    assert est.describe() == "gyro bias not yet estimated (no still window of 1000 ms; 2 judged moving)"
    with captured_logs() as logs:
        est.set_armed(True)
    assert logs[0]["event"] == "gyro_bias_not_estimated" and logs[0]["log_level"] == "warning"
    assert np.array_equal(est.correct(moving_imu(0, 10))["gx_radps"], moving_imu(0, 10)["gx_radps"])
    # A process started in the air (the first telemetry says armed) warns as well.
    with captured_logs() as logs:
        GyroBiasEstimator(SETTINGS).set_armed(True)
    assert logs[0]["event"] == "gyro_bias_not_estimated"


@pytest.mark.parametrize("accel_mps2, still", [(9.80665, True), (9.80665 + 0.4, True), (9.80665 + 0.6, False),
                                               (9.80665 - 1.0, False), (0.0, False)])
def test_the_accelerometer_must_read_gravity(accel_mps2, still):
    samples = noisy_imu(0, 1_500_000)
    samples["ay_mps2"] = -accel_mps2  # a steady push or free fall: the gyro alone would call it rest
    samples["ax_mps2"] = samples["az_mps2"] = 0.0
    assert estimate_bias(samples, SETTINGS).estimated is still


def test_a_window_needs_enough_samples():
    sparse = noisy_imu(0, 2_500_000, rate_hz=90.0)  # 90 samples a window
    assert not estimate_bias(sparse, SETTINGS).estimated
    assert estimate_bias(sparse, SETTINGS.model_copy(update={"min_samples": 80})).estimated


def test_chunks_of_any_size_give_the_same_estimate():
    samples = np.concatenate([noisy_imu(0, 2_000_000), moving_imu(2_000_000, 3_000_000),
                              noisy_imu(3_000_000, 6_500_000, seed=4)])
    whole = estimate_bias(samples, SETTINGS)
    rng = np.random.default_rng(7)
    cuts = np.sort(rng.choice(samples.size, 300, replace=False))
    est = disarmed()
    for chunk in np.split(samples, cuts):
        est.update(chunk)
    assert (est.still_windows, est.moving_windows) == (whole.still_windows, whole.moving_windows) == (5, 1)
    assert est.bias_radps == pytest.approx(whole.bias_radps, abs=1e-12)


def test_non_finite_samples_are_counted_and_left_out():
    samples = noisy_imu(0, 1_500_000)
    samples["gx_radps"][10:15] = np.nan
    samples["az_mps2"][20] = np.inf
    before = DROPS["gyro_bias.non_finite"]
    est = estimate_bias(samples, SETTINGS)
    assert DROPS["gyro_bias.non_finite"] - before == 6
    assert est.estimated and np.isfinite(est.bias_radps).all()


def test_a_clock_restart_starts_a_new_window():
    est = disarmed()
    est.update(noisy_imu(0, 700_000))
    est.update(noisy_imu(0, 1_300_000, seed=8))  # the camera replugged: its clock starts again
    # 0.7 s of the old stream never made a window; the new stream's [0, 1) s did.
    assert est.still_windows == 1 and est.still_from_us == 0 and est.still_to_us == 1_000_000


def test_bad_input_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="expected IMU_DTYPE"):
        disarmed().update(np.zeros((3, 7)))


def test_settings_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"pipeline\.gyro_bias\.max_gyro_std_radps"):
        parse_config({"pipeline": {"gyro_bias": {"max_gyro_std_radps": -0.01}}}, "bad.toml")
    with pytest.raises(ConfigError, match=r"pipeline\.gyro_bias\.window_ms"):
        parse_config({"pipeline": {"gyro_bias": {"window_ms": 50}}}, "bad.toml")
    assert parse_config({}, "empty.toml").pipeline.gyro_bias == GyroBiasSettings()


def test_derotation_with_the_bias_subtracted_beats_the_raw_gyro():
    camera = CameraModel()
    omega_cam = np.array([0.4, -0.6, 1.0])
    derotation = DerotationSettings(gyro_window_us=0)
    events = rotating_camera(camera, omega_cam, 150_000, n_edges=40, jitter_us=10, seed=11)
    flow = normal_flow(events, FlowState.create(240, 180), FlowSettings(), camera)
    moving = imu_samples_for_rotation(omega_cam, camera_from_imu(derotation.camera_from_imu), 0, 150_000)
    for i, name in enumerate(GYRO):
        moving[name] += BIAS[i]
    est = disarmed()
    est.update(noisy_imu(-3_000_000, -1))  # still on the ground before the rotation
    est.set_armed(True)
    est.update(moving)

    def residual(samples):
        omega = camera_rates_radps(samples, 0, 150_000, derotation)
        out = derotate(flow, omega, camera)
        return float(np.median(np.hypot(out["u"], out["v"])))

    raw = residual(moving)
    corrected = residual(est.correct(moving))
    speed = float(np.median(np.hypot(flow["u"], flow["v"])))
    assert corrected < 0.02 * speed  # as the bias-free gyro does (test_pipeline_derotation)
    assert raw > 0.05 * speed and raw > 4 * corrected


@needs_real
def test_the_lateral_boxes_recording_counts_as_still_after_its_first_second():
    # The camera slides sideways without turning: its accelerometer stays at |a| = 9.90 ± 0.03 m/s², and its gyro
    # reads the bias (README: about +3.5, -4.9, +0.3 °/s) plus a wobble about y (std 0.7 °/s in the first 200 ms).
    imu = read_ecd_folder(REAL / "davis240c_lateral_boxes").imu
    est = estimate_bias(imu, SETTINGS)
    assert (est.still_windows, est.moving_windows) == (1, 1)  # [0, 1) s wobbles too much, [1, 2) s is still
    bias_dps = np.degrees(est.bias_radps)
    assert bias_dps == pytest.approx([3.50, -5.10, 0.32], abs=0.02)
    assert np.abs(bias_dps - [3.5, -4.9, 0.3]).max() < 0.25
    # With iNav's limit (0.034 rad/s) both windows count, and their mean on y is the README's -4.9.
    loose = estimate_bias(imu, SETTINGS.model_copy(update={"max_gyro_std_radps": 0.034}))
    assert loose.still_windows == 2 and np.degrees(loose.bias_radps) == pytest.approx([3.51, -4.94, 0.31], abs=0.02)


@needs_real
def test_the_roll_recording_is_never_still():
    est = estimate_bias(read_ecd_folder(REAL / "davis240c_roll_disk").imu, SETTINGS)
    assert not est.estimated and est.moving_windows == 1  # 1.6 s: one whole window, rolling at 12-46 °/s


# ----- the flight process ------------------------------------------------------------------------------------------
class StillCamera:
    """Events (a column sweeping right) and 1 kHz IMU samples of a camera at rest with gyro bias BIAS, its clock
    running with real time from the first read; from `drift_from_us` of its clock the bias is BIAS + 0.02 rad/s."""

    def __init__(self, drift_from_us: int):
        self.drift_from_us = drift_from_us

    async def run(self, on_data) -> None:
        import asyncio
        import time

        from faithpilot.types import make_events

        start_s, t_us = time.monotonic(), 0
        while True:
            await asyncio.sleep(0.005)
            now_us = int((time.monotonic() - start_s) * 1e6) // 1000 * 1000
            if now_us <= t_us:
                continue
            t = np.arange(t_us, now_us, 100, dtype=np.int64)
            events = make_events(t, (t // 1000) % 240, np.arange(t.size) % 180, np.ones(t.size))
            imu = noisy_imu(t_us, now_us, seed=t_us)
            drifted = imu["t_us"] >= self.drift_from_us
            for name in GYRO:
                imu[name][drifted] += 0.02
            t_us = now_us
            on_data(events, imu)


class ImuRecordingPipeline:
    """Stands in for run_batch: keeps each batch's IMU samples, decides nothing."""

    def __init__(self):
        self.imu = []

    def __call__(self, events, imu):
        from test_app_fakes import ScriptedDecision

        self.imu.append(imu)
        return type("Result", (), {"decision": ScriptedDecision(False, 0, "recording")})()


def test_the_flight_process_estimates_while_disarmed_subtracts_and_holds_once_armed():
    import asyncio

    from faithpilot.app import EXIT_OK, Devices, FlightProcess
    from faithpilot.config import FaithpilotConfig
    from faithpilot.sdnotify import Notifier
    from test_app_fakes import FakeFc, FakeRange

    config = FaithpilotConfig.model_validate({"logging": {"status_period_s": 0.25},
                                              "pipeline": {"gyro_bias": {"window_ms": 500.0}}})
    fc = FakeFc()
    fc.armed = False
    pipeline = ImuRecordingPipeline()
    devices = Devices(StillCamera(drift_from_us=1_700_000), FakeRange(), fc, pipeline=pipeline)
    process = FlightProcess(config, devices, notifier=Notifier({}))

    async def main():
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        loop.call_later(1.4, fc.set, True)  # armed at 1.4 s; the camera's bias drifts from 1.7 s of its clock on
        loop.call_later(2.2, stop.set)
        return await process.run(stop)

    with captured_logs() as logs:
        assert asyncio.run(main()) == EXIT_OK
    status = [e["gyro_bias"] for e in logs if e["event"] == "status"]
    # The first status line comes at 0.25 s, before 0.5 s of the camera's clock: no window can have closed yet.
    assert status[0].startswith("gyro bias not yet estimated") and "held while armed" in status[-1]
    assert [e["event"] for e in logs if e["event"].startswith("gyro_bias")] == ["gyro_bias_estimated",
                                                                                "gyro_bias_held"]
    est = process.gyro_bias
    assert est.armed and 2 <= est.still_windows <= 3 and np.abs(est.bias_radps - BIAS).max() < 1e-3
    # What the pipeline was given: the raw gyro until the first window closed (the camera's read that closed it at
    # 0.5 s is corrected whole), then the gyro less the bias; the drift after arming is not absorbed into the held
    # estimate, so it reaches derotation whole.
    imu = np.concatenate(pipeline.imu)
    imu = imu[np.unique(imu["t_us"], return_index=True)[1]]  # batches overlap by the derotation window
    t_us = imu["t_us"]
    assert np.abs(gyro(imu[t_us < 200_000]).mean(axis=0) - BIAS).max() < 1e-3
    assert np.abs(gyro(imu[(t_us >= 600_000) & (t_us < 1_700_000)]).mean(axis=0)).max() < 1e-3
    assert gyro(imu[t_us >= 1_700_000]).mean(axis=0) == pytest.approx(np.full(3, 0.02), abs=1e-3)


# ----- faithpilot replay on a dataset ------------------------------------------------------------------------------
@pytest.mark.parametrize("still", [True, False])
def test_replay_of_a_dataset_subtracts_the_bias_of_its_still_stretch_and_says_so(monkeypatch, still):
    import faithpilot.pipeline.batch as batch
    from faithpilot.config import FaithpilotConfig
    from faithpilot.replay import replay_dataset
    from faithpilot.types import make_events

    imu = np.concatenate([noisy_imu(0, 1_200_000) if still else moving_imu(0, 1_200_000),
                          moving_imu(1_200_000, 2_000_000)])
    t = np.arange(0, 2_000_000, 1000)
    events = make_events(t, (t // 10_000) % 240, np.arange(t.size) % 180, np.ones(t.size))
    given = []
    run_batch = batch.run_batch
    monkeypatch.setattr(batch, "run_batch", lambda ev, samples, *a: given.append(samples) or run_batch(ev, samples, *a))
    result = replay_dataset(events, imu, FaithpilotConfig())
    seen = np.concatenate(given)
    imu = imu[np.isin(imu["t_us"], seen["t_us"])]  # what the batches covered (not a sample at the first event's time)
    assert np.array_equal(seen["t_us"], imu["t_us"]) and seen.size > 1900
    if still:
        assert result.gyro_bias.startswith("gyro bias +2.8") and result.gyro_bias.endswith("subtracted from every sample")
        assert np.abs(gyro(seen[seen["t_us"] < 1_000_000]).mean(axis=0)).max() < 4e-4
    else:
        assert result.gyro_bias == ("gyro bias not yet estimated (no still window of 1000 ms; 1 judged moving): the "
                                    "raw gyro is used")
        assert np.array_equal(gyro(seen), gyro(imu))
