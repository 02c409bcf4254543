"""Freshness limits and failsafe actions ([safety] in config.toml)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from faithpilot.settings_base import Section

#: release: stop overriding, the pilot (MSP) or iNav's own failsafe (MAVLink) flies.
#: descend: hold level and sink slowly on the TFMini, then release once low or after `descend_max_s`.
#: warn: log only.
FailsafeAction = Literal["release", "descend", "warn"]


class SafetySettings(Section):
    dvs_timeout_ms: int = Field(200, ge=10, le=10_000)
    imu_timeout_ms: int = Field(100, ge=10, le=10_000)
    tfmini_timeout_ms: int = Field(200, ge=10, le=10_000)
    telemetry_timeout_ms: int = Field(300, ge=10, le=10_000)
    crsf_timeout_ms: int = Field(100, ge=10, le=10_000)
    #: No pipeline decision for this long (pipeline stuck, behind, or failing) means flying blind, ms.
    pipeline_timeout_ms: int = Field(300, ge=10, le=10_000)
    on_dvs_stale: FailsafeAction = "descend"
    on_imu_stale: FailsafeAction = "descend"
    on_tfmini_stale: FailsafeAction = "release"
    on_telemetry_lost: FailsafeAction = "release"
    on_crsf_lost: FailsafeAction = "release"
    on_pipeline_stale: FailsafeAction = "descend"
    descend_rate_mps: float = Field(0.3, gt=0.0, le=2.0)
    descend_release_height_m: float = Field(0.3, ge=0.0, le=5.0)
    descend_max_s: float = Field(5.0, gt=0.0, le=60.0)
