"""Derotation: remove the camera's own rotation (from the gyro) from the normal flow.

Rotation moves a static point's image independently of its depth, so its flow is known from the gyro alone. For a
camera turning at omega (rad/s, optical frame: x right, y down, z forward) a static direction P in camera
coordinates obeys dP/dt = -omega x P; with xb = X/Z, yb = Y/Z that gives

    d(xb)/dt = xb yb wx - (1 + xb^2) wy + yb wz,     d(yb)/dt = (1 + yb^2) wx - xb yb wy - xb wz,

times fx, fy for px/s (yaw right, wy > 0, moves the scene left: u < 0). Unlike the authors (x/120 - 1 on raw pixels,
faith_reference.md §1.5) this uses the real intrinsics at the undistorted position, and the corrected normal
magnitude keeps its sign instead of being clamped at zero.
"""

from __future__ import annotations

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.jit import njit
from faithpilot.pipeline.settings import DerotationSettings
from faithpilot.queues import count_drop
from faithpilot.types import FLOW_DTYPE, IMU_DTYPE

#: With no gyro sample in the window, the newest older sample stands in if it is at most this old, µs.
STALE_GYRO_LIMIT_US = 50_000

_AXES = {"x": 0, "y": 1, "z": 2}


def camera_from_imu(axes: tuple[str, str, str] | list[str]) -> np.ndarray:
    """The signed permutation M (3x3) with omega_cam = M @ omega_imu; axes[i] names the IMU axis (with its sign)
    along optical axis i, e.g. ("-x", "-y", "+z") for the DVS240's x-left, y-up IMU frame."""
    matrix = np.zeros((3, 3))
    for row, axis in enumerate(axes):
        if len(axis) != 2 or axis[0] not in "+-" or axis[1] not in _AXES:
            raise ValueError(f"camera_from_imu: axis {axis!r} must be a sign and an axis, e.g. '-y'")
        matrix[row, _AXES[axis[1]]] = 1.0 if axis[0] == "+" else -1.0
    if sorted(axis[1] for axis in axes) != sorted(_AXES):
        raise ValueError(f"camera_from_imu: {list(axes)} must name each of x, y, z exactly once")
    return matrix


def _check_structured(array: np.ndarray, dtype: np.dtype, stage: str, what: str) -> None:
    if not isinstance(array, np.ndarray) or array.ndim != 1 or array.dtype.names is None:
        raise ValueError(f"{stage}: expected a 1-D {what} structured array, got {type(array).__name__}")
    for name in dtype.names:
        if name not in array.dtype.names or array.dtype.fields[name][0] != dtype.fields[name][0]:
            raise ValueError(f"{stage}: {what} needs field {name!r} of type {dtype.fields[name][0]}")


def camera_rates_radps(imu: np.ndarray, t_start_us: int, t_end_us: int, settings: DerotationSettings) -> np.ndarray:
    """IMU_DTYPE samples -> mean body rate over the window in the camera optical frame, float64 (3,).

    The window [t_start_us, t_end_us] is clipped to its last settings.gyro_window_us (0: not clipped). With no
    sample in it, the newest older sample is used if it is at most STALE_GYRO_LIMIT_US before the window, else
    zeros; zeros too when derotation is disabled. Samples with a non-finite rate are dropped (imu.non_finite)."""
    _check_structured(imu, IMU_DTYPE, "camera_rates_radps", "IMU_DTYPE")
    if t_end_us < t_start_us:
        raise ValueError(f"camera_rates_radps: window ends ({t_end_us} µs) before it starts ({t_start_us} µs)")
    if not settings.enabled:
        return np.zeros(3)
    if settings.gyro_window_us > 0:
        t_start_us = max(t_start_us, t_end_us - settings.gyro_window_us)
    mean_imu = np.zeros(3)
    non_finite, found = _gyro_mean_kernel(imu["t_us"], imu["gx_radps"], imu["gy_radps"], imu["gz_radps"],
                                          np.int64(t_start_us), np.int64(t_end_us), np.int64(STALE_GYRO_LIMIT_US),
                                          mean_imu)
    if non_finite:
        count_drop("imu", "non_finite", int(non_finite))
    if not found:
        return np.zeros(3)
    return camera_from_imu(settings.camera_from_imu) @ mean_imu


@njit
def _gyro_mean_kernel(t_us, gx, gy, gz, t_start_us, t_end_us, stale_us, mean_out):
    """Into mean_out the mean rate of the finite samples in [t_start_us, t_end_us] (summed in sample order from 0,
    as numpy sums the rows of an (n, 3) array), else the rate of the newest finite sample at most stale_us older
    (the first of equal times). Returns (non-finite samples, whether mean_out was set)."""
    non_finite = 0
    inside = 0
    newest = -1
    for i in range(t_us.shape[0]):
        if not (np.isfinite(gx[i]) and np.isfinite(gy[i]) and np.isfinite(gz[i])):
            non_finite += 1
            continue
        t = t_us[i]
        if t_start_us <= t <= t_end_us:
            mean_out[0] += gx[i]
            mean_out[1] += gy[i]
            mean_out[2] += gz[i]
            inside += 1
        elif t_start_us - stale_us <= t < t_start_us and (newest < 0 or t > t_us[newest]):
            newest = i
    if inside:
        for a in range(3):
            mean_out[a] /= inside
    elif newest >= 0:
        mean_out[0], mean_out[1], mean_out[2] = gx[newest], gy[newest], gz[newest]
    return non_finite, inside > 0 or newest >= 0


