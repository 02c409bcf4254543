"""MAVLink 2 through pymavlink, sans-I/O: bytes in -> messages out, messages -> bytes.

pymavlink's `MAVLink` object normally owns a file; here it writes into an in-memory buffer that `encode()` empties,
so sequence numbers stay pymavlink's business while no port is touched. Incoming bytes are framed here and each
candidate frame is decoded (and CRC-checked) by pymavlink; garbage (bad CRC, unknown ids, torn frames) becomes
counted drops, and whatever pymavlink raises on hostile input is caught at this one boundary.
"""

from __future__ import annotations

import io
import math
from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink

from faithpilot.drivers.errors import LocalProtocolError
from faithpilot.queues import count_drop

MAV_MODE_FLAG_SAFETY_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 0x80
#: RC_CHANNELS_OVERRIDE: "leave this channel alone" (ch1-8: 0 and 65535; ch9-18 also 65534 means release).
RC_NO_CHANGE = 0
RC_OVERRIDE_CHANNELS = 18
_MARKERS = frozenset((mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2))
#: Float fields that must be finite: a message with a NaN or infinite one is dropped here (counted as
#: "non_finite_<type>"), so no consumer flies on it.
FINITE_FIELDS = {"ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")}
#: Messages whose streams faithpilot asks for, by REQUEST_DATA_STREAM id and by message id.
STREAMS = {
    "ATTITUDE": (mavlink.MAV_DATA_STREAM_EXTRA1, mavlink.MAVLINK_MSG_ID_ATTITUDE),
    "RC_CHANNELS": (mavlink.MAV_DATA_STREAM_RC_CHANNELS, mavlink.MAVLINK_MSG_ID_RC_CHANNELS),
    "SYS_STATUS": (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, mavlink.MAVLINK_MSG_ID_SYS_STATUS),
}

#: iNav's CLI setting for the rate of each message faithpilot reads. Builds that ignore REQUEST_DATA_STREAM and
#: SET_MESSAGE_INTERVAL send at these settings only, and send HEARTBEAT with VFR_HUD on extra2 [INAV
#: telemetry/mavlink.c processMAVLinkTelemetry].
INAV_RATE_SETTINGS = {
    "ATTITUDE": "mavlink_extra1_rate",
    "HEARTBEAT": "mavlink_extra2_rate",
    "RC_CHANNELS": "mavlink_rc_chan_rate",
    "SYS_STATUS": "mavlink_ext_status_rate",
}
#: iNav's MAVLink telemetry scheduler runs at this rate (TELEMETRY_MAVLINK_MAXRATE), Hz.
INAV_TELEMETRY_HZ = 50


