"""Benewake TFMini family (TFmini, TFmini-S, TFmini Plus) serial protocol, sans-I/O.

Data frames: `59 59 Dist_L Dist_H Str_L Str_H B6 B7 Sum`, sum = low byte of the sum of bytes 0..7, distance in cm.
Commands (TFmini-S/Plus): `5A len id payload... sum`. Facts: hardware_protocols.md §C.

`TfminiDecoder` follows h11's shape: `receive_data(bytes)` buffers, `next_event()` returns one `RangeFrame` or
`NEED_DATA`. A checksum-valid frame whose reading is unusable (no target, too weak, saturated, outside the model's
datasheet range) is still returned, with `distance_m = None`, because it proves the sensor is alive; broken frames
and garbage are dropped and counted. `RateGate` drops readings that moved implausibly fast (it needs receive times,
which the transport has).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Final

from faithpilot.drivers.errors import LocalProtocolError
from faithpilot.queues import count_drop

HEADER: Final = b"\x59\x59"
FRAME_BYTES: Final = 9
COMMAND_HEADER: Final = 0x5A
MODELS: Final = ("tfmini", "tfmini-s", "tfmini-plus")

# Distance codes that are not distances: 0 (Plus: no target / weak), 0xFFFF (S: -1 weak), 0xFFFC (S: -4 ambient
# saturation), and 0x7FFF and above (ArduPilot treats >= 32768 as out of range; 0x7FFF = 327.67 m was seen flown).
_INVALID_DISTANCE_CM: Final = frozenset({0, 0xFFFF, 0xFFFC})
_FIRST_INVALID_HIGH_CM: Final = 0x7FFF
_STRENGTH_SATURATED: Final = 0xFFFF
#: Datasheet measuring range per model, cm (fact sheet C): a reading outside it is not a measurement.
RANGE_CM: Final = {"tfmini": (30, 1200), "tfmini-s": (10, 1200), "tfmini-plus": (10, 1200)}

DROP_REASONS: Final = ("bad_checksum", "invalid_distance", "out_of_range", "weak_signal", "saturated_signal",
                       "garbage_bytes", "implausible_rate")


class _NeedData:
    def __repr__(self) -> str:
        return "NEED_DATA"


NEED_DATA: Final = _NeedData()


@dataclass(frozen=True)
class RangeFrame:
    #: metres, or None when the frame carries no usable reading (see `reason`)
    distance_m: float | None
    strength: int
    #: °C on the TFmini-S/Plus; None on the original TFmini (bytes 6/7 are its range mode)
    temperature_c: float | None
    #: why distance_m is None: "invalid_distance", "out_of_range", "weak_signal" or "saturated_signal"; None when good
    reason: str | None = None


def checksum(data: bytes) -> int:
    return sum(data) & 0xFF


class TfminiDecoder:
    def __init__(self, min_strength: int = 100, model: str = "tfmini-s", source: str = "tfmini"):
        if model not in MODELS:
            raise ValueError(f"unknown TFMini model {model!r}; expected one of {MODELS}")
        if not 0 <= min_strength <= 0xFFFF:
            raise ValueError(f"min_strength {min_strength} outside 0..65535")
        self.min_strength = min_strength
        self.has_temperature = model != "tfmini"
        self.range_cm = RANGE_CM[model]
        self.source = source
        self.counters: Counter[str] = Counter()
        self._buffer = bytearray()

    def receive_data(self, data: bytes) -> None:
        self._buffer += data

    def next_event(self) -> RangeFrame | _NeedData:
        buf = self._buffer
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a trailing 0x59: it may be the first header byte
                keep = 1 if buf[-1:] == HEADER[:1] else 0
                self._drop("garbage_bytes", len(buf) - keep)
                del buf[: len(buf) - keep]
                return NEED_DATA
            if start:
                self._drop("garbage_bytes", start)
                del buf[:start]
            if len(buf) < FRAME_BYTES:  # the buffer never holds more than one partial frame between calls
                return NEED_DATA
            frame = bytes(buf[:FRAME_BYTES])
            if checksum(frame[:8]) != frame[8]:
                # resync one byte on: the real header may start inside this false one (59 59 59 ...)
                self._drop("bad_checksum", 1)
                del buf[:1]
                continue
            del buf[:FRAME_BYTES]
            return self._parse(frame)

    def _parse(self, frame: bytes) -> RangeFrame:
        distance_cm = int.from_bytes(frame[2:4], "little")
        strength = int.from_bytes(frame[4:6], "little")
        temperature_c = int.from_bytes(frame[6:8], "little") / 8.0 - 256.0 if self.has_temperature else None
        if strength == _STRENGTH_SATURATED:
            reason = "saturated_signal"
        elif strength < self.min_strength:
            reason = "weak_signal"
        elif distance_cm in _INVALID_DISTANCE_CM or distance_cm >= _FIRST_INVALID_HIGH_CM:
            reason = "invalid_distance"
        elif not self.range_cm[0] <= distance_cm <= self.range_cm[1]:
            reason = "out_of_range"
        else:
            return RangeFrame(distance_cm / 100.0, strength, temperature_c)
        self._drop(reason, 1)
        return RangeFrame(None, strength, temperature_c, reason)

    def _drop(self, reason: str, n: int) -> None:
        if n > 0:
            self.counters[reason] += n
            count_drop(self.source, reason, n)


class RateGate:
    """Drops a reading that lies farther from the last accepted one than `max_rate_mps` allows, counted as
    "implausible_rate" under `source`: a lone spike (a stray return, a corrupt frame with a lucky checksum) is never
    flown.

    The allowance grows with the time since the last accepted reading, so a real step of the ground (a table edge
    under the vehicle) is accepted step / max_rate_mps seconds later instead of never. Frames read in one chunk share
    one receive time; two frames are never closer than `min_interval_s` (one frame period of the sensor).
    """

    def __init__(self, max_rate_mps: float, min_interval_s: float, source: str = "tfmini"):
        if not max_rate_mps > 0 or not min_interval_s > 0:
            raise ValueError(f"RateGate needs max_rate_mps > 0 and min_interval_s > 0, "
                             f"got {max_rate_mps} and {min_interval_s}")
        self.max_rate_mps = max_rate_mps
        self.min_interval_s = min_interval_s
        self.source = source
        self.dropped = 0
        self._last: tuple[float, int] | None = None  # (distance m, receive time µs) of the last accepted reading

    def accept(self, distance_m: float, t_us: int) -> bool:
        if self._last is not None:
            last_m, last_us = self._last
            elapsed_s = max((t_us - last_us) * 1e-6, self.min_interval_s)
            if abs(distance_m - last_m) > self.max_rate_mps * elapsed_s:
                self.dropped += 1
                count_drop(self.source, "implausible_rate")
                return False
        self._last = (distance_m, t_us)
        return True


# ---------------------------------------------------------------------------------------------- commands
def build_command(command_id: int, payload: bytes = b"") -> bytes:
    """`5A len id payload sum` (TFmini-S/Plus); len counts every byte of the frame."""
    if not 0 <= command_id <= 0xFF:
        raise LocalProtocolError(f"TFMini command id {command_id} outside 0..255")
    length = 4 + len(payload)
    if length > 0xFF:
        raise LocalProtocolError(f"TFMini command payload of {len(payload)} bytes is too long")
    body = bytes([COMMAND_HEADER, length, command_id]) + payload
    return body + bytes([checksum(body)])


def frame_rate_command(rate_hz: int) -> bytes:
    """Set the output rate (0 = triggered mode); TFmini-S/Plus only, and lost at power-off unless saved."""
    if not 0 <= rate_hz <= 1000:
        raise LocalProtocolError(f"TFMini frame rate {rate_hz} Hz outside 0..1000")
    return build_command(0x03, rate_hz.to_bytes(2, "little"))


def save_settings_command() -> bytes:
    """Persist the settings sent before it (`5A 04 11 6F`)."""
    return build_command(0x11)
