"""A simulated TFmini-S on a pseudo-terminal: frames at a rate from a `distance_m()` callable, with faults to switch.

The driver opens `twin.path` like a real serial port. Faults: garbage bytes between frames, torn frames (written in
two pieces with a pause), bad checksums, weak signal, and silence. Commands the host writes (5A frames) are parsed
and recorded; a frame-rate command changes the output rate, as on the sensor. Facts: hardware_protocols.md §C.

Run alone: `python -m faithpilot.sim.devices.tfmini_twin --distance-m 1.5` prints the port path.
"""

from __future__ import annotations

import argparse
import os
import pty
import random
import threading
import tty
from typing import Callable

import structlog

from faithpilot import clock
from faithpilot.drivers.tfmini_codec import COMMAND_HEADER, HEADER, checksum

log = structlog.get_logger()


def encode_frame(distance_cm: int, strength: int, temperature_c: float | None = 25.0) -> bytes:
    """One 9-byte TFmini-S/Plus data frame (temperature None: the original TFmini's bytes 6/7 = 0x07, 0x00)."""
    if not (0 <= distance_cm <= 0xFFFF and 0 <= strength <= 0xFFFF):
        raise ValueError(f"distance {distance_cm} cm or strength {strength} outside 0..65535")
    tail = bytes([0x07, 0x00]) if temperature_c is None else \
        int(round((temperature_c + 256.0) * 8)).to_bytes(2, "little")
    body = HEADER + distance_cm.to_bytes(2, "little") + strength.to_bytes(2, "little") + tail
    return body + bytes([checksum(body)])


class TfminiTwin:
    def __init__(self, distance_m: Callable[[], float | None], rate_hz: float = 100.0, strength: int = 1000,
                 temperature_c: float | None = 25.0, seed: int = 0):
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.distance_m = distance_m
        self.rate_hz = rate_hz
        self.strength = strength
        self.temperature_c = temperature_c
        self.frames_sent = 0
        self.dropped_writes = 0
        #: every 5A command frame received from the host, in order
        self.commands: list[bytes] = []
        self.path: str | None = None
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._silent = False
        self._torn = False
        self._bad_checksum_probability = 0.0
        self._garbage_per_frame = 0
        self._garbage_once = b""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = self._slave = -1
        self._host_bytes = bytearray()

    # ------------------------------------------------------------------ faults
    def set_silent(self, silent: bool = True) -> None:
        with self._lock:
            self._silent = silent

    def set_torn(self, torn: bool = True) -> None:
        with self._lock:
            self._torn = torn

    def set_bad_checksum(self, probability: float = 1.0) -> None:
        with self._lock:
            self._bad_checksum_probability = probability

    def set_garbage(self, bytes_per_frame: int) -> None:
        """Random bytes before every frame (0 = off)."""
        with self._lock:
            self._garbage_per_frame = bytes_per_frame

    def inject_garbage(self, data: bytes) -> None:
        """These exact bytes before the next frame."""
        with self._lock:
            self._garbage_once += data

    # ------------------------------------------------------------------ life cycle
    def start(self) -> str:
        self._master, self._slave = pty.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._run, name="tfmini-twin", daemon=True)
        self._thread.start()
        log.info("tfmini_twin_started", path=self.path, rate_hz=self.rate_hz)
        return self.path

    @property
    def thread(self) -> threading.Thread | None:
        """The thread writing the frames, once started (benchmarks schedule it as hardware)."""
        return self._thread

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> "TfminiTwin":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ device loop
    def _next_bytes(self) -> tuple[bytes, bool]:
        with self._lock:
            distance = self.distance_m()
            if distance is None:  # no target in range: the Plus convention
                frame = encode_frame(0, 0, self.temperature_c)
            else:
                frame = encode_frame(min(max(int(round(distance * 100)), 0), 0xFFFF), self.strength,
                                     self.temperature_c)
            if self._rng.random() < self._bad_checksum_probability:
                frame = frame[:8] + bytes([(frame[8] + 1) & 0xFF])
            garbage = self._garbage_once + bytes(self._rng.randrange(256) for _ in range(self._garbage_per_frame))
            self._garbage_once = b""
            return garbage + frame, self._torn

    def _write(self, data: bytes) -> None:
        try:
            written = os.write(self._master, data)
        except (BlockingIOError, OSError):
            written = 0
        if written != len(data):  # the host is not reading: a UART would overrun the same way
            self.dropped_writes += 1

    def _run(self) -> None:
        next_s = clock.monotonic_s()
        while not self._stop.is_set():
            self._read_host()
            if not self._silent:
                data, torn = self._next_bytes()
                if torn:
                    cut = len(data) - 4
                    self._write(data[:cut])
                    clock.sleep_blocking(0.002)
                    self._write(data[cut:])
                else:
                    self._write(data)
                self.frames_sent += 1
            next_s += 1.0 / self.rate_hz
            clock.wait(self._stop, next_s - clock.monotonic_s())

    def _read_host(self) -> None:
        try:
            self._host_bytes += os.read(self._master, 256)
        except (BlockingIOError, OSError):
            pass
        buf = self._host_bytes
        while True:
            start = buf.find(bytes([COMMAND_HEADER]))
            if start < 0:
                buf.clear()
                return
            del buf[:start]
            if len(buf) >= 2 and not 4 <= buf[1] <= 16:  # no TFMini command is shorter or longer
                del buf[:1]
                continue
            if len(buf) < 2 or len(buf) < buf[1]:
                return
            frame = bytes(buf[: buf[1]])
            if checksum(frame[:-1]) != frame[-1]:
                del buf[:1]
                continue
            del buf[: len(frame)]
            self.commands.append(frame)
            if frame[2] == 0x03 and len(frame) == 6:  # frame rate; 0 = triggered, which the twin does not model
                rate = int.from_bytes(frame[3:5], "little")
                if rate:
                    self.rate_hz = float(rate)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="simulated TFmini-S on a pseudo-terminal")
    parser.add_argument("--distance-m", type=float, default=1.5)
    parser.add_argument("--rate-hz", type=float, default=100.0)
    args = parser.parse_args(argv)
    twin = TfminiTwin(lambda: args.distance_m, args.rate_hz)
    print(twin.start(), flush=True)
    try:
        while True:
            clock.sleep_blocking(1.0)
    except KeyboardInterrupt:
        twin.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
