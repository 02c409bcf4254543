"""`faithpilot bench latency`: the flight process against its simulated devices (faithpilot.sim.twin_rig), timed.

Measured: from the host receiving a batch's last event to the next RC frame arriving at the simulated iNav (the
frame that carries the decision of that batch at the latest), p50/p99, under a ~1 M events/s stream; for the
decisions that changed the mode (CRUISE -> AVOID), from the decision to the first frame that rolls; and the control
tick lateness (actual minus scheduled tick time). The stream repeats a pole approach every `--pass-s` so the flight
avoids several times. Two flights in one run: the frame of a mode change at the next tick (before issue 15 item 3)
and at once (`FlightCore.act_on_decision`, now). `--realtime PRIO` sets control.realtime_priority for the run; the
header says how the flight process is scheduled, and each flight's line how its loop and the twins' threads ran
(the twins' scheduling: faithpilot.bench.soak).
"""

from __future__ import annotations

import argparse
import asyncio
import os

import numpy as np

from faithpilot.app import FlightStats
from faithpilot.bench.reference import reference_line
from faithpilot.config import FaithpilotConfig, load_config
from faithpilot.control.state_machine import Mode
from faithpilot.queues import DROPS
from faithpilot.sim.twin_rig import TwinRig, fly_rig
from faithpilot.types import EVENT_DTYPE

# ----- the benchmark ------------------------------------------------------------------------------------------------
#: The spacing of a burst's repeated events in dense_stream, µs.
BURST_SPACING_US = 200


def dense_stream(config: FaithpilotConfig, rate_eps: float, duration_s: float, seed: int = 7,
                 pass_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """~`rate_eps` events/s: a pole approach (at 2 m/s, ending 2 m from the pole; with `pass_s`, an approach of that
    length again and again), each of its events a burst of as many same-polarity events BURST_SPACING_US apart as
    the rate allows, the rest uniform background events.

    A real pixel fires several events as an edge passes (the plane fit's burst rule fits the first); a stream of
    single events topped up with background to 1 M events/s would be mostly background, which at that density
    passes the noise filter as structure and leaves no obstacle to avoid."""
    from faithpilot.analytic_scene import ApproachScene, approach_events, still_imu
    from faithpilot.camera import CameraModel

    camera = CameraModel.from_settings(config.camera)
    end_us = int(duration_s * 1e6)
    pass_us = end_us if pass_s is None else int(pass_s * 1e6)
    length_m = 2.0 * pass_us * 1e-6
    scene = ApproachScene(speed_mps=2.0, pole_x_m=(-0.3, 0.1), pole_depth_m=length_m + 2.0,
                          wall_left_depth_m=length_m + 6.0, wall_right_depth_m=length_m + 12.0)
    passes = []
    for k, t0_us in enumerate(range(0, end_us, pass_us)):
        piece = approach_events(camera, scene, 0, min(pass_us, end_us - t0_us), jitter_us=20.0, seed=seed + k)
        piece["t_us"] += t0_us
        passes.append(piece)
    edges = np.concatenate(passes)
    wanted = int(rate_eps * duration_s)
    burst = max(wanted // max(len(edges), 1), 1)
    structured = np.repeat(edges, burst)
    structured["t_us"] += np.tile(np.arange(burst, dtype=np.int64) * BURST_SPACING_US, len(edges))
    structured = structured[structured["t_us"] < end_us]  # a burst at the very end is cut with the stream
    rng = np.random.default_rng(seed)
    n_noise = max(wanted - len(structured), 0)
    noise = np.zeros(n_noise, dtype=EVENT_DTYPE)
    noise["t_us"] = rng.integers(0, end_us, n_noise)
    noise["x"] = rng.integers(0, camera.width_px, n_noise)
    noise["y"] = rng.integers(0, camera.height_px, n_noise)
    noise["p"] = rng.choice(np.array([-1, 1], dtype=np.int8), n_noise)
    events = np.concatenate([structured, noise])
    events = events[np.argsort(events["t_us"], kind="stable")]
    return events, still_imu(0, end_us)


#: Issue 15's target for the last event of a batch -> its RC frame at the flight controller, p99, ms.
TARGET_EVENT_TO_FRAME_P99_MS = 15.0
#: The drop counters of a batch the pipeline never ran: the thread runner's queue, the process runner's ring.
DROPPED_BATCHES = ("pipeline_batches", "pipeline_ring.overwritten")
#: --twin-priority's default: the twins' threads above the flight's loop (a real device is never late for the
#: companion's sake).
TWIN_PRIORITY = 20


def dropped_batches(before: dict) -> int:
    """Batches dropped since the DROPS snapshot `before`."""
    return sum(DROPS.get(key, 0) - before.get(key, 0) for key in DROPPED_BATCHES)


def percentiles_ms(values_us) -> tuple[float, float, float]:
    a = np.asarray(values_us, dtype=float) / 1000.0
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=10.0, help="measured flight time (after warm-up), s")
    parser.add_argument("--rate", type=float, default=1e6, help="event rate of the stream, events/s")
    parser.add_argument("--warmup-s", type=float, default=3.0, help="discarded start (numba load, engaging), s")
    parser.add_argument("--pass-s", type=float, default=3.5,
                        help="the pole approach restarts this often, s (each pass decides one avoidance)")
    parser.add_argument("--config", default=None, help="config file (e.g. with pipeline.batch_ms = 10); default: built-in")
    add_runner_arguments(parser)


def _priority(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"{value}: a SCHED_FIFO priority is 1..99 (0 = off)")
    return value


def add_runner_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runner", choices=("thread", "process"), default=None,
                        help="pipeline.runner for this run (default: the config's)")
    parser.add_argument("--realtime", default=None, metavar="PRIO", type=_priority,
                        help="control.realtime_priority for this run: the loop thread SCHED_FIFO at PRIO, 0 = off "
                        "(default: the config's)")
    parser.add_argument("--twin-priority", type=_priority, default=TWIN_PRIORITY, metavar="PRIO",
                        help="the simulated devices' own threads (event feeder, TFMini twin) SCHED_FIFO at PRIO, "
                        f"standing in for hardware the companion's load cannot delay; 0 = normal threads (default "
                        f"{TWIN_PRIORITY}; refused, they run normal and a warning says so)")


