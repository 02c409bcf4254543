"""MAVLink wrapper: real MAVLink 2 frames through pymavlink, RC override semantics, and hostile input.

Fuzzing checks pymavlink's handling inside our wrapper: 50 000 random + 50 000 mutated strings raise nothing,
and a valid frame after garbage is still decoded (our own framing resyncs one byte at a time).
"""

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from faithpilot.drivers.errors import LocalProtocolError
from faithpilot.queues import DROPS
from faithpilot.drivers.mavlink_codec import MavlinkCodec, rc_channels_values, rc_override_fields, rc_override_values

from test_msp_fuzz import N_EMBEDDED, N_MUTATED, N_RANDOM, embedded_cases, mutated_strings, random_strings


def _pair():
    return MavlinkCodec(255, 191), MavlinkCodec(1, 1)


def test_rc_override_is_a_mavlink2_frame_and_round_trips():
    gcs, fc = _pair()
    fields = rc_override_fields([1500, 1400, 1100, 1600, 2000, 1000, 1500, 1500])
    assert fields[8:] == [0] * 10  # channels faithpilot does not send: "no change"
    wire = gcs.encode(gcs.mav.rc_channels_override_encode(1, 1, *fields))
    assert wire[0] == 0xFD and wire[7:10] == bytes([70, 0, 0])  # MAVLink 2 marker, message id 70
    (message,) = fc.feed(wire)
    assert message.get_type() == "RC_CHANNELS_OVERRIDE" and message.get_srcSystem() == 255
    values = rc_override_values(message)
    assert values[:8] == [1500, 1400, 1100, 1600, 2000, 1000, 1500, 1500] and values[8:] == [None] * 10


def test_override_no_change_flags_per_channel_range():
    gcs, fc = _pair()
    fields = [65535, 0, 1500, 1500, 1500, 1500, 1500, 65534] + [65534, 65535, 0, 1700] + [0] * 6
    (message,) = fc.feed(gcs.encode(gcs.mav.rc_channels_override_encode(1, 1, *fields)))
    values = rc_override_values(message)
    # ch1-8: only 0 and 65535 mean "no change" (65534 is a pulse value there); ch9-18 also 65534.
    assert values[:8] == [None, None, 1500, 1500, 1500, 1500, 1500, 65534]
    assert values[8:12] == [None, None, None, 1700]


def test_override_builder_refuses_flags_as_pulses():
    with pytest.raises(LocalProtocolError):
        rc_override_fields([0, 1500, 1500, 1500])
    with pytest.raises(LocalProtocolError):
        rc_override_fields([1500] * 19)


def test_rc_channels_telemetry_count():
    fc, gcs = MavlinkCodec(1, 1), MavlinkCodec(255, 191)
    message = fc.mav.rc_channels_encode(0, 5, 1400, 1450, 1550, 1200, 2000, *([0] * 13), 255)
    (got,) = gcs.feed(fc.encode(message))
    assert rc_channels_values(got) == [1400, 1450, 1550, 1200, 2000]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_attitude_is_dropped_and_counted(bad):
    fc = MavlinkCodec(1, 1)
    good = fc.encode(fc.mav.attitude_encode(10, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03))
    before = DROPS["mav_test.non_finite_attitude"]
    ours = MavlinkCodec(255, 191, "mav_test")
    for field in range(6):
        values = [0.1, -0.2, 3.0, 0.01, 0.02, 0.03]
        values[field] = bad
        (message,) = ours.feed(fc.encode(fc.mav.attitude_encode(10, *values)) + good)
        assert (message.roll, message.pitch, message.yaw) == pytest.approx((0.1, -0.2, 3.0))
    assert DROPS["mav_test.non_finite_attitude"] == before + 6


def test_sequence_numbers_advance():
    gcs, fc = _pair()
    hb = gcs.mav.heartbeat_encode(18, 8, 0, 0, 4)
    a, b = fc.feed(gcs.encode(hb) + gcs.encode(hb))
    assert (b.get_seq() - a.get_seq()) % 256 == 1


def _valid(rng):
    gcs, fc = _pair()
    out = [gcs.encode(gcs.mav.rc_channels_override_encode(1, 1, *rc_override_fields([rng.randrange(900, 2100)] * 8)))
           for _ in range(10)]
    out += [fc.encode(fc.mav.attitude_encode(rng.randrange(10**6), 0.1, -0.2, 3.0, 0.01, 0.02, 0.03))]
    out += [fc.encode(fc.mav.heartbeat_encode(2, 0, 0x80 | 0x01, 0, 4))]
    out += [fc.encode(fc.mav.sys_status_encode(0, 0, 0, 100, 16000, -1, -1, 0, 0, 0, 0, 0, 0))]
    return out


SYNC = [bytes([0xFD]), bytes([0xFE]), bytes([0xFD, 0x09, 0x00, 0x00, 0x00, 0x01, 0x01, 0x00, 0x00, 0x00])]


def _survives(strings) -> None:
    shared = MavlinkCodec(255, 191, "mavlink_fuzz")
    for data in strings:
        for message in MavlinkCodec(255, 191, "mavlink_fuzz").feed(data):
            assert not isinstance(message, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown))
        shared.feed(data)


def test_random_bytes_never_raise():
    _survives(random_strings(random.Random(21), N_RANDOM, SYNC))


def test_mutated_frames_never_raise():
    rng = random.Random(22)
    _survives(mutated_strings(rng, N_MUTATED, _valid(rng)))


def _frame_at(buf: bytes) -> int | None:
    codec = MavlinkCodec(255, 191)
    codec.receive_data(buf)
    return len(buf) - codec.buffered if codec.next_message() is not None and codec.dropped == 0 else None


def test_every_valid_frame_in_garbage_is_found():
    rng = random.Random(23)
    n = N_EMBEDDED // 3  # pymavlink decoding is the slow part
    cases, skipped = embedded_cases(rng, n, _valid(rng), SYNC, _frame_at, b"\x00" * 280)
    assert skipped < n * 0.03
    for data, wire in cases:
        (expected,) = MavlinkCodec(1, 1).feed(wire)
        got = MavlinkCodec(1, 1).feed(data)
        assert any(m.get_msgbuf() == expected.get_msgbuf() for m in got), data.hex()
