"""MSP (MultiWii Serial Protocol) as iNav speaks it: framing v1, v2 and v2-over-v1, and the payloads faithpilot uses.

Sans-I/O: `MspDecoder.receive_data(bytes)` buffers, `next_frame()` returns one `MspFrame` or None; `encode(frame)`
returns the bytes to write. Nothing here knows about ports, clocks or tasks. A corrupt frame is a counted drop (the
decoder drops one byte and rescans, so a valid frame right behind garbage is still found); a header announcing more
payload than its command can carry is corrupt at once (the decoder does not wait for bytes that belong to the frames
behind it); building a frame the protocol cannot carry raises `LocalProtocolError`; a payload that cannot be parsed
raises `RemoteProtocolError`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal, Mapping, Sequence

from faithpilot.drivers.crc import crc8_dvb_s2
from faithpilot.drivers.errors import LocalProtocolError, RemoteProtocolError
from faithpilot.queues import count_drop

MSP_RAW_IMU = 102
MSP_RC = 105
MSP_ATTITUDE = 108
MSP_BOXIDS = 119
MSP_SET_RAW_RC = 200
MSP2_INAV_STATUS = 0x2000
#: v1 command number that tunnels a v2 frame.
MSP_V2_FRAME = 255

#: Permanent box ids (fc_msp_box.c): stable across iNav versions, unlike the box indices.
BOX_ID_FAILSAFE = 27
BOX_ID_MSP_RC_OVERRIDE = 50

ARMING_FLAG_ARMED = 1 << 2
ARMING_FLAG_WAS_EVER_ARMED = 1 << 3
ARMING_FLAG_FAILSAFE_SYSTEM = 1 << 7

#: iNav's MAX_SUPPORTED_RC_CHANNEL_COUNT: a longer MSP_SET_RAW_RC gets an error reply.
MAX_RC_CHANNELS = 18
#: iNav drops requests longer than its inbound buffer (msp_serial.h).
MAX_REQUEST_PAYLOAD_BYTES = 192
#: Longest reply payload of each command faithpilot reads, bytes (hardware_protocols.md D2). A reply or error header
#: announcing more is corrupt: one wrong length byte must not make the decoder wait for (and hold back) the replies
#: behind it.
MAX_REPLY_PAYLOAD_BYTES = {
    MSP_RAW_IMU: 18,  # 9 x int16
    MSP_RC: 2 * 34,  # u16 per receiver channel: 18 in iNav's rx.h, room for builds with up to 34
    MSP_ATTITUDE: 6,  # 3 x int16
    MSP_BOXIDS: 128,  # one byte per active box, as many boxes as the largest mask below has bits
    MSP_SET_RAW_RC: 0,  # an empty acknowledgement
    MSP2_INAV_STATUS: 13 + 16 + 1,  # 13-byte head, a box mask of up to four u32 words, the mixer profile byte
}
#: Replies of any other command: faithpilot asks for none, so such a reply is unsolicited or a corrupt command number.
OTHER_REPLY_MAX_PAYLOAD_BYTES = 64

Direction = Literal["<", ">", "!"]
Framing = Literal["v1", "v2", "v2-over-v1"]
_DIRECTIONS = frozenset(b"<>!")


@dataclass(frozen=True)
class MspFrame:
    """One MSP message. direction "<" is a request to the FC, ">" a reply, "!" an error reply."""

    direction: Direction
    cmd: int
    payload: bytes = b""
    framing: Framing = "v2"
    #: v2 flag byte (0 in everything iNav sends).
    flag: int = 0


def _xor(data: bytes | bytearray) -> int:
    x = 0
    for byte in data:
        x ^= byte
    return x


def _v2_body(frame: MspFrame) -> bytes:
    """flag, cmd, size, payload, crc: the part of a v2 frame after `$ X dir`."""
    if not 0 <= frame.cmd <= 0xFFFF:
        raise LocalProtocolError(f"MSP v2 command {frame.cmd} outside 0..65535")
    if not 0 <= frame.flag <= 0xFF:
        raise LocalProtocolError(f"MSP v2 flag {frame.flag} outside 0..255")
    if len(frame.payload) > 0xFFFF:
        raise LocalProtocolError(f"MSP v2 payload of {len(frame.payload)} bytes exceeds 65535")
    head = struct.pack("<BHH", frame.flag, frame.cmd, len(frame.payload)) + frame.payload
    return head + bytes([crc8_dvb_s2(head)])


def _v1_frame(direction: bytes, cmd: int, payload: bytes) -> bytes:
    if not 0 <= cmd <= 0xFF:
        raise LocalProtocolError(f"MSP v1 command {cmd} outside 0..255 (use v2)")
    if len(payload) < 255:
        body = bytes([len(payload), cmd]) + payload
    elif len(payload) <= 0xFFFF:
        # Jumbo frame: size byte 255, then the real size; iNav only sends these, it never accepts them.
        body = bytes([255, cmd]) + struct.pack("<H", len(payload)) + payload
    else:
        raise LocalProtocolError(f"MSP v1 payload of {len(payload)} bytes exceeds 65535")
    return b"$M" + direction + body + bytes([_xor(body)])


def encode(frame: MspFrame) -> bytes:
    """The wire bytes of `frame`."""
    if frame.direction not in ("<", ">", "!"):
        raise LocalProtocolError(f"MSP direction {frame.direction!r} is not one of '<', '>', '!'")
    direction = frame.direction.encode()
    if frame.framing == "v1":
        return _v1_frame(direction, frame.cmd, frame.payload)
    if frame.framing == "v2":
        return b"$X" + direction + _v2_body(frame)
    if frame.framing == "v2-over-v1":
        return _v1_frame(direction, MSP_V2_FRAME, _v2_body(frame))
    raise LocalProtocolError(f"unknown MSP framing {frame.framing!r}")


def request(cmd: int, payload: bytes = b"", framing: Framing = "v2") -> bytes:
    """Bytes of a request to the FC."""
    if len(payload) > MAX_REQUEST_PAYLOAD_BYTES:
        raise LocalProtocolError(f"MSP request payload of {len(payload)} bytes: iNav drops more than 192")
    return encode(MspFrame("<", cmd, payload, framing))


class MspDecoder:
    """Byte stream -> MspFrame. Corrupt or oversized frames are dropped and counted under `source`.

    Requests may carry what iNav accepts (MAX_REQUEST_PAYLOAD_BYTES); replies and error replies what their command
    can carry (`reply_limits`, bytes by command, else `other_reply_limit`).
    """

    def __init__(self, source: str = "msp", reply_limits: Mapping[int, int] = MAX_REPLY_PAYLOAD_BYTES,
                 other_reply_limit: int = OTHER_REPLY_MAX_PAYLOAD_BYTES):
        self.source = source
        self.reply_limits = dict(reply_limits)
        self.other_reply_limit = other_reply_limit
        self._buf = bytearray()
        self.frames = 0
        self.dropped = 0

    def receive_data(self, data: bytes) -> None:
        self._buf += data

    def feed(self, data: bytes) -> list[MspFrame]:
        """`receive_data` then every complete frame."""
        self.receive_data(data)
        frames = []
        while (frame := self.next_frame()) is not None:
            frames.append(frame)
        return frames

    @property
    def buffered(self) -> int:
        """Bytes received but not yet consumed by a frame or a drop."""
        return len(self._buf)

    def _drop(self, reason: str, n: int = 1) -> None:
        # Drop only the first byte: a real frame may start anywhere inside what looked like a header.
        del self._buf[:n]
        self.dropped += 1
        count_drop(self.source, reason)

    def max_payload_bytes(self, direction: int, cmd: int) -> int:
        """The longest payload a frame of `direction` (the byte: '<', '>' or '!') and `cmd` may announce."""
        if direction == 0x3C:  # '<'
            return MAX_REQUEST_PAYLOAD_BYTES
        return self.reply_limits.get(cmd, self.other_reply_limit)

    def next_frame(self) -> MspFrame | None:
        buf = self._buf
        while True:
            start = buf.find(b"$")
            if start < 0:
                buf.clear()
                return None
            if start:
                del buf[:start]
            if len(buf) < 3:
                return None
            if buf[1] not in (0x4D, 0x58) or buf[2] not in _DIRECTIONS:  # 'M' / 'X'
                self._drop("bad_header")
                continue
            result = self._parse_v1() if buf[1] == 0x4D else self._parse_v2()
            if result is None:
                return None
            if result is not False:
                self.frames += 1
                return result

    def _parse_v1(self) -> MspFrame | None | bool:
        """A frame, None (need more bytes) or False (dropped a byte, rescan)."""
        buf = self._buf
        if len(buf) < 5:
            return None
        size, cmd, offset = buf[3], buf[4], 5
        if size == 255:
            if len(buf) < 7:
                return None
            size, offset = buf[5] | buf[6] << 8, 7
        if cmd == MSP_V2_FRAME:
            if size < 6:  # not even a v2 header and CRC
                self._drop("bad_tunnelled_v2")
                return False
            if len(buf) < offset + 3:
                return None
            # The limit of the tunnelled command, plus its 5-byte v2 header and CRC.
            limit = self.max_payload_bytes(buf[2], buf[offset + 1] | buf[offset + 2] << 8) + 6
        else:
            limit = self.max_payload_bytes(buf[2], cmd)
        if size > limit:
            self._drop("oversize")
            return False
        end = offset + size
        if len(buf) < end + 1:
            return None
        if _xor(buf[3:end]) != buf[end]:
            self._drop("bad_checksum")
            return False
        direction = chr(buf[2])
        payload = bytes(buf[offset:end])
        if cmd == MSP_V2_FRAME:
            inner = self._parse_v2_body(payload, direction)
            if inner is None:
                self._drop("bad_tunnelled_v2")
                return False
            del buf[: end + 1]
            return inner
        del buf[: end + 1]
        return MspFrame(direction, cmd, payload, "v1")  # type: ignore[arg-type]

    def _parse_v2(self) -> MspFrame | None | bool:
        buf = self._buf
        if len(buf) < 8:
            return None
        size = buf[6] | buf[7] << 8
        if size > self.max_payload_bytes(buf[2], buf[4] | buf[5] << 8):
            self._drop("oversize")
            return False
        end = 8 + size
        if len(buf) < end + 1:
            return None
        if crc8_dvb_s2(buf[3:end]) != buf[end]:
            self._drop("bad_crc")
            return False
        frame = MspFrame(chr(buf[2]), buf[4] | buf[5] << 8, bytes(buf[8:end]), "v2", buf[3])  # type: ignore[arg-type]
        del buf[: end + 1]
        return frame

    @staticmethod
    def _parse_v2_body(body: bytes, direction: str) -> MspFrame | None:
        if len(body) < 6:
            return None
        flag, cmd, size = struct.unpack_from("<BHH", body)
        if len(body) != 5 + size + 1 or crc8_dvb_s2(body[:-1]) != body[-1]:
            return None
        return MspFrame(direction, cmd, body[5:-1], "v2-over-v1", flag)  # type: ignore[arg-type]


# --- payloads -----------------------------------------------------------------------------------------------------


def _u16_values(values: Sequence[int], what: str) -> bytes:
    for v in values:
        if not 0 <= int(v) <= 0xFFFF:
            raise LocalProtocolError(f"{what}: value {v} outside 0..65535")
    return struct.pack(f"<{len(values)}H", *(int(v) for v in values))


def _u16_list(payload: bytes, what: str) -> tuple[int, ...]:
    if len(payload) % 2:
        raise RemoteProtocolError(f"{what}: odd payload length {len(payload)}")
    return struct.unpack(f"<{len(payload) // 2}H", payload)


def encode_set_raw_rc(wire_us: Sequence[int]) -> bytes:
    """MSP_SET_RAW_RC payload: µs per channel in receiver (wire) order, as iNav's `map` expects."""
    if not 1 <= len(wire_us) <= MAX_RC_CHANNELS:
        raise LocalProtocolError(f"MSP_SET_RAW_RC carries 1..{MAX_RC_CHANNELS} channels, got {len(wire_us)}")
    return _u16_values(wire_us, "MSP_SET_RAW_RC")


