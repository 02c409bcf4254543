"""A quadrotor as iNav's ANGLE mode flies it: RC sticks in, rigid-body motion out.

Sticks set target attitudes (±500 µs = ± max_angle_deg, first-order response), throttle sets thrust around the
hover throttle (first-order motor lag), the yaw stick sets a yaw rate. Translation: thrust along body +z, gravity,
linear drag, and a ground plane at z = 0. Frames as docs/architecture.md: world z up, body FLU (x forward, y left,
z up), so a positive roll angle lowers the right side and a positive pitch angle lowers the nose.

Attitude is Z-Y-X Euler (yaw, pitch, roll): R_world_from_body = Rz(yaw) Ry(pitch) Rx(roll). Integration is a fixed
step (settings.rate_hz) with the attitude and thrust lags updated exactly and the translation semi-implicitly.
Every step is recorded in VEHICLE_STATE_DTYPE, which carries what the IMU simulator and the renderer need.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from faithpilot.drivers.channels import RcFrame
from faithpilot.sim.settings import VehicleSettings
from faithpilot.sim.trajectory import GRAVITY_MPS2  # one value of g for the whole simulator

#: One integration step of the vehicle: pose, velocity, body rates and specific force (accelerometer reading
#: without noise, body frame), all in the units of their names.
VEHICLE_STATE_DTYPE = np.dtype(
    [
        ("t_us", np.int64),
        ("x_m", np.float64),
        ("y_m", np.float64),
        ("z_m", np.float64),
        ("vx_mps", np.float64),
        ("vy_mps", np.float64),
        ("vz_mps", np.float64),
        ("roll_rad", np.float64),
        ("pitch_rad", np.float64),
        ("yaw_rad", np.float64),
        ("p_radps", np.float64),
        ("q_radps", np.float64),
        ("r_radps", np.float64),
        ("fx_mps2", np.float64),
        ("fy_mps2", np.float64),
        ("fz_mps2", np.float64),
    ]
)


def rotation_entries(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, ...]:
    """Z-Y-X Euler angles -> the rotation taking body vectors to world vectors, its 9 entries row by row (plain
    floats: the vehicle's steps and the IMU window's kernel use them without building an array)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    )


def rotation_world_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Z-Y-X Euler angles -> the 3x3 rotation taking body vectors to world vectors."""
    return np.array(rotation_entries(roll_rad, pitch_rad, yaw_rad)).reshape(3, 3)


def body_rates_radps(roll_rad: float, pitch_rad: float, droll: float, dpitch: float, dyaw: float) -> tuple[float, float, float]:
    """Euler-angle rates -> body rates (p, q, r) for the Z-Y-X convention."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    return droll - dyaw * sp, dpitch * cr + dyaw * cp * sr, -dpitch * sr + dyaw * cp * cr


def stick_to_unit(value_us: int) -> float:
    """An RC pulse -> stick deflection in [-1, 1] (1000..2000 µs)."""
    return min(max((value_us - 1500) / 500.0, -1.0), 1.0)


