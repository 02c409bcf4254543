"""MSP codec against the hand-computed frames of hardware_protocols.md D2, plus round trips and payload parsers."""

import struct

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from faithpilot.drivers import msp_codec as msp
from faithpilot.drivers.crc import crc8_dvb_s2
from faithpilot.drivers.errors import LocalProtocolError, RemoteProtocolError
from faithpilot.queues import DROPS

H = bytes.fromhex
SET_RAW_RC_8 = [1500, 1500, 1000, 1500, 1000, 1000, 1000, 1000]  # R P T Y AUX1-4 in AETR wire order


def test_crc8_dvb_s2_check_value():
    assert crc8_dvb_s2(b"123456789") == 0xBC
    assert crc8_dvb_s2(b"6789", crc8_dvb_s2(b"12345")) == 0xBC  # continues across pieces


@pytest.mark.parametrize("cmd, framing, expected", [
    (msp.MSP_RC, "v1", "24 4D 3C 00 69 69"),
    (msp.MSP_ATTITUDE, "v1", "24 4D 3C 00 6C 6C"),
    (msp.MSP_BOXIDS, "v1", "24 4D 3C 00 77 77"),
    (msp.MSP2_INAV_STATUS, "v2", "24 58 3C 00 00 20 00 00 32"),
    (msp.MSP_RC, "v2", "24 58 3C 00 69 00 00 00 5C"),
    (msp.MSP2_INAV_STATUS, "v2-over-v1", "24 4D 3C 06 FF 00 00 20 00 00 32 EB"),
])
def test_requests_match_fact_sheet(cmd, framing, expected):
    assert msp.request(cmd, framing=framing) == H(expected)
    assert msp.MspDecoder().feed(H(expected)) == [msp.MspFrame("<", cmd, b"", framing)]


def test_set_raw_rc_matches_fact_sheet_v1_and_v2():
    payload = msp.encode_set_raw_rc(SET_RAW_RC_8)
    assert msp.request(msp.MSP_SET_RAW_RC, payload, "v1") == H(
        "24 4D 3C 10 C8 DC 05 DC 05 E8 03 DC 05 E8 03 E8 03 E8 03 E8 03 EA")
    assert msp.request(msp.MSP_SET_RAW_RC, payload, "v2") == H(
        "24 58 3C 00 C8 00 10 00 DC 05 DC 05 E8 03 DC 05 E8 03 E8 03 E8 03 E8 03 F4")
    assert msp.parse_set_raw_rc(payload) == tuple(SET_RAW_RC_8)


@st.composite
def frames(draw):
    """Any frame the decoder accepts: a payload no longer than its direction and command may carry."""
    direction = draw(st.sampled_from(["<", ">", "!"]))
    cmd = draw(st.one_of(st.sampled_from(sorted(msp.MAX_REPLY_PAYLOAD_BYTES)), st.integers(0, 0xFFFF)))
    limit = msp.MspDecoder().max_payload_bytes(ord(direction), cmd)
    frame = msp.MspFrame(direction, cmd, draw(st.binary(max_size=limit)),
                         draw(st.sampled_from(["v1", "v2", "v2-over-v1"])), draw(st.integers(0, 255)))
    assume(frame.framing != "v1" or (frame.cmd <= 255 and frame.cmd != msp.MSP_V2_FRAME and frame.flag == 0))
    return frame


@settings(max_examples=300, deadline=None)
@given(frames(), st.binary(max_size=20).map(lambda b: b.replace(b"$", b"")))
def test_round_trip_whole_byte_by_byte_and_behind_junk(frame, junk):
    wire = msp.encode(frame)
    assert msp.MspDecoder().feed(wire) == [frame]
    decoder = msp.MspDecoder()
    got = [f for byte in wire for f in decoder.feed(bytes([byte]))]
    assert got == [frame]
    assert msp.MspDecoder().feed(junk + wire + junk) == [frame]


