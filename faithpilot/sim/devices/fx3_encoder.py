"""The inverse of `drivers.dvs240_codec`: events and IMU samples -> the 16-bit words a DAVIS FX3 sends.

Used by the fake camera (`fake_dvs240.py`) and by round-trip tests. The word builders are also the vocabulary of
hand-written test streams. Facts: hardware_protocols.md §A4/§A5.
"""

from __future__ import annotations

import math

import numpy as np

from faithpilot.drivers.dvs240_codec import STANDARD_GRAVITY_MPS2, temperature_formula
from faithpilot.jit import njit
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE

TIMESTAMP_RESET_WORD = 0x0001
IMU_START_WORD = 0x0005
IMU_END_WORD = 0x0007
_MAX_WRAP = 0x0FFF


def timestamp_word(t_us: int) -> int:
    return 0x8000 | (t_us & 0x7FFF)


def wrap_word(multiplier: int) -> int:
    if not 0 <= multiplier <= _MAX_WRAP:
        raise ValueError(f"wrap multiplier {multiplier} outside 0..{_MAX_WRAP}")
    return 0x7000 | multiplier


def y_word(y: int) -> int:
    return 0x1000 | _address(y)


def x_word(x: int, on: bool) -> int:
    return (0x3000 if on else 0x2000) | _address(x)


def imu_byte_word(byte: int) -> int:
    return 0x5000 | (byte & 0xFF)


def imu_scale_word(accel_fs: int, gyro_fs: int, temp: bool = True, gyro: bool = True, accel: bool = True) -> int:
    present = int(temp) | int(gyro) << 1 | int(accel) << 2
    return 0x5000 | 0x300 | present << 5 | (accel_fs & 3) << 2 | (gyro_fs & 3)


def imu_sample_words(raw: tuple[int, int, int, int, int, int, int], accel_fs: int, gyro_fs: int) -> list[int]:
    """START, scale config, 14 big-endian bytes of raw (ax ay az temp gx gy gz), END."""
    data = b"".join(int(v).to_bytes(2, "big", signed=True) for v in raw)
    return [IMU_START_WORD, imu_scale_word(accel_fs, gyro_fs)] + [imu_byte_word(b) for b in data] + [IMU_END_WORD]


def words_to_bytes(words) -> bytes:
    return np.asarray(words, dtype="<u2").tobytes()


def _address(value: int) -> int:
    if not 0 <= value <= 0x0FFF:
        raise ValueError(f"address {value} outside the 12-bit range")
    return value


def imu_to_raw(imu: np.ndarray, accel_fs: int, gyro_fs: int, imu_type: int = 1) -> np.ndarray:
    """IMU_DTYPE samples -> int16 raw (n, 7) in wire order ax ay az temp gx gy gz, saturating like the sensor."""
    a_lsb_per_mps2 = 16384.0 / (1 << accel_fs) / STANDARD_GRAVITY_MPS2
    g_lsb_per_radps = 65536.0 / (500.0 * (1 << gyro_fs)) * 180.0 / math.pi
    temp_div, temp_offset_c = temperature_formula(imu_type)
    columns = (
        imu["ax_mps2"] * a_lsb_per_mps2, imu["ay_mps2"] * a_lsb_per_mps2, imu["az_mps2"] * a_lsb_per_mps2,
        (imu["temp_c"].astype(np.float64) - temp_offset_c) * temp_div,
        imu["gx_radps"] * g_lsb_per_radps, imu["gy_radps"] * g_lsb_per_radps, imu["gz_radps"] * g_lsb_per_radps,
    )
    raw = np.rint(np.nan_to_num(np.stack(columns, axis=1))) if len(imu) else np.zeros((0, 7))
    return np.clip(raw, -32768, 32767).astype(np.int16)


# encoder state slots: current 2^15 block, low 15 bits last sent, last Y sent
_E_BLOCK, _E_LOW, _E_Y = 0, 1, 2


@njit
def _advance(t, state, out, n):
    block = t >> 15
    if block > state[_E_BLOCK]:
        delta = block - state[_E_BLOCK]
        while delta > 0:
            step = min(delta, _MAX_WRAP)
            out[n] = 0x7000 | step
            n += 1
            delta -= step
        state[_E_BLOCK] = block
        state[_E_LOW] = 0  # after a wrap the decoder's time is the block start
    low = t & 0x7FFF
    if low != state[_E_LOW]:
        out[n] = 0x8000 | low
        n += 1
        state[_E_LOW] = low
    return n


