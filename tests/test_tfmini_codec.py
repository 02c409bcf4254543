"""TFMini codec against the fact sheet's frames (hardware_protocols.md §C)."""

import pytest

from faithpilot.drivers.errors import LocalProtocolError
from faithpilot.drivers.tfmini_codec import (
    NEED_DATA, RangeFrame, TfminiDecoder, build_command, frame_rate_command, save_settings_command,
)
from faithpilot.queues import DROPS
from faithpilot.sim.devices.tfmini_twin import encode_frame

#: TFmini-S/Plus, 123 cm, strength 1000, 25 °C (raw 0x08C8), checksum 0xE8.
FACT_SHEET_FRAME = bytes.fromhex("59597B00E803C808E8")


def drain(decoder):
    out = []
    while (event := decoder.next_event()) is not NEED_DATA:
        out.append(event)
    return out


def decode(data: bytes, **kwargs):
    decoder = TfminiDecoder(**kwargs)
    decoder.receive_data(data)
    return drain(decoder), decoder


def test_fact_sheet_frame():
    frames, decoder = decode(FACT_SHEET_FRAME)
    assert frames == [RangeFrame(1.23, 1000, 25.0)]
    assert sum(decoder.counters.values()) == 0


def test_twin_encoder_reproduces_the_fact_sheet_frame():
    assert encode_frame(123, 1000, 25.0) == FACT_SHEET_FRAME


def test_original_tfmini_has_no_temperature():
    frames, _ = decode(encode_frame(250, 300, None), model="tfmini")
    assert frames == [RangeFrame(2.5, 300, None)]


def test_byte_by_byte_and_with_junk_in_front():
    decoder = TfminiDecoder()
    results = []
    for b in b"\x00\x59\x12" + FACT_SHEET_FRAME + FACT_SHEET_FRAME:
        decoder.receive_data(bytes([b]))
        results += drain(decoder)
    assert results == [RangeFrame(1.23, 1000, 25.0)] * 2
    assert decoder.counters["garbage_bytes"] == 3


def test_resync_inside_a_false_header():
    # 59 59 59 ...: the first 0x59 is junk; the frame starts one byte later
    frames, decoder = decode(b"\x59" + FACT_SHEET_FRAME)
    assert frames == [RangeFrame(1.23, 1000, 25.0)]
    assert decoder.counters["bad_checksum"] == 1


def test_bad_checksum_is_dropped_and_the_next_frame_found():
    broken = FACT_SHEET_FRAME[:8] + b"\x00"
    before = DROPS["tfmini.bad_checksum"]
    frames, decoder = decode(broken + FACT_SHEET_FRAME)
    assert frames == [RangeFrame(1.23, 1000, 25.0)]
    assert decoder.counters["bad_checksum"] == 1 and DROPS["tfmini.bad_checksum"] == before + 1


@pytest.mark.parametrize(("distance_cm", "strength", "reason"), [
    (0, 1000, "invalid_distance"),        # Plus: no target
    (0xFFFF, 1000, "invalid_distance"),   # S: -1
    (0xFFFC, 1000, "invalid_distance"),   # S: -4 ambient saturation
    (40000, 1000, "invalid_distance"),    # >= 32768
    (500, 99, "weak_signal"),
    (500, 0xFFFF, "saturated_signal"),
])
def test_unusable_readings_carry_no_distance(distance_cm, strength, reason):
    frames, decoder = decode(encode_frame(distance_cm, strength))
    assert frames == [RangeFrame(None, strength, 25.0, reason)]
    assert decoder.counters[reason] == 1


def test_min_strength_is_configurable():
    frames, _ = decode(encode_frame(500, 50), min_strength=20)
    assert frames[0].distance_m == 5.0


def test_temperature_formula():
    frames, _ = decode(encode_frame(100, 500, -10.5))
    assert frames[0].temperature_c == -10.5


def test_command_frames_match_the_fact_sheet():
    assert frame_rate_command(100) == bytes.fromhex("5A06036400C7")
    assert frame_rate_command(0) == bytes.fromhex("5A06030000 63".replace(" ", ""))
    assert save_settings_command() == bytes.fromhex("5A04116F")
    assert build_command(0x01) == bytes.fromhex("5A04015F")  # version
    assert build_command(0x06, (115200).to_bytes(4, "little")) == bytes.fromhex("5A080600C201002B")
    with pytest.raises(LocalProtocolError):
        frame_rate_command(1001)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="model"):
        TfminiDecoder(model="tf02")
