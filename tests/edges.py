"""Analytic event generators with exact ground truth, for the pipeline tests and benchmarks.

Both work per raw pixel: take the pixel's undistorted position (or ray), solve for the instants an edge crosses it,
and emit one event per crossing, so the true normal flow is known exactly at every event.
- `moving_edges` (from faithpilot.bench.flow, which benchmarks on it): parallel straight edges (a stripe pattern)
  translating in the undistorted image at a known normal velocity; edges alternate ON / OFF.
- `rotating_camera`: a camera rotating at a constant rate (optical frame) among distant edges (great circles of the
  view sphere); `imu_samples_for_rotation` gives the matching gyro samples in the IMU frame.
"""

from __future__ import annotations

import numpy as np

from faithpilot.bench.flow import jittered_events, moving_edges, pixel_grid
from faithpilot.camera import CameraModel
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE

__all__ = ["moving_edges", "rotating_camera", "imu_samples_for_rotation", "pixel_rays", "rotate_vectors"]


def rotate_vectors(v: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: rotate vectors v (N,3) about the unit axis by angle_rad (right hand)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return v * c + np.cross(axis, v) * s + np.outer(v @ axis, axis) * (1.0 - c)


def pixel_rays(camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every raw pixel (x, y) and its unit ray (N,3) in the optical frame (through the undistortion model)."""
    xs, ys = pixel_grid(camera)
    xn, yn = camera.undistort_normalised(xs, ys)
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    return xs, ys, rays / np.linalg.norm(rays, axis=1, keepdims=True)


def rotating_camera(
    camera: CameraModel,
    omega_cam_radps: np.ndarray,
    duration_us: int,
    n_edges: int = 40,
    jitter_us: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """A camera rotating at a constant omega (rad/s, optical frame, its own angular velocity) among n_edges distant
    straight edges (planes through the camera centre with random normals m, seeded).

    The camera-to-world rotation is R(t) = exp(t [omega]x), so pixel ray r looks along R(t) r and crosses edge m when
    m.R(t) r = 0; polarity is the sign of the crossing (which side of the edge comes into view)."""
    omega = np.asarray(omega_cam_radps, dtype=float)
    rate = float(np.linalg.norm(omega))
    if rate == 0.0:
        return np.zeros(0, dtype=EVENT_DTYPE)
    axis = omega / rate
    rng = np.random.default_rng(seed)
    # Edge normals near-perpendicular to the view axis so their great circles cross the field of view.
    normals = rng.normal(size=(n_edges, 3)) * np.array([1.0, 1.0, 0.3])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    xs, ys, rays = pixel_rays(camera)
    theta_max = rate * duration_us * 1e-6
    ts, xo, yo, po = [], [], [], []
    for m in normals:
        # m.R r = A cos th + B sin th + C (1 - cos th), with A = m.r, B = m.(k x r), C = (m.k)(k.r).
        a_ = rays @ m
        b_ = np.cross(axis, rays) @ m
        c_ = (m @ axis) * (rays @ axis)
        amp = np.hypot(a_ - c_, b_)
        phase = np.arctan2(b_, a_ - c_)
        ratio = np.divide(-c_, amp, out=np.full_like(amp, 2.0), where=amp > 0)
        ok = np.abs(ratio) <= 1.0
        spread = np.arccos(np.clip(ratio, -1.0, 1.0))
        for sign in (1.0, -1.0):
            th = np.mod(phase + sign * spread, 2 * np.pi)
            hit = ok & (th < theta_max)
            # m.R r = amp cos(th - phase) + C, so its slope at the root is -amp sin(th - phase) = -sign amp sin(spread).
            pol = np.where(sign * np.sin(spread[hit]) > 0, -1, 1)
            ts.append(th[hit] / rate * 1e6)
            xo.append(xs[hit])
            yo.append(ys[hit])
            po.append(pol)
    columns = [np.concatenate(c) for c in (ts, xo, yo, po)]
    return jittered_events(*columns, jitter_us, seed + 1)


def imu_samples_for_rotation(
    omega_cam_radps: np.ndarray, camera_from_imu: np.ndarray, t_start_us: int, t_end_us: int, rate_hz: float = 1000.0
) -> np.ndarray:
    """Gyro samples (IMU frame) of a constant camera rotation: omega_imu = M^T omega_cam for the signed permutation
    M = camera_from_imu (omega_cam = M omega_imu). Accelerometer: 1 g along the IMU's y (up) axis."""
    t = np.arange(t_start_us, t_end_us + 1, int(round(1e6 / rate_hz)), dtype=np.int64)
    gyro = camera_from_imu.T @ np.asarray(omega_cam_radps, dtype=float)
    imu = np.zeros(t.shape[0], dtype=IMU_DTYPE)
    imu["t_us"] = t
    imu["ay_mps2"] = 9.81
    imu["gx_radps"], imu["gy_radps"], imu["gz_radps"] = gyro
    imu["temp_c"] = 25.0
    return imu