def test_jumbo_v1_reply_round_trips():
    # MSP_BOXNAMES (116) is no command faithpilot reads: a decoder told it may carry 512 bytes.
    frame = msp.MspFrame(">", 116, bytes(range(256)) * 2, "v1")
    wire = msp.encode(frame)
    assert wire[3] == 255 and struct.unpack_from("<H", wire, 5)[0] == 512
    assert msp.MspDecoder(reply_limits={116: 512}).feed(wire) == [frame]
    assert msp.MspDecoder("msp_test").feed(wire) == []  # 512 bytes is more than an unread command's 64


def _attitude_replies(n: int, framing: str = "v2") -> list[tuple[msp.MspFrame, bytes]]:
    frames = [msp.MspFrame(">", msp.MSP_ATTITUDE, msp.encode_attitude(msp.MspAttitude(i, -i, i % 360)), framing)
              for i in range(n)]
    return [(f, msp.encode(f)) for f in frames]


@pytest.mark.parametrize("framing", ["v2", "v2-over-v1"])
def test_an_impossible_length_holds_back_no_reply(framing):
    """Issue 16 item 9: `$X>` flag 0, MSP2_INAV_STATUS, length 1000 (under the old 1024-byte cap) held back 67
    MSP_ATTITUDE replies before the first came out. The status can carry 30 bytes: the header is dropped at once
    and every reply behind it comes out as it completes."""
    head = struct.pack("<BHH", 0, msp.MSP2_INAV_STATUS, 1000)
    bad = b"$X>" + head if framing == "v2" else b"$M>" + bytes([255, msp.MSP_V2_FRAME]) + struct.pack("<H", 1006) + head
    decoder = msp.MspDecoder("msp_test")
    before = DROPS["msp_test.oversize"]
    assert decoder.feed(bad) == []
    out_per_reply = [decoder.feed(wire) for _, wire in _attitude_replies(67, framing)]
    assert out_per_reply == [[frame] for frame, _ in _attitude_replies(67, framing)]
    assert DROPS["msp_test.oversize"] == before + 1


def test_a_wrong_length_within_the_limit_delays_two_replies_and_loses_none():
    """A length the status could carry (30) but this frame does not: the decoder waits for 30 bytes, the CRC fails,
    and it rescans from the byte after the bad frame's start, so the replies it held come out."""
    bad = b"$X>" + struct.pack("<BHH", 0, msp.MSP2_INAV_STATUS, 30)
    replies = _attitude_replies(10)
    decoder = msp.MspDecoder("msp_test")
    before = DROPS["msp_test.bad_crc"]
    decoder.feed(bad)
    out = [decoder.feed(wire) for _, wire in replies]
    assert [f for batch in out for f in batch] == [frame for frame, _ in replies]
    assert out[0] == out[1] == [] and len(out[2]) == 3  # 30 + CRC bytes cover two replies and part of the third
    assert DROPS["msp_test.bad_crc"] == before + 1


def test_unread_commands_and_requests_have_their_own_limits():
    decoder = msp.MspDecoder("msp_test")
    assert decoder.max_payload_bytes(ord(">"), 0x1234) == msp.OTHER_REPLY_MAX_PAYLOAD_BYTES
    assert decoder.max_payload_bytes(ord("!"), msp.MSP_ATTITUDE) == 6
    # Requests: whatever iNav accepts (192 bytes), so the twin decodes every request iNav would.
    assert decoder.max_payload_bytes(ord("<"), msp.MSP_ATTITUDE) == msp.MAX_REQUEST_PAYLOAD_BYTES
    too_long = msp.encode(msp.MspFrame(">", 0x1234, bytes(65)))
    good = msp.encode(msp.MspFrame(">", 0x1234, bytes(64)))
    assert decoder.feed(too_long + good) == [msp.MspFrame(">", 0x1234, bytes(64))]


