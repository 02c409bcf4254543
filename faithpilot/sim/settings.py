"""Tunables of the simulator and of the closed-loop bench flight ([sim.*] in config.toml)."""

from __future__ import annotations

from pydantic import Field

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


class SimSettings(Section):
    seed: int = 1
    events: EventSimSettings = EventSimSettings()
    imu: ImuSimSettings = ImuSimSettings()
