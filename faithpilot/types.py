"""The data model: numpy structured arrays with their units in the field names.

Every stage takes and returns these, so a batch can be handed from the USB reader to the pipeline, written to a
recording and read back without conversion. Field access is by name; column order never matters.
"""

from __future__ import annotations

import numpy as np

#: Standard gravity, m/s² (what an accelerometer at rest reads).
G_MPS2 = 9.80665

SENSOR_WIDTH_PX = 240
SENSOR_HEIGHT_PX = 180

#: Polarity events of the DVS240. `t_us` µs since the stream's origin, x to the right and y down from the
#: top-left pixel (libcaer's convention), `p` +1 (ON, brighter) or -1 (OFF, darker).
EVENT_DTYPE = np.dtype([("t_us", np.int64), ("x", np.uint16), ("y", np.uint16), ("p", np.int8)])

#: 6-axis IMU samples in the camera IMU's own frame (libcaer axes: x right, y up, z along the lens).
#: Accelerometer in m/s², gyro in rad/s, temperature in °C.
IMU_DTYPE = np.dtype(
    [
        ("t_us", np.int64),
        ("ax_mps2", np.float64),
        ("ay_mps2", np.float64),
        ("az_mps2", np.float64),
        ("gx_radps", np.float64),
        ("gy_radps", np.float64),
        ("gz_radps", np.float64),
        ("temp_c", np.float32),
    ]
)

#: Normal optic flow vectors. x, y are *undistorted* pixel positions (pinhole model with the camera's fx, fy, cx,
#: cy); u, v are the normal flow in px/s at that undistorted position. `t_us` is the event that produced it.
FLOW_DTYPE = np.dtype(
    [
        ("t_us", np.int64),
        ("x", np.float32),
        ("y", np.float32),
        ("u", np.float32),
        ("v", np.float32),
    ]
)


def concat_records(parts, dtype: np.dtype) -> np.ndarray:
    """np.concatenate of structured arrays of one dtype, byte for byte: numpy promotes the fields of every part
    and copies a packed dtype field by field, about ten times slower on the simulator's small per-step arrays."""
    if not parts:
        return np.zeros(0, dtype=dtype)
    for part in parts:
        if part.dtype != dtype:
            raise TypeError(f"concat_records: a part of dtype {part.dtype}, expected {dtype}")
    return np.concatenate([np.ascontiguousarray(part).view(np.uint8) for part in parts]).view(dtype)


def empty_events(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=EVENT_DTYPE)


def empty_imu(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=IMU_DTYPE)


def empty_flow(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=FLOW_DTYPE)


def make_events(t_us, x, y, p) -> np.ndarray:
    """Build an event array from columns (any array-likes of equal length)."""
    t_us = np.asarray(t_us)
    out = np.empty(t_us.shape[0], dtype=EVENT_DTYPE)
    out["t_us"] = t_us
    out["x"] = np.asarray(x)
    out["y"] = np.asarray(y)
    out["p"] = np.asarray(p)
    return out


def make_flow(x, y, u, v, t_us=None) -> np.ndarray:
    """Build a flow array from columns; `t_us` defaults to 0."""
    x = np.asarray(x, dtype=np.float32)
    out = np.zeros(x.shape[0], dtype=FLOW_DTYPE)
    out["x"] = x
    out["y"] = np.asarray(y)
    out["u"] = np.asarray(u)
    out["v"] = np.asarray(v)
    if t_us is not None:
        out["t_us"] = np.asarray(t_us)
    return out
