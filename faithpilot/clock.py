"""The process-wide clock: every time read and sleep of the flight process, the drivers and the device twins.

At speed 1.0 (the default, and always in flight) it is plain `time.monotonic` and `asyncio.sleep`. The simulator
sets another speed once at start (`set_speed`): clock time then passes `speed` times as fast as real time, so with
speed 0.1 a renderer slower than real time can still feed a flight process that believes it runs in real time.
Every duration handed to this module (`sleep`, `wait`, `timeout`, `call_later`) is in clock seconds.

A speed change keeps the clock continuous (it goes on from its current reading at the new rate); `reset()` returns
to plain real time, which may jump, so it is for the end of a test, with nothing running on the clock.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Callable

_speed = 1.0
#: While scaled: clock ns = _origin_ns + (real ns - _origin_real_ns) * _speed.
_scaled = False
_origin_ns = 0
_origin_real_ns = 0


def check_speed(speed: float) -> None:
    if not (isinstance(speed, (int, float)) and 1e-3 <= speed <= 1e3):
        raise ValueError(f"clock speed must be between 0.001 and 1000 (clock s per real s), got {speed!r}")


def set_speed(speed: float) -> None:
    """Clock seconds per real second; set once at the start of a simulation, before the tasks and threads."""
    global _speed, _scaled, _origin_ns, _origin_real_ns
    check_speed(speed)
    now_ns = monotonic_ns()
    _origin_real_ns = time.monotonic_ns()
    _origin_ns = now_ns
    _speed = float(speed)
    _scaled = True


def reset() -> None:
    """Back to plain real time at speed 1.0 (tests: after a scaled run, nothing left on the clock)."""
    global _speed, _scaled
    _speed, _scaled = 1.0, False


def speed() -> float:
    return _speed


def monotonic_ns() -> int:
    if not _scaled:
        return time.monotonic_ns()
    return _origin_ns + round((time.monotonic_ns() - _origin_real_ns) * _speed)


def monotonic_us() -> int:
    return monotonic_ns() // 1000


def monotonic_s() -> float:
    if not _scaled:
        return time.monotonic()
    return monotonic_ns() * 1e-9


def real_s(clock_s: float) -> float:
    """How long `clock_s` of clock time lasts in real time."""
    return clock_s / _speed


async def sleep(clock_s: float) -> None:
    await asyncio.sleep(real_s(clock_s))


def sleep_blocking(clock_s: float) -> None:
    """time.sleep on the clock, for threads."""
    time.sleep(real_s(max(0.0, clock_s)))


def wait(event: threading.Event, clock_s: float | None) -> bool:
    """threading.Event.wait with a timeout in clock seconds (None: no timeout)."""
    return event.wait(None if clock_s is None else real_s(max(0.0, clock_s)))


def timeout(clock_s: float):
    """asyncio.timeout for clock seconds."""
    return asyncio.timeout(real_s(clock_s))


def call_later(loop: asyncio.AbstractEventLoop, clock_s: float, callback: Callable[[], object]) -> asyncio.TimerHandle:
    """loop.call_later in clock seconds."""
    return loop.call_later(real_s(clock_s), callback)
