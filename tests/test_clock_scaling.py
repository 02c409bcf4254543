"""faithpilot.clock: plain monotonic time at speed 1.0, scaled and continuous otherwise; durations in clock seconds.

Real time is a fake here (the module's `time` is replaced), so every expectation is exact arithmetic."""

from __future__ import annotations

import asyncio
import threading
import types

import pytest

from faithpilot import clock


class FakeTime:
    def __init__(self, start_ns: int = 5_000_000_000):
        self.ns = start_ns
        self.slept: list[float] = []

    def monotonic_ns(self) -> int:
        return self.ns

    def monotonic(self) -> float:
        return self.ns * 1e-9

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.ns += round(s * 1e9)


@pytest.fixture
def fake_time(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr(clock, "time", types.SimpleNamespace(monotonic_ns=fake.monotonic_ns, monotonic=fake.monotonic,
                                                             sleep=fake.sleep))
    yield fake
    clock.reset()


def test_default_is_plain_monotonic_time(fake_time):
    assert clock.speed() == 1.0
    assert clock.monotonic_ns() == 5_000_000_000
    assert clock.monotonic_us() == 5_000_000
    assert clock.monotonic_s() == fake_time.monotonic()
    fake_time.ns += 1234
    assert clock.monotonic_ns() == 5_000_001_234
    assert clock.real_s(0.25) == 0.25


def test_slow_motion_runs_at_the_speed_and_starts_where_real_time_was(fake_time):
    clock.set_speed(0.1)
    assert clock.monotonic_us() == 5_000_000  # continuous at the switch
    fake_time.ns += 2_000_000_000  # 2 s of real time ...
    assert clock.monotonic_us() == 5_200_000  # ... are 0.2 s on the clock
    assert clock.monotonic_s() == pytest.approx(5.2, abs=1e-9)
    assert clock.real_s(0.05) == pytest.approx(0.5)


def test_a_speed_change_keeps_the_clock_continuous(fake_time):
    clock.set_speed(0.5)
    fake_time.ns += 1_000_000_000
    assert clock.monotonic_us() == 5_500_000
    clock.set_speed(4.0)
    assert clock.monotonic_us() == 5_500_000
    fake_time.ns += 1_000_000_000
    assert clock.monotonic_us() == 9_500_000


def test_reset_returns_to_real_time(fake_time):
    clock.set_speed(0.1)
    fake_time.ns += 1_000_000_000
    clock.reset()
    assert clock.speed() == 1.0
    assert clock.monotonic_ns() == fake_time.ns


def test_blocking_sleep_and_event_wait_last_the_real_equivalent(fake_time, monkeypatch):
    clock.set_speed(0.2)
    before_us = clock.monotonic_us()
    clock.sleep_blocking(0.01)
    assert fake_time.slept == [pytest.approx(0.05)]
    assert clock.monotonic_us() - before_us == 10_000
    clock.sleep_blocking(-1.0)  # a deadline already past: no wait
    assert fake_time.slept[-1] == 0.0

    timeouts = []

    class Event(threading.Event):
        def wait(self, timeout=None):
            timeouts.append(timeout)
            return False

    assert clock.wait(Event(), 0.03) is False
    assert clock.wait(Event(), None) is False
    assert timeouts == [pytest.approx(0.15), None]


def test_async_sleep_timeout_and_call_later_are_scaled(monkeypatch):
    real_sleeps = []

    async def fake_sleep(s):
        real_sleeps.append(s)

    def bracketed(loop, make):
        """(loop time before, the thing's deadline, loop time after): a starved test worker cannot move the deadline
        out of [before, after] + its delay."""
        before_s = loop.time()
        thing = make()
        return before_s, thing.when(), loop.time(), thing

    async def main():
        clock.set_speed(10.0)
        try:
            loop = asyncio.get_running_loop()
            *handle_times, handle = bracketed(loop, lambda: clock.call_later(loop, 5.0, lambda: None))
            handle.cancel()
            *timeout_times, _ = bracketed(loop, lambda: clock.timeout(2.0))
            monkeypatch.setattr(clock.asyncio, "sleep", fake_sleep)
            await clock.sleep(0.3)
            return handle_times, timeout_times
        finally:
            clock.reset()

    (before_s, when_s, after_s), (t_before_s, t_when_s, t_after_s) = asyncio.run(main())
    assert before_s + 0.5 - 1e-9 <= when_s <= after_s + 0.5 + 1e-9  # 5 clock s at 10x: 0.5 s
    assert t_before_s + 0.2 - 1e-9 <= t_when_s <= t_after_s + 0.2 + 1e-9  # 2 clock s: 0.2 s
    assert real_sleeps == [pytest.approx(0.03)]


@pytest.mark.parametrize("bad", [0.0, -1.0, 1e-4, 1e4, float("nan"), "fast"])
def test_a_speed_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="clock speed"):
        clock.set_speed(bad)
    assert clock.speed() == 1.0
