"""The closed loop's world: everything outside the flight code, in one simulated time.

A scene, the vehicle model, the event-camera simulator, the IMU simulator and a TFMini reading of the vehicle's
height. Both drivers of the closed loop fly in it: virtual time (faithpilot.sim.flight_virtual) and the real flight
process against the device twins (faithpilot.sim.flight_realtime).
"""

from __future__ import annotations

import math

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.control.commands import angle_to_stick_us
from faithpilot.drivers.channels import RcFrame
from faithpilot.drivers.fc_link import Telemetry
from faithpilot.sim.imu_sim import ImuNoise, imu_samples
from faithpilot.sim.scenario import Scenario, cruise_drag_per_s
from faithpilot.sim.settings import SimConfig
from faithpilot.sim.vehicle import (
    GRAVITY_MPS2,
    VEHICLE_STATE_DTYPE,
    Vehicle,
    VehicleInit,
    pose_at_from_states,
)
from faithpilot.types import concat_records


class World:
    """Everything outside the flight code: scene, vehicle, event camera, IMU and lidar, in one simulated time."""

    def __init__(self, scenario: Scenario, config: SimConfig):
        from faithpilot.sim.event_sim import EventCameraSim  # heavy (numba): imported only when flying

        self.scenario = scenario
        self.config = config
        scene = scenario.build_scene()
        if scenario.texture_density != 1.0:
            scene = scene.with_texture_density(scenario.texture_density)
        self.scene = scene
        ev = config.sim.events
        event_settings = ev.model_copy(
            update={
                "noise_rate_hz": ev.noise_rate_hz * scenario.noise_scale,
                "contrast_threshold": ev.contrast_threshold * scenario.contrast_scale,
            }
        )
        # The vehicle's drag makes the cruise pitch settle at the scenario's cruise speed.
        vehicle_settings = config.sim.vehicle.model_copy(
            update={"drag_per_s": cruise_drag_per_s(scenario.cruise_speed_mps, config.control.cruise_pitch_deg)}
        )
        self.vehicle = Vehicle(
            vehicle_settings,
            config.control.max_angle_deg,
            VehicleInit(
                position_m=scenario.start_xyz_m,
                yaw_rad=scenario.heading_rad,
                speed_mps=scenario.cruise_speed_mps,
                pitch_rad=math.radians(config.control.cruise_pitch_deg),
            ),
        )
        self.pilot_frame = pilot_cruise_frame(config)
        self.vehicle.set_rc(self.pilot_frame)
        self.camera = CameraModel.from_settings(config.camera)
        self.camera_sim = EventCameraSim(scene, self.camera, event_settings, seed=scenario.seed)
        self.imu_noise = ImuNoise(config.sim.imu, seed=scenario.seed + 1)
        first = self.vehicle.snapshot()
        self.camera_sim.reset(int(first["t_us"][0]), self.vehicle.pose())
        self.states: list[np.ndarray] = [first]
        self._window = [first]  # states since the last camera read, plus the one before them
        self._imu_t_us = int(first["t_us"][0])

    def step_to(self, t_us: int) -> None:
        states = self.vehicle.step_to(t_us)
        if states.size:
            self.states.append(states)
            self._window.append(states)

    def read_camera(self, t_us: int) -> tuple[np.ndarray, np.ndarray]:
        """Events and IMU samples in (last read, t_us]; the vehicle must already be stepped to t_us."""
        return self.render_window(self.take_window(), t_us)

    def take_window(self) -> np.ndarray:
        """The vehicle's states since the last camera read plus the one before them; the next window starts here."""
        window = concat_records(self._window, VEHICLE_STATE_DTYPE)
        self._window = [window[-1:]]
        return window

    def render_window(self, window: np.ndarray, t_us: int) -> tuple[np.ndarray, np.ndarray]:
        """Events and IMU samples in (last read, t_us] along `window` (from take_window, spanning up to t_us)."""
        events = self.camera_sim.advance(t_us, pose_at_from_states(window))
        imu = imu_window(window, self._imu_t_us, t_us, self.config.sim.imu, self.imu_noise)
        self._imu_t_us = t_us
        return events, imu

    def telemetry(self, t_us: int, backend: str) -> Telemetry:
        """What iNav reports: its attitude (roll right +, pitch nose down +, heading clockwise), the gyro in its
        FRD body frame, and the channels it flies on."""
        v = self.vehicle
        p, q, r = v.rates
        return Telemetry(
            t_us=t_us, armed=True, override_mode_active=True if backend == "msp" else None, failsafe=False,
            roll_rad=v.roll, pitch_rad=v.pitch, yaw_rad=-v.yaw, p_radps=p, q_radps=-q, r_radps=-r, rc=v.rc,
        )

    def range_m(self) -> float:
        """TFMini pointing down on a flat floor: the slant distance along the tilted body axis."""
        v = self.vehicle
        return v.height_m / max(math.cos(v.roll) * math.cos(v.pitch), 0.2)

    def newest_state(self) -> np.ndarray:
        """The vehicle's state now, a one-row view of the recorded states (no copy)."""
        return self.states[-1][-1:]

    def all_states(self) -> np.ndarray:
        return concat_records(self.states, VEHICLE_STATE_DTYPE)


def imu_window(states: np.ndarray, t0_us: int, t1_us: int, settings, noise) -> np.ndarray:
    """IMU samples at settings.rate_hz in (t0, t1], interpolated from the vehicle's states (which span the window)."""
    from faithpilot.sim.state_interp import states_at  # numba: imported only when flying

    period_us = 1e6 / settings.rate_hz
    k = np.arange(math.floor(t0_us / period_us) + 1, math.floor(t1_us / period_us) + 1)
    t_us = np.round(k * period_us).astype(np.int64)
    t_us = t_us[(t_us > t0_us) & (t_us <= t1_us)]
    rot, omega, f_body = states_at(t_us, states, np.unwrap(states["yaw_rad"]))
    accel_world = np.einsum("nij,nj->ni", rot, f_body) - np.array([0.0, 0.0, GRAVITY_MPS2])
    return imu_samples(t_us, rot, omega, accel_world, noise, temp_c=settings.temp_c)


def pilot_cruise_frame(config: SimConfig) -> RcFrame:
    """The pilot's sticks in the simulation: level cruise at hover throttle, armed, override switch to faithpilot."""
    ch = config.drivers.channels
    aux = [1500] * max(ch.count - 4, ch.override_switch_channel - 4, ch.arm_channel - 4)
    aux[ch.arm_channel - 5] = 2000
    aux[ch.override_switch_channel - 5] = 1000
    return RcFrame(
        roll_us=1500,
        pitch_us=angle_to_stick_us(config.control.cruise_pitch_deg, config.control.max_angle_deg),
        throttle_us=config.sim.vehicle.hover_throttle_us,
        yaw_us=1500,
        aux_us=tuple(aux),
    )

