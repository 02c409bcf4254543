"""Analytic event generators with exact ground truth, for the pipeline tests and benchmarks.

Both work per raw pixel: take the pixel's undistorted position (or ray), solve for the instants an edge crosses it,
and emit one event per crossing, so the true normal flow is known exactly at every event.
- `moving_edges`: parallel straight edges (a stripe pattern) translating in the undistorted image at a known
  normal velocity; edges alternate ON / OFF.
- `rotating_camera`: a camera rotating at a constant rate (optical frame) among distant edges (great circles of the
  view sphere); `imu_samples_for_rotation` gives the matching gyro samples in the IMU frame.
"""

from __future__ import annotations

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE, make_events


def _pixel_grid(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = np.meshgrid(np.arange(camera.width_px), np.arange(camera.height_px), indexing="ij")
    return xs.ravel(), ys.ravel()


def _finish(t_us: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray, jitter_us: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.rint(t_us + rng.normal(0.0, jitter_us, t_us.shape[0])).astype(np.int64) if jitter_us > 0 else np.rint(t_us).astype(np.int64)
    order = np.argsort(t, kind="stable")
    return make_events(t[order], x[order], y[order], p[order])


def moving_edges(
    camera: CameraModel,
    normal_angle_rad: float,
    speed_px_per_s: float,
    duration_us: int,
    period_px: float = 16.0,
    jitter_us: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """Straight edges with unit normal n = (cos a, sin a), moving along n at speed_px_per_s in undistorted px.

    Edge k sits at n.(q - c) = s t - k period/2 (c = the principal point), ON for even k, OFF for odd k; the true
    normal flow everywhere is speed * n. Events in [0, duration_us), time-sorted, Gaussian jitter of jitter_us."""
    ux, uy = camera.undistortion_table_px
    xs, ys = _pixel_grid(camera)
    n = np.array([np.cos(normal_angle_rad), np.sin(normal_angle_rad)])
    w = n[0] * (ux[xs, ys] - camera.cx_px) + n[1] * (uy[xs, ys] - camera.cy_px)
    half = period_px / 2.0
    reach_px = speed_px_per_s * duration_us * 1e-6
    ts, xo, yo, po = [], [], [], []
    for k in range(int(np.floor(w.min() / half)) - 1, int(np.ceil((w.max() + reach_px) / half)) + 1):
        # Edge k crosses the pixel when s t = w + k half.
        t = (w + k * half) / speed_px_per_s * 1e6
        hit = (t >= 0) & (t < duration_us)
        ts.append(t[hit])
        xo.append(xs[hit])
        yo.append(ys[hit])
        po.append(np.full(int(hit.sum()), 1 if k % 2 == 0 else -1))
    return _finish(np.concatenate(ts), np.concatenate(xo), np.concatenate(yo), np.concatenate(po), jitter_us, seed)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate vectors v (N,3) about the unit axis by angle (N,)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * (v @ axis)[:, None] * (1.0 - c)


def pixel_rays(camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every raw pixel (x, y) and its unit ray (N,3) in the optical frame (through the undistortion model)."""
    xs, ys = _pixel_grid(camera)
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
            # d/dth (m.R r) at the root: -A sin + B cos + C sin, i.e. -amp sin(th - phase) = -sign amp sin(spread).
            pol = np.where(sign * np.sin(spread[hit]) > 0, -1, 1)
            ts.append(th[hit] / rate * 1e6)
            xo.append(xs[hit])
            yo.append(ys[hit])
            po.append(pol)
    return _finish(np.concatenate(ts), np.concatenate(xo), np.concatenate(yo), np.concatenate(po), jitter_us, seed + 1)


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
