"""`faithpilot run --record FILE`: a bench flight of the real process (fake-USB DVS240 streaming a pole approach, the
iNav and TFMini twins on ptys, the real pipeline) is recorded, and `faithpilot replay FILE` re-runs it with identical
decisions, transitions and RC frames; a tampered recording is caught.

`approach_devices` is also the --devices factory of the recorded process (tests/ on PYTHONPATH)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from faithpilot.recording import load_recording

TESTS = Path(__file__).resolve().parent
FLIGHT_S = 3.0
#: The recorded process runs on a slowed process clock (faithpilot.clock): every part of it — control ticks,
#: freshness limits, the twins, the camera's stream — sees a 3 s flight while the pipeline has four times the real
#: time per batch, so a loaded machine gives the same flight (on this 2-core machine shared with other jobs, the
#: pipeline ran 17 of the 50 batches a second in real time, dropping the rest, and the test failed 1 run in 2).
CLOCK_SPEED = 0.25
#: Freshness limits with margin: the twins, the feeder and the pipeline share one process on shared CI cores.
CONFIG_TOML = """
[safety]
dvs_timeout_ms = 400
imu_timeout_ms = 300
tfmini_timeout_ms = 400
telemetry_timeout_ms = 500
pipeline_timeout_ms = 600
"""


def approach_devices(config):
    """A pole 5 m ahead at 2 m/s in front of a wall twice as far on the right as on the left (as test_app_e2e)."""
    from faithpilot import clock
    from faithpilot.analytic_scene import ApproachScene, approach_events, still_imu
    from faithpilot.sim.twin_rig import TwinRig
    from faithpilot.camera import CameraModel
    from faithpilot.sim.devices.fake_dvs240 import FakeDvs240Backend
    from faithpilot.types import empty_events, empty_imu

    end_us = round((FLIGHT_S + 1.0) * 1e6)
    scene = ApproachScene(speed_mps=2.0, pole_x_m=(-0.3, 0.1), pole_depth_m=5.0, wall_left_depth_m=7.0,
                          wall_right_depth_m=14.0)
    events = approach_events(CameraModel.from_settings(config.camera), scene, 0, end_us, jitter_us=20.0, seed=1)
    clock.set_speed(CLOCK_SPEED)  # before the twins start: everything runs on the one clock
    # The approach plays once the flight process starts the camera: the pipeline loads first (seconds on a loaded
    # machine), and a stream begun before it would be over, or buffered and read in one burst, by then.
    camera = FakeDvs240Backend.from_arrays(events, still_imu(0, end_us), realtime=True)
    return TwinRig(config, empty_events(), empty_imu(), camera=camera).devices


def faithpilot(*args, timeout_s=600):  # a hang guard: a loaded machine takes minutes to start a pipeline
    env = {**os.environ, "PYTHONPATH": str(TESTS)}
    env.pop("NOTIFY_SOCKET", None)
    return subprocess.run([sys.executable, "-m", "faithpilot", *args], env=env, capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.fixture(scope="module", params=["thread", "process"])
def recorded(tmp_path_factory, request):
    """A recorded flight with each pipeline.runner (the process runner records each batch as its result returns)."""
    folder = tmp_path_factory.mktemp("record")
    config = folder / "bench.toml"
    config.write_text(CONFIG_TOML + f'[pipeline]\nrunner = "{request.param}"\n')
    path = folder / "flight.npz"
    run = faithpilot("run", "--config", str(config), "--devices", "test_app_record:approach_devices",
                     "--duration-s", str(FLIGHT_S), "--record", str(path))
    assert run.returncode == 0, run.stderr[-3000:]
    assert "recording_saved" in run.stderr
    return path


def test_the_recording_holds_the_flight(recorded):
    rec = load_recording(recorded)
    assert rec.header["source"] == "app"
    assert rec.header["config"]["safety"]["dvs_timeout_ms"] == 400
    targets = [tr["target"] for tr in rec.header["transitions"]]
    assert targets[:2] == ["CRUISE", "AVOID"], rec.header["transitions"]
    batches = rec["batches"]
    # the batches the pipeline ran (a slow start or a busy core drops some from its queue), each with its inputs
    assert len(batches) > 20
    assert np.all(batches["events_stop"] >= batches["events_start"])
    assert batches["collision"].any()
    assert len(rec["events"]) == batches["events_stop"][-1]
    ticks = rec["rc_out"]
    assert len(ticks) > 0.8 * FLIGHT_S * 50
    assert (ticks["roll_us"][~ticks["release"]] != 1500).any()  # the avoidance was flown


def test_replay_reproduces_every_decision(recorded):
    replay = faithpilot("replay", str(recorded))
    assert replay.returncode == 0, replay.stdout + replay.stderr[-2000:]
    assert "replay identical" in replay.stdout


def test_replay_catches_a_tampered_recording(recorded, tmp_path):
    rec = load_recording(recorded)
    arrays = dict(rec.arrays)
    batches = arrays["batches"].copy()
    first = int(np.flatnonzero(batches["collision"])[0])
    batches["collision"][first] = False  # a decision the pipeline did not take
    arrays["batches"] = batches
    arrays["header"] = np.array(json.dumps(rec.header))
    tampered = tmp_path / "tampered.npz"
    np.savez_compressed(tampered, **arrays)
    replay = faithpilot("replay", str(tampered))
    assert replay.returncode == 1
    assert "batch decisions differ in 1 of" in replay.stdout
