"""Dvs240Source over real pyusb against the fake DVS240 backend: open, config, start/stop sequences, streaming,
torn transfers, unplug and reconnect."""

import asyncio
import os
import threading

import numpy as np
import pytest

from faithpilot.drivers import dvs240_codec as codec
from faithpilot.drivers.dvs240 import Dvs240Source, find_cameras
from faithpilot.drivers.settings import DvsSettings
from faithpilot.sim.devices.fake_dvs240 import FakeDvs240Backend
from faithpilot.sim.devices.fx3_encoder import words_to_bytes
from faithpilot.types import IMU_DTYPE, make_events

from test_app_realtime import PRIORITY, needs_fifo
from test_dvs240_codec import HAND_EVENTS, HAND_IMU, HAND_WORDS, as_tuples, imu_tuple

SETTINGS = DvsSettings(read_timeout_ms=20, reconnect_interval_s=0.05)


class Harness:
    """Runs a Dvs240Source as a task and collects what it delivers."""

    def __init__(self, fake: FakeDvs240Backend, settings: DvsSettings = SETTINGS, reader_priority: int = 0):
        self.fake = fake
        self.source = Dvs240Source(settings, backend=fake, reader_priority=reader_priority)
        self.events: list[np.ndarray] = []
        self.imu: list[np.ndarray] = []
        self.task: asyncio.Task | None = None

    def _on_data(self, events, imu):
        self.events.append(events)
        self.imu.append(imu)

    async def __aenter__(self):
        self.task = asyncio.create_task(self.source.run(self._on_data))
        await self.until(lambda: self.source.connected)
        return self

    async def __aexit__(self, *exc):
        self.task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await self.task

    async def until(self, predicate, timeout_s: float = 10.0):
        async with asyncio.timeout(timeout_s):
            while not predicate():
                await asyncio.sleep(0.005)

    def all_events(self):
        return np.concatenate(self.events) if self.events else np.zeros(0)

    def all_imu(self):
        return np.concatenate(self.imu) if self.imu else np.zeros(0, IMU_DTYPE)


def _writes_after(fake, t_s):
    return [(m, p, v) for t, m, p, v in fake.config_writes() if t >= t_s]


def test_open_uploads_biases_and_runs_the_start_sequence():
    fake = FakeDvs240Backend()

    async def main():
        async with Harness(fake):
            pass

    asyncio.run(main())
    ops = [name for _, name, _ in fake.operations]
    assert ops[:3] == ["open", "set_configuration", "claim_interface"]
    # SYSINFO was read with 0xBF IN requests before any write
    reads = [(c.value, c.index) for c in fake.control_log if c.request_type == 0xC0]
    assert (codec.SYSINFO, codec.SYS_LOGIC_VERSION) in reads and (codec.SYSINFO, codec.SYS_LOGIC_PATCH) in reads
    # the 22 bias words, each as its own 0xBF write with a big-endian payload
    bias_writes = [c for c in fake.control_log if c.is_config_write and c.value == codec.CHIP and c.index < 22]
    assert [(c.index, c.config_value) for c in bias_writes][:22] == list(enumerate(codec.DAVIS240_BIASES))
    assert bias_writes[0].data == bytes([0x00, 0x00, 0x42, 0x7F])
    writes = fake.config_writes()
    as_dict = {(m, p): v for _, m, p, v in writes}
    assert as_dict[(codec.IMU, codec.IMU_ACCEL_FULL_SCALE)] == 1 and as_dict[(codec.IMU, codec.IMU_GYRO_FULL_SCALE)] == 1

    # start: the ten run flags cleared in libcaer's order, 10 ms, clear halt, reads, chip on, 200 ms, ...
    first_clear = next(i for i, w in enumerate(writes) if (w[1], w[2]) == codec.RUN_FLAGS[0] and w[3] == 0)
    start = writes[first_clear:first_clear + 18]
    assert [(m, p, v) for _, m, p, v in start[:10]] == [(m, p, 0) for m, p in codec.RUN_FLAGS]
    expected_on = [(m, p, 1) for m, p in codec.START_POWER + codec.START_STREAM + codec.START_SENSORS]
    assert [(m, p, v) for _, m, p, v in start[10:]] == expected_on
    t_halt = next(t for t, name, arg in fake.operations if name == "clear_halt" and arg == codec.DATA_ENDPOINT)
    t_first_read = next(t for t, name, _ in fake.operations if name == "first_bulk_read")
    t_chip, t_usb, t_dvs = start[10][0], start[11][0], start[14][0]
    assert start[9][0] + 0.010 <= t_halt <= t_first_read <= t_chip
    assert t_usb - t_chip >= 0.200 and t_dvs - start[13][0] >= 0.050  # the documented pauses, at least
    assert (codec.APS, codec.APS_RUN, 1) not in [(m, p, v) for _, m, p, v in start]  # DVS + IMU only


