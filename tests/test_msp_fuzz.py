"""Fuzzing the MSP decoder: random and mutated byte strings never raise, and valid frames in garbage are found.

A seeded pure-Python loop (fast, deterministic) rather than hypothesis: 50 000 random + 50 000 mutated strings.
The helpers here are shared by the CRSF and MAVLink fuzz tests.
"""

from __future__ import annotations

import random

from faithpilot.drivers import msp_codec as msp

N_RANDOM = 50_000
N_MUTATED = 50_000
N_EMBEDDED = 3_000


def random_strings(rng: random.Random, n: int, sync_tokens: list[bytes], max_len: int = 80):
    """Random bytes, half of them salted with sync tokens so the parser gets past its first check."""
    for _ in range(n):
        data = bytearray(rng.randbytes(rng.randrange(max_len)))
        if rng.random() < 0.5:
            for _ in range(rng.randrange(1, 4)):
                at = rng.randrange(len(data) + 1)
                data[at:at] = rng.choice(sync_tokens)
        yield bytes(data)


def mutate(rng: random.Random, frame: bytes) -> bytes:
    data = bytearray(frame)
    for _ in range(rng.randrange(1, 4)):
        op = rng.randrange(5)
        at = rng.randrange(len(data) + 1)
        if op == 0 and data:
            data[min(at, len(data) - 1)] ^= 1 << rng.randrange(8)
        elif op == 1:
            data[at:at] = bytes([rng.randrange(256)])
        elif op == 2 and data:
            del data[min(at, len(data) - 1)]
        elif op == 3:
            del data[at:]
        else:
            data += data[at:]
    return bytes(data)


def mutated_strings(rng: random.Random, n: int, valid: list[bytes]):
    for _ in range(n):
        yield mutate(rng, rng.choice(valid))


def embedded_cases(rng: random.Random, n: int, valid: list[bytes], sync_tokens: list[bytes], frame_at,
                   padding: bytes):
    """(data, wire): `wire` between two garbage strings and then `padding` (enough inert bytes to complete any
    header the garbage started), minus the cases no decoder could solve.

    `frame_at(buf)` is a brute-force oracle: the length of a checksum-valid frame starting exactly at buf[0], else
    None. When the garbage itself holds such a frame overlapping `wire` (a 1-in-256 checksum collision), the real
    frame is legitimately lost, so the case is skipped; the returned count of skips must stay small.
    """
    cases, skipped = [], 0
    for _ in range(n):
        wire = rng.choice(valid)
        head = next(random_strings(rng, 1, sync_tokens, 40))
        data = head + wire + next(random_strings(rng, 1, sync_tokens, 40)) + padding
        if any((size := frame_at(data[p:])) is not None and p + size > len(head) for p in range(len(head))):
            skipped += 1
        else:
            cases.append((data, wire))
    return cases, skipped


def _msp_valid(rng: random.Random) -> list[bytes]:
    """Frames of every framing and direction, each with a payload its command may carry."""
    limits = msp.MspDecoder()
    out = []
    for framing in ("v1", "v2", "v2-over-v1"):
        for cmd in (msp.MSP_RC, msp.MSP_ATTITUDE, msp.MSP_SET_RAW_RC, msp.MSP_BOXIDS, msp.MSP2_INAV_STATUS, 116):
            if framing == "v1" and cmd > 0xFF:
                continue
            for direction in "<>!":
                size = rng.randrange(min(40, limits.max_payload_bytes(ord(direction), cmd)) + 1)
                out.append(msp.encode(msp.MspFrame(direction, cmd, rng.randbytes(size), framing)))
    return out


SYNC = [b"$M<", b"$M>", b"$X>", b"$X<", b"$M!", b"$", b"$M>\xff"]


def _check_decoder_survives(strings) -> int:
    """Feed each string to a fresh decoder and all of them to one long-lived decoder; returns frames found."""
    shared = msp.MspDecoder("msp_fuzz")
    found = 0
    for data in strings:
        for frame in msp.MspDecoder("msp_fuzz").feed(data):
            # Whatever comes out is a real frame: it encodes back to something that decodes to itself.
            assert msp.MspDecoder().feed(msp.encode(frame)) == [frame]
            found += 1
        shared.feed(data)
    return found


def test_random_bytes_never_raise():
    _check_decoder_survives(random_strings(random.Random(1), N_RANDOM, SYNC))


def test_mutated_frames_never_raise():
    rng = random.Random(2)
    found = _check_decoder_survives(mutated_strings(rng, N_MUTATED, _msp_valid(rng)))
    assert found > 0  # some mutations (duplication, a flipped byte behind the frame) leave a valid frame


def _msp_frame_at(buf: bytes) -> int | None:
    if buf[:1] != b"$":
        return None
    decoder = msp.MspDecoder()
    decoder.receive_data(buf)
    # A frame with nothing dropped before it started at buf[0].
    return len(buf) - decoder.buffered if decoder.next_frame() is not None and decoder.dropped == 0 else None


def test_every_valid_frame_in_garbage_is_found():
    rng = random.Random(3)
    # Padding: the longest payload any header may announce (a request's 192 bytes) + v2-over-v1 framing.
    padding = b"\x00" * (msp.MAX_REQUEST_PAYLOAD_BYTES + 16)
    cases, skipped = embedded_cases(rng, N_EMBEDDED, _msp_valid(rng), SYNC, _msp_frame_at, padding)
    assert skipped < N_EMBEDDED * 0.03
    for data, wire in cases:
        (expected,) = msp.MspDecoder().feed(wire)
        assert expected in msp.MspDecoder().feed(data), data[:200].hex()
