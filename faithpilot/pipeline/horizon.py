"""Horizon: which flow vectors lie under the flight level, from the accelerometer's gravity direction.

In steady flight the accelerometer's specific force balances gravity (thrust and drag together), so its mean points
straight up whatever the vehicle's pitch and roll; its opposite is "down" in the camera frame. A ray is below the
horizon when it points down; the floor, and anything whose top is under the vehicle, is seen only below it, while an
obstacle in a level flight path crosses it.

Clustering leaves out the vectors more than `max_below_deg` below the horizon (batch.py). The textured floor's TTC
runs continuously from its nearest visible row (about 1.3 s at 2 m/s and 1 m height) to infinity at the horizon, and
at a pole's foot it equals the pole's: DBSCAN on (x, y, TTC) chained the pole, the floor and the walls into one
cluster across the view, whose box then held a near pass's FOE (issue 14's misreads). Reference: none (the authors
cluster every vector).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.pipeline.derotation import camera_from_imu
from faithpilot.pipeline.settings import HorizonSettings
from faithpilot.queues import count_drop
from faithpilot.types import G_MPS2

_ACCEL_FIELDS = ("ax_mps2", "ay_mps2", "az_mps2")


@dataclass
class HorizonState:
    """The low-passed specific force in the camera frame, m/s², and the time of its newest sample, µs."""

    specific_force_cam_mps2: np.ndarray | None = None
    t_us: int | None = None

    def update(self, imu: np.ndarray, axes: tuple[str, str, str], time_constant_ms: float) -> None:
        """Blend the mean of `imu`'s finite accelerometer samples (IMU_DTYPE) newer than the last update in,
        weighted by the time they span since it against time_constant_ms (0: the newest mean replaces the old).
        Older samples are left out: in flight each batch also carries the gyro history of the batches before it,
        which this state has already blended."""
        if imu.shape[0] and self.t_us is not None:
            imu = imu[imu["t_us"] > self.t_us]
        accel = np.stack([imu[name] for name in _ACCEL_FIELDS], axis=1) if imu.shape[0] else np.zeros((0, 3))
        finite = np.isfinite(accel).all(axis=1)
        if not finite.any():
            return
        t_us = int(imu["t_us"][finite].max())
        mean = camera_from_imu(axes) @ accel[finite].mean(axis=0)
        if self.specific_force_cam_mps2 is None or time_constant_ms == 0:
            self.specific_force_cam_mps2, self.t_us = mean, t_us
        else:
            keep = math.exp(-(t_us - self.t_us) / (time_constant_ms * 1000.0))
            self.specific_force_cam_mps2 = keep * self.specific_force_cam_mps2 + (1.0 - keep) * mean
            self.t_us = t_us


def camera_down(state: HorizonState, settings: HorizonSettings) -> np.ndarray | None:
    """The unit "down" vector in the camera frame (x right, y down, z forward), or None when no sample has come or
    the specific force is off standard gravity by more than settings.accel_tolerance_mps2 (accelerating: the
    vector would not point up), counted as horizon.no_gravity."""
    force = state.specific_force_cam_mps2
    if force is None:
        count_drop("horizon", "no_gravity")
        return None
    magnitude = float(np.linalg.norm(force))
    if abs(magnitude - G_MPS2) > settings.accel_tolerance_mps2:
        count_drop("horizon", "no_gravity")
        return None
    return -force / magnitude


def under_flight_level(flow: np.ndarray, down: np.ndarray, camera: CameraModel, max_below_deg: float) -> np.ndarray:
    """Bool per FLOW_DTYPE vector (undistorted px): its ray points more than max_below_deg below the horizon."""
    xn, yn = camera.rays(flow["x"].astype(np.float64), flow["y"].astype(np.float64))
    sin_below = (xn * down[0] + yn * down[1] + down[2]) / np.sqrt(xn * xn + yn * yn + 1.0)
    return sin_below > math.sin(math.radians(max_below_deg))
