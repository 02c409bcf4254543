"""TfminiSource on real pyserial over pseudo-terminals: garbage, silence, a slow reader, commands, and the twin."""

import asyncio
import math
import os
import time

import pytest

from faithpilot.drivers.settings import TfminiSettings
from faithpilot.queues import DROPS
from faithpilot.drivers.tfmini import TfminiSource
from faithpilot.drivers.tfmini_codec import frame_rate_command
from faithpilot.sim.devices.tfmini_twin import TfminiTwin, encode_frame

from ptys import open_pty_pair


class Collector:
    def __init__(self, delay_s: float = 0.0):
        self.readings: list[tuple[float | None, int]] = []
        self.delay_s = delay_s

    def __call__(self, distance_m, t_us):
        self.readings.append((distance_m, t_us))
        if self.delay_s:
            time.sleep(self.delay_s)  # a loop busy elsewhere: bytes pile up in the port meanwhile


async def until(predicate, timeout_s=5.0):
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.005)


async def stop(task):
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task


def test_frames_among_garbage_are_stamped_and_offset():
    pair = open_pty_pair()
    got = Collector()

    async def main():
        source = TfminiSource(TfminiSettings(port=pair.path, mount_offset_m=0.05))
        task = asyncio.create_task(source.run(got))
        await until(lambda: source.connected)
        t0_us = time.monotonic_ns() // 1000
        os.write(pair.master, b"\x00\xff\x59" + encode_frame(123, 1000) + b"garbage" + encode_frame(200, 40)
                 + encode_frame(130, 500)[:5])
        await asyncio.sleep(0.05)
        os.write(pair.master, encode_frame(130, 500)[5:])
        await until(lambda: len(got.readings) == 3)
        await stop(task)
        return source, t0_us

    try:
        source, t0_us = asyncio.run(main())
    finally:
        pair.close()
    assert [d for d, _ in got.readings] == [pytest.approx(1.18), None, pytest.approx(1.25)]
    assert all(t >= t0_us for _, t in got.readings)
    assert got.readings[2][1] > got.readings[0][1]  # the torn frame completed in a later chunk
    assert source.decoder.counters["garbage_bytes"] >= 9 and source.decoder.counters["weak_signal"] == 1


def test_silence_then_recovery_and_the_frame_rate_command():
    pair = open_pty_pair()
    got = Collector()

    async def main():
        source = TfminiSource(TfminiSettings(port=pair.path, frame_rate_hz=250))
        task = asyncio.create_task(source.run(got))
        await until(lambda: source.connected)
        await asyncio.sleep(0.3)  # the sensor says nothing
        assert got.readings == [] and not task.done()
        os.write(pair.master, encode_frame(150, 800))
        await until(lambda: len(got.readings) == 1)
        sent = os.read(pair.master, 100)
        await stop(task)
        return sent

    try:
        sent = asyncio.run(main())
    finally:
        pair.close()
    assert sent == frame_rate_command(250) == bytes.fromhex("5A0603FA005D")
    assert got.readings[0][0] == pytest.approx(1.5)


def test_slow_reader_loses_nothing_that_arrived_whole():
    pair = open_pty_pair()
    got = Collector(delay_s=0.004)
    n = 300

    async def main():
        source = TfminiSource(TfminiSettings(port=pair.path))
        task = asyncio.create_task(source.run(got))
        await until(lambda: source.connected)
        for k in range(n):  # far faster than the callback consumes them
            os.write(pair.master, encode_frame(100 + k, 1000))
        await until(lambda: len(got.readings) == n, timeout_s=30)
        await stop(task)

    try:
        asyncio.run(main())
    finally:
        pair.close()
    assert [round(d * 100) for d, _ in got.readings] == list(range(100, 100 + n))


def test_missing_port_is_reported_and_retried():
    async def main():
        source = TfminiSource(TfminiSettings(port="/dev/does-not-exist", reconnect_interval_s=0.02))
        task = asyncio.create_task(source.run(Collector()))
        await until(lambda: source.last_error is not None)
        await asyncio.sleep(0.1)
        assert not task.done() and not source.connected
        await stop(task)
        return source

    source = asyncio.run(main())
    assert "cannot open serial port '/dev/does-not-exist'" in source.last_error


def test_against_the_twin_with_faults():
    height = {"m": 1.25}
    got = Collector()
    with TfminiTwin(lambda: height["m"], rate_hz=200) as twin:
        twin.set_torn(True)
        twin.set_garbage(3)

        async def main():
            source = TfminiSource(TfminiSettings(port=twin.path, frame_rate_hz=500))
            task = asyncio.create_task(source.run(got))
            await until(lambda: len(got.readings) >= 10)
            twin.set_bad_checksum(1.0)
            await asyncio.sleep(0.1)
            n_bad = len(got.readings)
            twin.set_bad_checksum(0.0)
            twin.set_silent(True)
            await asyncio.sleep(0.1)
            n_silent = len(got.readings)
            height["m"] = 2.5
            twin.set_silent(False)
            await until(lambda: got.readings[-1][0] == pytest.approx(2.5))
            await stop(task)
            return source, n_bad, n_silent

        source, n_bad, n_silent = asyncio.run(main())
        commands = list(twin.commands)
        rate = twin.rate_hz
    valid = [d for d, _ in got.readings if d is not None]
    assert set(round(d, 2) for d in valid) <= {1.25, 2.5}
    assert source.decoder.counters["bad_checksum"] >= 5
    assert n_silent - n_bad <= 2  # nothing arrives while silent (give or take frames in flight)
    assert commands == [frame_rate_command(500)] and rate == 500


def _throttle_flown(frames: list[tuple[int, bytes]]) -> list[int]:
    """The throttle FlightCore commands each 20 ms tick while TFMini frames (receive µs, bytes) reach it through
    TfminiSource.readings, as in flight; every other input is fresh and healthy."""
    from test_control_core import engaged

    flight = engaged()
    flight.silent = {"tfmini"}
    source = TfminiSource(TfminiSettings())
    throttle, pending = [], list(frames)
    while pending:
        while pending and pending[0][0] <= flight.t_us:
            t_us, data = pending.pop(0)
            for distance_m in source.readings(data, t_us):
                flight.core.observe_range(t_us, distance_m)
        throttle.append(flight.tick().throttle_us)
    return throttle


@pytest.mark.parametrize(("bad_cm", "reason"), [
    (0x7FFF, "invalid_distance"),  # 327.67 m: raised the throttle by up to 140 µs before
    (1, "out_of_range"),  # 1 cm
    (1100, "implausible_rate"),  # 11 m, within the datasheet range, for one frame at 1 m
])
def test_one_implausible_frame_does_not_change_the_throttle(bad_cm, reason):
    # 2 s at 100 Hz over ground that rises and falls 20 cm around 1 m, so the height hold works throughout.
    heights_cm = [round(100 + 20 * math.sin(2 * math.pi * k / 200)) for k in range(200)]
    frames = [(20_000 + k * 10_000, encode_frame(h, 1000)) for k, h in enumerate(heights_cm)]
    bad_at = 100  # the frame right at a control tick: the one the tick would fly on
    assert frames[bad_at][0] % 20_000 == 0
    with_bad = frames[:bad_at] + [(frames[bad_at][0], encode_frame(bad_cm, 1000))] + frames[bad_at + 1:]
    without = frames[:bad_at] + frames[bad_at + 1:]
    before = DROPS[f"tfmini.{reason}"]
    assert _throttle_flown(with_bad) == _throttle_flown(without)
    assert DROPS[f"tfmini.{reason}"] == before + 1
