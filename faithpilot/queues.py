"""Bounded single-producer / single-consumer queues with a stated overflow policy, and the drop counters.

Sensor streams use `LatestQueue`: when full, the oldest item is dropped and counted (in flight, latency beats
completeness). Command paths use a plain `asyncio.Queue(maxsize)` whose `put()` blocks.
"""

from __future__ import annotations

import asyncio
from collections import Counter
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")

#: Process-wide drop counters, keyed "queue_name" or "source.reason"; read by the status log line.
DROPS: Counter[str] = Counter()


class LatestQueue(asyncio.Queue, Generic[T]):
    """asyncio.Queue whose `offer()` never blocks: on overflow it drops the oldest item and counts it."""

    def __init__(self, maxsize: int, name: str):
        if maxsize < 1:
            raise ValueError(f"{name}: a LatestQueue needs maxsize >= 1, got {maxsize}")
        super().__init__(maxsize)
        self.name = name
        self.dropped = 0

    def offer(self, item: T) -> None:
        if self.full():
            self.get_nowait()
            self.task_done()
            self.dropped += 1
            DROPS[self.name] += 1
        self.put_nowait(item)


def count_drop(source: str, reason: str, n: int = 1) -> None:
    """Record `n` dropped items of `source` for `reason` (a malformed frame, a torn packet, ...)."""
    DROPS[f"{source}.{reason}"] += n


def shed_even_stride(items: np.ndarray, max_items: int, source: str, reason: str) -> np.ndarray:
    """Load shedding: more than max_items keep exactly max_items, an even stride through them (order kept,
    deterministic); the others are counted as the drop source.reason."""
    if items.size <= max_items:
        return items
    count_drop(source, reason, items.size - max_items)
    return items[np.arange(max_items) * items.size // max_items]


def shed_events(events: np.ndarray, max_events: int) -> np.ndarray:
    """A batch of more than max_events keeps an even stride of exactly max_events, the others counted as
    pipeline.events_shed. (Here, not in the pipeline, so that the process runner's ring applies it without loading
    the pipeline.)"""
    return shed_even_stride(events, max_events, "pipeline", "events_shed")