def parse_set_raw_rc(payload: bytes) -> tuple[int, ...]:
    if not payload or len(payload) > 2 * MAX_RC_CHANNELS:
        raise RemoteProtocolError(f"MSP_SET_RAW_RC: payload of {len(payload)} bytes")
    return _u16_list(payload, "MSP_SET_RAW_RC")


def encode_rc(internal_us: Sequence[int]) -> bytes:
    """MSP_RC reply payload (iNav's internal order: roll, pitch, yaw, throttle, AUX1...)."""
    return _u16_values(internal_us, "MSP_RC")


def parse_rc(payload: bytes) -> tuple[int, ...]:
    """MSP_RC reply -> µs in internal order (roll, pitch, yaw, throttle, AUX1...)."""
    values = _u16_list(payload, "MSP_RC")
    if len(values) < 4:
        raise RemoteProtocolError(f"MSP_RC: {len(values)} channels, need at least 4")
    return values


@dataclass(frozen=True)
class MspAttitude:
    """MSP_ATTITUDE as iNav sends it: roll and pitch in 0.1°, yaw in whole degrees."""

    roll_decideg: int
    pitch_decideg: int
    yaw_deg: int


def encode_attitude(att: MspAttitude) -> bytes:
    try:
        return struct.pack("<hhh", att.roll_decideg, att.pitch_decideg, att.yaw_deg)
    except struct.error as exc:
        raise LocalProtocolError(f"MSP_ATTITUDE: {att} does not fit int16: {exc}") from None


