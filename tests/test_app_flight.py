"""The flight process in-process against fake devices: engage, avoid, dry run, pilot override, release on every
exit path, exit codes, sd_notify."""

from __future__ import annotations

import asyncio
import os
import socket
import tempfile

import numpy as np
import pytest

from faithpilot.app import EXIT_DEVICE_MISSING, EXIT_ERROR, EXIT_OK, Devices, FlightProcess
from faithpilot.config import FaithpilotConfig
from faithpilot.control.state_machine import Mode
from faithpilot.sdnotify import Notifier
from faithpilot.types import empty_imu, make_events
from test_app_fakes import FakeCamera, FakeFc, FakeRange, ScriptedPipeline

PERIOD_US = 20_000


def fly(seconds, devices=None, dry_run=False, during=None, **kw):
    """Run the process for `seconds` (or until it ends); `during(process)` is an async script run alongside."""
    devices = devices or Devices(FakeCamera(), FakeRange(), FakeFc(), pipeline=ScriptedPipeline())
    process = FlightProcess(FaithpilotConfig(), devices, dry_run=dry_run, notifier=Notifier({}), **kw)

    async def main():
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(seconds, stop.set)
        if during is None:
            return await process.run(stop)
        task = asyncio.create_task(process.run(stop))
        await during(process)
        return await task

    return asyncio.run(main()), process


def kinds(fc):
    return [kind for _, kind, _ in fc.record]


def test_engages_sends_frames_and_releases_at_stop():
    code, process = fly(0.6)
    fc = process.devices.fc
    assert code == EXIT_OK
    assert kinds(fc)[0] == "release"  # MANUAL until telemetry and the first decisions arrived
    assert "rc" in kinds(fc) and kinds(fc)[-1] == "release"
    assert process.core.history[0].target is Mode.CRUISE
    sent = [frame for _, kind, frame in fc.record if kind == "rc"]
    assert {f.pitch_us for f in sent} == {1600} and {f.roll_us for f in sent} == {1500}
    # Fixed rate: consecutive frames one control period apart on average.
    times = [t for t, kind, _ in fc.record if kind == "rc"]
    assert (times[-1] - times[0]) / (len(times) - 1) == pytest.approx(PERIOD_US, rel=0.1)


def test_avoidance_rolls_right_for_avoid_duration():
    devices = Devices(FakeCamera(), FakeRange(), FakeFc(), pipeline=ScriptedPipeline(400_000, 440_000))
    code, process = fly(2.6, devices)
    assert code == EXIT_OK
    modes = [t.target for t in process.core.history]
    assert modes[:3] == [Mode.CRUISE, Mode.AVOID, Mode.RECOVER]
    rolls = [(t, f.roll_us) for t, kind, f in devices.fc.record if kind == "rc"]
    rolling = [t for t, roll in rolls if roll > 1500]
    assert {roll for _, roll in rolls if roll > 1500} == {1833}
    duration_us = rolling[-1] - rolling[0] + PERIOD_US
    assert duration_us == pytest.approx(1_500_000, abs=PERIOD_US * 1.5)


def test_dry_run_never_sends():
    code, process = fly(0.5, dry_run=True)
    assert code == EXIT_OK
    assert set(kinds(process.devices.fc)) == {"release"}
    assert process.core.mode is Mode.CRUISE  # everything else runs


def test_pilot_switch_released_within_one_tick():
    async def during(process):
        fc = process.devices.fc
        await asyncio.sleep(0.4)
        fc.set(override=False)
        await asyncio.sleep(0.2)
        fc.set(override=True)

    code, process = fly(0.9, during=during)
    fc = process.devices.fc
    switched_us = fc.mode_changes[0][0]
    after = [(t, kind) for t, kind, _ in fc.record if t >= switched_us]
    assert after[0][1] == "release" and after[0][0] - switched_us <= PERIOD_US + 5_000
    back_us = fc.mode_changes[1][0]
    assert not any(kind == "rc" for t, kind, _ in fc.record if switched_us <= t < back_us)
    assert any(kind == "rc" for t, kind, _ in fc.record if t > back_us)  # handed back


