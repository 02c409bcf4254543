"""The pilot's CRSF receiver on a companion UART (MAVLink backend): latest sticks, link state, statistics.

CRSF signals failsafe by silence, so the link is lost when no valid RC_CHANNELS_PACKED arrived for `lost_after_ms`
(LINK_STATISTICS does not count: it keeps coming for seconds after the RF link died). Each RC frame is handed to
`on_frame` in the same event-loop callback that read it, so a pass-through adds no scheduling delay.

A CRC-valid frame is valid only if every channel lies in the range iNav accepts (`drivers.channels.min_us` ..
`max_us`, iNav's rx_min_usec / rx_max_usec, 885..2115 µs by default; CRSF's 11 bits span 881..2159 µs). Any other
frame is dropped and counted (`crsf.channel_out_of_range`): it is not passed through (faithpilot's wire encoding
clamps, which would turn an invalid pulse iNav rejects into a valid extreme one), and it does not keep the link alive.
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
from faithpilot.queues import count_drop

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
        self.out_of_range_frames = 0
        self._was_ok = False
        self._out_of_range: tuple[int, ...] = ()  # channels (1-based) out of range in the last frame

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
                us = frame.us
                if not self._in_range(us):
                    continue
                self.latest = from_wire(us, self.channels)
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

    def _in_range(self, us: tuple[int, ...]) -> bool:
        """Every channel within min_us..max_us; otherwise the frame is counted as dropped, logged per new set."""
        low, high = self.channels.min_us, self.channels.max_us
        bad = tuple(i + 1 for i, v in enumerate(us) if not low <= v <= high)
        if bad != self._out_of_range:
            if bad:
                log.warning("crsf_channel_out_of_range", receiver=self.name,
                            channels_us={ch: us[ch - 1] for ch in bad}, valid_us=(low, high),
                            action="frames dropped (not passed through, link not refreshed)",
                            keys="drivers.channels.min_us / max_us (iNav's rx_min_usec / rx_max_usec)")
            else:
                log.info("crsf_channels_in_range", receiver=self.name)
            self._out_of_range = bad
        if bad:
            self.out_of_range_frames += 1
            count_drop(self.name, "channel_out_of_range")
        return not bad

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