def parse_attitude(payload: bytes) -> MspAttitude:
    if len(payload) < 6:
        raise RemoteProtocolError(f"MSP_ATTITUDE: payload of {len(payload)} bytes, need 6")
    return MspAttitude(*struct.unpack_from("<hhh", payload))


@dataclass(frozen=True)
class MspRawImu:
    """MSP_RAW_IMU: accelerometer in 1/512 g, gyro in whole °/s, magnetometer raw; all int16 in FC body axes."""

    acc_raw: tuple[int, int, int]
    gyro_dps: tuple[int, int, int]
    mag_raw: tuple[int, int, int] = (0, 0, 0)

    ACC_LSB_PER_G = 512


def encode_raw_imu(imu: MspRawImu) -> bytes:
    try:
        return struct.pack("<9h", *imu.acc_raw, *imu.gyro_dps, *imu.mag_raw)
    except struct.error as exc:
        raise LocalProtocolError(f"MSP_RAW_IMU: {imu} does not fit int16: {exc}") from None


def parse_raw_imu(payload: bytes) -> MspRawImu:
    if len(payload) < 18:
        raise RemoteProtocolError(f"MSP_RAW_IMU: payload of {len(payload)} bytes, need 18")
    v = struct.unpack_from("<9h", payload)
    return MspRawImu(v[0:3], v[3:6], v[6:9])