@dataclass
class VehicleInit:
    """Where a flight starts: position (m), yaw (rad, 0 = +x world, counter-clockwise), speed along the heading."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 1.0)
    yaw_rad: float = 0.0
    speed_mps: float = 0.0
    pitch_rad: float = 0.0


class Vehicle:
    """The simulated airframe. `set_rc` latches the channels iNav flies on; `step_to(t_us)` integrates to t_us."""

    def __init__(self, settings: VehicleSettings, max_angle_deg: float, init: VehicleInit | None = None, t_us: int = 0):
        if max_angle_deg <= 0.0 or max_angle_deg > 90.0:
            raise ValueError(f"max_angle_deg = {max_angle_deg}: must be in (0, 90]")
        init = init or VehicleInit()
        self.settings = settings
        self._max_angle_rad = math.radians(max_angle_deg)
        self._dt_us = int(round(1e6 / settings.rate_hz))
        self.t_us = int(t_us)
        self.pos = list(map(float, init.position_m))
        self.vel = [init.speed_mps * math.cos(init.yaw_rad), init.speed_mps * math.sin(init.yaw_rad), 0.0]
        self.roll = 0.0
        self.pitch = float(init.pitch_rad)
        self.yaw = float(init.yaw_rad)
        self.rates = (0.0, 0.0, 0.0)
        # Start at hover thrust so a flight begins in equilibrium rather than with a drop.
        self.thrust_mps2 = GRAVITY_MPS2 if self.pos[2] > 0.0 else 0.0
        self.rc = RcFrame(throttle_us=settings.hover_throttle_us)
        self._accel = [0.0, 0.0, 0.0]
        self.on_ground = self.pos[2] <= 0.0

    # -- inputs ---------------------------------------------------------------------------------------------
    def set_rc(self, frame: RcFrame) -> None:
        self.rc = frame

    def thrust_command_mps2(self, throttle_us: int) -> float:
        """Throttle pulse -> commanded thrust acceleration: zero at idle, 1 g at hover, linear, capped."""
        s = self.settings
        span = s.hover_throttle_us - s.idle_throttle_us
        return min(max((throttle_us - s.idle_throttle_us) / span, 0.0), s.max_thrust_g) * GRAVITY_MPS2

    # -- integration ----------------------------------------------------------------------------------------
    def step_to(self, t_end_us: int) -> np.ndarray:
        """Integrate in fixed steps up to t_end_us (the last step may be shorter); returns every step's state."""
        if t_end_us < self.t_us:
            raise ValueError(f"step_to({t_end_us}) is before the vehicle's time {self.t_us}")
        rows = []
        while self.t_us < t_end_us:
            dt_us = min(self._dt_us, t_end_us - self.t_us)
            self._step(dt_us * 1e-6)
            self.t_us += dt_us
            rows.append(self._row())
        return np.array(rows, dtype=VEHICLE_STATE_DTYPE)

    def _step(self, dt_s: float) -> None:
        s, rc = self.settings, self.rc
        # Attitude and thrust: exact first-order lags toward the stick targets.
        a_att = 1.0 - math.exp(-dt_s / s.attitude_time_constant_s)
        a_thr = 1.0 - math.exp(-dt_s / s.thrust_time_constant_s)
        roll_target = stick_to_unit(rc.roll_us) * self._max_angle_rad
        pitch_target = stick_to_unit(rc.pitch_us) * self._max_angle_rad
        # Yaw stick right (> 1500) turns clockwise seen from above: negative about world z.
        dyaw = -stick_to_unit(rc.yaw_us) * math.radians(s.max_yaw_rate_dps)
        droll = (roll_target - self.roll) * a_att / dt_s
        dpitch = (pitch_target - self.pitch) * a_att / dt_s
        self.roll += droll * dt_s
        self.pitch += dpitch * dt_s
        self.yaw = math.remainder(self.yaw + dyaw * dt_s, math.tau)
        self.rates = body_rates_radps(self.roll, self.pitch, droll, dpitch, dyaw)
        self.thrust_mps2 += (self.thrust_command_mps2(rc.throttle_us) - self.thrust_mps2) * a_thr

        r = rotation_entries(self.roll, self.pitch, self.yaw)
        acc = [
            r[3 * i + 2] * self.thrust_mps2 - s.drag_per_s * self.vel[i] - (GRAVITY_MPS2 if i == 2 else 0.0)
            for i in range(3)
        ]
        self.on_ground = self.pos[2] <= 0.0 and acc[2] <= 0.0
        if self.on_ground:
            # Resting on the floor: the ground carries the weight and friction stops sliding.
            acc = [0.0, 0.0, 0.0]
            self.vel = [0.0, 0.0, 0.0]
        for i in range(3):
            self.vel[i] += acc[i] * dt_s
            self.pos[i] += self.vel[i] * dt_s
        if self.pos[2] < 0.0:
            self.pos[2] = 0.0
            self.vel[2] = max(self.vel[2], 0.0)
        self._accel = acc

    def snapshot(self) -> np.ndarray:
        """The current state as a one-row VEHICLE_STATE_DTYPE array (the flight's first sample)."""
        return np.array([self._row()], dtype=VEHICLE_STATE_DTYPE)

    def _row(self) -> tuple:
        r = rotation_entries(self.roll, self.pitch, self.yaw)
        # Specific force = acceleration minus gravity, in body axes (what an ideal accelerometer reads): Rᵀ f,
        # summed in the order numpy's r.T @ f sums.
        fx, fy, fz = self._accel[0], self._accel[1], self._accel[2] + GRAVITY_MPS2
        f_body = [r[j] * fx + r[3 + j] * fy + r[6 + j] * fz for j in range(3)]
        return (
            self.t_us, *self.pos, *self.vel, self.roll, self.pitch, self.yaw, *self.rates, *f_body,
        )

    # -- outputs --------------------------------------------------------------------------------------------
    @property
    def height_m(self) -> float:
        return self.pos[2]

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position_m (3,), R_world_from_body (3, 3)) now."""
        return np.array(self.pos), rotation_world_from_body(self.roll, self.pitch, self.yaw)


def pose_at_from_states(states: np.ndarray):
    """States (VEHICLE_STATE_DTYPE, time ordered, >= 1 row) -> `pose_at(t_us)` interpolating position and Euler
    angles linearly (steps are short, so angle interpolation is accurate), clamped to the recorded span."""
    if states.size == 0:
        raise ValueError("pose_at_from_states needs at least one vehicle state")
    t = states["t_us"].astype(np.float64)
    yaw_unwrapped = np.unwrap(states["yaw_rad"])

    def pose_at(t_us: int) -> tuple[np.ndarray, np.ndarray]:
        pos = np.array([np.interp(t_us, t, states[k]) for k in ("x_m", "y_m", "z_m")])
        roll = float(np.interp(t_us, t, states["roll_rad"]))
        pitch = float(np.interp(t_us, t, states["pitch_rad"]))
        yaw = float(np.interp(t_us, t, yaw_unwrapped))
        return pos, rotation_world_from_body(roll, pitch, yaw)

    return pose_at
