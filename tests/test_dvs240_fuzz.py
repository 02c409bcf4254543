"""DVS240 decoder fuzzing: random and mutated byte strings never raise, and valid words after garbage still decode."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from faithpilot.drivers.dvs240_codec import Dvs240Decoder
from faithpilot.drivers.settings import DvsSettings
from faithpilot.sim.devices.fx3_encoder import (
    Fx3Encoder, imu_sample_words, timestamp_word, words_to_bytes, x_word, y_word,
)
from faithpilot.types import make_events

N_STRINGS = 100_000


def _check_invariants(events, imu):
    assert np.all(events["x"] < 240) and np.all(events["y"] < 180)
    assert np.all(np.isin(events["p"], (-1, 1)))
    assert np.all(events["t_us"] >= 0)
    finite = imu[np.isfinite(imu["ax_mps2"])]
    assert np.all(np.abs(finite["ax_mps2"]) <= 16 * 9.80665)


def _check_batches(batches) -> int:
    if not batches:
        return 0
    events = np.concatenate([b[0] for b in batches])
    _check_invariants(events, np.concatenate([b[1] for b in batches]))
    batches.clear()
    return len(events)


def _valid_stream(rng) -> bytes:
    n = 2000
    events = make_events(np.cumsum(rng.integers(0, 5000, n)), rng.integers(0, 240, n), rng.integers(0, 180, n),
                         rng.choice([-1, 1], n))
    return Fx3Encoder().encode(events)


def test_100k_random_and_mutated_strings_raise_nothing():
    rng = np.random.default_rng(2024)
    pool = rng.integers(0, 256, 4_000_000, dtype=np.uint8).tobytes()
    valid = np.frombuffer(_valid_stream(rng), np.uint8)
    # every random choice drawn up front: the loop is then mostly decoder calls
    starts = rng.integers(0, len(pool) - 80, N_STRINGS)
    lengths = rng.integers(0, 80, N_STRINGS)
    valid_starts = rng.integers(0, len(valid) - 64, N_STRINGS)
    flips = rng.integers(0, 64, (N_STRINGS, 2))
    flip_bits = rng.integers(1, 256, (N_STRINGS, 2), dtype=np.uint8)
    inserts = rng.integers(0, 3, N_STRINGS)
    decoder = Dvs240Decoder(DvsSettings())
    n_events = 0
    batches = []
    for k in range(N_STRINGS):
        if k % 2:  # random bytes of random (often odd) length
            data = pool[starts[k]:starts[k] + lengths[k]]
        else:  # a slice of a valid stream with two flipped bytes, one deleted and up to two inserted
            chunk = valid[valid_starts[k]:valid_starts[k] + 64].copy()
            chunk[flips[k]] ^= flip_bits[k]
            cut = lengths[k] % 64
            data = chunk[:cut].tobytes() + pool[starts[k]:starts[k] + inserts[k]] + chunk[cut + 1:].tobytes()
        batches.append(decoder.feed(data))
        if len(batches) == 5000:
            n_events += _check_batches(batches)
    n_events += _check_batches(batches)
    assert n_events > 10_000  # the fuzz really exercised the event path


@settings(max_examples=300, deadline=None)
@given(garbage=st.binary(max_size=300), t_us=st.integers(0, 0x7FFF), x=st.integers(0, 239), y=st.integers(0, 179),
       on=st.booleans())
def test_event_after_garbage_is_found(garbage, t_us, x, y, on):
    garbage = garbage[: len(garbage) & ~1]  # the device never sends half words; only transfers tear them
    decoder = Dvs240Decoder(DvsSettings())
    decoder.feed(garbage)
    events, _ = decoder.feed(words_to_bytes([timestamp_word(t_us), y_word(y), x_word(x, on)]))
    assert len(events) == 1
    e = events[0]
    assert (int(e["x"]), int(e["y"]), int(e["p"])) == (x, y, 1 if on else -1)
    assert int(e["t_us"]) & 0x7FFF == t_us


@settings(max_examples=200, deadline=None)
@given(garbage=st.binary(max_size=300), raw=st.tuples(*[st.integers(-32768, 32767)] * 7),
       accel_fs=st.integers(0, 3), gyro_fs=st.integers(0, 3))
def test_imu_sample_after_garbage_is_found(garbage, raw, accel_fs, gyro_fs):
    garbage = garbage[: len(garbage) & ~1]
    decoder = Dvs240Decoder(DvsSettings())
    decoder.feed(garbage)
    words = imu_sample_words(raw, accel_fs, gyro_fs)
    _, imu = decoder.feed(words_to_bytes(words))
    assert len(imu) == 1
    lsb_per_g = 16384 / 2**accel_fs
    assert imu["ax_mps2"][0] == raw[0] / lsb_per_g * 9.80665
    assert abs(imu["temp_c"][0] - (raw[3] / 340 + 35)) < 1e-3


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=0, max_size=400), cuts=st.lists(st.integers(0, 400), max_size=5))
def test_any_split_decodes_like_the_whole(data, cuts):
    whole_ev, whole_imu = Dvs240Decoder(DvsSettings()).feed(data)
    decoder = Dvs240Decoder(DvsSettings())
    bounds = [0] + sorted(min(c, len(data)) for c in cuts) + [len(data)]
    parts = [decoder.feed(data[a:b]) for a, b in zip(bounds, bounds[1:])]
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), whole_ev)
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), whole_imu)
