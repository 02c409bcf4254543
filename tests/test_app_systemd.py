"""The shipped systemd unit and udev rule say what the flight process relies on."""

import configparser
import re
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


def service_directives(text: str | None = None) -> dict[str, list[str]]:
    """[Service] key -> every value in order (DeviceAllow= and SystemCallFilter= repeat; configparser keeps one), of
    the shipped unit or of the unit `text`."""
    out: dict[str, list[str]] = {}
    section = None
    for line in (text or (SYSTEMD / "faithpilot.service").read_text()).splitlines():
        line = line.strip()
        if line.startswith("["):
            section = line
        elif section == "[Service]" and line and not line.startswith("#"):
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


def test_unit_is_notify_with_watchdog_restart_and_unprivileged_user():
    service = unit()["Service"]
    assert service["Type"] == "notify"
    assert float(service["WatchdogSec"].rstrip("s")) > 0
    assert service["Restart"] == "on-failure"
    assert service["User"] == "faithpilot" and service["User"] != "root"
    assert "faithpilot run --config" in service["ExecStart"]
    assert service["RestartPreventExitStatus"] == "2"  # a bad config does not restart-loop


def test_unit_compiles_every_kernel_before_the_flight_process_starts():
    service = unit()["Service"]
    run = service["ExecStart"].split()
    assert service["ExecStartPre"].split() == [run[0], "warm-up", *run[2:]]  # the same program and config
    assert service["TimeoutStartSec"] == "5min"  # a cold cache on a companion computer: minutes, not 90 s


def test_unit_drops_what_the_process_does_not_need():
    d = service_directives()
    one = {k: v[-1] for k, v in d.items()}
    assert one["CapabilityBoundingSet"] == "" and one["AmbientCapabilities"] == ""  # no capability at all
    for key in ("NoNewPrivileges", "PrivateTmp", "PrivateMounts", "ProtectHome", "ProtectKernelTunables",
                "ProtectKernelModules", "ProtectKernelLogs", "ProtectControlGroups", "ProtectClock", "ProtectHostname",
                "RestrictNamespaces", "LockPersonality", "RestrictRealtime", "RestrictSUIDSGID", "RemoveIPC"):
        assert one.get(key) == "yes", key
    assert one["ProtectSystem"] == "strict" and one["ProtectProc"] == "invisible" and one["UMask"] == "0077"
    assert one["IPAddressDeny"] == "any" and one["SystemCallArchitectures"] == "native"
    assert d["SystemCallFilter"] == ["@system-service", "~@privileged @resources"]
    assert one["SystemCallErrorNumber"] == "EPERM"
    assert set(one["RestrictAddressFamilies"].split()) == {"AF_UNIX", "AF_NETLINK"}  # notify socket, libusb hotplug


def test_unit_keeps_what_the_process_needs():
    d = service_directives()
    one = {k: v[-1] for k, v in d.items()}
    # The camera through usbfs (pyusb) and the serial ports; nothing else under /dev.
    assert one["DevicePolicy"] == "closed"
    assert {"char-usb_device rw", "char-ttyAMA rw", "char-ttyUSB rw", "char-ttyACM rw"} <= set(d["DeviceAllow"])
    # numba's kernel cache lives in the (writable) cache directory, outside the installed package.
    assert one["CacheDirectory"] == "faithpilot"
    assert "NUMBA_CACHE_DIR=/var/cache/faithpilot/numba" in d["Environment"]
    # JIT code must be mapped executable, re-plugs arrive over netlink, the devices must stay visible.
    for key in ("MemoryDenyWriteExecute", "PrivateNetwork", "PrivateDevices", "ProcSubset"):
        assert key not in d, key


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_security_exposure_at_most_3():
    result = subprocess.run(["systemd-analyze", "security", "--offline=true", str(SYSTEMD / "faithpilot.service")],
                            capture_output=True, text=True)
    match = re.search(r"Overall exposure level for faithpilot\.service: ([0-9.]+)", result.stdout + result.stderr)
    assert match, result.stdout + result.stderr
    assert float(match.group(1)) <= 3.0


def _udev_rules() -> list[str]:
    rules = (SYSTEMD / "99-faithpilot.rules").read_text()
    return [line for line in rules.splitlines() if line and not line.startswith("#")]


def test_udev_rule_covers_camera_and_serial_ports():
    live = _udev_rules()
    assert any('ATTR{idVendor}=="152a"' in line and 'GROUP="faithpilot"' in line for line in live)
    for port in ("ttyAMA0", "ttyAMA1", "ttyAMA2"):
        assert any(f'KERNEL=="{port}"' in line and 'GROUP="faithpilot"' in line for line in live)


def test_udev_rule_matches_only_the_dvs240_and_only_tty_devices():
    live = _udev_rules()
    usb = [line for line in live if 'ATTR{idVendor}=="152a"' in line]
    assert usb and all('ATTR{idProduct}=="841a"' in line for line in usb)  # not every iniVation device
    ttys = [line for line in live if 'KERNEL=="tty' in line]
    assert len(ttys) == 3 and all(line.startswith('SUBSYSTEM=="tty", ') for line in ttys)


def _verify_complaints(text: str, tmp_path) -> list[str]:
    """What `systemd-analyze verify` says about the unit `text` (run with this interpreter)."""
    copy = tmp_path / "faithpilot.service"
    copy.write_text(text.replace("/opt/faithpilot/venv/bin/faithpilot ", f"{sys.executable} -m faithpilot "))
    result = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True)
    return [line for line in (result.stdout + result.stderr).splitlines() if str(copy) in line or "faithpilot.service:" in line]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_accepts_the_unit(tmp_path):
    complaints = _verify_complaints((SYSTEMD / "faithpilot.service").read_text(), tmp_path)
    assert not complaints, "\n".join(complaints)


def _realtime_enabled_unit() -> str:
    """The unit with the real-time control loop let through as its comment says: RestrictRealtime=yes deleted,
    LimitRTPRIO= and the later SystemCallFilter= line uncommented."""
    text = (SYSTEMD / "faithpilot.service").read_text()
    assert "\nRestrictRealtime=yes\n" in text and "\n#LimitRTPRIO=10\n" in text
    assert "\n#SystemCallFilter=sched_setscheduler\n" in text
    return (text.replace("\nRestrictRealtime=yes\n", "\n").replace("\n#LimitRTPRIO=10\n", "\nLimitRTPRIO=10\n")
            .replace("\n#SystemCallFilter=sched_setscheduler\n", "\nSystemCallFilter=sched_setscheduler\n"))


def test_the_real_time_loop_lines_re_allow_sched_setscheduler_after_the_deny_list():
    d = service_directives(_realtime_enabled_unit())
    # Allow list first (the default action: deny), then the deny list, then the call added back: the order matters.
    assert d["SystemCallFilter"] == ["@system-service", "~@privileged @resources", "sched_setscheduler"]
    assert "RestrictRealtime" not in d and "CPUSchedulingPolicy" not in d  # the loop thread asks for it, not systemd
    assert int(d["LimitRTPRIO"][0]) >= 10  # the priority the comment tells to set in control.realtime_priority


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_accepts_the_unit_with_the_real_time_loop(tmp_path):
    complaints = _verify_complaints(_realtime_enabled_unit(), tmp_path)
    assert not complaints, "\n".join(complaints)
