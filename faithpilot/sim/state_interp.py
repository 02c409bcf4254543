"""The vehicle's states interpolated at IMU sample times in one numba kernel (world.imu_window's per-sample work).

The arithmetic is numpy's own, so the samples are the same to the bit as np.interp per column and
vehicle.rotation_world_from_body per sample: the same slope, offset and end rules as np.interp, and the rotation's
entries from the same function, compiled.
"""

from __future__ import annotations

import numpy as np

from faithpilot.jit import njit
from faithpilot.sim.vehicle import VEHICLE_STATE_DTYPE, rotation_entries

_rotation_entries = njit(rotation_entries)
_COLUMN = {name: i for i, name in enumerate(VEHICLE_STATE_DTYPE.names)}
_ROLL, _PITCH, _P, _FX = _COLUMN["roll_rad"], _COLUMN["pitch_rad"], _COLUMN["p_radps"], _COLUMN["fx_mps2"]


@njit
def _interp(x: float, xp: np.ndarray, fp: np.ndarray, j: int) -> float:
    """np.interp(x, xp, fp) with j the last index with xp[j] <= x (-1 if none): numpy's rules and arithmetic."""
    if j < 0:
        return fp[0]
    if j >= xp.size - 1:
        return fp[xp.size - 1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    value = slope * (x - xp[j]) + fp[j]
    if np.isnan(value):
        value = slope * (x - xp[j + 1]) + fp[j + 1]
        if np.isnan(value) and fp[j] == fp[j + 1]:
            value = fp[j]
    return value


@njit
def _states_at(t: np.ndarray, st: np.ndarray, columns: np.ndarray, yaw: np.ndarray):
    rot = np.empty((t.size, 3, 3))
    omega = np.empty((t.size, 3))
    f_body = np.empty((t.size, 3))
    j = -1
    for i in range(t.size):
        while j + 1 < st.size and st[j + 1] <= t[i]:
            j += 1
        r = _rotation_entries(_interp(t[i], st, columns[:, _ROLL], j), _interp(t[i], st, columns[:, _PITCH], j),
                              _interp(t[i], st, yaw, j))
        for k in range(9):
            rot[i, k // 3, k % 3] = r[k]
        for k in range(3):
            omega[i, k] = _interp(t[i], st, columns[:, _P + k], j)
            f_body[i, k] = _interp(t[i], st, columns[:, _FX + k], j)
    return rot, omega, f_body


def states_at(t_us: np.ndarray, states: np.ndarray, yaw_unwrapped: np.ndarray):
    """At the (increasing) times t_us: R_world_from_body (N, 3, 3), body rates (N, 3) and body specific force
    (N, 3), interpolated linearly between the states (VEHICLE_STATE_DTYPE, time ordered), the yaw along
    yaw_unwrapped, held at the ends."""
    states = np.ascontiguousarray(states, dtype=VEHICLE_STATE_DTYPE)
    columns = states.view(np.float64).reshape(states.size, len(VEHICLE_STATE_DTYPE))  # t_us's column unused
    return _states_at(np.asarray(t_us, dtype=np.float64), states["t_us"].astype(np.float64), columns,
                      np.asarray(yaw_unwrapped, dtype=np.float64))
