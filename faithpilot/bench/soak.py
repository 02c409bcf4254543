"""`faithpilot bench soak`: the flight process against its simulated devices (faithpilot.sim.twin_rig) for minutes,
with busy processes beside it, and what the pilot and iNav would notice.

The camera plays `bench latency`'s stream (a pole approach every `--pass-s`, its events as bursts, ~`--rate`
events/s) over and over, each pass later on the device clock (FakeDvs240Backend.from_arrays with loop_us), so the
flight avoids again and again; `--load L` starts L processes that spin on a core each; `--pin-core N` pins the
flight process (and so its pipeline, thread or worker process) and the busy processes to core N, the estimate for a
companion computer's single slow core. The flight process is not reniced; `--realtime PRIO` sets
control.realtime_priority for the run (the loop thread SCHED_FIFO, everything it starts afterwards SCHED_OTHER).

How the simulated devices are scheduled: the iNav twin is a task on the flight's own asyncio loop, so it shares the
loop thread's policy and its delays (an RC frame gap it sees includes its own wake-up); the camera plays its stream
in a thread of the fake camera's own standing in for its FPGA (FakeDvs240Backend.start_device_clock; with
`--encode-in-reader`, in the flight's USB reader thread instead, as before); the event feeder and the TFMini
twin are threads of this bench process. Real devices are separate hardware that the companion computer's load cannot
delay, so by default (`--twin-priority 20`, bench only) the camera's clock, the feeder and the TFMini threads run
SCHED_FIFO 20, in both arms of a realtime A/B; refused (no privilege), they run normal, and the header line says so.

Printed: control tick lateness p99/max, the gap between RC frames at the simulated iNav (p99/max; MSP iNav drops the
override after 200 ms without frames), failsafe trips with their causes and the link's own stale-command releases,
dropped batches, the pipeline latency, the load average, and the reference workload's time
(faithpilot.bench.reference) before the load starts and with it running, so that runs on different days compare.

    faithpilot bench soak --minutes 30 --load 2
    faithpilot bench soak --minutes 3 --load 1 --pin-core 1 --runner process
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys

import numpy as np

from faithpilot.app import FlightStats
from faithpilot.bench.latency import (
    add_runner_arguments,
    dense_stream,
    dropped_batches,
    percentiles_ms,
    policy_line,
    realtime_summary,
    with_runner,
)
from faithpilot.bench.reference import reference_line
from faithpilot.config import FaithpilotConfig, load_config
from faithpilot.control.state_machine import Mode
from faithpilot.queues import DROPS

#: Targets of issue 15 with two busy processes on the machine, ms.
TARGET_TICK_LATENESS_MS = 10.0
TARGET_RC_GAP_MS = 40.0
#: How often the RC frames that reached the simulated iNav are taken out of its (bounded) record, s.
DRAIN_PERIOD_S = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--minutes", type=float, default=30.0, help="measured flight time, min (default 30)")
    parser.add_argument("--load", type=int, default=2, help="busy processes beside the flight process (default 2)")
    parser.add_argument("--pin-core", type=int, default=None, metavar="N",
                        help="pin the flight process and the busy processes to core N")
    add_runner_arguments(parser)
    parser.add_argument("--rate", type=float, default=3e5,
                        help="event rate of the stream, events/s (default 3e5: three times the real DAVIS240C roll "
                        "recording's; the bench's fake camera encodes it in this process, on its device clock thread)")
    parser.add_argument("--pass-s", type=float, default=3.5, help="length of one pole approach, s (default 3.5)")
    parser.add_argument("--warmup-s", type=float, default=5.0, help="discarded start (loading, engaging), s")
    parser.add_argument("--config", default=None, help="config file; default: built-in")
    parser.add_argument("--encode-in-reader", action="store_true",
                        help="the fake camera encodes its stream in the flight's USB reader thread, which a real "
                        "camera's reader does not (before session 12; for comparison)")


def busy_processes(n: int, core: int | None) -> list[subprocess.Popen]:
    """`n` processes spinning in Python, pinned to `core` when given."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    if core is not None:
        for proc in procs:
            os.sched_setaffinity(proc.pid, {core})
    return procs


