"""A thin asyncio transport over a pyserial port: bytes in, bytes out, no meaning.

The port is opened non-blocking and watched with the event loop's reader, so no thread is needed and a silent
device never blocks the loop. Writes that the OS cannot take at once are dropped and counted (a stuck UART must
not stall the control loop; the protocol above resends at its own rate).
"""

from __future__ import annotations

import asyncio
import os

import serial

from faithpilot.drivers.errors import DeviceMissing
from faithpilot.queues import count_drop


class SerialTransport:
    def __init__(self, port: serial.Serial, name: str):
        self._port = port
        self.name = name
        self._loop = asyncio.get_running_loop()
        self._chunks: asyncio.Queue[bytes] = asyncio.Queue(maxsize=256)
        self._closed = False
        self._loop.add_reader(port.fileno(), self._on_readable)

    @classmethod
    async def open(cls, path: str, baud: int, name: str) -> "SerialTransport":
        """Open `path`; raises DeviceMissing with the reason when the port cannot be opened."""
        try:
            port = serial.Serial(path, baud, timeout=0, write_timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceMissing(f"{name}: cannot open serial port {path!r}: {exc}") from None
        return cls(port, name)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._port.fileno(), 4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""  # the other end went away (EIO on a pty, unplugged USB-UART)
        if not data:
            self._loop.remove_reader(self._port.fileno())
            self._closed = True
        if self._chunks.full():
            self._chunks.get_nowait()
            count_drop(self.name, "rx_overflow")
        self._chunks.put_nowait(data)

    async def read(self) -> bytes:
        """The next chunk of received bytes; b"" once the port is closed or gone."""
        if self._closed and self._chunks.empty():
            return b""
        return await self._chunks.get()

    def write(self, data: bytes) -> bool:
        """Write without blocking; returns False (and counts a drop) if the OS did not take every byte."""
        if self._closed:
            count_drop(self.name, "tx_closed")
            return False
        try:
            written = os.write(self._port.fileno(), data)
        except (BlockingIOError, OSError):
            written = 0
        if written != len(data):
            count_drop(self.name, "tx_incomplete")
            return False
        return True

    def close(self) -> None:
        if not self._closed:
            self._loop.remove_reader(self._port.fileno())
            self._closed = True
        self._port.close()
