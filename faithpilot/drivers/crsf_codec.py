"""CRSF (Crossfire / ExpressLRS receiver to flight controller), sans-I/O.

Frame: `address | len | type | payload | crc`, len = type + payload + crc (2..62), CRC-8/DVB-S2 over type + payload.
`CrsfDecoder` turns bytes into `RcChannels`, `LinkStatistics` or `CrsfFrame` (any other type); a frame that fails a
check costs one dropped byte and a rescan, so the next valid frame is always found. Channel ticks become µs with
iNav's own integer formula, so faithpilot sees exactly the pulses iNav would.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Sequence

from faithpilot.drivers.crc import crc8_dvb_s2
from faithpilot.drivers.errors import LocalProtocolError
from faithpilot.queues import count_drop

ADDRESS_FLIGHT_CONTROLLER = 0xC8
#: Addresses a receiver may put in byte 0 (FC, handset, receiver, TX module, broadcast).
VALID_ADDRESSES = frozenset((0xC8, 0xEA, 0xEC, 0xEE, 0x00))
TYPE_LINK_STATISTICS = 0x14
TYPE_RC_CHANNELS_PACKED = 0x16
MIN_LEN, MAX_LEN = 2, 62
N_CHANNELS = 16
MAX_TICKS = 0x7FF


@dataclass(frozen=True)
class CrsfFrame:
    """A CRC-valid frame of a type faithpilot does not interpret."""

    address: int
    type: int
    payload: bytes


@dataclass(frozen=True)
class RcChannels:
    """0x16 RC_CHANNELS_PACKED: 16 channels in the transmitter's (wire) order."""

    ticks: tuple[int, ...]

    @property
    def us(self) -> tuple[int, ...]:
        return tuple(ticks_to_us(t) for t in self.ticks)


@dataclass(frozen=True)
class LinkStatistics:
    """0x14 LINK_STATISTICS. RSSI in -dBm as sent (a positive number), LQ in %, SNR in dB."""

    uplink_rssi_ant1: int
    uplink_rssi_ant2: int
    uplink_link_quality_pct: int
    uplink_snr_db: int
    active_antenna: int
    rf_mode: int
    uplink_tx_power: int
    downlink_rssi: int
    downlink_link_quality_pct: int
    downlink_snr_db: int


_LINK_STATS = struct.Struct(">BBBbBBBBBb")


def ticks_to_us(ticks: int) -> int:
    """iNav's crsfReadRawRC: 172 -> 988, 992 -> 1500, 1811 -> 2012."""
    return ticks * 1024 // 1639 + 881


def us_to_ticks(us: int) -> int:
    """The smallest tick value iNav reads as `us` (exact inverse of `ticks_to_us` for 881..2159 µs)."""
    if not 881 <= us <= ticks_to_us(MAX_TICKS):
        raise LocalProtocolError(f"CRSF cannot carry {us} µs (881..{ticks_to_us(MAX_TICKS)})")
    return -(-(us - 881) * 1639 // 1024)


def encode_frame(frame_type: int, payload: bytes, address: int = ADDRESS_FLIGHT_CONTROLLER) -> bytes:
    if not 0 <= frame_type <= 0xFF or not 0 <= address <= 0xFF:
        raise LocalProtocolError(f"CRSF address {address} / type {frame_type} outside 0..255")
    length = len(payload) + 2
    if length > MAX_LEN:
        raise LocalProtocolError(f"CRSF payload of {len(payload)} bytes exceeds {MAX_LEN - 2}")
    body = bytes([frame_type]) + payload
    return bytes([address, length]) + body + bytes([crc8_dvb_s2(body)])


def pack_channels(ticks: Sequence[int]) -> bytes:
    """16 × 11 bit, little-endian bit order: channel i sits at bits 11·i .. 11·i + 10."""
    if len(ticks) != N_CHANNELS:
        raise LocalProtocolError(f"RC_CHANNELS_PACKED carries {N_CHANNELS} channels, got {len(ticks)}")
    value = 0
    for i, t in enumerate(ticks):
        if not 0 <= t <= MAX_TICKS:
            raise LocalProtocolError(f"CRSF channel {i + 1} = {t} ticks outside 0..{MAX_TICKS}")
        value |= t << (11 * i)
    return value.to_bytes(22, "little")


def unpack_channels(payload: bytes) -> tuple[int, ...]:
    value = int.from_bytes(payload[:22], "little")
    return tuple((value >> (11 * i)) & MAX_TICKS for i in range(N_CHANNELS))


def encode_rc_channels(ticks: Sequence[int]) -> bytes:
    return encode_frame(TYPE_RC_CHANNELS_PACKED, pack_channels(ticks))


def encode_link_statistics(stats: LinkStatistics) -> bytes:
    try:
        payload = _LINK_STATS.pack(*(getattr(stats, f) for f in LinkStatistics.__dataclass_fields__))
    except struct.error as exc:
        raise LocalProtocolError(f"LINK_STATISTICS {stats}: {exc}") from None
    return encode_frame(TYPE_LINK_STATISTICS, payload)


def _interpret(address: int, frame_type: int, payload: bytes) -> CrsfFrame | RcChannels | LinkStatistics | None:
    """The typed frame, or None when a known type has the wrong size."""
    if frame_type == TYPE_RC_CHANNELS_PACKED:
        return RcChannels(unpack_channels(payload)) if len(payload) == 22 else None
    if frame_type == TYPE_LINK_STATISTICS:
        return LinkStatistics(*_LINK_STATS.unpack(payload)) if len(payload) == _LINK_STATS.size else None
    return CrsfFrame(address, frame_type, payload)


class CrsfDecoder:
    """Byte stream -> frames; every rejected byte run is counted under `source`."""

    def __init__(self, source: str = "crsf"):
        self.source = source
        self._buf = bytearray()
        self.frames = 0
        self.dropped = 0

    def receive_data(self, data: bytes) -> None:
        self._buf += data

    def feed(self, data: bytes) -> list[CrsfFrame | RcChannels | LinkStatistics]:
        self.receive_data(data)
        frames = []
        while (frame := self.next_frame()) is not None:
            frames.append(frame)
        return frames

    def _drop(self, reason: str) -> None:
        del self._buf[:1]
        self.dropped += 1
        count_drop(self.source, reason)

    def next_frame(self) -> CrsfFrame | RcChannels | LinkStatistics | None:
        buf = self._buf
        while len(buf) >= 2:
            if buf[0] not in VALID_ADDRESSES:
                # Skip the whole run of implausible bytes at once; one count per run.
                skip = next((i for i, b in enumerate(buf) if b in VALID_ADDRESSES), len(buf))
                del buf[:skip]
                self.dropped += 1
                count_drop(self.source, "bad_address")
                continue
            length = buf[1]
            if not MIN_LEN <= length <= MAX_LEN:
                self._drop("bad_length")
                continue
            if len(buf) < length + 2:
                return None
            body = bytes(buf[2: length + 1])
            if crc8_dvb_s2(body) != buf[length + 1]:
                self._drop("bad_crc")
                continue
            frame = _interpret(buf[0], body[0], body[1:])
            if frame is None:
                self._drop("bad_size")
                continue
            del buf[: length + 2]
            self.frames += 1
            return frame
        return None
