"""Noise filter: per-pixel refractory period, then a background-activity (isolated event) filter.

Both run in one pass over the time-ordered events against a persistent map of each pixel's last event time, so a
batch boundary changes nothing. The authors had only the refractory check (200 ms, on the plane fit's SAE); here it
has its own state, and the background-activity filter removes the isolated shot-noise events the plane fit would
otherwise turn into spurious vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from faithpilot.jit import njit
from faithpilot.pipeline.settings import NoiseSettings
from faithpilot.queues import count_drop
from faithpilot.types import EVENT_DTYPE

#: Stored in a time map for "this pixel has not fired": below every real timestamp, tested before any subtraction.
NEVER_US = np.iinfo(np.int64).min


def event_columns(events: np.ndarray, stage: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate an EVENT_DTYPE array (fields by name, any order) and return contiguous (t_us, x, y, p) columns."""
    if not isinstance(events, np.ndarray) or events.ndim != 1 or events.dtype.names is None:
        kind = type(events).__name__ if not isinstance(events, np.ndarray) else f"{events.ndim}-D {events.dtype}"
        raise ValueError(f"{stage}: expected a 1-D EVENT_DTYPE structured array, got {kind}")
    for name in EVENT_DTYPE.names:
        want = EVENT_DTYPE.fields[name][0]
        if name not in events.dtype.names:
            raise ValueError(f"{stage}: events lack field {name!r} (EVENT_DTYPE has {EVENT_DTYPE.names})")
        got = events.dtype.fields[name][0]
        if got != want:
            raise ValueError(f"{stage}: events field {name!r} is {got}, EVENT_DTYPE needs {want}")
    return (
        np.ascontiguousarray(events["t_us"]),
        np.ascontiguousarray(events["x"]),
        np.ascontiguousarray(events["y"]),
        np.ascontiguousarray(events["p"]),
    )


def check_time_map(array: np.ndarray, ndim: int, stage: str, name: str, dtype=np.int64) -> None:
    """A persistent per-pixel map must be a writable C-contiguous array of its dtype (int64 times by default) and
    the expected rank."""
    if not isinstance(array, np.ndarray) or array.dtype != dtype or array.ndim != ndim:
        raise ValueError(f"{stage}: {name} must be a {np.dtype(dtype)} array with {ndim} dimensions; build it with "
                         "create()")
    if not (array.flags.c_contiguous and array.flags.writeable):
        raise ValueError(f"{stage}: {name} must be writable and C-contiguous; build it with create()")


def new_time_map(owner: str, width_px: int, height_px: int, *leading: int) -> np.ndarray:
    """int64 [*leading, width, height] per-pixel event times, all NEVER_US ("no event yet")."""
    if width_px < 1 or height_px < 1:
        raise ValueError(f"{owner}: sensor size must be positive, got {width_px}x{height_px}")
    return np.full((*leading, width_px, height_px), NEVER_US, dtype=np.int64)


@dataclass
class NoiseState:
    """Persistent per-pixel state across batches."""

    #: int64 [width, height]: time of each pixel's last event that passed the refractory check (any polarity),
    #: NEVER_US before its first.
    last_t_us: np.ndarray

    @classmethod
    def create(cls, width_px: int, height_px: int) -> "NoiseState":
        return cls(new_time_map("NoiseState", width_px, height_px))


@njit
def _filter_kernel(t_us, x, y, last_t_us, refractory_us, window_us, keep):
    """Mark the events that survive in `keep`, update `last_t_us`; return the number of out-of-range events."""
    width, height = last_t_us.shape
    out_of_range = 0
    for i in range(t_us.shape[0]):
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        if xi >= width or yi >= height:
            out_of_range += 1
            continue
        t = t_us[i]
        last = last_t_us[xi, yi]
        if last != NEVER_US and t - last < refractory_us:
            continue
        # Every event past the refractory check is a real firing of this pixel, so it supports its neighbours
        # whether or not it survives itself (a moving edge's first pixel has no support yet, the rest do).
        last_t_us[xi, yi] = t
        if window_us <= 0:
            keep[i] = True
            continue
        keep[i] = _supported(last_t_us, xi, yi, t, window_us)
    return out_of_range


@njit
def _supported(last_t_us, xi, yi, t, window_us):
    """Whether one of the 8 neighbours of pixel (xi, yi) fired within window_us before t; the first one found
    answers (most events are supported: the later rows of the map, often not in the cache, are then not read)."""
    width, height = last_t_us.shape
    for nx in range(max(xi - 1, 0), min(xi + 2, width)):
        for ny in range(max(yi - 1, 0), min(yi + 2, height)):
            if nx == xi and ny == yi:
                continue
            s = last_t_us[nx, ny]
            if s != NEVER_US and t - s <= window_us:
                return True
    return False


def filter_noise(events: np.ndarray, state: NoiseState, settings: NoiseSettings) -> np.ndarray:
    """EVENT_DTYPE in -> the surviving EVENT_DTYPE events, in input order.

    Per event: refractory first (dropped if closer than refractory_us to the pixel's last accepted event, either
    polarity; a dropped event does not restart the period), then the background-activity test (kept only if one
    of the 8 neighbours fired within background_window_us before it; 0 disables it). Events outside the state's
    sensor are dropped and counted as noise.out_of_range. Input should be time-ordered (the camera's order); a
    late event only sees neighbours older than itself."""
    t_us, x, y, _ = event_columns(events, "filter_noise")
    check_time_map(state.last_t_us, 2, "filter_noise", "NoiseState.last_t_us")
    keep = np.zeros(t_us.shape[0], dtype=np.bool_)
    out_of_range = _filter_kernel(
        t_us, x, y, state.last_t_us, np.int64(settings.refractory_us), np.int64(settings.background_window_us), keep
    )
    if out_of_range:
        count_drop("noise", "out_of_range", int(out_of_range))
    return events.take(np.flatnonzero(keep))  # 4x faster than a boolean index on the 13-byte records
