"""TFMini codec against the fact sheet's frames (hardware_protocols.md §C)."""

import pytest

from faithpilot.drivers.errors import LocalProtocolError
from faithpilot.drivers.tfmini_codec import (
    NEED_DATA, RANGE_CM, RangeFrame, RateGate, TfminiDecoder, build_command, frame_rate_command, save_settings_command,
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
    (0x7FFF, 1000, "invalid_distance"),   # 327.67 m: flown before issue 16 item 12
    (1, 1000, "out_of_range"),            # 1 cm: the TFmini-S measures from 10 cm
    (9, 1000, "out_of_range"),
    (1201, 1000, "out_of_range"),         # ... up to 12 m
    (500, 99, "weak_signal"),
    (500, 0xFFFF, "saturated_signal"),
])
def test_unusable_readings_carry_no_distance(distance_cm, strength, reason):
    frames, decoder = decode(encode_frame(distance_cm, strength))
    assert frames == [RangeFrame(None, strength, 25.0, reason)]
    assert decoder.counters[reason] == 1


def test_datasheet_range_per_model():
    for model, (low_cm, high_cm) in RANGE_CM.items():
        for cm, ok in ((low_cm - 1, False), (low_cm, True), (high_cm, True), (high_cm + 1, False)):
            (frame,), _ = decode(encode_frame(cm, 1000), model=model)
            assert (frame.distance_m == cm / 100) if ok else frame.reason == "out_of_range", (model, cm)
    assert RANGE_CM["tfmini"] == (30, 1200)  # the original TFmini: 0.3-12 m


def test_rate_gate_drops_a_spike_and_takes_a_real_step_later():
    gate = RateGate(max_rate_mps=5.0, min_interval_s=0.01, source="tfmini_test")
    before = DROPS["tfmini_test.implausible_rate"]
    assert gate.accept(1.00, 0)  # the first reading: nothing to compare with
    assert gate.accept(1.04, 10_000)  # 4 cm in 10 ms (4 m/s)
    assert not gate.accept(11.0, 20_000)  # a lone spike within the datasheet range
    assert gate.accept(1.05, 30_000)  # compared with the last accepted reading, 20 ms earlier
    assert not gate.accept(1.12, 30_000)  # same chunk: at least one frame period apart, 7 cm > 5 cm
    # The ground steps up 0.49 m (a table edge): dropped until 0.49 m / 5 m/s = 98 ms after the last accepted one.
    t_us, accepted = 40_000, []
    while not accepted or not accepted[-1][1]:
        accepted.append((t_us, gate.accept(0.56, t_us)))
        t_us += 10_000
    assert accepted[-1][0] == 130_000  # the first frame 98 ms or more after 30 ms
    assert gate.dropped == 2 + 9 and DROPS["tfmini_test.implausible_rate"] == before + 11
    with pytest.raises(ValueError, match="max_rate_mps"):
        RateGate(0.0, 0.01)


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