def test_disarm_stops_sending():
    async def during(process):
        await asyncio.sleep(0.3)
        process.devices.fc.set(armed=False)

    _, process = fly(0.6, during=during)
    fc = process.devices.fc
    disarmed_us = fc.mode_changes[0][0]
    assert not any(kind == "rc" for t, kind, _ in fc.record if t > disarmed_us + PERIOD_US + 5_000)


def test_camera_unplug_fails_safe_and_keeps_running():
    camera = FakeCamera()

    async def during(process):
        await asyncio.sleep(0.4)
        camera.unplugged = True

    code, process = fly(1.0, Devices(camera, FakeRange(), FakeFc(), pipeline=ScriptedPipeline()), during=during)
    assert code == EXIT_OK
    assert process.core.mode is Mode.FAILSAFE
    assert "dvs_stale->descend" in process.core.last_failsafe.reasons  # (the camera's IMU went quiet with it)


def test_rangefinder_silence_releases():
    rangefinder = FakeRange()

    async def during(process):
        await asyncio.sleep(0.4)
        rangefinder.silent = True

    _, process = fly(1.0, Devices(FakeCamera(), rangefinder, FakeFc(), pipeline=ScriptedPipeline()), during=during)
    assert process.core.mode is Mode.FAILSAFE
    assert kinds(process.devices.fc)[-2:] == ["release", "release"]  # failsafe release, then the exit release
    assert "tfmini_stale" in process.core.history[-1].cause


def test_pipeline_errors_are_counted_not_fatal():
    code, process = fly(0.5, Devices(FakeCamera(), FakeRange(), FakeFc(), pipeline=ScriptedPipeline(fail_every=3)))
    assert code == EXIT_OK and process.core.mode is Mode.CRUISE


def test_device_crash_releases_and_exits_with_error():
    fc = FakeFc(fail_after_s=0.3)
    code, _ = fly(2.0, Devices(FakeCamera(), FakeRange(), fc, pipeline=ScriptedPipeline()))
    assert code == EXIT_ERROR
    assert "rc" in kinds(fc) and kinds(fc)[-1] == "release"


def test_missing_device_exit_code():
    fc = FakeFc(missing=True)
    code, _ = fly(2.0, Devices(FakeCamera(), FakeRange(), fc, pipeline=ScriptedPipeline()))
    assert code == EXIT_DEVICE_MISSING
    assert kinds(fc)[-1] == "release"


def test_cancellation_releases():
    fc = FakeFc()

    async def main():
        process = FlightProcess(FaithpilotConfig(), Devices(FakeCamera(), FakeRange(), fc, pipeline=ScriptedPipeline()),
                                notifier=Notifier({}))
        task = asyncio.create_task(process.run())
        await asyncio.sleep(0.4)
        task.cancel()  # what asyncio.run does on KeyboardInterrupt
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    assert "rc" in kinds(fc) and kinds(fc)[-1] == "release"


def test_sd_notify_ready_and_watchdog():
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "notify")
        server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        server.bind(path)
        server.setblocking(False)
        try:
            notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"})
            assert notifier.watchdog_period_us == 100_000
            devices = Devices(FakeCamera(), FakeRange(), FakeFc(), pipeline=ScriptedPipeline())
            process = FlightProcess(FaithpilotConfig(), devices, notifier=notifier)

            async def main():
                stop = asyncio.Event()
                asyncio.get_running_loop().call_later(0.5, stop.set)
                return await process.run(stop)

            assert asyncio.run(main()) == EXIT_OK
            messages = []
            while True:
                try:
                    messages.append(server.recv(256).decode())
                except BlockingIOError:
                    break
        finally:
            server.close()
    assert messages[0] == "READY=1" and messages[-1] == "STOPPING=1"
    assert 5 <= messages.count("WATCHDOG=1") <= 12  # every quarter of WatchdogSec (50 ms) over 0.5 s


def test_notifier_without_socket_is_silent():
    notifier = Notifier({})
    assert not notifier.enabled and not notifier.ready() and not notifier.watchdog(0)


