"""Slicing the camera's event stream into pipeline batches of `pipeline.batch_ms` of device time.

Pure and deterministic (the flight process, the closed-loop simulator and replay slice alike): a slice
[t0, t0 + batch) is complete once an event at or past its end arrives. A gap in the stream skips the empty slices.
Each batch carries the IMU samples of its slice (plus the preceding gyro window for derotation) and the host time at
which its last event was received, the start of the event-to-RC latency.

A camera whose clock restarts (unplugged and plugged in again, a timestamp reset) sends times near 0 again: an event
more than `reset_tolerance_us` older than the newest one seen starts a new stream, as does `restart()` (the flight
process calls it when the camera reconnects). The open slice and the pending IMU samples of the old stream are dropped
(counted as batcher.restart_events / batcher.restart_imu) and the slice grid starts again at the new stream's first
event; every batch carries the number of its stream, so the pipeline knows to start its time maps afresh.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import structlog

from faithpilot.queues import count_drop
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE, concat_records

log = structlog.get_logger()


#: IMU samples kept while no batch completes (4 s at the DVS240's 1 kHz).
MAX_PENDING_IMU = 4096


@dataclass(frozen=True)
class Batch:
    events: np.ndarray
    imu: np.ndarray
    t0_us: int
    t1_us: int
    #: Host time at which the batch's last event was received (the read that carried it).
    last_event_host_us: int
    #: Which stream of the camera the batch belongs to: 0, then one more after each restart.
    stream: int = 0


def reset_index(t_us: np.ndarray, last_t_us: int | None, tolerance_us: int) -> int | None:
    """Index of the first time in `t_us` more than `tolerance_us` before its predecessor (`last_t_us` for the
    first), i.e. where a restarted clock begins; None when there is none."""
    if not len(t_us):
        return None
    if last_t_us is not None and int(t_us[0]) < last_t_us - tolerance_us:
        return 0
    back = np.flatnonzero(np.diff(t_us) < -tolerance_us)
    return int(back[0]) + 1 if back.size else None


class EventBatcher:
    def __init__(self, batch_us: int, imu_history_us: int = 0, reset_tolerance_us: int = 50_000):
        if batch_us <= 0:
            raise ValueError(f"batch_us must be positive, got {batch_us}")
        if reset_tolerance_us <= 0:
            raise ValueError(f"reset_tolerance_us must be positive, got {reset_tolerance_us}")
        self.batch_us = int(batch_us)
        self.imu_history_us = int(imu_history_us)
        self.reset_tolerance_us = int(reset_tolerance_us)
        self._events: list[np.ndarray] = []
        self._imu = np.empty(0, IMU_DTYPE)
        self._t0_us: int | None = None
        self._last_t_us: int | None = None
        # (newest event time of a read, host time of that read), to date each batch's last event.
        self._reads: deque[tuple[int, int]] = deque()
        #: The current stream's number (Batch.stream); also how many restarts there were.
        self.stream = 0

    def restart(self, reason: str) -> None:
        """Start a new stream: what is pending of the old one is dropped (counted), the slice grid starts afresh."""
        n_events = sum(len(e) for e in self._events)
        for reason, n in (("restart_events", n_events), ("restart_imu", len(self._imu))):
            if n:
                count_drop("batcher", reason, n)
        log.warning("event_stream_restart", reason=reason, stream=self.stream + 1, events_dropped=n_events,
                    imu_dropped=len(self._imu))
        self._events = []
        self._imu = self._imu[:0]
        self._t0_us = self._last_t_us = None
        self._reads.clear()
        self.stream += 1

    def push(self, events: np.ndarray, imu: np.ndarray, host_us: int) -> list[Batch]:
        """Add one read (events and IMU in time order); returns the batches it completed, oldest first."""
        if events.dtype != EVENT_DTYPE or imu.dtype != IMU_DTYPE:
            raise TypeError(f"push() needs EVENT_DTYPE and IMU_DTYPE arrays, got {events.dtype} and {imu.dtype}")
        out: list[Batch] = []
        while (k := reset_index(events["t_us"], self._last_t_us, self.reset_tolerance_us)) is not None:
            out += self._push_events(events[:k], host_us)  # the old stream's last events, before its end is dropped
            self.restart(f"event time jumped back from {self._last_t_us} to {int(events['t_us'][k])} µs")
            events = events[k:]
        if len(imu):
            last_imu_us = int(self._imu["t_us"][-1]) if len(self._imu) else None
            j = reset_index(imu["t_us"], last_imu_us, self.reset_tolerance_us)
            if j is not None and len(self._imu) + j:  # the IMU's clock restarted: older samples fit no slice to come
                count_drop("batcher", "restart_imu", len(self._imu) + j)
                self._imu, imu = self._imu[:0], imu[j:]
            # Bounded: a still scene sends IMU but no events, and nothing would consume the samples.
            self._imu = concat_records([self._imu, imu], IMU_DTYPE)[-MAX_PENDING_IMU:]
        return out + self._push_events(events, host_us)

    def _push_events(self, events: np.ndarray, host_us: int) -> list[Batch]:
        if not len(events):
            return []
        if self._t0_us is None:
            self._t0_us = int(events["t_us"][0])
        self._last_t_us = int(events["t_us"][-1])
        self._events.append(events)
        self._reads.append((int(events["t_us"][-1]), host_us))
        if int(events["t_us"][-1]) < self._t0_us + self.batch_us:
            return []
        pending = concat_records(self._events, EVENT_DTYPE) if len(self._events) > 1 else self._events[0]
        out: list[Batch] = []
        t = pending["t_us"]
        start = 0
        while start < len(pending):
            t0 = self._t0_us
            t1 = t0 + self.batch_us
            stop = int(np.searchsorted(t, t1, side="left"))
            if stop == len(pending):
                break  # this slice is still open
            if stop > start:
                out.append(self._make_batch(pending[start:stop], t0, t1))
            start = stop
            # Skip empty slices across a gap, staying on the slice grid.
            self._t0_us = t1 + (int(t[start]) - t1) // self.batch_us * self.batch_us
        self._events = [pending[start:]] if start < len(pending) else []
        return out

    def _make_batch(self, events: np.ndarray, t0_us: int, t1_us: int) -> Batch:
        last_t = int(events["t_us"][-1])
        while len(self._reads) > 1 and self._reads[0][0] < last_t:
            self._reads.popleft()
        host_us = self._reads[0][1]
        imu_t = self._imu["t_us"]
        lo = int(np.searchsorted(imu_t, t0_us - self.imu_history_us, side="left"))
        hi = int(np.searchsorted(imu_t, t1_us, side="left"))
        imu = self._imu[lo:hi].copy()
        # The next slice starts at t1 or later: it needs nothing older than its gyro history.
        keep = int(np.searchsorted(imu_t, t1_us - self.imu_history_us, side="left"))
        self._imu = self._imu[keep:]
        return Batch(events.copy(), imu, t0_us, t1_us, host_us, self.stream)