@njit
def _rotation_at(x_px, y_px, omega, fx, fy, cx, cy):
    """Rotational flow (px/s) at one undistorted position (the module docstring's formula)."""
    xb = (x_px - cx) / fx
    yb = (y_px - cy) / fy
    u = fx * (xb * yb * omega[0] - (1.0 + xb * xb) * omega[1] + yb * omega[2])
    v = fy * ((1.0 + yb * yb) * omega[0] - xb * yb * omega[1] - xb * omega[2])
    return u, v


@njit
def _rotational_flow_kernel(x_px, y_px, omega, fx, fy, cx, cy, u_out, v_out):
    for i in range(x_px.shape[0]):
        u_out[i], v_out[i] = _rotation_at(x_px[i], y_px[i], omega, fx, fy, cx, cy)


@njit
def _rotational_flow_each_kernel(x_px, y_px, omega, fx, fy, cx, cy, u_out, v_out):
    for i in range(x_px.shape[0]):
        u_out[i], v_out[i] = _rotation_at(x_px[i], y_px[i], omega[i], fx, fy, cx, cy)


@njit
def _derotate_kernel(x_px, y_px, u, v, omega, fx, fy, cx, cy):
    """In place on u, v: with n = (u, v)/|m|, (|m| - rot.n) n = (u, v) (1 - rot.(u, v)/|m|^2)."""
    for i in range(x_px.shape[0]):
        m2 = np.float64(u[i]) * u[i] + np.float64(v[i]) * v[i]
        if m2 == 0.0:
            continue
        rot_u, rot_v = _rotation_at(np.float64(x_px[i]), np.float64(y_px[i]), omega, fx, fy, cx, cy)
        scale = 1.0 - (rot_u * u[i] + rot_v * v[i]) / m2
        u[i] = u[i] * scale
        v[i] = v[i] * scale


def _omega(omega_cam_radps, stage: str) -> np.ndarray:
    omega = np.asarray(omega_cam_radps, dtype=np.float64)
    if omega.shape != (3,) or not np.isfinite(omega).all():
        raise ValueError(f"{stage}: omega_cam_radps must be 3 finite rates (rad/s), got {omega_cam_radps!r}")
    return omega


def _intrinsics(camera: CameraModel) -> tuple[float, float, float, float]:
    return float(camera.fx_px), float(camera.fy_px), float(camera.cx_px), float(camera.cy_px)


def rotational_flow(x_px, y_px, omega_cam_radps, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Flow (px/s, float64, shape of the broadcast inputs) that the camera's rotation omega (rad/s, optical frame)
    induces at undistorted positions x_px, y_px."""
    omega = _omega(omega_cam_radps, "rotational_flow")
    x, y = np.broadcast_arrays(np.asarray(x_px, dtype=np.float64), np.asarray(y_px, dtype=np.float64))
    shape = x.shape
    x = np.ascontiguousarray(x).ravel()
    y = np.ascontiguousarray(y).ravel()
    u = np.empty(x.shape[0])
    v = np.empty(x.shape[0])
    _rotational_flow_kernel(x, y, omega, *_intrinsics(camera), u, v)
    return u.reshape(shape), v.reshape(shape)


def rotational_flow_each(x_px, y_px, omega_cam_radps, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """As rotational_flow, with one rate per position: omega_cam_radps (n, 3) rad/s, x_px, y_px (n,) undistorted
    px; the true flow of a pure-rotation recording at each of its vectors."""
    omega = np.ascontiguousarray(omega_cam_radps, dtype=np.float64)
    x = np.ascontiguousarray(x_px, dtype=np.float64)
    y = np.ascontiguousarray(y_px, dtype=np.float64)
    if omega.shape != (x.shape[0], 3) or x.shape != y.shape or not np.isfinite(omega).all():
        raise ValueError(f"rotational_flow_each: need x, y of shape (n,) and n x 3 finite rates (rad/s), got "
                         f"{x.shape}, {y.shape}, {omega.shape}")
    u = np.empty(x.shape[0])
    v = np.empty(x.shape[0])
    _rotational_flow_each_kernel(x, y, omega, *_intrinsics(camera), u, v)
    return u, v


def derotate(flow: np.ndarray, omega_cam_radps: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Remove the rotational component from normal flow (FLOW_DTYPE in and out, same vectors in the same order).

    Normal flow sees only the component of the image motion along its normal n: the rotation contributes
    rot.n there, which is subtracted from the signed normal magnitude; a vector may reverse. Zero vectors (no
    normal direction) stay zero."""
    _check_structured(flow, FLOW_DTYPE, "derotate", "FLOW_DTYPE")
    omega = _omega(omega_cam_radps, "derotate")
    out = flow.copy()
    if flow.shape[0] == 0 or not omega.any():
        return out
    _derotate_kernel(out["x"], out["y"], out["u"], out["v"], omega, *_intrinsics(camera))  # in place, on the fields
    return out