def soak_flight(config: FaithpilotConfig, events, imu, loop_us: int, seconds: float, twin_priority: int = 0,
                encode_in_reader: bool = False):
    """One flight of `seconds` on the twins (their threads SCHED_FIFO at `twin_priority`, 0 = normal) with the camera
    looping (events, imu) every loop_us, encoded by its device clock thread (or in the flight's reader thread,
    `encode_in_reader`); returns (exit code, process, RC frame arrival times at the simulated iNav in
    s, how the twins' threads ran)."""
    from faithpilot.sim.devices.fake_dvs240 import FakeDvs240Backend
    from faithpilot.sim.twin_rig import TwinRig, fly_rig
    from faithpilot.types import empty_events, empty_imu

    arrivals: list[float] = []

    async def drain(rig) -> None:
        """Move the RC frames' arrival times out of the twin's record while flying (it keeps the last 200 000
        commands of every kind; 30 min of status polls and frames are more)."""
        commands = rig.inav.commands
        while True:
            await asyncio.sleep(DRAIN_PERIOD_S)
            taken = [commands.popleft() for _ in range(len(commands))]
            arrivals.extend(t for t, _ in rig.rc_commands(taken))

    async def main():
        camera = FakeDvs240Backend.from_arrays(events, imu, loop_us=loop_us)
        if not encode_in_reader:
            camera.start_device_clock()
        rig = TwinRig(config, empty_events(), empty_imu(), camera=camera)
        drainer = asyncio.create_task(drain(rig))
        try:
            code, process = await fly_rig(rig, seconds, stats=FlightStats(keep_all=True),
                                          twin_priority=twin_priority)
        finally:
            drainer.cancel()
            rig.close()
        arrivals.extend(t for t, _ in rig.rc_commands())
        return code, process, rig.twin_policy

    code, process, twin_policy = asyncio.run(main())
    return code, process, np.array(arrivals), twin_policy


def _fmt(values_us) -> str:
    if not len(values_us):
        return "no samples"
    _, p99, top = percentiles_ms(values_us)
    return f"p99 {p99:.2f} ms, max {top:.2f} ms"


def _verdict(values_us, target_ms: float) -> str:
    if not len(values_us):
        return "not measured"
    return "met" if np.max(values_us) / 1000 <= target_ms else "NOT met"


#: The late ticks listed by name in the report, the latest first.
LATE_TICKS_LISTED = 8


def late_ticks(tick_log, start_us: int, flight_start_us: int, limit_ms: float) -> str:
    """The ticks from `start_us` on later than `limit_ms`: how many, and the latest LATE_TICKS_LISTED as "at T s (L
    ms)" with T since `flight_start_us`, so that a stall can be matched with what else happened then."""
    late = [(t, v) for t, v in tick_log if t >= start_us and v > limit_ms * 1000]
    listed = ", ".join(f"at {(t - flight_start_us) * 1e-6:.1f} s ({v / 1000:.1f} ms)"
                       for t, v in late[::-1][:LATE_TICKS_LISTED])
    return f"{len(late)} ticks later than {limit_ms:g} ms" + (f": {listed}" if late else "")


