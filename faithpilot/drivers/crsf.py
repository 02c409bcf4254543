"""The pilot's CRSF receiver on a companion UART (MAVLink backend): latest sticks, link state, statistics.

CRSF signals failsafe by silence, so the link is lost when no CRC-valid RC_CHANNELS_PACKED arrived for
`lost_after_ms` (LINK_STATISTICS does not count: it keeps coming for seconds after the RF link died). Each RC frame
is handed to `on_frame` in the same event-loop callback that read it, so a pass-through adds no scheduling delay.
"""

from __future__ import annotations

import asyncio
from typing import Callable

import structlog

from faithpilot.clock import monotonic_us, sleep
from faithpilot.drivers.channels import RcFrame, from_wire
from faithpilot.drivers.crsf_codec import CrsfDecoder, LinkStatistics, RcChannels
from faithpilot.drivers.errors import DeviceMissing
from faithpilot.drivers.serial_transport import SerialTransport
from faithpilot.drivers.settings import ChannelSettings, CrsfSettings

log = structlog.get_logger()


class CrsfReceiver:
    def __init__(self, settings: CrsfSettings, channels: ChannelSettings = ChannelSettings(),
                 on_frame: Callable[[int, RcFrame], None] | None = None, name: str = "crsf"):
        """`on_frame(t_us, frame)` is called for every CRC-valid RC frame (host monotonic µs)."""
        self.settings = settings
        self.channels = channels
        self.on_frame = on_frame
        self.name = name
        self.decoder = CrsfDecoder(name)
        self.latest: RcFrame | None = None
        self.latest_t_us: int | None = None
        self.statistics: LinkStatistics | None = None
        self.statistics_t_us: int | None = None
        self.rc_frames = 0
        self._was_ok = False

    @property
    def link_ok(self) -> bool:
        return self.link_ok_at(monotonic_us())

    def link_ok_at(self, now_us: int) -> bool:
        last = self.latest_t_us
        return last is not None and now_us - last < self.settings.lost_after_ms * 1000

    def receive(self, data: bytes, t_us: int) -> None:
        """Feed received bytes (transport-free, so tests and replays can drive it)."""
        for frame in self.decoder.feed(data):
            if isinstance(frame, RcChannels):
                self.latest = from_wire(frame.us, self.channels)
                self.latest_t_us = t_us
                self.rc_frames += 1
                if not self._was_ok:
                    self._was_ok = True
                    log.info("crsf_link_up", receiver=self.name)
                if self.on_frame is not None:
                    self.on_frame(t_us, self.latest)
            elif isinstance(frame, LinkStatistics):
                self.statistics = frame
                self.statistics_t_us = t_us

    def check_lost(self, now_us: int) -> bool:
        """True (and logged once) when the link just went from ok to lost."""
        if self._was_ok and not self.link_ok_at(now_us):
            self._was_ok = False
            log.warning("crsf_link_lost", receiver=self.name, silent_ms=(now_us - (self.latest_t_us or now_us)) / 1000)
            return True
        return False

    async def run(self) -> None:
        transport = await SerialTransport.open(self.settings.port, self.settings.baud, self.name)
        log.info("crsf_open", receiver=self.name, port=self.settings.port, baud=self.settings.baud)
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._watch())
                while data := await transport.read():
                    self.receive(data, monotonic_us())
                raise DeviceMissing(f"{self.name}: serial port {self.settings.port!r} closed")
        finally:
            transport.close()

    async def _watch(self) -> None:
        """Log the loss while the port is silent (no bytes, so nothing else would notice)."""
        while True:
            await sleep(self.settings.lost_after_ms / 4000)
            self.check_lost(monotonic_us())
