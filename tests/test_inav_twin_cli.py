"""`faithpilot devices simulate` and `faithpilot bench rc`: the pieces that can be checked without a terminal."""

import argparse
import asyncio
import tomllib

import pytest

from faithpilot.bench import rc as bench_rc
from faithpilot.config import parse_config
from faithpilot.sim.devices import cli


def test_config_snippet_is_valid_config():
    text = cli.config_snippet("mavlink", "/dev/pts/7", "/dev/pts/8", "/dev/pts/9")
    config = parse_config(tomllib.loads(text))
    assert config.drivers.flight_controller.backend == "mavlink"
    assert (config.drivers.flight_controller.port, config.drivers.crsf.port, config.drivers.tfmini.port) == (
        "/dev/pts/7", "/dev/pts/8", "/dev/pts/9")
    assert "[drivers.crsf]" not in cli.config_snippet("msp", "/dev/pts/7", None, None)


def test_pilot_switch_sides_per_backend():
    # MSP: the override box (channel 6) must be active for faithpilot to fly; MAVLink: above 1700 µs the pilot flies.
    assert cli.pilot_frame("msp", pilot_flies=False, armed=True).aux_us[:2] == (2000, 2000)
    assert cli.pilot_frame("msp", pilot_flies=True, armed=False).aux_us[:2] == (1000, 1000)
    assert cli.pilot_frame("mavlink", pilot_flies=False, armed=True).aux_us[:2] == (2000, 1000)
    assert cli.pilot_frame("mavlink", pilot_flies=True, armed=True).aux_us[:2] == (2000, 2000)


def test_simulate_serves_for_a_while_and_stops(capsys):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    asyncio.run(cli.serve(parser.parse_args(["--fc-backend", "mavlink", "--duration-s", "0.2"])))
    out = capsys.readouterr().out
    assert "iNav (mavlink) : /dev/" in out and "CRSF receiver : /dev/" in out and 'backend = "mavlink"' in out


def test_percentiles():
    figures = bench_rc.percentiles_ms([0.001 * i for i in range(100, 0, -1)])
    assert figures["n"] == 100
    assert (figures["p50"], figures["p99"], figures["max"]) == pytest.approx((51.0, 100.0, 100.0))
    assert bench_rc.percentiles_ms([]) == {"n": 0}


def test_bench_round_trip_delivers_every_frame_on_both_backends():
    for backend in ("msp", "mavlink"):
        latencies, lost = asyncio.run(bench_rc.round_trip(backend, 15))
        assert lost == 0 and len(latencies) == 15 and all(t > 0 for t in latencies)


def test_bench_pass_through_times_every_pilot_frame():
    hops = asyncio.run(bench_rc.pass_through(10))
    assert len(hops["total"]) == len(hops["hop"]) == 10  # none lost, none waiting out iNav's failsafe
    assert all(0 < hop < total for hop, total in zip(hops["hop"], hops["total"]))
    assert len(hops["added"]) >= 10