def report(process, arrivals_s: np.ndarray, warmup_s: float, drops_before: dict) -> list[str]:
    stats = process.stats
    start_us = stats.start_us + warmup_s * 1e6
    lateness = [v for t, v in stats.tick_log if t >= start_us]
    arrivals_us = np.sort(arrivals_s) * 1e6
    gaps = np.diff(arrivals_us[arrivals_us >= start_us])
    trips = [t for t in process.core.history if t.target is Mode.FAILSAFE and t.source is not Mode.FAILSAFE]
    causes = "; ".join(f"{(t.t_us - stats.start_us) * 1e-6:.1f} s: {t.cause}" for t in trips) or "none"
    stale_releases = getattr(process.devices.fc, "stale_command_releases", 0)
    drops = {k: v - drops_before.get(k, 0) for k, v in DROPS.items() if v != drops_before.get(k, 0)}
    dropped = dropped_batches(drops_before)
    latency = [s.decision_us - s.last_event_host_us for s in stats.latency if s.last_event_host_us >= start_us]
    lines = [
        f"control tick lateness: {_fmt(lateness)} (target max <= {TARGET_TICK_LATENESS_MS:g} ms: "
        f"{_verdict(lateness, TARGET_TICK_LATENESS_MS)}); ticks skipped {stats.totals['ticks_skipped']}; "
        + late_ticks(stats.tick_log, start_us, stats.start_us, TARGET_TICK_LATENESS_MS),
        f"RC frame gap at the simulated iNav: {_fmt(gaps)} over {len(gaps)} gaps (target max <= "
        f"{TARGET_RC_GAP_MS:g} ms: {_verdict(gaps, TARGET_RC_GAP_MS)})",
        f"failsafe trips: {len(trips)} ({causes}); the link's stale-command releases: {stale_releases} "
        f"(target: none: {'met' if not trips and not stale_releases else 'NOT met'})",
        f"batches: {stats.totals['batches']} run, {dropped} dropped; drops {drops or 'none'}",
        "last event -> decision (pipeline): {:.2f} / {:.2f} / {:.2f} ms p50 / p99 / max".format(
            *percentiles_ms(latency)) if latency else "last event -> decision: no samples",
        f"mode at the end: {process.core.mode.value}, "
        f"{stats.totals['events'] / max((process.clock.now_us() - stats.start_us) * 1e-6, 1e-9) / 1e6:.2f} "
        "M events/s delivered",
    ]
    return lines


def run(args) -> int:
    from faithpilot.logs import configure_logging

    configure_logging("console", "warning")
    config = with_runner(load_config(args.config), args.runner, args.realtime)
    if args.pin_core is not None:
        os.sched_setaffinity(0, {args.pin_core})  # before any thread or the worker starts: they inherit it
    seconds = args.warmup_s + args.minutes * 60
    pinned = f", pinned to core {args.pin_core}" if args.pin_core is not None else ""
    print(f"faithpilot bench soak: {args.minutes:g} min (+{args.warmup_s:g} s warm-up), runner "
          f"{config.pipeline.runner}, {args.load} busy processes{pinned}, {args.rate / 1e6:.2f} M events/s "
          f"(a {args.pass_s:g} s pole approach, looped), batch_ms {config.pipeline.batch_ms:g}, "
          f"{os.cpu_count()} cores", flush=True)
    print(policy_line(config), flush=True)
    print(reference_line("before the load") + f"; load average {os.getloadavg()[0]:.2f}", flush=True)
    events, imu = dense_stream(config, args.rate, args.pass_s)
    loop_us = int(args.pass_s * 1e6)
    load = busy_processes(args.load, args.pin_core)
    try:
        print(reference_line("with the load") + f"; load average {os.getloadavg()[0]:.2f}", flush=True)
        drops_before = dict(DROPS)
        code, process, arrivals, twin_policy = soak_flight(config, events, imu, loop_us, seconds, args.twin_priority,
                                                           args.encode_in_reader)
        load_end = os.getloadavg()
    finally:
        for proc in load:
            proc.kill()
            proc.wait()
    encoder = "the flight's USB reader thread" if args.encode_in_reader else "the fake camera's clock thread"
    print(f"flight: {realtime_summary(process)}; the iNav twin on its loop; {twin_policy}; the camera's stream "
          f"encoded in {encoder}")
    print(f"flight: exit {code}; load average at the end {load_end[0]:.2f} / {load_end[1]:.2f} / {load_end[2]:.2f} "
          "(1 / 5 / 15 min)")
    for line in report(process, arrivals, args.warmup_s, drops_before):
        print(line)
    return 0
