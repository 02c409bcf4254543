"""What the flight core asks the app to do each tick, and the ANGLE-mode stick mapping.

A tick yields either an `RcFrame` (send it as the override) or a `Release` (stop overriding: MSP stops sending and
iNav hands the sticks back to the pilot's receiver; MAVLink passes the pilot's CRSF channels through).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from faithpilot.drivers.channels import RcFrame

STICK_CENTRE_US = 1500
STICK_HALF_RANGE_US = 500


@dataclass(frozen=True)
class Release:
    reason: str


Command = RcFrame | Release


def angle_to_stick_us(angle_deg: float, max_angle_deg: float) -> int:
    """ANGLE mode: ±500 µs around 1500 commands ± max_angle_deg; angles beyond it saturate at the stick's end."""
    if not max_angle_deg > 0.0:
        raise ValueError(f"max_angle_deg must be positive, got {max_angle_deg}")
    if not math.isfinite(angle_deg):
        raise ValueError(f"angle_deg must be finite, got {angle_deg}")
    fraction = max(-1.0, min(1.0, angle_deg / max_angle_deg))
    return STICK_CENTRE_US + round(fraction * STICK_HALF_RANGE_US)


def stick_to_angle_deg(stick_us: int, max_angle_deg: float) -> float:
    """Inverse of `angle_to_stick_us` (inside the stick range)."""
    return (stick_us - STICK_CENTRE_US) / STICK_HALF_RANGE_US * max_angle_deg


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
