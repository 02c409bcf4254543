"""Freshness of every input: when each was last seen, and whether it is older than its timeout.

Pure bookkeeping on caller-supplied times (`now_us`, host monotonic µs), so a scripted timeline tests it exactly.
An input never seen is stale: faithpilot does not engage before every input it needs has arrived once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from faithpilot.safety.settings import SafetySettings


class Input(str, Enum):
    DVS = "dvs"
    IMU = "imu"
    TFMINI = "tfmini"
    TELEMETRY = "telemetry"
    CRSF = "crsf"
    PIPELINE = "pipeline"  # decisions, i.e. the vision pipeline end to end


def timeouts_us(settings: SafetySettings) -> dict[Input, int]:
    return {
        Input.DVS: settings.dvs_timeout_ms * 1000,
        Input.IMU: settings.imu_timeout_ms * 1000,
        Input.TFMINI: settings.tfmini_timeout_ms * 1000,
        Input.TELEMETRY: settings.telemetry_timeout_ms * 1000,
        Input.CRSF: settings.crsf_timeout_ms * 1000,
        Input.PIPELINE: settings.pipeline_timeout_ms * 1000,
    }


def is_stale(last_us: int | None, now_us: int, timeout_us: int) -> bool:
    return last_us is None or now_us - last_us > timeout_us


@dataclass
class FreshnessMonitor:
    timeouts_us: dict[Input, int]
    last_us: dict[Input, int] = field(default_factory=dict)

    @classmethod
    def from_settings(cls, settings: SafetySettings) -> "FreshnessMonitor":
        return cls(timeouts_us(settings))

    def mark(self, source: Input, t_us: int) -> None:
        # Keep the newest time: an out-of-order older stamp must not make an input look staler than it is.
        previous = self.last_us.get(source)
        if previous is None or t_us > previous:
            self.last_us[source] = t_us

    def stale(self, source: Input, now_us: int) -> bool:
        return is_stale(self.last_us.get(source), now_us, self.timeouts_us[source])

    def age_us(self, source: Input, now_us: int) -> int | None:
        last = self.last_us.get(source)
        return None if last is None else now_us - last
