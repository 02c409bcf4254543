"""`faithpilot bench latency`: the flight process against its simulated devices (faithpilot.sim.twin_rig), timed.

Measured: from the host receiving a batch's last event to the next RC frame arriving at the simulated iNav (the
frame that carries the decision of that batch at the latest), p50/p99, under a ~1 M events/s stream; for the
decisions that changed the mode (CRUISE -> AVOID), from the decision to the first frame that rolls; and the control
tick lateness (actual minus scheduled tick time). The stream repeats a pole approach every `--pass-s` so the flight
avoids several times. Two flights in one run: the frame of a mode change at the next tick (before issue 15 item 3)
and at once (`FlightCore.act_on_decision`, now).
"""

from __future__ import annotations

import argparse
import asyncio

import numpy as np

from faithpilot.app import FlightStats
from faithpilot.bench.reference import reference_line
from faithpilot.config import FaithpilotConfig, load_config
from faithpilot.control.state_machine import Mode
from faithpilot.queues import DROPS
from faithpilot.sim.twin_rig import TwinRig, fly_rig
from faithpilot.types import EVENT_DTYPE

# ----- the benchmark ------------------------------------------------------------------------------------------------
def dense_stream(config: FaithpilotConfig, rate_eps: float, duration_s: float, seed: int = 7,
                 pass_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """~`rate_eps` events/s: the pole approach of `bench batch` (at 2 m/s, ending 2 m from the pole) plus uniform
    background events to reach the rate; with `pass_s`, an approach of that length again and again."""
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
    structured = np.concatenate(passes)
    rng = np.random.default_rng(seed)
    n_noise = max(int(rate_eps * duration_s) - len(structured), 0)
    noise = np.zeros(n_noise, dtype=EVENT_DTYPE)
    noise["t_us"] = rng.integers(0, end_us, n_noise)
    noise["x"] = rng.integers(0, camera.width_px, n_noise)
    noise["y"] = rng.integers(0, camera.height_px, n_noise)
    noise["p"] = rng.choice(np.array([-1, 1], dtype=np.int8), n_noise)
    events = np.concatenate([structured, noise])
    events = events[np.argsort(events["t_us"], kind="stable")]
    return events, still_imu(0, end_us)


#: The drop counters of a batch the pipeline never ran: the thread runner's queue, the process runner's ring.
DROPPED_BATCHES = ("pipeline_batches", "pipeline_ring.overwritten")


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
    add_runner_argument(parser)


def add_runner_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runner", choices=("thread", "process"), default=None,
                        help="pipeline.runner for this run (default: the config's)")


def with_runner(config: FaithpilotConfig, runner: str | None) -> FaithpilotConfig:
    """The config with pipeline.runner set to `runner` (unchanged for None)."""
    if runner is None:
        return config
    return config.model_copy(update={"pipeline": config.pipeline.model_copy(update={"runner": runner})})


def measure(config: FaithpilotConfig, events, imu, total_s: float, warmup_s: float, frame_at_decision: bool) -> dict:
    """One flight on the twins; its figures (lists of µs) by measure, and a summary line."""
    async def main():
        rig = TwinRig(config, events, imu)
        try:
            code, process = await fly_rig(rig, total_s, stats=FlightStats(keep_all=True),
                                          frame_at_decision=frame_at_decision)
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
    change_us = []
    for t in process.core.history:
        if t.source is Mode.CRUISE and t.target is Mode.AVOID and t.t_us >= t_start_us:
            decision_us = decisions_us[np.searchsorted(decisions_us, t.t_us, side="right") - 1]
            k = np.searchsorted(rolling_us, decision_us)
            if k < len(rolling_us):
                change_us.append(rolling_us[k] - decision_us)
    summary = (f"exit {code}, mode at end {process.core.mode.value}, "
               f"{stats.totals['events'] / total_s / 1e6:.2f} M events/s delivered, "
               f"batches dropped {dropped_batches(drops_before)}, "
               f"{len(latencies)} batches and {len(change_us)} mode changes measured")
    return {"summary": summary, "rows": {
        "last event -> decision (pipeline)": pipeline_us,
        "last event -> RC frame at sim iNav": latencies,
        "mode change: decision -> its frame": change_us,
        "control tick lateness": [v for t, v in stats.tick_log if t >= t_start_us],
    }}


def run(args) -> int:
    from faithpilot.logs import configure_logging

    configure_logging("console", "warning")
    config = with_runner(load_config(args.config), args.runner)
    period_us = 1e6 / config.control.rate_hz
    total_s = args.warmup_s + args.seconds
    print(f"generating and encoding {total_s:g} s of a {args.rate / 1e6:.2f} M events/s stream; pipeline.runner "
          f"{config.pipeline.runner} ...", flush=True)
    print(reference_line(), flush=True)
    events, imu = dense_stream(config, args.rate, total_s + 0.5, pass_s=args.pass_s)
    flights = {}
    for name, at_decision in (("at the tick (before)", False), ("at once (now)", True)):
        flights[name] = measure(config, events, imu, total_s, args.warmup_s, at_decision)
        print(f"flight, a mode change's frame {name}: {flights[name]['summary']}", flush=True)
    header = "".join(f"{name:>30}" for name in flights)
    print(f"\n{'':<38}{header}\n{'measure':<38}" + f"{'p50 / p99 / max ms':>30}" * len(flights))
    for row in next(iter(flights.values()))["rows"]:
        cells = []
        for flight in flights.values():
            values = flight["rows"][row]
            cells.append("{:.2f} / {:.2f} / {:.2f}".format(*percentiles_ms(values)) if values else "no samples")
        print(f"{row:<38}" + "".join(f"{c:>30}" for c in cells))
    print(f"\nbaseline: one control period is {period_us / 1000:.1f} ms (rate_hz = {config.control.rate_hz:g}), "
          f"so a decision left to the tick waits up to one period for its frame; batch_ms = "
          f"{config.pipeline.batch_ms:g}. The authors' ROS node published at 5 Hz (200 ms); iNav drops an MSP "
          "override after 200 ms without frames.")
    print(reference_line("after the flights"))
    return 0
