"""Altitude hold on the TFMini: PID on height around the hover throttle.

Thrust is taken as proportional to throttle above 1000 µs (motors idle), so tilt compensation scales that part by
1/(cos(roll)·cos(pitch)). The D term acts on the measured climb rate (no kick on setpoint changes); the integrator is
clamped and frozen while the output saturates or is rate-limited (anti-windup). When the range drops out the last
throttle is held; after `dropout_hold_s` the hold reports itself unavailable and the failsafe decides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from faithpilot.control.settings import AltitudeSettings

ZERO_THRUST_US = 1000.0


@dataclass(frozen=True)
class AltitudeOutput:
    throttle_us: int
    #: True while no fresh range arrives and the last throttle is held.
    holding: bool
    #: True once the dropout lasted longer than dropout_hold_s: the hold cannot fly the vehicle any more.
    unavailable: bool
    setpoint_m: float


def range_unavailable(now_us: int, last_valid_us: int | None, settings: AltitudeSettings) -> bool:
    """No valid range for longer than dropout_hold_s (or never): the hold cannot fly the vehicle."""
    return last_valid_us is None or now_us - last_valid_us > settings.dropout_hold_s * 1e6


def tilt_factor(roll_rad: float, pitch_rad: float, min_cos: float) -> float:
    """1 / (cos roll · cos pitch), bounded so a wild attitude cannot ask for full throttle."""
    return 1.0 / max(math.cos(roll_rad) * math.cos(pitch_rad), min_cos)


class AltitudeHold:
    def __init__(self, settings: AltitudeSettings):
        self.s = settings
        self.reset(0, float(settings.hover_throttle_us), None)

    def reset(self, now_us: int, throttle_us: float, height_m: float | None, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> None:
        """Start from the current throttle and height, so engaging causes no jump (bumpless transfer)."""
        s = self.s
        self._throttle_us = float(min(max(throttle_us, s.throttle_min_us), s.throttle_max_us))
        self._setpoint_m = s.target_m if height_m is None else float(height_m)
        # Preload the integrator with what the current throttle means at level, so P = D = 0 reproduces it.
        level_us = ZERO_THRUST_US + (self._throttle_us - ZERO_THRUST_US) / tilt_factor(roll_rad, pitch_rad, s.tilt_compensation_min_cos)
        self._integrator_us = self._clamp_integrator(level_us - s.hover_throttle_us)
        self._last_height_m = height_m
        self._last_sample_us: int | None = None if height_m is None else now_us
        self._climb_mps = 0.0
        self._last_update_us = now_us

    def _clamp_integrator(self, value_us: float) -> float:
        limit = self.s.integrator_limit_us
        return min(max(value_us, -limit), limit)

    def update(
        self,
        now_us: int,
        height_m: float | None,
        height_t_us: int | None,
        roll_rad: float,
        pitch_rad: float,
        target_m: float,
        setpoint_rate_mps: float | None = None,
    ) -> AltitudeOutput:
        """One control step. `height_m` is the newest valid range (or None) and `height_t_us` when it arrived; the
        setpoint slews toward `target_m` at `setpoint_rate_mps` (default: the configured rate)."""
        s = self.s
        dt_s = max(now_us - self._last_update_us, 0) * 1e-6
        self._last_update_us = now_us
        rate_mps = s.setpoint_rate_mps if setpoint_rate_mps is None else setpoint_rate_mps
        self._setpoint_m = _slew(self._setpoint_m, target_m, rate_mps * dt_s)

        age_us = None if height_t_us is None or height_m is None else now_us - height_t_us
        if age_us is None or age_us > s.dropout_after_ms * 1000:
            unavailable = range_unavailable(now_us, self._last_sample_us, s)
            return AltitudeOutput(round(self._throttle_us), True, unavailable, self._setpoint_m)

        if height_t_us != self._last_sample_us:
            self._update_climb_rate(height_m, height_t_us)
        error_m = self._setpoint_m - height_m
        p_us = s.kp_us_per_m * error_m
        d_us = -s.kd_us_per_m_per_s * self._climb_mps
        candidate_i_us = self._clamp_integrator(self._integrator_us + s.ki_us_per_m_s * error_m * dt_s)

        factor = tilt_factor(roll_rad, pitch_rad, s.tilt_compensation_min_cos)
        wanted_us = ZERO_THRUST_US + (s.hover_throttle_us + p_us + candidate_i_us + d_us - ZERO_THRUST_US) * factor
        limited_us = min(max(wanted_us, s.throttle_min_us), s.throttle_max_us)
        max_step_us = s.max_rate_us_per_s * dt_s
        limited_us = _slew(self._throttle_us, limited_us, max_step_us)
        # Anti-windup: integrate only when the output is not held back in the direction the error pushes.
        pushing_up = error_m > 0.0
        blocked = (limited_us < wanted_us - 1e-9 and pushing_up) or (limited_us > wanted_us + 1e-9 and not pushing_up)
        if not blocked:
            self._integrator_us = candidate_i_us
        self._throttle_us = limited_us
        return AltitudeOutput(round(limited_us), False, False, self._setpoint_m)

    def _update_climb_rate(self, height_m: float, height_t_us: int) -> None:
        if self._last_height_m is not None and self._last_sample_us is not None and height_t_us > self._last_sample_us:
            dt_s = (height_t_us - self._last_sample_us) * 1e-6
            raw_mps = (height_m - self._last_height_m) / dt_s
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.s.derivative_cutoff_hz * dt_s)
            self._climb_mps += alpha * (raw_mps - self._climb_mps)
        self._last_height_m = height_m
        self._last_sample_us = height_t_us

    @property
    def integrator_us(self) -> float:
        return self._integrator_us

    @property
    def throttle_us(self) -> float:
        return self._throttle_us


def _slew(current: float, target: float, max_step: float) -> float:
    return current + min(max(target - current, -max_step), max_step)
