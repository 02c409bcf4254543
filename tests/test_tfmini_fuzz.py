"""TFMini decoder fuzzing: random and mutated byte strings never raise; valid frames in garbage are all found."""

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from faithpilot.drivers.tfmini_codec import NEED_DATA, RANGE_CM, RangeFrame, TfminiDecoder
from faithpilot.sim.devices.tfmini_twin import encode_frame

N_STRINGS = 100_000


def test_100k_random_and_mutated_strings_raise_nothing():
    rng = random.Random(99)
    valid = b"".join(encode_frame(rng.randrange(10, 1200), rng.randrange(100, 5000)) for _ in range(200))
    decoder = TfminiDecoder()
    found = 0
    for k in range(N_STRINGS):
        if k % 2:
            data = rng.randbytes(rng.randrange(0, 40))
        else:
            start = rng.randrange(0, len(valid) - 40)
            chunk = bytearray(valid[start:start + rng.randrange(1, 40)])
            chunk[rng.randrange(len(chunk))] ^= rng.randrange(1, 256)
            data = bytes(chunk)
        decoder.receive_data(data)
        while (frame := decoder.next_event()) is not NEED_DATA:
            assert frame.distance_m is None or 0 < frame.distance_m < 327.68
            found += 1
    assert found > 1000 and decoder.counters["garbage_bytes"] > 0


def _no_header_in_tail(junk: bytes) -> bytes:
    """A 0x59 in the last 8 junk bytes can open a false frame overlapping the real one, which then passes its
    checksum with probability 1/256 and hides the real frame: no decoder can tell them apart, so keep it out."""
    return junk[:-8] + junk[-8:].replace(b"\x59", b"\x58")


# Readings the default model (TFmini-S) can give: its datasheet range, any usable strength.
frames_strategy = st.lists(st.tuples(st.integers(*RANGE_CM["tfmini-s"]), st.integers(100, 65534),
                                     st.integers(-200, 200)), min_size=1, max_size=5)


@settings(max_examples=300, deadline=None)
@given(frames=frames_strategy, junk=st.lists(st.binary(max_size=30), min_size=6, max_size=6),
       chunk=st.integers(1, 20))
def test_every_valid_frame_embedded_in_garbage_is_found(frames, junk, chunk):
    encoded = [encode_frame(d, s, float(t)) for d, s, t in frames]
    stream = b"".join(_no_header_in_tail(j) + f for j, f in zip(junk, encoded)) + junk[-1]
    decoder = TfminiDecoder()
    got = []
    for i in range(0, len(stream), chunk):
        decoder.receive_data(stream[i:i + chunk])
        while (frame := decoder.next_event()) is not NEED_DATA:
            got.append(frame)
    expected = [RangeFrame(d / 100, s, float(t)) for d, s, t in frames]
    # garbage may contain frames of its own by chance; every real frame must be there, in order
    it = iter(got)
    assert all(any(g == e for g in it) for e in expected)
