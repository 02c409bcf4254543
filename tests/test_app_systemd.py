"""The shipped systemd unit and udev rule say what the flight process relies on."""

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parent.parent / "systemd"


def unit():
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str
    parser.read(SYSTEMD / "faithpilot.service")
    return parser


def test_unit_is_notify_with_watchdog_restart_and_unprivileged_user():
    service = unit()["Service"]
    assert service["Type"] == "notify"
    assert float(service["WatchdogSec"].rstrip("s")) > 0
    assert service["Restart"] == "on-failure"
    assert service["User"] == "faithpilot" and service["User"] != "root"
    assert "faithpilot run --config" in service["ExecStart"]
    assert service["RestartPreventExitStatus"] == "2"  # a bad config does not restart-loop


def test_udev_rule_covers_camera_and_serial_ports():
    rules = (SYSTEMD / "99-faithpilot.rules").read_text()
    live = [line for line in rules.splitlines() if line and not line.startswith("#")]
    assert any('ATTR{idVendor}=="152a"' in line and 'GROUP="faithpilot"' in line for line in live)
    for port in ("ttyAMA0", "ttyAMA1", "ttyAMA2"):
        assert any(f'KERNEL=="{port}"' in line and 'GROUP="faithpilot"' in line for line in live)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_accepts_the_unit(tmp_path):
    text = (SYSTEMD / "faithpilot.service").read_text()
    exec_line = next(line for line in text.splitlines() if line.startswith("ExecStart="))
    copy = tmp_path / "faithpilot.service"
    copy.write_text(text.replace(exec_line, f"ExecStart={sys.executable} -m faithpilot run"))
    result = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True)
    complaints = [line for line in (result.stdout + result.stderr).splitlines() if str(copy) in line or "faithpilot.service:" in line]
    assert not complaints, "\n".join(complaints)
