"""Fuzzing the CRSF decoder (50 000 random + 50 000 mutated strings) and finding frames inside garbage."""

import random

from faithpilot.drivers import crsf_codec as crsf
from faithpilot.drivers.crc import crc8_dvb_s2

from test_msp_fuzz import N_EMBEDDED, N_MUTATED, N_RANDOM, embedded_cases, mutated_strings, random_strings

SYNC = [bytes([0xC8, 0x18, 0x16]), bytes([0xC8, 0x0C, 0x14]), bytes([0xC8]), bytes([0xEE, 0x04])]


def _valid(rng: random.Random) -> list[bytes]:
    out = [crsf.encode_rc_channels([rng.randrange(2048) for _ in range(16)]) for _ in range(20)]
    out += [crsf.encode_link_statistics(crsf.LinkStatistics(*(rng.randrange(100) for _ in range(10))))]
    out += [crsf.encode_frame(0x29, rng.randbytes(rng.randrange(61)), 0xEC) for _ in range(5)]
    return out


def _survives(strings) -> None:
    shared = crsf.CrsfDecoder("crsf_fuzz")
    for data in strings:
        crsf.CrsfDecoder("crsf_fuzz").feed(data)
        shared.feed(data)


def test_random_bytes_never_raise():
    _survives(random_strings(random.Random(11), N_RANDOM, SYNC))


def test_mutated_frames_never_raise():
    rng = random.Random(12)
    _survives(mutated_strings(rng, N_MUTATED, _valid(rng)))


def _frame_at(buf: bytes) -> int | None:
    """Brute force: a plausible address, a legal length and a matching CRC at buf[0]."""
    if len(buf) < 4 or buf[0] not in crsf.VALID_ADDRESSES or not 2 <= buf[1] <= 62 or len(buf) < buf[1] + 2:
        return None
    return buf[1] + 2 if crc8_dvb_s2(buf[2: buf[1] + 1]) == buf[buf[1] + 1] else None


def test_every_valid_frame_in_garbage_is_found():
    rng = random.Random(13)
    # 64 bytes that are no address complete any frame the garbage started.
    cases, skipped = embedded_cases(rng, N_EMBEDDED, _valid(rng), SYNC, _frame_at, b"\x01" * 64)
    assert skipped < N_EMBEDDED * 0.03
    for data, wire in cases:
        (expected,) = crsf.CrsfDecoder().feed(wire)
        assert expected in crsf.CrsfDecoder().feed(data), data.hex()