def test_status_line_reports_rates_queues_drops_and_latency():
    from structlog.testing import capture_logs

    config = FaithpilotConfig.model_validate({"logging": {"status_period_s": 0.25}})
    devices = Devices(FakeCamera(), FakeRange(), FakeFc(), pipeline=ScriptedPipeline())
    process = FlightProcess(config, devices, notifier=Notifier({}))

    async def main():
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(0.9, stop.set)
        return await process.run(stop)

    with capture_logs() as logs:
        assert asyncio.run(main()) == EXIT_OK
    status = [e for e in logs if e["event"] == "status"]
    assert len(status) == 3
    last = status[-1]
    assert last["rates"]["ticks_per_s"] == pytest.approx(50, rel=0.2)
    assert last["rates"]["events_per_s"] == pytest.approx(200_000, rel=0.3)  # the fake's rate
    assert last["rates"]["batches_per_s"] == pytest.approx(50, rel=0.3)  # 20 ms slices of device time
    assert process.stats.totals["events"] == devices.camera.delivered
    assert "pipeline_batches" in last["queue_depth"] and isinstance(last["drops"], dict)
    assert last["pipeline_latency"]["p50_ms"] >= 0 and last["tick_lateness"]["max_ms"] >= 0
    transitions = [e for e in logs if e["event"] == "transition"]
    assert transitions[0]["target"] == "CRUISE" and transitions[0]["cause"]


class ReplugCamera:
    """A steady stream (one event per 100 µs of its clock, 2 ms of it per read); after `replug_at_us` it is unplugged
    and plugged in again: `stream` goes up (as Dvs240Source's does) and, with `clock_restarts`, its clock starts again
    near 0 as a real camera's does."""

    def __init__(self, replug_at_us: int = 400_000, clock_restarts: bool = True):
        self.replug_at_us = replug_at_us
        self.clock_restarts = clock_restarts
        self.stream = 1
        self.new_stream_from_us: int | None = None

    async def run(self, on_data) -> None:
        t_us = 0
        while True:
            await asyncio.sleep(0.002)
            if self.new_stream_from_us is None and t_us >= self.replug_at_us:
                self.stream += 1
                t_us = 500 if self.clock_restarts else t_us + 100_000
                self.new_stream_from_us = t_us
            t = np.arange(t_us, t_us + 2_000, 100, dtype=np.int64)
            imu = empty_imu(1)
            imu["t_us"] = t_us
            on_data(make_events(t, (t // 1000) % 240, np.arange(len(t)) % 180, np.ones(len(t))), imu)
            t_us += 2_000


class StreamPipeline(ScriptedPipeline):
    """Records each batch's first and last event time and every reset."""

    def __init__(self):
        super().__init__()
        self.spans: list[tuple[int, int]] = []
        self.resets: list[int] = []

    def __call__(self, events, imu):
        self.spans.append((int(events["t_us"][0]), int(events["t_us"][-1])))
        return super().__call__(events, imu)

    def reset(self, reason: str) -> None:
        self.resets.append(len(self.spans))


@pytest.mark.parametrize("clock_restarts", [True, False])
def test_a_replugged_camera_makes_a_batch_within_one_batch_period(clock_restarts):
    """Issue 16 item 10: after a replug the batcher kept its old slice start and held every event of the new stream
    until the device clock passed its old value (pipeline_stale lasted 11.5 s after the camera was back)."""
    camera, pipeline = ReplugCamera(clock_restarts=clock_restarts), StreamPipeline()
    code, process = fly(1.5, Devices(camera, FakeRange(), FakeFc(), pipeline=pipeline))
    assert code == EXIT_OK and camera.new_stream_from_us is not None
    assert process.batcher.stream == 1 and len(pipeline.resets) == 1
    first_new = pipeline.spans[pipeline.resets[0]]
    batch_us = round(FaithpilotConfig().pipeline.batch_ms * 1000)
    # The first batch of the new stream is its first slice: it starts at the new stream's first event and spans
    # less than one batch period (the old batcher would have held it, then emitted everything at once).
    assert first_new[0] == camera.new_stream_from_us and first_new[1] - first_new[0] < batch_us
    assert all(last < camera.replug_at_us + 2_000 for _, last in pipeline.spans[:pipeline.resets[0]])
