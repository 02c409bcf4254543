"""Tunables of the state machine and the altitude hold ([control.*] in config.toml)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from faithpilot.settings_base import Section


class AltitudeSettings(Section):
    target_m: float = Field(1.0, ge=0.2, le=10.0)
    hover_throttle_us: int = Field(1450, ge=1000, le=2000)
    kp_us_per_m: float = Field(200.0, ge=0.0, le=2000.0)
    ki_us_per_m_s: float = Field(40.0, ge=0.0, le=2000.0)
    kd_us_per_m_per_s: float = Field(140.0, ge=0.0, le=2000.0)
    #: Integrator contribution is limited to ± this, µs (anti-windup).
    integrator_limit_us: float = Field(150.0, ge=0.0, le=1000.0)
    throttle_min_us: int = Field(1150, ge=1000, le=2000)
    throttle_max_us: int = Field(1800, ge=1000, le=2000)
    #: Largest throttle change per second, µs/s.
    max_rate_us_per_s: float = Field(1000.0, gt=0.0, le=100_000.0)
    #: On a range dropout the last throttle is held this long before the failsafe takes over, s.
    dropout_hold_s: float = Field(0.5, ge=0.0, le=10.0)
    #: No valid range for this long is a dropout: the PID freezes and the last throttle is held, ms.
    dropout_after_ms: int = Field(60, ge=1, le=1000)
    #: The height setpoint slews toward its target at this rate (bumpless engage, gentle steps), m/s.
    setpoint_rate_mps: float = Field(0.5, gt=0.0, le=10.0)
    #: Low-pass cut-off of the measured climb rate used by the D term, Hz.
    derivative_cutoff_hz: float = Field(10.0, gt=0.0, le=100.0)
    #: Tilt compensation divides by cos(roll)·cos(pitch), never by less than this (≈ 60° of tilt).
    tilt_compensation_min_cos: float = Field(0.5, gt=0.1, le=1.0)

    @model_validator(mode="after")
    def _check(self):
        if not self.throttle_min_us < self.hover_throttle_us < self.throttle_max_us:
            raise ValueError(
                f"hover_throttle_us = {self.hover_throttle_us} must lie between throttle_min_us = {self.throttle_min_us} "
                f"and throttle_max_us = {self.throttle_max_us}"
            )
        return self


class ControlSettings(Section):
    #: Control loop rate: RC overrides are written at this rate, Hz.
    rate_hz: float = Field(50.0, ge=20.0, le=200.0)
    #: iNav's max_angle_inclination: the tilt at full stick, deg (ANGLE mode maps ±500 µs to ± this).
    max_angle_deg: float = Field(30.0, gt=0.0, le=90.0)
    #: Forward pitch held in cruise, deg (positive = nose down, flying forward).
    cruise_pitch_deg: float = Field(6.0, ge=0.0, le=30.0)
    #: Roll angle of an avoidance manoeuvre, deg.
    avoid_roll_deg: float = Field(20.0, gt=0.0, le=45.0)
    avoid_duration_s: float = Field(1.5, gt=0.0, le=10.0)
    #: Level flight after an avoidance, during which no new avoidance starts, s.
    recover_duration_s: float = Field(1.0, ge=0.0, le=10.0)
    #: Minimum time from the start of one avoidance to the start of the next, s. Reference: 3.0.
    min_avoid_interval_s: float = Field(3.0, ge=0.0, le=60.0)
    #: Roll side when the pipeline reports a collision but cannot choose a side (one cluster): 0 = do not avoid.
    undecided_roll_direction: Literal[-1, 0, 1] = 0
    #: A pipeline decision older than this is ignored, ms.
    decision_max_age_ms: int = Field(100, ge=1, le=1000)
    #: Yaw hold: yaw stick per radian of heading error, µs/rad (ANGLE mode's yaw stick commands a yaw rate).
    yaw_kp_us_per_rad: float = Field(200.0, ge=0.0, le=5000.0)
    #: The thread running the flight process's asyncio loop (control ticks, RC writer, serial I/O) runs SCHED_FIFO at
    #: this priority, with SCHED_RESET_ON_FORK (every thread and process it starts runs SCHED_OTHER), and so does the
    #: camera's USB reader thread; 0 = off.
    realtime_priority: int = Field(0, ge=0, le=99)
    altitude: AltitudeSettings = AltitudeSettings()