def test_stop_sequence_and_release_on_cancel():
    fake = FakeDvs240Backend()

    async def main():
        async with Harness(fake) as h:
            h.t_stop = fake.control_log[-1].t_s
        return h

    h = asyncio.run(main())
    stop = _writes_after(fake, h.t_stop)[-10:]
    assert stop == [(m, p, 0) for m, p in codec.RUN_FLAGS]
    assert [name for _, name, _ in fake.operations][-2:] == ["release_interface", "close"]
    assert not h.source.connected


def test_streams_events_and_imu_in_order_with_torn_transfers():
    fake = FakeDvs240Backend(max_transfer_bytes=7)  # odd: tears words and IMU samples at every boundary
    rng = np.random.default_rng(3)
    n = 3000
    events = make_events(np.cumsum(rng.integers(0, 50, n)) + 1000, rng.integers(0, 240, n), rng.integers(0, 180, n),
                         rng.choice([-1, 1], n))
    imu = np.zeros(10, IMU_DTYPE)
    imu["t_us"] = np.linspace(events["t_us"][0], events["t_us"][-1], 10).astype(np.int64)
    imu["az_mps2"] = 9.80665
    imu["temp_c"] = 30.0

    async def main():
        async with Harness(fake) as h:
            fake.push(events, imu)
            await h.until(lambda: sum(map(len, h.events)) == n and sum(map(len, h.imu)) == 10)
            return h

    h = asyncio.run(main())
    np.testing.assert_array_equal(h.all_events(), events)
    got_imu = h.all_imu()
    np.testing.assert_array_equal(got_imu["t_us"], imu["t_us"])
    np.testing.assert_allclose(got_imu["az_mps2"], 9.80665, rtol=1e-4)
    assert h.source.counters["events"] == n and h.source.counters["imu_samples"] == 10


def test_hand_stream_through_usb():
    fake = FakeDvs240Backend(max_transfer_bytes=5)

    async def main():
        async with Harness(fake) as h:
            fake.push_bytes(words_to_bytes(HAND_WORDS))
            await h.until(lambda: len(h.all_imu()) == 1)
            return h

    h = asyncio.run(main())
    assert as_tuples(h.all_events()) == HAND_EVENTS
    assert imu_tuple(h.all_imu()[0]) == pytest.approx(HAND_IMU, abs=1e-9)


def test_unplug_is_reported_and_the_camera_reconnects():
    fake = FakeDvs240Backend()

    async def main():
        async with Harness(fake) as h:
            fake.push(make_events([10, 20], [1, 2], [3, 4], [1, -1]))
            await h.until(lambda: len(h.all_events()) == 2)
            fake.unplug()
            await h.until(lambda: not h.source.connected)
            assert "No such device" in h.source.last_error
            await asyncio.sleep(0.2)  # several retries while the camera is away
            assert h.source.counters["open_failures"] >= 1
            fake.replug()
            await h.until(lambda: h.source.connected)
            fake.push(make_events([30], [5], [6], [1]))
            await h.until(lambda: len(h.all_events()) == 3)
            return h

    h = asyncio.run(main())
    assert as_tuples(h.all_events()) == [(10, 1, 3, 1), (20, 2, 4, -1), (30, 5, 6, 1)]
    counters = h.source.counters
    assert counters["connects"] == 2 and counters["disconnects"] == 1
    # the second connection uploaded the configuration again
    assert sum(1 for _, m, p, v in fake.config_writes() if (m, p) == (codec.CHIP, 0)) == 2


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"product_id": 0x841B}, "DAVIS FX2 not supported"),
    ({"logic_version": 17}, "logic version 17"),
    ({"bcd_device": 0x0305}, "firmware 5"),
])
def test_refused_devices_are_named_and_never_started(kwargs, message):
    fake = FakeDvs240Backend(**kwargs)

    async def main():
        source = Dvs240Source(SETTINGS, backend=fake)
        task = asyncio.create_task(source.run(lambda e, i: None))
        async with asyncio.timeout(5):
            while source.last_error is None:
                await asyncio.sleep(0.005)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return source

    source = asyncio.run(main())
    assert message in source.last_error and not source.connected
    assert not any(m == codec.MUX and v == 1 for _, m, p, v in fake.config_writes())


def test_find_cameras_lists_identity():
    listing = find_cameras(FakeDvs240Backend(serial="00000042"))
    assert [(c.product_id, c.serial, c.firmware, c.supported) for c in listing] == [(0x841A, "00000042", 6, True)]
    fx2 = find_cameras(FakeDvs240Backend(product_id=0x841B))
    assert not fx2[0].supported and "DAVIS FX2 not supported" in fx2[0].note


