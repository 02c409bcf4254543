"""Tunables of the simulator and of the closed-loop bench flight ([sim.*] in config.toml)."""

from __future__ import annotations

from pydantic import Field, model_validator

from faithpilot.settings_base import Section


class EventSimSettings(Section):
    #: Mean contrast threshold C of log-intensity crossings (ESIM / v2e), and its per-pixel std.
    contrast_threshold: float = Field(0.2, gt=0.0, le=2.0)
    contrast_threshold_std: float = Field(0.02, ge=0.0, le=1.0)
    #: Pixel refractory period of the simulated sensor, µs.
    refractory_us: int = Field(100, ge=0, le=100_000)
    #: Background-activity noise per pixel, Hz.
    noise_rate_hz: float = Field(0.1, ge=0.0, le=100.0)
    #: Largest log-intensity change allowed between two renders before the step is refined.
    max_log_step: float = Field(0.1, gt=0.0, le=2.0)
    min_render_dt_us: int = Field(200, ge=10, le=100_000)
    max_render_dt_us: int = Field(5_000, ge=100, le=100_000)


class ImuSimSettings(Section):
    rate_hz: float = Field(1000.0, ge=50.0, le=8000.0)
    gyro_noise_radps: float = Field(0.005, ge=0.0, le=1.0)
    gyro_bias_radps: float = Field(0.002, ge=0.0, le=1.0)
    accel_noise_mps2: float = Field(0.05, ge=0.0, le=10.0)


class VehicleSettings(Section):
    """The simulated quadrotor (faithpilot.sim.vehicle): iNav ANGLE-mode response and rigid-body translation."""

    #: Integration rate, Hz (>= 200 so the attitude lag is resolved).
    rate_hz: float = Field(400.0, ge=200.0, le=5000.0)
    #: First-order time constant of the attitude response to a stick target, s.
    attitude_time_constant_s: float = Field(0.1, gt=0.0, le=5.0)
    #: First-order time constant of thrust to a throttle change (motor/ESC lag), s.
    thrust_time_constant_s: float = Field(0.03, gt=0.0, le=2.0)
    #: Throttle pulse giving zero thrust, µs.
    idle_throttle_us: int = Field(1000, ge=800, le=1500)
    #: Throttle pulse whose thrust equals the weight, µs (should match control.altitude.hover_throttle_us).
    hover_throttle_us: int = Field(1450, ge=1000, le=2000)
    #: Thrust at full throttle is capped at this many g.
    max_thrust_g: float = Field(2.5, ge=1.0, le=10.0)
    #: Linear drag coefficient: drag acceleration = -drag_per_s * velocity, 1/s.
    drag_per_s: float = Field(0.5, ge=0.0, le=10.0)
    #: Yaw rate at full yaw stick, deg/s.
    max_yaw_rate_dps: float = Field(180.0, gt=0.0, le=1000.0)

    @model_validator(mode="after")
    def _check(self):
        if self.idle_throttle_us >= self.hover_throttle_us:
            raise ValueError(
                f"idle_throttle_us = {self.idle_throttle_us} must be below hover_throttle_us = {self.hover_throttle_us}"
            )
        return self


class SimSettings(Section):
    seed: int = 1
    events: EventSimSettings = EventSimSettings()
    imu: ImuSimSettings = ImuSimSettings()
    vehicle: VehicleSettings = VehicleSettings()