def test_corrupt_checksum_is_dropped_and_counted_then_next_frame_found():
    good = msp.request(msp.MSP_RC, framing="v1")
    bad = bytearray(msp.request(msp.MSP_ATTITUDE, framing="v2"))
    bad[-1] ^= 0xFF
    decoder = msp.MspDecoder("msp_test")
    assert decoder.feed(bytes(bad) + good) == [msp.MspFrame("<", msp.MSP_RC, b"", "v1")]
    assert decoder.dropped >= 1


def test_builders_reject_what_the_protocol_cannot_carry():
    with pytest.raises(LocalProtocolError, match="v1 command 256"):
        msp.encode(msp.MspFrame("<", 256, b"", "v1"))
    with pytest.raises(LocalProtocolError, match="iNav drops more than 192"):
        msp.request(msp.MSP_SET_RAW_RC, bytes(194))
    with pytest.raises(LocalProtocolError, match="1..18 channels"):
        msp.encode_set_raw_rc([1500] * 19)
    with pytest.raises(LocalProtocolError, match="70000"):
        msp.encode_set_raw_rc([1500, 70000, 1500, 1500])


def test_rc_reply_is_internal_order():
    # Roll 1400, Pitch 1450, Yaw 1550, Throttle 1200 (iNav's internal R, P, Y, T order), AUX1 2000.
    payload = struct.pack("<5H", 1400, 1450, 1550, 1200, 2000)
    assert msp.parse_rc(payload) == (1400, 1450, 1550, 1200, 2000)
    with pytest.raises(RemoteProtocolError):
        msp.parse_rc(payload[:-1])
    with pytest.raises(RemoteProtocolError):
        msp.parse_rc(payload[:6])


def test_attitude_and_raw_imu_units():
    att = msp.parse_attitude(struct.pack("<hhh", -125, 300, 270))
    assert att == msp.MspAttitude(-125, 300, 270)  # -12.5°, 30.0°, 270°
    imu = msp.parse_raw_imu(struct.pack("<9h", 0, 0, 512, 10, -20, 30, 0, 0, 0))
    assert imu.acc_raw == (0, 0, 512) and imu.gyro_dps == (10, -20, 30)
    with pytest.raises(RemoteProtocolError):
        msp.parse_attitude(b"\x00" * 5)
    assert msp.encode_raw_imu(imu) == struct.pack("<9h", 0, 0, 512, 10, -20, 30, 0, 0, 0)


def _status_payload(arming_flags, mask_bytes, mixer=None):
    head = struct.pack("<HHHHBI", 1000, 0, 0b1, 12, 0x10, arming_flags)
    return head + mask_bytes + (b"" if mixer is None else bytes([mixer]))


def test_inav_status_fields_and_box_bits():
    # Armed (bit 2), box index 5 active (MSP RC OVERRIDE in the BOXIDS order below), 4-byte mask, mixer byte.
    payload = _status_payload(0b100, bytes([0b100000, 0, 0, 0]), mixer=1)
    status = msp.parse_inav_status(payload)
    assert status.armed and status.mixer_profile == 1 and status.box_mask_bytes == 4
    ids = msp.parse_boxids(bytes([0, 1, 3, 27, 51, 50]))
    assert msp.box_index(ids, msp.BOX_ID_MSP_RC_OVERRIDE) == 5
    assert status.box_active(5) and not status.box_active(4) and not status.box_active(None)
    assert msp.encode_inav_status(status) == payload


def test_inav_status_without_mixer_byte_and_with_8_byte_mask():
    status = msp.parse_inav_status(_status_payload(0, bytes(7) + b"\x01"))
    assert status.mixer_profile is None and status.box_mask_bytes == 8 and status.box_active(56)
    assert not status.armed
    with pytest.raises(RemoteProtocolError, match="no box mask"):
        msp.parse_inav_status(_status_payload(0, bytes(6)))
    with pytest.raises(RemoteProtocolError):
        msp.parse_inav_status(b"\x00" * 16)


def test_box_missing_from_firmware():
    assert msp.box_index((0, 1, 27, 51), msp.BOX_ID_MSP_RC_OVERRIDE) is None
