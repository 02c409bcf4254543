"""Failsafe decisions along scripted timelines (PX4 failsafe_test style): inputs arrive or stop at known times and
the action and its reasons are asserted at each step."""

import pytest

from faithpilot.safety.failsafe import FIXED_RULES, Action, FailsafeFlags, decide, rules_from_settings
from faithpilot.safety.monitors import FreshnessMonitor, Input, is_stale
from faithpilot.safety.settings import SafetySettings

MS = 1000
RULES = rules_from_settings(SafetySettings())


def flags_at(monitor: FreshnessMonitor, now_us: int) -> FailsafeFlags:
    return FailsafeFlags(
        dvs_stale=monitor.stale(Input.DVS, now_us),
        imu_stale=monitor.stale(Input.IMU, now_us),
        tfmini_stale=monitor.stale(Input.TFMINI, now_us),
        telemetry_lost=monitor.stale(Input.TELEMETRY, now_us),
    )


def run_timeline(settings, silent_after_us: dict, checkpoints):
    """Every input arrives each 10 ms until its `silent_after_us` time; assert (action, reasons) at checkpoints."""
    monitor = FreshnessMonitor.from_settings(settings)
    rules = rules_from_settings(settings)
    pending = dict(checkpoints)
    for now_us in range(0, max(pending) + 1, 10 * MS):
        for source in (Input.DVS, Input.IMU, Input.TFMINI, Input.TELEMETRY):
            if now_us <= silent_after_us.get(source, 10**12):
                monitor.mark(source, now_us)
        if now_us in pending:
            decision = decide(flags_at(monitor, now_us), now_us, rules)
            assert (decision.action, decision.reasons) == pending[now_us], f"at t = {now_us / MS} ms"


def test_healthy_then_camera_stops_descend_then_lidar_stops_release():
    run_timeline(
        SafetySettings(),
        {Input.DVS: 1000 * MS, Input.TFMINI: 1500 * MS},
        {
            500 * MS: (Action.NONE, ()),
            1200 * MS: (Action.NONE, ()),  # exactly dvs_timeout_ms after the last batch: not yet stale
            1210 * MS: (Action.DESCEND, ("dvs_stale->descend",)),
            1700 * MS: (Action.DESCEND, ("dvs_stale->descend",)),
            1710 * MS: (Action.RELEASE, ("tfmini_stale->release", "dvs_stale->descend")),
        },
    )


def test_warn_only_configuration_never_acts():
    settings = SafetySettings(on_dvs_stale="warn", on_imu_stale="warn")
    run_timeline(
        settings,
        {Input.DVS: 100 * MS, Input.IMU: 100 * MS},
        {150 * MS: (Action.NONE, ()), 400 * MS: (Action.WARN, ("dvs_stale->warn", "imu_stale->warn"))},
    )


def test_input_coming_back_clears_its_flag():
    monitor = FreshnessMonitor.from_settings(SafetySettings())
    for source in Input:
        monitor.mark(source, 0)
    assert decide(flags_at(monitor, 500 * MS), 500 * MS, RULES).action is Action.RELEASE
    for source in Input:
        monitor.mark(source, 490 * MS)
    assert decide(flags_at(monitor, 500 * MS), 500 * MS, RULES).action is Action.NONE
    monitor.mark(Input.IMU, 100 * MS)  # a late, older stamp does not age the input
    assert not monitor.stale(Input.IMU, 500 * MS)


def test_never_seen_is_stale():
    assert is_stale(None, 0, 1000)
    assert not is_stale(0, 1000, 1000) and is_stale(0, 1001, 1000)
    assert FreshnessMonitor.from_settings(SafetySettings()).stale(Input.CRSF, 0)


def test_ranking_and_fixed_rules():
    flags = FailsafeFlags(imu_stale=True, altitude_unavailable=True, crsf_lost=True)
    decision = decide(flags, 7, RULES)
    assert decision.action is Action.RELEASE and decision.t_us == 7
    assert decision.reasons == ("altitude_unavailable->release", "crsf_lost->release", "imu_stale->descend")
    # Even an all-warn configuration cannot downgrade a lost height or iNav's own failsafe.
    lenient = rules_from_settings(SafetySettings(**{f"on_{n}": "warn" for n in ("dvs_stale", "imu_stale", "tfmini_stale", "telemetry_lost", "crsf_lost")}))
    assert decide(FailsafeFlags(fc_failsafe=True, dvs_stale=True), 0, lenient).action is Action.RELEASE
    assert set(FIXED_RULES) == {"altitude_unavailable", "fc_failsafe"}
    assert list(Action) == sorted(Action)


def test_missing_rule_is_a_clear_error():
    with pytest.raises(ValueError, match="dvs_stale"):
        decide(FailsafeFlags(dvs_stale=True), 0, {})
