"""CRSF codec against the computed frames of hardware_protocols.md F2, iNav's µs formula, and link statistics."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from faithpilot.drivers import crsf_codec as crsf
from faithpilot.drivers.errors import LocalProtocolError

H = bytes.fromhex
ALL_992 = H("C8 18 16 E0 03 1F F8 C0 07 3E F0 81 0F 7C E0 03 1F F8 C0 07 3E F0 81 0F 7C AD")
SECOND = H("C8 18 16 AC 98 38 F8 7E 01 70 F0 81 0F 7C E0 03 1F F8 C0 07 3E F0 81 0F 7C D9")
SECOND_TICKS = (172, 1811, 992, 191, 1792) + (992,) * 11


def test_all_992_vector():
    assert crsf.encode_rc_channels([992] * 16) == ALL_992
    (frame,) = crsf.CrsfDecoder().feed(ALL_992)
    assert frame == crsf.RcChannels((992,) * 16)
    assert frame.us == (1500,) * 16


def test_second_vector_and_inav_microseconds():
    assert crsf.encode_rc_channels(SECOND_TICKS) == SECOND
    (frame,) = crsf.CrsfDecoder().feed(SECOND)
    assert frame.ticks == SECOND_TICKS
    # iNav: t·1024/1639 + 881, integer: 172 -> 988, 1811 -> 2012, 191 -> 1000, 1792 -> 2000 (fact sheet F2).
    assert frame.us[:5] == (988, 2012, 1500, 1000, 2000)


def test_us_to_ticks_inverts_inav_formula_over_the_whole_range():
    for us in range(881, crsf.ticks_to_us(crsf.MAX_TICKS) + 1):
        assert crsf.ticks_to_us(crsf.us_to_ticks(us)) == us
    with pytest.raises(LocalProtocolError):
        crsf.us_to_ticks(880)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 0x7FF), min_size=16, max_size=16), st.binary(max_size=12))
def test_channels_round_trip_whole_bytewise_and_behind_junk(ticks, junk):
    wire = crsf.encode_rc_channels(ticks)
    assert crsf.unpack_channels(crsf.pack_channels(ticks)) == tuple(ticks)
    decoder = crsf.CrsfDecoder()
    assert [f for b in wire for f in decoder.feed(bytes([b]))] == [crsf.RcChannels(tuple(ticks))]
    junk = bytes(b for b in junk if b not in crsf.VALID_ADDRESSES)
    assert crsf.CrsfDecoder().feed(junk + wire + junk) == [crsf.RcChannels(tuple(ticks))]


def test_link_statistics_round_trip_and_layout():
    stats = crsf.LinkStatistics(60, 62, 98, -3, 1, 5, 3, 58, 100, 7)
    wire = crsf.encode_link_statistics(stats)
    assert wire[:3] == bytes([0xC8, 0x0C, 0x14]) and len(wire) == 14
    assert wire[3:13] == bytes([60, 62, 98, 0xFD, 1, 5, 3, 58, 100, 7])
    assert crsf.CrsfDecoder().feed(wire) == [stats]


def test_bad_crc_and_bad_length_cost_one_byte_each():
    bad = bytearray(ALL_992)
    bad[10] ^= 0x01
    decoder = crsf.CrsfDecoder()
    assert decoder.feed(bytes(bad) + SECOND) == [crsf.RcChannels(SECOND_TICKS)]
    assert decoder.dropped >= 1
    assert crsf.CrsfDecoder().feed(b"\xc8\x01\xc8\x3f" + SECOND) == [crsf.RcChannels(SECOND_TICKS)]


def test_wrong_sized_known_type_is_dropped_other_types_pass():
    short_rc = crsf.encode_frame(crsf.TYPE_RC_CHANNELS_PACKED, bytes(21))
    other = crsf.encode_frame(0x08, b"\x01\x02\x03", address=0xEA)
    assert crsf.CrsfDecoder().feed(short_rc + other) == [crsf.CrsfFrame(0xEA, 0x08, b"\x01\x02\x03")]


def test_builders_reject_impossible_frames():
    with pytest.raises(LocalProtocolError, match="16 channels"):
        crsf.pack_channels([992] * 15)
    with pytest.raises(LocalProtocolError, match="2048 ticks"):
        crsf.pack_channels([992] * 15 + [2048])
    with pytest.raises(LocalProtocolError, match="exceeds 60"):
        crsf.encode_frame(0x08, bytes(61))
