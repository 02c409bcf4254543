"""The bench: the fake camera streams until stopped (a looped recording, device time rising through every pass), and a
`faithpilot run` that stops in FAILSAFE exits non-zero and says so on its last line."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from faithpilot.app import EXIT_FAILSAFE, EXIT_OK, Devices, run_summary
from faithpilot.control.state_machine import Mode
from faithpilot.sim.devices.fake_dvs240 import FakeDvs240Backend
from faithpilot.types import IMU_DTYPE, make_events
from test_app_fakes import FakeCamera, FakeFc, FakeRange, ScriptedPipeline
from test_app_flight import fly
from test_dvs240_transport import Harness

TESTS = Path(__file__).resolve().parent


def _recording(span_us: int, n: int = 400):
    t = np.arange(n) * (span_us // n)
    events = make_events(t, np.arange(n) % 240, np.arange(n) % 180, np.ones(n))
    imu = np.zeros(span_us // 10_000, IMU_DTYPE)
    imu["t_us"] = np.arange(imu.size) * 10_000
    return events, imu


def test_a_looped_recording_streams_on_with_the_device_clock_rising():
    span_us, loop_us, passes = 100_000, 120_000, 4
    events, imu = _recording(span_us)
    fake = FakeDvs240Backend.from_arrays(events, imu, realtime=True, loop_us=loop_us)

    async def main():
        async with Harness(fake) as h:
            await h.until(lambda: len(h.all_events()) >= passes * len(events))
            return h

    h = asyncio.run(main())
    got = h.all_events()[: passes * len(events)]
    expected = np.concatenate([events] * passes)
    expected["t_us"] += np.repeat(np.arange(passes) * loop_us, len(events))
    np.testing.assert_array_equal(got, expected)  # each pass whole, loop_us later than the one before
    imu_t = h.all_imu()["t_us"]
    assert np.all(np.diff(imu_t) > 0) and imu_t[-1] >= (passes - 1) * loop_us


def test_a_loop_needs_real_time_and_a_period_longer_than_the_recording():
    events, imu = _recording(100_000)
    with pytest.raises(ValueError, match="loop_us = 50000"):
        FakeDvs240Backend.from_arrays(events, imu, realtime=True, loop_us=50_000)
    with pytest.raises(ValueError, match="realtime"):
        FakeDvs240Backend.from_arrays(events, imu, realtime=False, loop_us=200_000)


def test_a_healthy_run_says_where_it_stopped():
    code, process = fly(0.8)
    assert code == EXIT_OK and process.core.mode is Mode.CRUISE
    code, line = run_summary(process)
    assert code == EXIT_OK
    assert line.startswith("faithpilot run: stopped in CRUISE after ") and line.endswith(", no failsafe")
    assert f"{process.stats.totals['rc_frames']} RC frames sent" in line


class RangeLostInFlight(FakeFc):
    """iNav that silences the TFMini once faithpilot has flown 10 RC frames (whatever the machine's speed)."""

    def __init__(self, rangefinder: FakeRange):
        super().__init__()
        self.rangefinder = rangefinder

    async def send_rc(self, frame) -> None:
        await super().send_rc(frame)
        if sum(kind == "rc" for _, kind, _ in self.record) >= 10:
            self.rangefinder.silent = True


def failing_range_devices(config=None) -> Devices:
    """Also for `faithpilot run --devices test_bench_devices:failing_range_devices`."""
    rangefinder = FakeRange()
    return Devices(FakeCamera(), rangefinder, RangeLostInFlight(rangefinder), pipeline=ScriptedPipeline())


def test_a_run_stopped_in_failsafe_exits_non_zero_and_names_the_cause():
    code, process = fly(1.5, failing_range_devices())
    assert code == EXIT_OK and process.core.mode is Mode.FAILSAFE  # the process itself stopped as asked
    code, line = run_summary(process)
    assert code == EXIT_FAILSAFE != EXIT_OK
    assert line.startswith("faithpilot run: ended in FAILSAFE, entered ") and "tfmini_stale" in line


def test_faithpilot_run_ending_in_failsafe_exits_4():
    env = {**os.environ, "PYTHONPATH": str(TESTS)}
    env.pop("NOTIFY_SOCKET", None)
    run = subprocess.run([sys.executable, "-m", "faithpilot", "run", "--devices",
                          "test_bench_devices:failing_range_devices", "--duration-s", "1.5"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == EXIT_FAILSAFE, run.stdout + run.stderr[-3000:]
    last = run.stdout.strip().splitlines()[-1]
    assert last.startswith("faithpilot run: ended in FAILSAFE") and "tfmini_stale" in last and last.endswith("exit 4")


def test_the_latency_stream_reaches_its_rate_mostly_with_bursts_of_the_approach_s_edges():
    from faithpilot.bench.latency import BURST_SPACING_US, dense_stream
    from faithpilot.config import FaithpilotConfig

    seconds = 1.0
    events, imu = dense_stream(FaithpilotConfig(), 1e6, seconds)
    assert len(events) == pytest.approx(1e6 * seconds, rel=0.01)
    assert np.all(np.diff(events["t_us"]) >= 0) and 0 <= events["t_us"][0] and events["t_us"][-1] < seconds * 1e6
    # A repeat: the same pixel and polarity exactly one spacing after an earlier event (uniform background almost
    # never is); at 1 M events/s most events are repeats, not background.
    key = (events["x"].astype(np.int64) * 180 + events["y"]) * 2 + (events["p"] > 0)
    seen = set(zip(key.tolist(), events["t_us"].tolist()))
    repeats = sum((k, t - BURST_SPACING_US) in seen for k, t in zip(key.tolist(), events["t_us"].tolist()))
    assert repeats > 0.6 * len(events)
    # It loops on the fake camera with a period of its own length (soak): no burst runs past the end.
    FakeDvs240Backend.from_arrays(events, imu, loop_us=int(seconds * 1e6))


def test_the_soak_report_names_the_late_ticks_after_the_warm_up_latest_first():
    from faithpilot.bench.soak import LATE_TICKS_LISTED, late_ticks

    start_us = 1_000_000
    log = [(start_us + k * 20_000, 500) for k in range(200)]
    log[10] = (start_us + 10 * 20_000, 12_000)  # in the warm-up: not counted
    log[150] = (start_us + 150 * 20_000, 34_500)
    log[180] = (start_us + 180 * 20_000, 10_001)
    text = late_ticks(log, start_us + 1_000_000, start_us, 10.0)
    assert text == "2 ticks later than 10 ms: at 3.6 s (10.0 ms), at 3.0 s (34.5 ms)"
    assert late_ticks(log, start_us + 1_000_000, start_us, 40.0) == "0 ticks later than 40 ms"
    many = [(start_us + k, 20_000) for k in range(20)]
    assert late_ticks(many, start_us, start_us, 10.0).count(" at ") == LATE_TICKS_LISTED
