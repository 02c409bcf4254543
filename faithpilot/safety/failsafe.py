"""The failsafe decision: which action the current input failures call for, ranked by severity.

Flags are plain booleans where False means healthy (PX4's FailsafeFlags habit). Each flag maps to one action; the
most severe active action wins and every active flag is named in the reasons. `decide` is pure: the flight core feeds
it flags computed at `now_us` and latches the outcome in its FAILSAFE mode.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum

from faithpilot.safety.settings import SafetySettings


class Action(IntEnum):
    """Ordered by severity: a larger value takes precedence."""

    NONE = 0
    WARN = 1
    DESCEND = 2
    RELEASE = 3

    @classmethod
    def from_setting(cls, value: str) -> "Action":
        return {"warn": cls.WARN, "descend": cls.DESCEND, "release": cls.RELEASE}[value]


@dataclass(frozen=True)
class FailsafeFlags:
    dvs_stale: bool = False
    imu_stale: bool = False
    tfmini_stale: bool = False
    telemetry_lost: bool = False
    #: Only meaningful on the MAVLink backend, where the pilot's CRSF receiver is read by faithpilot.
    crsf_lost: bool = False
    pipeline_stale: bool = False
    #: The altitude hold ran out of range data for longer than dropout_hold_s.
    altitude_unavailable: bool = False
    #: iNav reports its own RX/override failsafe.
    fc_failsafe: bool = False

    def active(self) -> tuple[str, ...]:
        return tuple(f.name for f in fields(self) if getattr(self, f.name))


#: Flags whose action is not configurable: without height or against iNav's own failsafe we cannot fly safely.
FIXED_RULES = {"altitude_unavailable": Action.RELEASE, "fc_failsafe": Action.RELEASE}


def rules_from_settings(settings: SafetySettings) -> dict[str, Action]:
    return {
        "dvs_stale": Action.from_setting(settings.on_dvs_stale),
        "imu_stale": Action.from_setting(settings.on_imu_stale),
        "tfmini_stale": Action.from_setting(settings.on_tfmini_stale),
        "telemetry_lost": Action.from_setting(settings.on_telemetry_lost),
        "crsf_lost": Action.from_setting(settings.on_crsf_lost),
        "pipeline_stale": Action.from_setting(settings.on_pipeline_stale),
        **FIXED_RULES,
    }


@dataclass(frozen=True)
class FailsafeDecision:
    action: Action
    #: "flag->action" for every active flag, most severe first.
    reasons: tuple[str, ...]
    t_us: int


def decide(flags: FailsafeFlags, now_us: int, rules: dict[str, Action]) -> FailsafeDecision:
    missing = [name for name in flags.active() if name not in rules]
    if missing:
        raise ValueError(f"no failsafe rule for flag(s) {missing}")
    active = sorted(flags.active(), key=lambda name: (-rules[name], name))
    action = max((rules[name] for name in active), default=Action.NONE)
    return FailsafeDecision(action, tuple(f"{name}->{rules[name].name.lower()}" for name in active), now_us)