@njit
def _encode(ev_t, ev_x, ev_y, ev_p, imu_t, imu_raw, scale_word, state, out):
    n = 0
    i = 0
    j = 0
    n_ev = ev_t.shape[0]
    n_imu = imu_t.shape[0]
    while i < n_ev or j < n_imu:
        if j >= n_imu or (i < n_ev and ev_t[i] <= imu_t[j]):
            n = _advance(ev_t[i], state, out, n)
            if ev_y[i] != state[_E_Y]:
                out[n] = 0x1000 | ev_y[i]
                n += 1
                state[_E_Y] = ev_y[i]
            out[n] = (0x3000 if ev_p[i] > 0 else 0x2000) | ev_x[i]
            n += 1
            i += 1
        else:
            n = _advance(imu_t[j], state, out, n)
            out[n] = 0x0005
            out[n + 1] = scale_word
            n += 2
            for k in range(7):
                value = np.int64(imu_raw[j, k]) & 0xFFFF
                out[n] = 0x5000 | (value >> 8)
                out[n + 1] = 0x5000 | (value & 0xFF)
                n += 2
            out[n] = 0x0007
            n += 1
            j += 1
    return n


class Fx3Encoder:
    """Stateful encoder: successive `encode` calls continue one stream (times must not go backwards)."""

    def __init__(self, accel_fs: int = 1, gyro_fs: int = 1, imu_type: int = 1, columns: int = 240, rows: int = 180):
        if not (0 <= accel_fs <= 3 and 0 <= gyro_fs <= 3):
            raise ValueError(f"full-scale indices must be 0..3, got accel {accel_fs}, gyro {gyro_fs}")
        self.accel_fs = accel_fs
        self.gyro_fs = gyro_fs
        self.imu_type = imu_type
        self.columns = columns
        self.rows = rows
        self._scale_word = imu_scale_word(accel_fs, gyro_fs)
        self._state = np.zeros(3, dtype=np.int64)
        self.last_t_us = 0

    @classmethod
    def for_settings(cls, accel_full_scale_g: int, gyro_full_scale_dps: int, imu_type: int = 1) -> "Fx3Encoder":
        return cls((2, 4, 8, 16).index(accel_full_scale_g), (250, 500, 1000, 2000).index(gyro_full_scale_dps),
                   imu_type)

    def reset(self) -> None:
        """Start a new stream (the device was restarted: its clock and the decoder's state begin at zero)."""
        self._state[:] = 0
        self.last_t_us = 0

    def encode(self, events: np.ndarray | None = None, imu: np.ndarray | None = None) -> bytes:
        events = np.zeros(0, EVENT_DTYPE) if events is None else events
        imu = np.zeros(0, IMU_DTYPE) if imu is None else imu
        self._check(events, imu)
        if len(events) == 0 and len(imu) == 0:
            return b""
        ev_t = np.ascontiguousarray(events["t_us"], dtype=np.int64)
        imu_t = np.ascontiguousarray(imu["t_us"], dtype=np.int64)
        last_t = max(ev_t[-1] if len(ev_t) else 0, imu_t[-1] if len(imu_t) else 0)
        wraps = ((last_t >> 15) - self._state[_E_BLOCK]) // _MAX_WRAP + 1
        out = np.empty(4 * len(events) + 19 * len(imu) + 2 * wraps, dtype=np.uint16)
        n = _encode(ev_t, np.ascontiguousarray(events["x"], dtype=np.int64),
                    np.ascontiguousarray(events["y"], dtype=np.int64), np.ascontiguousarray(events["p"]),
                    imu_t, imu_to_raw(imu, self.accel_fs, self.gyro_fs, self.imu_type), self._scale_word,
                    self._state, out)
        self.last_t_us = int(last_t)
        return out[:n].astype("<u2").tobytes()

    def _check(self, events: np.ndarray, imu: np.ndarray) -> None:
        if events.dtype != EVENT_DTYPE or imu.dtype != IMU_DTYPE:
            raise TypeError("encode() takes EVENT_DTYPE events and IMU_DTYPE samples")
        for name, t in (("events", events["t_us"]), ("imu", imu["t_us"])):
            if len(t) and (np.any(np.diff(t) < 0) or t[0] < self.last_t_us):
                raise ValueError(f"{name} t_us must be sorted and not before {self.last_t_us} (stream so far)")
        if len(events) and (events["x"].max() >= self.columns or events["y"].max() >= self.rows):
            raise ValueError(f"event outside the {self.columns}x{self.rows} array")

