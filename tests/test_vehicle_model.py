"""The simulated quadrotor against hand-derived physics: hover, roll direction, terminal speed, attitude lag."""

import math

import numpy as np
import pytest

from faithpilot.drivers.channels import RcFrame
from faithpilot.sim.settings import VehicleSettings
from faithpilot.sim.vehicle import (
    GRAVITY_MPS2,
    Vehicle,
    VehicleInit,
    body_rates_radps,
    pose_at_from_states,
    rotation_world_from_body,
)

SETTINGS = VehicleSettings()
HOVER = RcFrame(throttle_us=SETTINGS.hover_throttle_us)


def test_hover_throttle_holds_height():
    v = Vehicle(SETTINGS, 30.0, VehicleInit(position_m=(0.0, 0.0, 1.0)))
    v.set_rc(HOVER)
    states = v.step_to(5_000_000)
    assert np.abs(states["z_m"] - 1.0).max() < 1e-9
    # An ideal accelerometer at hover reads +1 g along body z and nothing else.
    assert states["fz_mps2"][-1] == pytest.approx(GRAVITY_MPS2)
    assert abs(states["fx_mps2"][-1]) < 1e-9 and abs(states["fy_mps2"][-1]) < 1e-9


def test_integration_rate_is_at_least_200_hz():
    v = Vehicle(SETTINGS, 30.0)
    states = v.step_to(1_000_000)
    assert np.diff(states["t_us"]).max() <= 5_000
    with pytest.raises(ValueError):
        VehicleSettings(rate_hz=100.0)


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_roll_right_moves_toward_the_vehicles_right(yaw_deg):
    yaw = math.radians(yaw_deg)
    v = Vehicle(SETTINGS, 30.0, VehicleInit(position_m=(0.0, 0.0, 1.0), yaw_rad=yaw))
    v.set_rc(RcFrame(roll_us=1700, throttle_us=SETTINGS.hover_throttle_us))
    states = v.step_to(1_000_000)
    displacement = np.array([states["x_m"][-1], states["y_m"][-1]])
    right = np.array([math.sin(yaw), -math.cos(yaw)])  # body -y in the world
    assert displacement @ right > 0.3
    assert abs(displacement @ np.array([math.cos(yaw), math.sin(yaw)])) < 1e-6
    # Roll right is a positive roll angle in FLU (right side down), and the rate gyro saw it positive too.
    assert states["roll_rad"][-1] > 0 and states["p_radps"][:20].min() > 0


def test_pitch_stick_forward_flies_forward_and_drag_gives_the_terminal_speed():
    # Hold height by hand: thrust = g / cos(pitch) needs a throttle above hover; instead check the horizontal
    # balance g*tan(pitch) = drag * v on the ground-truth thrust the model reports.
    v = Vehicle(SETTINGS, 30.0, VehicleInit(position_m=(0.0, 0.0, 50.0)))
    pitch_us = 1600  # 0.2 of full stick = 6 deg
    pitch = 0.2 * math.radians(30.0)
    span = SETTINGS.hover_throttle_us - SETTINGS.idle_throttle_us
    throttle_us = round(SETTINGS.idle_throttle_us + span / math.cos(pitch))
    v.set_rc(RcFrame(pitch_us=pitch_us, throttle_us=throttle_us))
    states = v.step_to(20_000_000)
    thrust = v.thrust_command_mps2(throttle_us)
    expected_vx = thrust * math.sin(pitch) / SETTINGS.drag_per_s
    assert states["vx_mps"][-1] == pytest.approx(expected_vx, rel=1e-3)
    assert abs(states["vy_mps"][-1]) < 1e-9


def test_attitude_time_constant_as_configured():
    tau = 0.2
    settings = VehicleSettings(attitude_time_constant_s=tau)
    v = Vehicle(settings, 30.0)
    v.set_rc(RcFrame(roll_us=2000, throttle_us=settings.hover_throttle_us))
    states = v.step_to(2_000_000)
    target = math.radians(30.0)
    at_tau = np.interp(tau * 1e6, states["t_us"], states["roll_rad"])
    assert at_tau / target == pytest.approx(1.0 - math.exp(-1.0), abs=1e-3)
    assert states["roll_rad"][-1] == pytest.approx(target, rel=1e-3)


def test_yaw_stick_right_turns_clockwise_at_the_configured_rate():
    v = Vehicle(SETTINGS, 30.0)
    v.set_rc(RcFrame(yaw_us=1750, throttle_us=SETTINGS.hover_throttle_us))
    states = v.step_to(500_000)
    expected = -0.5 * math.radians(SETTINGS.max_yaw_rate_dps)
    assert states["r_radps"][-1] == pytest.approx(expected)
    assert states["yaw_rad"][-1] == pytest.approx(expected * 0.5)


def test_ground_contact_stops_the_fall_and_the_slide():
    v = Vehicle(SETTINGS, 30.0, VehicleInit(position_m=(0.0, 0.0, 0.5), speed_mps=1.0))
    v.set_rc(RcFrame(throttle_us=1000))
    states = v.step_to(3_000_000)
    assert states["z_m"].min() == 0.0
    assert states["vx_mps"][-1] == 0.0 and states["z_m"][-1] == 0.0
    # On the floor the accelerometer reads +1 g up, as in a hover.
    assert states["fz_mps2"][-1] == pytest.approx(GRAVITY_MPS2)


def test_body_rates_match_the_rotation_derivative():
    rng = np.random.default_rng(7)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.6, 0.6, 3)
        rates = rng.uniform(-2.0, 2.0, 3)
        h = 1e-6
        r0 = rotation_world_from_body(roll, pitch, yaw)
        r1 = rotation_world_from_body(roll + rates[0] * h, pitch + rates[1] * h, yaw + rates[2] * h)
        omega_hat = r0.T @ (r1 - r0) / h  # skew matrix of the body rates
        numeric = np.array([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
        assert np.allclose(body_rates_radps(roll, pitch, *rates), numeric, atol=1e-4)


def test_pose_interpolation_between_steps():
    v = Vehicle(SETTINGS, 30.0, VehicleInit(position_m=(0.0, 0.0, 1.0), speed_mps=2.0))
    v.set_rc(HOVER)
    states = v.step_to(100_000)
    pose_at = pose_at_from_states(states)
    t = int(states["t_us"][3] + 1_000)
    pos, rot = pose_at(t)
    assert pos[0] == pytest.approx(np.interp(t, states["t_us"], states["x_m"]))
    assert np.allclose(rot, rotation_world_from_body(0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        pose_at_from_states(states[:0])