def with_runner(config: FaithpilotConfig, runner: str | None, realtime: int | None = None) -> FaithpilotConfig:
    """The config with pipeline.runner set to `runner` and control.realtime_priority to `realtime` (each unchanged
    for None)."""
    if runner is not None:
        config = config.model_copy(update={"pipeline": config.pipeline.model_copy(update={"runner": runner})})
    if realtime is not None:
        config = config.model_copy(update={"control": config.control.model_copy(
            update={"realtime_priority": realtime})})
    return config


def realtime_summary(process) -> str:
    """What the flight's loop thread actually ran at (control.realtime_priority may have been refused)."""
    if process.realtime:
        return f"the loop thread ran SCHED_FIFO {process.config.control.realtime_priority}"
    refused = " (SCHED_FIFO refused)" if process.config.control.realtime_priority else ""
    return f"the loop thread ran at the normal policy{refused}"


def policy_line(config: FaithpilotConfig) -> str:
    """How the flight process is scheduled, for a benchmark's header."""
    priority = config.control.realtime_priority
    loop = (f"SCHED_FIFO {priority} with reset-on-fork (its pipeline thread or worker and to_thread workers "
            f"SCHED_OTHER), the USB reader thread SCHED_FIFO {priority}" if priority
            else "the normal policy (SCHED_OTHER)")
    return (f"scheduling: the flight's loop thread (control, RC writer, serial I/O and the iNav twin) at {loop}; "
            f"nice {os.getpriority(os.PRIO_PROCESS, 0)}")


