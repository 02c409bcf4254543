"""The `faithpilot` command. Each subcommand lives in its own module exposing `add_arguments(parser)` and
`run(args) -> int`; only the chosen one is imported, so a slow or broken subsystem never delays the others."""

from __future__ import annotations

import argparse
import importlib
import sys

#: command words -> (module, one-line help)
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("run",): ("faithpilot.app", "fly: the flight process (onboard, or on the bench against simulated devices)"),
    ("sim",): ("faithpilot.sim.closed_loop", "closed-loop simulated flight at a pole (no hardware needed)"),
    ("replay",): ("faithpilot.replay", "re-run a recording, or play a dataset (ECD, AEDAT 2/3.1/4, ODA)"),
    ("check-config",): ("faithpilot.config_cli", "validate a config file and exit"),
    ("warm-up",): ("faithpilot.warmup_cli", "compile every kernel into numba's cache before the flight process starts"),
    ("calibrate",): ("faithpilot.calibrate_axes", "calibrate imu-axes: the IMU-to-camera axes from a rotation recording"),
    ("bench", "foe"): ("faithpilot.bench.foe", "FOE estimators on flow with a known FOE (the paper's Table I)"),
    ("bench", "flow"): ("faithpilot.bench.flow", "plane-fit throughput and accuracy on moving edges, or --real on a recording"),
    ("bench", "batch"): ("faithpilot.bench.batch", "one batch through every pipeline stage, timed per stage"),
    ("bench", "decode"): ("faithpilot.bench.decode", "DVS240 USB decode throughput"),
    ("bench", "oda"): ("faithpilot.bench.oda", "FOE course error on the ODA trials rendered along their mocap flights"),
    ("bench", "latency"): ("faithpilot.bench.latency", "event-to-RC-frame latency of the flight process"),
    ("bench", "soak"): ("faithpilot.bench.soak", "the flight process for minutes beside busy processes: tick lateness, RC gaps, failsafes"),
    ("bench", "rc"): ("faithpilot.bench.rc", "RC round trip through the simulated iNav over a pseudo-terminal"),
    ("bench", "sim-vs-real"): ("faithpilot.bench.sim_vs_real", "the simulator's pixels beside a real DAVIS240C recording of the same scene and motion"),
    ("bench", "switch"): ("faithpilot.bench.switch", "pilot's switch off -> last override frame, MSP: status poll vs receiver tap"),
    ("devices", "list"): ("faithpilot.devices_cli", "show connected devices"),
    ("devices", "simulate"): ("faithpilot.sim.devices.cli", "start the simulated devices on pseudo-terminals"),
}


def _usage(group: tuple[str, ...] = ()) -> str:
    """The commands starting with `group` (all of them for none), one line each."""
    prefix = " ".join(("faithpilot",) + group)
    lines = [f"usage: {prefix} {'SUBCOMMAND' if group else 'COMMAND'} [options]", "",
             "subcommands:" if group else "commands:"]
    lines += [f"  {' '.join(words):<18} {text}" for words, (_, text) in COMMANDS.items() if words[:len(group)] == group]
    lines += ["", f"`{prefix} {'SUBCOMMAND' if group else 'COMMAND'} --help` shows the options of one."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    for words, (module_name, text) in sorted(COMMANDS.items(), key=lambda kv: -len(kv[0])):
        if tuple(argv[: len(words)]) == words:
            module = importlib.import_module(module_name)
            parser = argparse.ArgumentParser(prog="faithpilot " + " ".join(words), description=text)
            module.add_arguments(parser)
            args = parser.parse_args(argv[len(words):])
            return int(module.run(args) or 0)
    # No command matched: the usage of the longest group of commands the words start (`bench`, `devices`), or of all.
    group = next((words[:n] for words in COMMANDS for n in range(len(words) - 1, 0, -1)
                  if tuple(argv[:n]) == words[:n]), ())
    asked = argv[len(group):len(group) + 1] in (["-h"], ["--help"])
    if argv[len(group):] and not asked:
        print(f"faithpilot: unknown command {' '.join(argv[:len(group) + 1])!r}\n", file=sys.stderr)
    print(_usage(group), file=sys.stdout if asked else sys.stderr)
    return 0 if asked else 2
