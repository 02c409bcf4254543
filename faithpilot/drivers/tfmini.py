"""TFMini transport: the codec on a non-blocking SerialTransport, each reading stamped with its receive time."""

from __future__ import annotations

from typing import Callable

import structlog

from faithpilot.clock import monotonic_us, sleep
from faithpilot.drivers.errors import DeviceMissing
from faithpilot.drivers.serial_transport import SerialTransport
from faithpilot.drivers.settings import TfminiSettings
from faithpilot.drivers.tfmini_codec import NEED_DATA, TfminiDecoder, frame_rate_command

log = structlog.get_logger()

SOURCE = "tfmini"

#: on_range(distance_m or None, receive time in monotonic µs). None: the sensor answered but has no usable reading.
OnRange = Callable[[float | None, int], None]


class TfminiSource:
    def __init__(self, settings: TfminiSettings):
        self.settings = settings
        self.decoder = TfminiDecoder(settings.min_strength, settings.model, SOURCE)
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
        offset_m = self.settings.mount_offset_m
        while chunk := await transport.read():
            t_us = monotonic_us()  # one stamp per chunk: its frames arrived together
            self.decoder.receive_data(chunk)
            while (frame := self.decoder.next_event()) is not NEED_DATA:
                self.frames += 1
                on_range(None if frame.distance_m is None else frame.distance_m - offset_m, t_us)