def inav_delivered_rate_hz(setting_hz: int) -> float:
    """The rate iNav's scheduler delivers for a stream-rate setting: one message every 50 // setting + 1 ticks of
    its 50 Hz task (mavlinkStreamTrigger), so 2 gives 1.92 Hz, 10 gives 8.33 Hz, 20 gives 16.7 Hz, 26..50 give 25 Hz."""
    if setting_hz <= 0:
        return 0.0
    return INAV_TELEMETRY_HZ / (INAV_TELEMETRY_HZ // min(int(setting_hz), INAV_TELEMETRY_HZ) + 1)


class MavlinkCodec:
    """One MAVLink endpoint (our system/component id). `receive_data` + `next_message`, `encode`."""

    def __init__(self, system_id: int, component_id: int, source: str = "mavlink"):
        self._out = io.BytesIO()
        self.mav = mavlink.MAVLink(self._out, srcSystem=system_id, srcComponent=component_id)
        self.source = source
        self._buf = bytearray()
        self._pending: list = []
        self.dropped = 0

    def encode(self, message) -> bytes:
        """Serialise one pymavlink message (built with `self.mav.<name>_encode(...)`)."""
        try:
            self.mav.send(message)
        except (mavlink.MAVError, TypeError, ValueError, OverflowError) as exc:
            raise LocalProtocolError(f"cannot encode {message.get_type()}: {exc}") from None
        data = self._out.getvalue()
        self._out.seek(0)
        self._out.truncate()
        return data

    def receive_data(self, data: bytes) -> None:
        self._buf += data
        while (message := self._next_frame()) is not None:
            self._pending.append(message)

    def _next_frame(self):
        """Frame the buffer ourselves, one byte of resync per failure, and let pymavlink decode and CRC-check.

        pymavlink's own parser accepts a frame with an unknown message id unchecked (no CRC extra to check it
        with), which can swallow the valid frame behind a garbage header; here an unknown id is a one-byte drop.
        """
        buf = self._buf
        while buf:
            if buf[0] not in (mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2):
                skip = next((i for i, b in enumerate(buf) if b in _MARKERS), len(buf))
                del buf[:skip]
                self._count("bad_prefix")
                continue
            v2 = buf[0] == mavlink.PROTOCOL_MARKER_V2
            header_len = mavlink.HEADER_LEN_V2 if v2 else mavlink.HEADER_LEN_V1
            if len(buf) < header_len:
                return None
            signed = v2 and buf[2] & mavlink.MAVLINK_IFLAG_SIGNED
            total = header_len + buf[1] + 2 + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
            msg_id = buf[7] | buf[8] << 8 | buf[9] << 16 if v2 else buf[5]
            if msg_id not in mavlink.mavlink_map:
                self._drop_byte("unknown_message")
                continue
            if len(buf) < total:
                return None
            try:
                message = self.mav.decode(bytearray(buf[:total]))
            except Exception:  # noqa: BLE001 - MAVError on a bad CRC, struct errors on hostile payloads
                self._drop_byte("bad_frame")
                continue
            del buf[:total]
            kind = message.get_type()
            if not all(math.isfinite(getattr(message, f)) for f in FINITE_FIELDS.get(kind, ())):
                self._count(f"non_finite_{kind.lower()}")
                continue
            return message
        return None

    @property
    def buffered(self) -> int:
        """Bytes received but not yet consumed by a message or a drop."""
        return len(self._buf)

    def _drop_byte(self, reason: str) -> None:
        del self._buf[:1]
        self._count(reason)

    def _count(self, reason: str) -> None:
        self.dropped += 1
        count_drop(self.source, reason)

    def next_message(self):
        """The oldest complete message, or None."""
        return self._pending.pop(0) if self._pending else None

    def feed(self, data: bytes) -> list:
        self.receive_data(data)
        out, self._pending = self._pending, []
        return out


def rc_override_fields(wire_us: Sequence[int]) -> list[int]:
    """18 RC_CHANNELS_OVERRIDE fields: our channels in wire order, the rest 'no change'."""
    if not 1 <= len(wire_us) <= RC_OVERRIDE_CHANNELS:
        raise LocalProtocolError(f"RC_CHANNELS_OVERRIDE carries 1..18 channels, got {len(wire_us)}")
    values = [int(v) for v in wire_us]
    if any(not 1 <= v <= 65533 for v in values):
        raise LocalProtocolError(f"RC_CHANNELS_OVERRIDE values {values} must be pulses (0, 65534, 65535 are flags)")
    return values + [RC_NO_CHANGE] * (RC_OVERRIDE_CHANNELS - len(values))


def rc_override_values(message) -> list[int | None]:
    """The 18 fields of a received RC_CHANNELS_OVERRIDE, None where the sender means 'no change'."""
    out: list[int | None] = []
    for i in range(RC_OVERRIDE_CHANNELS):
        v = getattr(message, f"chan{i + 1}_raw")
        no_change = v in (0, 65535) if i < 8 else v in (0, 65534, 65535)
        out.append(None if no_change else v)
    return out


def rc_channels_values(message) -> list[int]:
    """RC_CHANNELS telemetry -> the first `chancount` values."""
    count = max(0, min(int(message.chancount), RC_OVERRIDE_CHANNELS))
    return [getattr(message, f"chan{i + 1}_raw") for i in range(count)]
