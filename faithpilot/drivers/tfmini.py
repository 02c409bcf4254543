"""TFMini transport: the codec on a non-blocking SerialTransport, each reading stamped with its receive time."""

from __future__ import annotations

from typing import Callable

import structlog

from faithpilot.clock import monotonic_us, sleep
from faithpilot.drivers.errors import DeviceMissing
from faithpilot.drivers.serial_transport import SerialTransport
from faithpilot.drivers.settings import TfminiSettings
from faithpilot.drivers.tfmini_codec import NEED_DATA, RateGate, TfminiDecoder, frame_rate_command

log = structlog.get_logger()

SOURCE = "tfmini"
#: The sensors' factory frame rate, Hz, when frame_rate_hz leaves it alone.
DEFAULT_FRAME_RATE_HZ = 100

#: on_range(distance_m or None, receive time in monotonic µs). None: the sensor answered but has no usable reading.
OnRange = Callable[[float | None, int], None]


class TfminiSource:
    def __init__(self, settings: TfminiSettings):
        self.settings = settings
        self.decoder = TfminiDecoder(settings.min_strength, settings.model, SOURCE)
        self.rate_gate = RateGate(settings.max_rate_mps, 1.0 / (settings.frame_rate_hz or DEFAULT_FRAME_RATE_HZ), SOURCE)
        self.connected = False
        self.frames = 0
        self.last_error: str | None = None

    async def run(self, on_range: OnRange) -> None:
        """Read until cancelled; reopens the port every reconnect_interval_s while it is missing."""
        while True:
            try:
                transport = await SerialTransport.open(self.settings.port, self.settings.baud, SOURCE)
            except DeviceMissing as exc:
                if str(exc) != self.last_error:
                    log.warning("tfmini_unavailable", reason=str(exc), retry_s=self.settings.reconnect_interval_s)
                    self.last_error = str(exc)
                await sleep(self.settings.reconnect_interval_s)
                continue
            try:
                self.connected = True
                self.last_error = None
                log.info("tfmini_opened", port=self.settings.port, baud=self.settings.baud, model=self.settings.model)
                if self.settings.frame_rate_hz is not None:
                    transport.write(frame_rate_command(self.settings.frame_rate_hz))
                await self._pump(transport, on_range)
                self.last_error = f"tfmini: port {self.settings.port} closed"
                log.warning("tfmini_lost", reason=self.last_error, retry_s=self.settings.reconnect_interval_s)
            finally:
                self.connected = False
                transport.close()
            await sleep(self.settings.reconnect_interval_s)

    async def _pump(self, transport: SerialTransport, on_range: OnRange) -> None:
        while chunk := await transport.read():
            t_us = monotonic_us()  # one stamp per chunk: its frames arrived together
            for distance_m in self.readings(chunk, t_us):
                on_range(distance_m, t_us)

    def readings(self, chunk: bytes, t_us: int) -> list[float | None]:
        """The height above the gear (m) of every frame completed by `chunk` received at `t_us`; None for a frame
        without a usable reading (outside the datasheet range, weak, or an implausible jump: each counted)."""
        self.decoder.receive_data(chunk)
        out: list[float | None] = []
        while (frame := self.decoder.next_event()) is not NEED_DATA:
            self.frames += 1
            distance_m = frame.distance_m
            if distance_m is not None and not self.rate_gate.accept(distance_m, t_us):
                distance_m = None
            out.append(None if distance_m is None else distance_m - self.settings.mount_offset_m)
        return out
