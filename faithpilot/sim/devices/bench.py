"""The bench device bundle: the real drivers on the serial ports of the config, the fake USB DVS240 in-process.

`faithpilot devices simulate` runs the iNav, TFMini (and CRSF) twins on pseudo-terminals; the camera cannot cross
a process boundary (pyusb talks to a backend object), so `faithpilot run --devices
faithpilot.sim.devices.bench:bench_devices` plugs the fake camera in here, streaming an approach to a pole in
front of a wall (the same analytic scene as `faithpilot bench batch`) in real time from the moment the flight process
starts the camera, and again and again (each pass later on the device clock) until the process stops it.
"""

from __future__ import annotations

from faithpilot.analytic_scene import ApproachScene, approach_events, still_imu
from faithpilot.app import Devices, build_devices
from faithpilot.camera import CameraModel
from faithpilot.config import FaithpilotConfig
from faithpilot.sim.devices.fake_dvs240 import FakeDvs240Backend

#: One pass of the streamed approach, µs: the pole from 12 m to 2 m at 0.5 m/s; the next pass starts at 12 m again.
PASS_US = 20_000_000


def bench_camera(config: FaithpilotConfig) -> FakeDvs240Backend:
    """The fake DVS240 streaming the approach over and over once started."""
    scene = ApproachScene(speed_mps=0.5, pole_x_m=(-0.3, 0.1), pole_depth_m=12.0, wall_left_depth_m=14.0,
                          wall_right_depth_m=18.0)
    events = approach_events(CameraModel.from_settings(config.camera), scene, 0, PASS_US, jitter_us=20.0, seed=1)
    return FakeDvs240Backend.from_arrays(events, still_imu(0, PASS_US), realtime=True, loop_us=PASS_US)


def bench_devices(config: FaithpilotConfig) -> Devices:
    return build_devices(config, usb_backend=bench_camera(config))
