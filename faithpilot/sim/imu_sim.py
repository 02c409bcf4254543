"""The DVS240's IMU: gyro and accelerometer samples consistent with a motion, in the libcaer IMU frame.

Gyro = body rates; accelerometer = specific force Rᵀ(a − g) (so a vehicle at rest reads +9.81 m/s² upward);
both rotated into the camera IMU frame (x left, y up, z along the lens, as measured on the ODA recording: see
docs/architecture.md), which is the optical frame turned 180° about the lens axis:
imu_from_body = diag(−1, −1, 1) · camera_from_body. Each axis gets white Gaussian noise per sample and a
constant bias drawn once per run (std settings.*_bias_*). Output faithpilot.types.IMU_DTYPE.
"""

from __future__ import annotations

import numpy as np

from faithpilot.sim.settings import ImuSimSettings
from faithpilot.sim.trajectory import CAMERA_FROM_BODY, GRAVITY_MPS2, BodyStates
from faithpilot.types import IMU_DTYPE

IMU_FROM_CAMERA = np.diag([-1.0, -1.0, 1.0])


def imu_from_body(camera_from_body: np.ndarray | None = None) -> np.ndarray:
    cfb = CAMERA_FROM_BODY if camera_from_body is None else np.asarray(camera_from_body, dtype=np.float64)
    return IMU_FROM_CAMERA @ cfb


class ImuNoise:
    """Per-run biases and the noise generator, so consecutive calls of the closed loop share one bias."""

    def __init__(self, settings: ImuSimSettings, seed: int):
        self.settings = settings
        self.rng = np.random.default_rng(seed)
        self.gyro_bias_radps = self.rng.normal(0.0, settings.gyro_bias_radps, 3)
        self.accel_bias_mps2 = self.rng.normal(0.0, settings.accel_bias_mps2, 3)

    def apply(self, gyro: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, n = self.settings, gyro.shape[0]
        return (
            gyro + self.gyro_bias_radps + self.rng.normal(0.0, s.gyro_noise_radps, (n, 3)),
            accel + self.accel_bias_mps2 + self.rng.normal(0.0, s.accel_noise_mps2, (n, 3)),
        )


def imu_samples(
    t_us: np.ndarray,
    r_world_from_body: np.ndarray,
    omega_body_radps: np.ndarray,
    accel_world_mps2: np.ndarray,
    noise: ImuNoise | None,
    camera_from_body: np.ndarray | None = None,
    temp_c: float = 35.0,
) -> np.ndarray:
    """IMU_DTYPE samples from a sequence of body states (the closed loop's entry point): times (N,) µs, attitude
    (N,3,3), body rates (N,3) rad/s FLU, world acceleration (N,3) m/s² (gravity excluded). noise=None: exact."""
    t_us = np.asarray(t_us, dtype=np.int64)
    n = t_us.shape[0]
    r = np.asarray(r_world_from_body, dtype=np.float64).reshape(n, 3, 3)
    omega = np.asarray(omega_body_radps, dtype=np.float64).reshape(n, 3)
    acc = np.asarray(accel_world_mps2, dtype=np.float64).reshape(n, 3)
    specific_force_world = acc + np.array([0.0, 0.0, GRAVITY_MPS2])
    f_body = np.einsum("nji,nj->ni", r, specific_force_world)
    m = imu_from_body(camera_from_body)
    gyro, accel = omega @ m.T, f_body @ m.T
    if noise is not None:
        gyro, accel = noise.apply(gyro, accel)
    out = np.empty(n, dtype=IMU_DTYPE)
    out["t_us"] = t_us
    out["ax_mps2"], out["ay_mps2"], out["az_mps2"] = accel.T
    out["gx_radps"], out["gy_radps"], out["gz_radps"] = gyro.T
    out["temp_c"] = temp_c
    return out


def imu_from_states(states: BodyStates, noise: ImuNoise | None, camera_from_body=None, temp_c: float = 35.0):
    return imu_samples(np.round(states.t_s * 1e6).astype(np.int64), states.r_world_from_body,
                       states.omega_body_radps, states.accel_mps2, noise, camera_from_body, temp_c)


def simulate_imu(trajectory, t_start_us: int, t_end_us: int, settings: ImuSimSettings, seed: int | None,
                 camera_from_body=None) -> np.ndarray:
    """Samples at settings.rate_hz over [t_start, t_end) of a trajectory; seed=None gives exact (noise-free) data."""
    period_us = 1e6 / settings.rate_hz
    t_us = np.round(np.arange(t_start_us, t_end_us, period_us)).astype(np.int64)
    states = trajectory.states(t_us * 1e-6)
    noise = None if seed is None else ImuNoise(settings, seed)
    return imu_from_states(states, noise, camera_from_body, settings.temp_c)
