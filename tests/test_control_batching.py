"""Batch slicing on the device clock: exact slice edges, gaps, IMU windows and the last-event host time."""

import numpy as np
import pytest

from faithpilot.control.batching import MAX_PENDING_IMU, EventBatcher
from faithpilot.types import empty_imu, empty_events, make_events


def events_at(t_us):
    t = np.asarray(t_us, dtype=np.int64)
    return make_events(t, np.zeros_like(t), np.zeros_like(t), np.ones_like(t))


def imu_at(t_us):
    imu = empty_imu(len(t_us))
    imu["t_us"] = t_us
    return imu


def test_slices_on_the_grid_whatever_the_read_sizes():
    t = np.arange(0, 100_000, 100)  # 10 kEv/s for 100 ms
    rng = np.random.default_rng(3)
    cuts = np.sort(rng.choice(np.arange(1, len(t)), 30, replace=False))
    batcher = EventBatcher(20_000)
    batches = []
    for k, chunk in enumerate(np.split(t, cuts)):
        batches += batcher.push(events_at(chunk), empty_imu(), host_us=k)
    assert [(b.t0_us, b.t1_us) for b in batches] == [(i * 20_000, (i + 1) * 20_000) for i in range(4)]
    for b in batches:  # each batch holds exactly its slice
        assert np.array_equal(b.events["t_us"], t[(t >= b.t0_us) & (t < b.t1_us)])
    # The last slice [80, 100) ms stays open until an event at or past 100 ms arrives.
    assert [(b.t0_us, len(b.events)) for b in batcher.push(events_at([100_000]), empty_imu(), 99)] == [(80_000, 200)]


def test_last_event_host_time_is_the_read_that_carried_it():
    batcher = EventBatcher(10_000)
    assert batcher.push(events_at([0, 5_000]), empty_imu(), host_us=1_000) == []
    assert batcher.push(events_at([9_000]), empty_imu(), host_us=2_000) == []
    (batch,) = batcher.push(events_at([10_000, 12_000]), empty_imu(), host_us=3_000)
    assert batch.last_event_host_us == 2_000 and len(batch.events) == 3


def test_gap_skips_empty_slices():
    batcher = EventBatcher(10_000)
    batcher.push(events_at([1_000]), empty_imu(), 0)
    (batch,) = batcher.push(events_at([95_000]), empty_imu(), 1)
    assert (batch.t0_us, batch.t1_us) == (1_000, 11_000)
    (batch,) = batcher.push(events_at([105_500]), empty_imu(), 2)
    assert (batch.t0_us, batch.t1_us) == (91_000, 101_000)  # still on the 1 ms + k·10 ms grid


def test_imu_of_the_slice_plus_history():
    batcher = EventBatcher(10_000, imu_history_us=5_000)
    imu_t = np.arange(0, 40_000, 1_000)
    batches = batcher.push(events_at(np.arange(0, 35_000, 500)), imu_at(imu_t), 0)
    assert [list(b.imu["t_us"]) for b in batches] == [
        list(range(0, 10_000, 1_000)),
        list(range(5_000, 20_000, 1_000)),
        list(range(15_000, 30_000, 1_000)),
    ]


def test_pending_imu_is_bounded_and_bad_input_rejected():
    batcher = EventBatcher(10_000)
    for k in range(10):
        batcher.push(empty_events(), imu_at(np.arange(k * 1000, (k + 1) * 1000)), k)
    assert len(batcher._imu) == MAX_PENDING_IMU
    with pytest.raises(TypeError, match="EVENT_DTYPE"):
        batcher.push(np.zeros(3), empty_imu(), 0)
    with pytest.raises(ValueError, match="positive"):
        EventBatcher(0)
