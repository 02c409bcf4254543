"""Slicing the camera's event stream into pipeline batches of `pipeline.batch_ms` of device time.

Pure and deterministic (the flight process, the closed-loop simulator and replay slice alike): a slice
[t0, t0 + batch) is complete once an event at or past its end arrives. A gap in the stream skips the empty slices.
Each batch carries the IMU samples of its slice (plus the preceding gyro window for derotation) and the host time at
which its last event was received, the start of the event-to-RC latency.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from faithpilot.types import EVENT_DTYPE, IMU_DTYPE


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


class EventBatcher:
    def __init__(self, batch_us: int, imu_history_us: int = 0):
        if batch_us <= 0:
            raise ValueError(f"batch_us must be positive, got {batch_us}")
        self.batch_us = int(batch_us)
        self.imu_history_us = int(imu_history_us)
        self._events: list[np.ndarray] = []
        self._imu = np.empty(0, IMU_DTYPE)
        self._t0_us: int | None = None
        # (newest event time of a read, host time of that read), to date each batch's last event.
        self._reads: deque[tuple[int, int]] = deque()

    def push(self, events: np.ndarray, imu: np.ndarray, host_us: int) -> list[Batch]:
        """Add one read (events and IMU in time order); returns the batches it completed, oldest first."""
        if events.dtype != EVENT_DTYPE or imu.dtype != IMU_DTYPE:
            raise TypeError(f"push() needs EVENT_DTYPE and IMU_DTYPE arrays, got {events.dtype} and {imu.dtype}")
        if len(imu):
            # Bounded: a still scene sends IMU but no events, and nothing would consume the samples.
            self._imu = np.concatenate([self._imu, imu])[-MAX_PENDING_IMU:]
        if not len(events):
            return []
        if self._t0_us is None:
            self._t0_us = int(events["t_us"][0])
        self._events.append(events)
        self._reads.append((int(events["t_us"][-1]), host_us))
        if int(events["t_us"][-1]) < self._t0_us + self.batch_us:
            return []
        pending = np.concatenate(self._events) if len(self._events) > 1 else self._events[0]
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
        return Batch(events.copy(), imu, t0_us, t1_us, host_us)