@dataclass(frozen=True)
class InavStatus:
    """MSP2_INAV_STATUS. `box_mask` bit i = the i-th entry of MSP_BOXIDS is active."""

    cycle_time_us: int
    i2c_errors: int
    sensor_status: int
    system_load_pct: int
    profiles: int
    arming_flags: int
    box_mask: int
    box_mask_bytes: int = 4
    mixer_profile: int | None = None

    @property
    def armed(self) -> bool:
        return bool(self.arming_flags & ARMING_FLAG_ARMED)

    def box_active(self, index: int | None) -> bool:
        return index is not None and bool(self.box_mask >> index & 1)


_STATUS_HEAD = struct.Struct("<HHHHBI")  # 13 bytes


def encode_inav_status(status: InavStatus) -> bytes:
    if status.box_mask_bytes % 4 or status.box_mask >> (8 * status.box_mask_bytes):
        raise LocalProtocolError(
            f"MSP2_INAV_STATUS: box mask does not fit {status.box_mask_bytes} bytes (a multiple of 4)")
    try:
        head = _STATUS_HEAD.pack(status.cycle_time_us, status.i2c_errors, status.sensor_status,
                                 status.system_load_pct, status.profiles, status.arming_flags)
    except struct.error as exc:
        raise LocalProtocolError(f"MSP2_INAV_STATUS: {exc}") from None
    tail = b"" if status.mixer_profile is None else bytes([status.mixer_profile])
    return head + status.box_mask.to_bytes(status.box_mask_bytes, "little") + tail


def parse_inav_status(payload: bytes) -> InavStatus:
    n_mask = len(payload) - _STATUS_HEAD.size
    if n_mask < 4:
        raise RemoteProtocolError(f"MSP2_INAV_STATUS: payload of {len(payload)} bytes, need at least 17")
    # The mask is a whole number of u32 words; one byte left over is the newer builds' mixer profile.
    mixer = None
    if n_mask % 4 == 1:
        n_mask -= 1
        mixer = payload[-1]
    elif n_mask % 4:
        raise RemoteProtocolError(f"MSP2_INAV_STATUS: {n_mask} bytes after the arming flags is no box mask")
    head = _STATUS_HEAD.unpack_from(payload)
    mask = int.from_bytes(payload[13: 13 + n_mask], "little")
    return InavStatus(*head, box_mask=mask, box_mask_bytes=n_mask, mixer_profile=mixer)


def encode_boxids(permanent_ids: Sequence[int]) -> bytes:
    if any(not 0 <= i <= 255 for i in permanent_ids):
        raise LocalProtocolError(f"MSP_BOXIDS: ids {list(permanent_ids)} outside 0..255")
    return bytes(permanent_ids)


def parse_boxids(payload: bytes) -> tuple[int, ...]:
    """Permanent box ids in the order of the INAV_STATUS box-mask bits."""
    return tuple(payload)


def box_index(permanent_ids: Sequence[int], permanent_id: int) -> int | None:
    """Bit index of a box in the mode mask, or None when this firmware lacks the box."""
    try:
        return list(permanent_ids).index(permanent_id)
    except ValueError:
        return None