def test_from_arrays_plays_a_recording_in_real_time():
    events = _recording()
    n = len(events)
    fake = FakeDvs240Backend.from_arrays(events, realtime=True)

    async def main():
        async with Harness(fake) as h:
            await h.until(lambda: len(h.all_events()) == n)
            return h

    h = asyncio.run(main())
    np.testing.assert_array_equal(h.all_events(), events)
    assert len(h.events) > 1  # released over time, not in one burst


def _recording(n: int = 500):
    return make_events(np.arange(n) * 200 + 5_000_000, np.arange(n) % 240, np.arange(n) % 180, np.ones(n))


@pytest.mark.parametrize("device_clock", [False, True])
def test_a_recording_is_encoded_by_the_device_clock_thread_once_started(device_clock):
    events = _recording()
    fake = FakeDvs240Backend.from_arrays(events, realtime=True)
    encoded_in = set()
    encode = fake.encoder.encode

    def noting_encode(*args):
        encoded_in.add(threading.current_thread().name)
        return encode(*args)

    fake.encoder.encode = noting_encode
    if device_clock:
        fake.start_device_clock()

    async def main():
        async with Harness(fake) as h:
            await h.until(lambda: len(h.all_events()) == len(events))
            return h

    try:
        h = asyncio.run(main())
    finally:
        fake.stop_device_clock()
    np.testing.assert_array_equal(h.all_events(), events)
    assert encoded_in == {"fake-dvs-clock" if device_clock else "dvs240-reader"}
    assert fake.device_clock is None or not fake.device_clock.is_alive()


def _reader_policy(reader_priority: int) -> tuple[int, int]:
    """(policy without the reset-on-fork flag, priority) of the reader thread of a streaming Dvs240Source."""
    async def main():
        async with Harness(FakeDvs240Backend(), reader_priority=reader_priority) as h:
            await h.until(lambda: h.fake.bulk_reads > 0)
            reader = next(t for t in threading.enumerate() if t.name == "dvs240-reader")
            return (os.sched_getscheduler(reader.native_id) & ~os.SCHED_RESET_ON_FORK,
                    os.sched_getparam(reader.native_id).sched_priority)

    return asyncio.run(main())


@needs_fifo
def test_the_reader_thread_runs_sched_fifo_at_the_reader_priority():
    assert _reader_policy(PRIORITY) == (os.SCHED_FIFO, PRIORITY)
    assert _reader_policy(0) == (os.SCHED_OTHER, 0)


def test_the_loop_keeps_running_through_the_start_sequence():
    fake = FakeDvs240Backend()
    ticks = []

    async def main():
        source = Dvs240Source(SETTINGS, backend=fake)
        task = asyncio.create_task(source.run(lambda e, i: None))
        while not source.connected:  # the start sequence sleeps >= 260 ms in its thread meanwhile
            ticks.append(len(fake.config_writes()))
            await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    # the loop ticked while the device was being configured and started, not only before and after
    assert len(set(ticks)) >= 3


def test_handoff_drops_the_oldest_when_the_loop_lags(monkeypatch):
    from faithpilot.drivers import dvs240
    from faithpilot.queues import DROPS

    monkeypatch.setattr(dvs240, "_HANDOFF_MAX_ITEMS", 10)
    delivered = []

    async def main():
        handoff = dvs240._Handoff(asyncio.get_running_loop(), lambda e, i: delivered.append(e))
        for k in range(5):  # the loop does not run in between: 5 x 4 events pile up
            handoff.put(make_events([k] * 4, [0] * 4, [0] * 4, [1] * 4), np.zeros(0, IMU_DTYPE))
        await asyncio.sleep(0)

    before = DROPS["dvs240.loop_backlog_events"]
    asyncio.run(main())
    assert len(delivered) == 1 and list(delivered[0]["t_us"]) == [3] * 4 + [4] * 4  # newest kept, coalesced
    assert DROPS["dvs240.loop_backlog_events"] == before + 12


def test_words_pushed_before_the_first_start_keep_the_time_base():
    fake = FakeDvs240Backend()
    fake.push(make_events([5, 100_000], [1, 2], [1, 1], [1, 1]))  # before the host even opened the camera

    async def main():
        async with Harness(fake) as h:
            fake.push(make_events([200_000], [3], [1], [1]))
            await h.until(lambda: len(h.all_events()) == 3)
            return h

    h = asyncio.run(main())
    assert list(h.all_events()["t_us"]) == [5, 100_000, 200_000]


def test_a_host_restart_gets_a_fresh_stream():
    fake = FakeDvs240Backend()

    async def session(t_us):
        async with Harness(fake) as h:
            fake.push(make_events([t_us], [1], [1], [1]))
            await h.until(lambda: len(h.all_events()) == 1)
            return int(h.all_events()["t_us"][0])

    assert asyncio.run(session(70_000)) == 70_000
    assert asyncio.run(session(90_000)) == 90_000  # a new decoder, and the words begin again from zero