def measure(config: FaithpilotConfig, events, imu, total_s: float, warmup_s: float, frame_at_decision: bool,
            twin_priority: int = 0) -> dict:
    """One flight on the twins (their threads SCHED_FIFO at `twin_priority`, 0 = normal); its figures (lists of µs)
    by measure, and a summary line."""
    async def main():
        rig = TwinRig(config, events, imu)
        try:
            code, process = await fly_rig(rig, total_s, stats=FlightStats(keep_all=True),
                                          frame_at_decision=frame_at_decision, twin_priority=twin_priority)
        finally:
            rig.close()
        return code, process, rig

    drops_before = dict(DROPS)
    code, process, rig = asyncio.run(main())
    stats = process.stats
    t_start_us = stats.start_us + warmup_s * 1e6
    commands = rig.rc_commands()
    arrivals = np.array([t for t, _ in commands]) * 1e6
    latencies, pipeline_us = [], []
    for sample in stats.latency:
        if sample.last_event_host_us < t_start_us:
            continue
        k = np.searchsorted(arrivals, sample.command_us)
        if k < len(arrivals):
            latencies.append(arrivals[k] - sample.last_event_host_us)
            pipeline_us.append(sample.decision_us - sample.last_event_host_us)
    # A mode change's decision: the last one observed at or before the transition (the transition itself with the
    # frame at the decision; the next tick without); its frame: the first one after it that rolls (wire order AETR).
    decisions_us = np.array([s.decision_us for s in stats.latency])
    rolling_us = np.array([t * 1e6 for t, wire in commands if wire[0] != 1500])
    change_us, change_from_event_us = [], []
    for t in process.core.history:
        if t.source is Mode.CRUISE and t.target is Mode.AVOID and t.t_us >= t_start_us:
            sample = stats.latency[np.searchsorted(decisions_us, t.t_us, side="right") - 1]
            k = np.searchsorted(rolling_us, sample.decision_us)
            if k < len(rolling_us):
                change_us.append(rolling_us[k] - sample.decision_us)
                change_from_event_us.append(rolling_us[k] - sample.last_event_host_us)
    summary = (f"exit {code}, mode at end {process.core.mode.value}, "
               f"{stats.totals['events'] / total_s / 1e6:.2f} M events/s delivered, "
               f"batches dropped {dropped_batches(drops_before)}, "
               f"{len(latencies)} batches and {len(change_us)} mode changes measured; {realtime_summary(process)}, "
               f"{rig.twin_policy}")
    return {"summary": summary, "rows": {
        "last event -> decision (pipeline)": pipeline_us,
        "last event -> RC frame at sim iNav": latencies,
        "mode change: decision -> its frame": change_us,
        "mode change: last event -> its frame": change_from_event_us,
        "control tick lateness": [v for t, v in stats.tick_log if t >= t_start_us],
    }}


def run(args) -> int:
    from faithpilot.logs import configure_logging

    configure_logging("console", "warning")
    config = with_runner(load_config(args.config), args.runner, args.realtime)
    period_us = 1e6 / config.control.rate_hz
    total_s = args.warmup_s + args.seconds
    print(f"generating and encoding {total_s:g} s of a {args.rate / 1e6:.2f} M events/s stream; pipeline.runner "
          f"{config.pipeline.runner} ...", flush=True)
    print(policy_line(config), flush=True)
    print(reference_line(), flush=True)
    events, imu = dense_stream(config, args.rate, total_s + 0.5, pass_s=args.pass_s)
    flights = {}
    for name, at_decision in (("at the tick (before)", False), ("at once (now)", True)):
        flights[name] = measure(config, events, imu, total_s, args.warmup_s, at_decision, args.twin_priority)
        print(f"flight, a mode change's frame {name}: {flights[name]['summary']}", flush=True)
    header = "".join(f"{name:>30}" for name in flights)
    print(f"\n{'':<38}{header}\n{'measure':<38}" + f"{'p50 / p99 / max ms':>30}" * len(flights))
    for row in next(iter(flights.values()))["rows"]:
        cells = []
        for flight in flights.values():
            values = flight["rows"][row]
            cells.append("{:.2f} / {:.2f} / {:.2f}".format(*percentiles_ms(values)) if values else "no samples")
        print(f"{row:<38}" + "".join(f"{c:>30}" for c in cells))
    now = flights["at once (now)"]["rows"]
    for row, what in (("mode change: last event -> its frame", "the frames that carry a new decision"),
                      ("last event -> RC frame at sim iNav", "every batch (a decision that changes nothing waits for "
                       "the next tick's frame)")):
        values = now[row]
        p99 = percentiles_ms(values)[1] if values else float("nan")
        verdict = "met" if values and p99 <= TARGET_EVENT_TO_FRAME_P99_MS else "NOT met"
        print(f"target: last event -> RC frame p99 <= {TARGET_EVENT_TO_FRAME_P99_MS:g} ms, {what}: {verdict} "
              f"({p99:.2f} ms over {len(values)})")
    print(f"\nbaseline: one control period is {period_us / 1000:.1f} ms (rate_hz = {config.control.rate_hz:g}), "
          f"so a decision left to the tick waits up to one period for its frame; batch_ms = "
          f"{config.pipeline.batch_ms:g}. The authors' ROS node published at 5 Hz (200 ms); iNav drops an MSP "
          "override after 200 ms without frames.")
    print(reference_line("after the flights"))
    return 0
