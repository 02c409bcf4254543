"""`faithpilot run` as a real process: SIGTERM and Ctrl-C release the override, exit codes are distinct."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ptys import open_pty_pair

TESTS = Path(__file__).resolve().parent


def start(tmp_path, *args):
    log_path = tmp_path / "fc.jsonl"
    env = {**os.environ, "PYTHONPATH": str(TESTS), "FAITHPILOT_FAKE_FC_LOG": str(log_path), "PYTHONFAULTHANDLER": "1"}
    env.pop("NOTIFY_SOCKET", None)
    # Ctrl-C as a terminal delivers it: the default disposition, whatever the test worker's own is.
    proc = subprocess.Popen([sys.executable, "-m", "faithpilot", "run", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, log_path


def communicate_or_dump(proc, timeout_s):
    """proc.communicate; past the timeout, SIGABRT makes the child's faulthandler print every thread's stack, and
    the test fails with it."""
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        _, err = proc.communicate(timeout=10)
        pytest.fail(f"no exit within {timeout_s} s; the stacks at SIGABRT:\n{err[-6000:]}")


async def abort_with_stacks(proc, why):
    """Fail the test with the child's every thread's stack: SIGABRT makes its faulthandler print them."""
    proc.send_signal(signal.SIGABRT)
    _, err = await asyncio.wait_for(proc.communicate(), 10)
    pytest.fail(f"{why}; the stacks at SIGABRT:\n{err.decode()[-6000:]}")


def records(log_path):
    if not log_path.exists():
        return []
    return [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]


def wait_for_frames(proc, log_path, n=10, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while sum(r["kind"] == "rc" for r in records(log_path)) < n:
        if proc.poll() is not None or time.monotonic() > deadline:
            out, err = proc.communicate(timeout=5)
            pytest.fail(f"no RC frames (exit {proc.returncode}):\n{err[-3000:]}")
        time.sleep(0.05)


@pytest.mark.parametrize(("signum", "exit_code"), [(signal.SIGTERM, 0), (signal.SIGINT, 130)])
def test_signal_releases_the_override(tmp_path, signum, exit_code):
    proc, log_path = start(tmp_path, "--devices", "test_app_fakes:make_devices")
    try:
        wait_for_frames(proc, log_path)
        proc.send_signal(signum)
        _, err = communicate_or_dump(proc, 20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == exit_code, err[-3000:]
    kinds = [r["kind"] for r in records(log_path)]
    assert kinds[-1] == "release"
    last_rc = max(i for i, k in enumerate(kinds) if k == "rc")
    assert "release" in kinds[last_rc:]  # released after the last frame, nothing sent afterwards
    assert "override_released" in err


def test_missing_device_exits_3_with_a_message(tmp_path):
    proc, _ = start(tmp_path, "--devices", "test_app_fakes:make_devices_missing")
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 3
    assert "/dev/nonexistent" in err and "a device was lost" in out
    assert "flight_controller (drivers.flight_controller.port): fake iNav: cannot open serial port '/dev/nonexistent'" in out


def test_missing_serial_port_exits_3(tmp_path):
    # The real device builder with the shipped ports, which do not exist on a CI machine.
    proc, _ = start(tmp_path)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err[-3000:]
    # Every missing device at once, each with the key that names it.
    assert "iNav: serial port '/dev/ttyAMA0' does not exist (set drivers.flight_controller.port)" in out
    assert "TFMini: serial port '/dev/ttyAMA1' does not exist (set drivers.tfmini.port)" in out
    assert "DVS240: no supported camera" in out


def test_no_camera_on_this_machine_exits_3(tmp_path):
    ptys = [open_pty_pair(), open_pty_pair()]
    config = tmp_path / "ports.toml"
    config.write_text(f'[drivers.flight_controller]\nport = "{ptys[0].path}"\n[drivers.tfmini]\nport = "{ptys[1].path}"\n')
    try:
        proc, _ = start(tmp_path, "--config", str(config))
        out, err = proc.communicate(timeout=60)
    finally:
        for pair in ptys:
            pair.close()
    assert proc.returncode == 3, err[-3000:]
    assert "DVS240: no supported camera" in out


def test_bad_config_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[control]\nrate_hz = 5000\n")
    proc, _ = start(tmp_path, "--config", str(bad))
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "control.rate_hz" in out


def test_sigterm_against_the_twins_stops_the_override_at_the_simulated_inav(tmp_path):
    """`faithpilot run` (real device builder, fake USB camera) flies the MSP iNav twin and the TFMini twin on ptys;
    after SIGTERM no override frame reaches the twin later than one control period, and the twin hands back."""
    from faithpilot.sim.twin_rig import MSP_SET_RAW_RC, pilot_frame
    from faithpilot.config import FaithpilotConfig
    from faithpilot.sim.devices.inav_twin import MspInavTwin
    from faithpilot.sim.devices.tfmini_twin import TfminiTwin

    config = FaithpilotConfig()
    period_s = 1.0 / config.control.rate_hz

    async def main():
        inav = MspInavTwin(box_channel=config.drivers.channels.override_switch_channel)
        inav.set_pilot(pilot_frame(config))
        inav.start()
        tfmini = TfminiTwin(lambda: 1.0)
        cfg = tmp_path / "twins.toml"
        cfg.write_text(f'[drivers.flight_controller]\nport = "{inav.path}"\n[drivers.tfmini]\nport = "{tfmini.start()}"\n')
        env = {**os.environ, "PYTHONPATH": str(TESTS), "PYTHONFAULTHANDLER": "1"}
        env.pop("NOTIFY_SOCKET", None)
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "faithpilot", "run", "--config", str(cfg), "--devices", "test_app_fakes:twin_devices",
            env=env, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        try:
            frames = lambda: [c.t_s for c in list(inav.commands) if c.name == MSP_SET_RAW_RC]
            deadline = time.monotonic() + 30
            while len(frames()) < 60:  # iNav engages the override after 0.7 s of valid frames
                if proc.returncode is not None:
                    _, err = await proc.communicate()
                    pytest.fail(f"the process exited {proc.returncode} before it flew the twin:\n{err.decode()[-3000:]}")
                if time.monotonic() > deadline:
                    await abort_with_stacks(proc, "the process never flew the twin in 30 s")
                await asyncio.sleep(0.05)
            assert inav.override_active and inav.flying.pitch_us == 1600  # iNav flies our cruise pitch
            sigterm_s = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            try:
                _, err = await asyncio.wait_for(proc.communicate(), 20)
            except asyncio.TimeoutError:
                await abort_with_stacks(proc, "no exit within 20 s of SIGTERM")
            await asyncio.sleep(1.2)  # iNav's override timeout (~0.9 s) passes
            return proc.returncode, err.decode(), sigterm_s, frames(), inav.flying, inav.override_active
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
            inav.close()
            tfmini.stop()

    code, err, sigterm_s, frames, flying, override_active = asyncio.run(main())
    assert code == 0, err[-3000:]
    assert frames[-1] <= sigterm_s + period_s + 0.01
    assert not override_active and flying.pitch_us == 1500  # handed back to the pilot's sticks
