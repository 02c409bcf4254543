"""`faithpilot bench decode`: DVS240 USB decode throughput on one core, in events/s.

Two synthetic streams from the FX3 encoder: "random" (every event a new pixel and time: ~2.7 words per event, the
worst case) and "edge" (a horizontal edge sweeping the array: events share a row and a timestamp, closer to a real
readout). Each is decoded in 64 KiB transfers, as the reader thread receives them, after one warm-up pass.
Figures are printed beside the target (10 MEv/s) and the DAVIS240's ~12 MEv/s peak bandwidth (survey figure,
unverified).
"""

from __future__ import annotations

import os
import time

import numpy as np

from faithpilot.drivers.dvs240_codec import Dvs240Decoder
from faithpilot.drivers.settings import DvsSettings
from faithpilot.sim.devices.fx3_encoder import Fx3Encoder
from faithpilot.types import make_events

TARGET_EV_PER_S = 10e6
SENSOR_PEAK_EV_PER_S = 12e6
TRANSFER_BYTES = 65536


def add_arguments(parser) -> None:
    parser.add_argument("--events", type=int, default=2_000_000, help="events per stream (default 2 000 000)")
    parser.add_argument("--repeats", type=int, default=5, help="timed passes; the best is reported")
    parser.add_argument("--seed", type=int, default=1,
                        help="seed of the synthetic streams' pixels, times and polarities (default 1)")


def random_stream(n: int, rng: np.random.Generator) -> np.ndarray:
    t_us = np.cumsum(rng.integers(0, 2, n))  # ~2 events per µs: above the sensor's peak rate
    return make_events(t_us, rng.integers(0, 240, n), rng.integers(0, 180, n), rng.choice([-1, 1], n))


def edge_stream(n: int, rng: np.random.Generator) -> np.ndarray:
    """A horizontal edge sweeping down fires whole rows; the readout sends one Y word per row, 8 events per µs."""
    k = np.arange(n)
    row = (k // 240) % 180
    column = k % 240
    t_us = k // 8
    return make_events(t_us, column, row, np.where(rng.random(n) < 0.8, 1, -1))


def time_decode(data: bytes, repeats: int) -> tuple[float, int]:
    """Best wall time of decoding `data` in 64 KiB transfers, and the event count."""
    chunks = [data[i:i + TRANSFER_BYTES] for i in range(0, len(data), TRANSFER_BYTES)]
    best = float("inf")
    n_events = 0
    for _ in range(repeats + 1):  # the first pass loads the cached kernel
        decoder = Dvs240Decoder(DvsSettings())
        t0 = time.perf_counter()
        n_events = sum(len(decoder.feed(chunk)[0]) for chunk in chunks)
        best = min(best, time.perf_counter() - t0)
    return best, n_events


def run(args) -> int:
    if not hasattr(os, "sched_setaffinity"):
        return _run(args)
    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(cores)})  # one core, as the reader thread gets
    try:
        return _run(args)
    finally:
        os.sched_setaffinity(0, cores)


def _run(args) -> int:
    rng = np.random.default_rng(args.seed)
    print(f"DVS240 decode, one core, {TRANSFER_BYTES // 1024} KiB transfers, best of {args.repeats}")
    print(f"{'stream':<8} {'events':>10} {'words/ev':>9} {'MEv/s':>8} {'MB/s':>8}  target {TARGET_EV_PER_S / 1e6:.0f} MEv/s,"
          f" sensor peak ~{SENSOR_PEAK_EV_PER_S / 1e6:.0f} MEv/s")
    for name, make in (("random", random_stream), ("edge", edge_stream)):
        data = Fx3Encoder().encode(make(args.events, rng))
        seconds, n_events = time_decode(data, args.repeats)
        rate = n_events / seconds
        print(f"{name:<8} {n_events:>10} {len(data) / 2 / n_events:>9.2f} {rate / 1e6:>8.1f} "
              f"{len(data) / seconds / 1e6:>8.0f}  {'meets' if rate >= TARGET_EV_PER_S else 'BELOW'} target, "
              f"{rate / SENSOR_PEAK_EV_PER_S:.1f}x sensor peak")
    return 0
