"""Batch slicing on the device clock: exact slice edges, gaps, IMU windows and the last-event host time."""

import numpy as np
import pytest

from faithpilot.control.batching import MAX_PENDING_IMU, EventBatcher
from faithpilot.queues import DROPS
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


def _stream(start_us, end_us, step_us=1_000):
    return events_at(np.arange(start_us, end_us, step_us))


@pytest.mark.parametrize("in_one_read", [False, True])
def test_a_clock_reset_makes_a_batch_within_one_batch_period(in_one_read):
    """Issue 16 item 10: after a replug the stream's times restart near 0, and the batcher held every event until the
    device clock passed its old value (270 810 events held 10 s later)."""
    batcher = EventBatcher(20_000, reset_tolerance_us=50_000)
    old = [batcher.push(_stream(t, t + 5_000), imu_at([t]), host_us=t) for t in range(0, 3_000_000, 5_000)]
    assert sum(len(b) for b in old) == 149 and batcher.stream == 0  # [2.98, 3.0) s is still open
    before = DROPS["batcher.restart_events"], DROPS["batcher.restart_imu"]
    if in_one_read:  # the reset inside one read: the old stream's last events, then the new stream
        got = batcher.push(events_at(np.r_[3_000_000:3_004_000:1_000, 100:5_100:1_000]), empty_imu(), 3_004_000)
    else:
        got = batcher.push(_stream(100, 5_100), imu_at([150]), host_us=3_005_000)
    assert [b.stream for b in got] == ([0] if in_one_read else []) and batcher.stream == 1  # [2.98, 3.0) s closed
    assert DROPS["batcher.restart_events"] > before[0]  # the old stream's open slice is dropped, counted
    if not in_one_read:
        assert DROPS["batcher.restart_imu"] > before[1]
    batches = []
    for t in range(5_100, 30_100, 5_000):
        batches += batcher.push(_stream(t, t + 5_000), imu_at([t + 50]), host_us=3_000_000 + t)
        if batches:
            break
    # The first slice of the new stream is [100, 20 100) µs, complete with the read that reaches 20 100 µs: one
    # batch period of device time after the reset.
    assert [(b.t0_us, b.t1_us, b.stream) for b in batches] == [(100, 20_100, 1)]
    assert t == 100 + 20_000


def test_small_jitter_back_is_no_reset_and_restart_starts_a_stream():
    batcher = EventBatcher(10_000, reset_tolerance_us=50_000)
    batcher.push(_stream(0, 100_000), empty_imu(), 0)
    batcher.push(_stream(60_000, 70_000), empty_imu(), 1)  # 40 ms back: within the tolerance
    assert batcher.stream == 0
    batcher.restart("camera reconnected")  # the flight process, on a reconnect (the clock need not jump)
    (batch,) = batcher.push(_stream(200_000, 211_000), empty_imu(), 2)
    assert (batch.t0_us, batch.stream) == (200_000, 1)
    with pytest.raises(ValueError, match="reset_tolerance_us"):
        EventBatcher(10_000, reset_tolerance_us=0)
