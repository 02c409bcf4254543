"""Altitude hold against a 1-D vehicle whose thrust is linear in throttle above 1000 µs (1 g at its hover throttle)."""

import math

import pytest

from faithpilot.control.altitude import AltitudeHold, tilt_factor
from faithpilot.control.settings import AltitudeSettings

G = 9.81
DT_US = 20_000  # 50 Hz control


class Vehicle1D:
    def __init__(self, height_m: float, hover_us: float = 1450.0, drag_per_s: float = 0.3):
        self.z, self.vz, self.hover_us, self.drag = height_m, 0.0, hover_us, drag_per_s

    def step(self, throttle_us: float, tilt_rad: float, dt_s: float, substeps: int = 10) -> None:
        h = dt_s / substeps
        for _ in range(substeps):
            thrust = G * max(throttle_us - 1000.0, 0.0) / (self.hover_us - 1000.0)
            az = thrust * math.cos(tilt_rad) - G - self.drag * self.vz
            self.vz += az * h
            self.z += self.vz * h
            if self.z <= 0.0:  # ground
                self.z, self.vz = 0.0, max(self.vz, 0.0)


def fly(hold, vehicle, seconds, target_m, t0_us=0, tilt_rad=0.0, range_ok=lambda t_us: True):
    """Run closed loop; returns (times_us, heights, throttles, outputs)."""
    log = []
    last_range = (None, None)
    for k in range(int(seconds * 1e6 / DT_US)):
        t_us = t0_us + k * DT_US
        if range_ok(t_us):
            last_range = (vehicle.z, t_us)
        out = hold.update(t_us, last_range[0], last_range[1], tilt_rad, 0.0, target_m)
        log.append((t_us, vehicle.z, out.throttle_us, out))
        vehicle.step(out.throttle_us, tilt_rad, DT_US * 1e-6)
    return log


def test_step_response_settles_without_big_overshoot():
    settings = AltitudeSettings()
    hold, vehicle = AltitudeHold(settings), Vehicle1D(0.5)
    hold.reset(0, settings.hover_throttle_us, vehicle.z)
    log = fly(hold, vehicle, 12.0, target_m=1.0)
    heights = [z for _, z, _, _ in log]
    assert max(heights) < 1.10  # overshoot under 20 % of the 0.5 m step
    settled = [t for t, z, _, _ in log if abs(z - 1.0) > 0.05]
    assert settled[-1] < 6e6  # within 5 cm after 6 s and for good
    assert abs(heights[-1] - 1.0) < 0.02


def test_integrator_removes_a_wrong_hover_throttle_and_p_alone_would_not():
    for ki, tolerance in ((40.0, 0.02), (0.0, None)):
        settings = AltitudeSettings(ki_us_per_m_s=ki)
        hold, vehicle = AltitudeHold(settings), Vehicle1D(1.0, hover_us=1500.0)  # 50 µs heavier than configured
        hold.reset(0, settings.hover_throttle_us, vehicle.z)
        final = fly(hold, vehicle, 20.0, target_m=1.0)[-1][1]
        if tolerance is None:
            assert final == pytest.approx(1.0 - 50.0 / settings.kp_us_per_m, abs=0.03)  # P-only droop 0.33 m
        else:
            assert abs(final - 1.0) < tolerance


def test_tilt_compensation_keeps_height_when_rolled():
    settings = AltitudeSettings()
    tilt = math.radians(20.0)
    hold, vehicle = AltitudeHold(settings), Vehicle1D(1.0)
    hold.reset(0, settings.hover_throttle_us, vehicle.z)
    log = fly(hold, vehicle, 1.5, target_m=1.0, tilt_rad=tilt)
    # The rate limiter lets the compensation through within a couple of ticks; height barely moves.
    assert min(z for _, z, _, _ in log) > 0.97
    assert log[-1][2] == pytest.approx(1000 + 450 / math.cos(tilt), abs=6)
    assert tilt_factor(tilt, 0.0, 0.5) == pytest.approx(1 / math.cos(tilt))
    assert tilt_factor(math.radians(80), 0.0, 0.5) == 2.0  # bounded


def test_anti_windup_freezes_the_integrator_while_saturated():
    settings = AltitudeSettings(kp_us_per_m=2000.0, ki_us_per_m_s=40.0)
    hold = AltitudeHold(settings)
    hold.reset(0, settings.hover_throttle_us, 0.0)
    for k in range(250):  # 5 s pinned on the ground, far below target: the output sits at throttle_max_us
        out = hold.update(k * DT_US, 0.0, k * DT_US, 0.0, 0.0, 5.0, setpoint_rate_mps=100.0)
    assert out.throttle_us == settings.throttle_max_us
    # Without anti-windup the integrator would hold ki * 5 m * 5 s = 1000 µs (clamped to 150).
    assert abs(hold.integrator_us) < 1.0


def test_integrator_clamped_to_its_limit():
    settings = AltitudeSettings(kp_us_per_m=10.0, ki_us_per_m_s=500.0, integrator_limit_us=60.0)
    hold = AltitudeHold(settings)
    hold.reset(0, settings.hover_throttle_us, 0.0)
    for k in range(250):
        hold.update(k * DT_US, 0.0, k * DT_US, 0.0, 0.0, 1.0, setpoint_rate_mps=100.0)
    assert hold.integrator_us == pytest.approx(60.0)


def test_throttle_rate_and_limits():
    settings = AltitudeSettings()
    hold = AltitudeHold(settings)
    hold.reset(0, settings.hover_throttle_us, 2.0)
    previous = settings.hover_throttle_us
    for k in range(1, 100):  # far too high: throttle falls at the rate limit down to throttle_min_us
        out = hold.update(k * DT_US, 9.0, k * DT_US, 0.0, 0.0, 0.2, setpoint_rate_mps=100.0)
        assert previous - out.throttle_us <= settings.max_rate_us_per_s * DT_US * 1e-6 + 1
        previous = out.throttle_us
    assert out.throttle_us == settings.throttle_min_us


def test_dropout_holds_last_throttle_then_reports_unavailable():
    settings = AltitudeSettings()
    hold, vehicle = AltitudeHold(settings), Vehicle1D(0.8)
    hold.reset(0, settings.hover_throttle_us, vehicle.z)
    cut_us = 2_000_000
    log = fly(hold, vehicle, 3.5, target_m=1.0, range_ok=lambda t_us: t_us < cut_us)
    last_valid_us = cut_us - DT_US
    before = next(thr for t, _, thr, _ in log if t == last_valid_us)
    for t, _, thr, out in log:
        lost_s = (t - last_valid_us) * 1e-6
        if lost_s * 1000 > settings.dropout_after_ms:
            assert out.holding and thr == before
            assert out.unavailable == (lost_s > settings.dropout_hold_s)
        elif t < cut_us:
            assert not out.holding and not out.unavailable
    assert log[-1][3].unavailable


def test_bumpless_engage_starts_from_the_pilots_throttle():
    settings = AltitudeSettings()
    hold = AltitudeHold(settings)
    hold.reset(0, 1530, 0.7)
    out = hold.update(DT_US, 0.7, DT_US, 0.0, 0.0, settings.target_m)
    # Same height as the setpoint start: D = 0, I preloaded; only the 1 cm setpoint slew adds kp * 0.01 m.
    assert abs(out.throttle_us - 1530) <= round(settings.kp_us_per_m * 0.01) + 1
    assert out.setpoint_m == pytest.approx(0.7 + settings.setpoint_rate_mps * DT_US * 1e-6)
