"""The flow the stages after derotation (FOE, TTC, clustering, obstacles) see: this batch's derotated flow, or the
last `pipeline.flow_window_ms` of it.

A real sensor's plane fit keeps few of a 20 ms batch's events (8.5 % on the real DAVIS240C roll recording; about a
fifth of the ideal simulated pixel's vectors on an approach), too few for FAITH's hull to close or for DBSCAN to find
an obstacle's density. In cruise the course and the obstacles change slowly, so the vectors of the last few
batches, each derotated with its own batch's gyro, describe the same scene. The window is kept as the batches' own
arrays and trimmed by event time, so a pause in the stream empties it.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from faithpilot.types import concat_records


class FlowWindow:
    """Recent derotated flow batches; `push` returns the flow of the window ending at the newest vector."""

    def __init__(self) -> None:
        #: (batch, its oldest and newest event time µs), oldest batch first.
        self._batches: deque[tuple[np.ndarray, int, int]] = deque()

    def push(self, flow: np.ndarray, window_ms: float) -> np.ndarray:
        """flow itself when window_ms is 0, else every kept vector newer than the newest one minus window_ms (a new
        array, in batch and vector order)."""
        if window_ms <= 0.0:
            return flow
        if flow.size:
            t_us = flow["t_us"]
            self._batches.append((flow, int(t_us.min()), int(t_us.max())))
        if not self._batches:
            return flow
        start_us = self._batches[-1][2] - round(window_ms * 1000.0)
        while self._batches[0][2] <= start_us:  # never the newest batch: its newest is in the window
            self._batches.popleft()
        # Whole batches copied as they are; only the oldest ones, which reach back past start_us, masked.
        parts = [batch if oldest_us > start_us else batch.take(np.flatnonzero(batch["t_us"] > start_us))
                 for batch, oldest_us, _ in self._batches]
        return concat_records(parts, parts[-1].dtype)
