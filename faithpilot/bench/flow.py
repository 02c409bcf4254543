"""`faithpilot bench flow`: plane-fit throughput and normal-flow accuracy on analytic moving edges.

The events are exact (`moving_edges`): straight edges translating at a known normal velocity in the undistorted
image, one event per raw pixel per edge crossing, with Gaussian timestamp jitter. Throughput is measured on one
core after warm-up; accuracy is the median relative speed error per speed and orientation.

    faithpilot bench flow                    # throughput + accuracy table
    faithpilot bench flow --compile-check    # also: first-compile time, then a second process loading the cache
    faithpilot bench flow --real DIR --calib fx,fy,cx,cy [--against KEY=VALUE]   # real rotation, gyro truth
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from faithpilot.bench import flow_real
from faithpilot.camera import CameraModel
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.pipeline.settings import FlowSettings
from faithpilot.types import make_events

#: The authors' C++ plane fit (dvs_of) on these machines, events/s: the baseline quoted in the task.
BASELINE_EVENTS_PER_S = 1.1e6
TARGET_EVENTS_PER_S = 2.0e6
TARGET_MEDIAN_SPEED_ERROR = 0.03

SPEEDS_PX_PER_S = (100.0, 300.0, 1000.0, 3000.0)
ANGLES_DEG = (0.0, 30.0, 60.0, 90.0, 135.0, 225.0, 300.0)


def pixel_grid(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Every raw pixel's (x, y), flattened, x-major like the undistortion table."""
    xs, ys = np.meshgrid(np.arange(camera.width_px), np.arange(camera.height_px), indexing="ij")
    return xs.ravel(), ys.ravel()


def jittered_events(
    t_us: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray, jitter_us: float, seed: int
) -> np.ndarray:
    """Exact crossing times (float µs) -> time-sorted EVENT_DTYPE with Gaussian jitter of jitter_us (seeded)."""
    if jitter_us > 0:
        t_us = t_us + np.random.default_rng(seed).normal(0.0, jitter_us, t_us.shape[0])
    t = np.rint(t_us).astype(np.int64)
    order = np.argsort(t, kind="stable")
    return make_events(t[order], x[order], y[order], p[order])


def moving_edges(
    camera: CameraModel,
    normal_angle_rad: float,
    speed_px_per_s: float,
    duration_us: int,
    period_px: float = 16.0,
    jitter_us: float = 0.0,
    seed: int = 0,
    events_per_crossing: int = 1,
) -> np.ndarray:
    """Straight edges with unit normal n = (cos a, sin a), moving along n at speed_px_per_s in undistorted px.

    Edge k sits at n.(q - c) = s t - k period/2 (q undistorted position, c the principal point), ON for even k,
    OFF for odd k, so the true normal flow everywhere is speed * n. Events in [0, duration_us), time-sorted.
    events_per_crossing > 1: a high-contrast edge, whose brightness step is several contrast thresholds, fires that
    many events at a pixel, evenly over the time the edge takes to sweep one pixel (as the event simulator and a
    real sensor do); the crossing time is the first of them."""
    if events_per_crossing < 1:
        raise ValueError(f"events_per_crossing = {events_per_crossing}: need at least one")
    ux, uy = camera.undistortion_table_px
    xs, ys = pixel_grid(camera)
    w = np.cos(normal_angle_rad) * (ux[xs, ys] - camera.cx_px) + np.sin(normal_angle_rad) * (uy[xs, ys] - camera.cy_px)
    half = period_px / 2.0
    reach_px = speed_px_per_s * duration_us * 1e-6
    ts, xo, yo, po = [], [], [], []
    for k in range(int(np.floor(w.min() / half)) - 1, int(np.ceil((w.max() + reach_px) / half)) + 1):
        # Edge k crosses the pixel when s t = w + k half.
        crossing_us = (w + k * half) / speed_px_per_s * 1e6
        for j in range(events_per_crossing):
            t = crossing_us + j / events_per_crossing / speed_px_per_s * 1e6
            hit = (t >= 0) & (t < duration_us)
            ts.append(t[hit])
            xo.append(xs[hit])
            yo.append(ys[hit])
            po.append(np.full(int(hit.sum()), 1 if k % 2 == 0 else -1, dtype=np.int8))
    columns = [np.concatenate(c) for c in (ts, xo, yo, po)]
    return jittered_events(*columns, jitter_us, seed)


def median_speed_error(flow: np.ndarray, speed_px_per_s: float) -> float:
    return float(np.median(np.abs(np.hypot(flow["u"], flow["v"]) - speed_px_per_s)) / speed_px_per_s)


def throughput_events_per_s(events: np.ndarray, settings: FlowSettings, camera: CameraModel, repeats: int) -> float:
    """Best of `repeats` runs over the whole stream from an empty SAE, wrapper included, after a warm-up."""
    normal_flow(events[:2000], FlowState.create(camera.width_px, camera.height_px), settings, camera)
    best_s = np.inf
    for _ in range(repeats):
        state = FlowState.create(camera.width_px, camera.height_px)
        start = time.perf_counter()
        normal_flow(events, state, settings, camera)
        best_s = min(best_s, time.perf_counter() - start)
    return events.shape[0] / best_s


def accuracy_table(
    settings: FlowSettings, camera: CameraModel, jitter_us: float, travel_px: float, events_per_crossing: int = 1
) -> dict[tuple[float, float], tuple[float, float]]:
    """(speed, angle) -> (median relative speed error, fraction of events with a vector)."""
    table = {}
    for speed in SPEEDS_PX_PER_S:
        for angle in ANGLES_DEG:
            duration_us = int(travel_px / speed * 1e6)
            events = moving_edges(camera, np.radians(angle), speed, duration_us, jitter_us=jitter_us, seed=int(angle),
                                  events_per_crossing=events_per_crossing)
            flow = normal_flow(events, FlowState.create(camera.width_px, camera.height_px), settings, camera)
            table[speed, angle] = (median_speed_error(flow, speed), flow.shape[0] / max(events.shape[0], 1))
    return table


def _first_call_s() -> float:
    """Time the first call of every pipeline-front kernel (compile, or load from the numba cache)."""
    from faithpilot.pipeline.derotation import derotate, rotational_flow
    from faithpilot.pipeline.noise import NoiseState, filter_noise
    from faithpilot.pipeline.settings import NoiseSettings

    camera = CameraModel()
    events = moving_edges(camera, 0.3, 500.0, 5_000)
    start = time.perf_counter()
    filter_noise(events, NoiseState.create(camera.width_px, camera.height_px), NoiseSettings())
    flow = normal_flow(events, FlowState.create(camera.width_px, camera.height_px), FlowSettings(), camera)
    derotate(flow, np.array([0.1, 0.2, 0.3]), camera)
    rotational_flow(np.zeros(3), np.zeros(3), np.array([0.1, 0.2, 0.3]), camera)
    return time.perf_counter() - start


def compile_check() -> tuple[float, float]:
    """First-call time in a process with an empty numba cache, then in a second process reading that cache."""
    code = "from faithpilot.bench.flow import _first_call_s; print(_first_call_s())"
    with tempfile.TemporaryDirectory() as cache_dir:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
        command = [sys.executable, "-c", code]
        runs = [float(subprocess.run(command, env=env, check=True, capture_output=True, text=True).stdout) for _ in range(2)]
    return runs[0], runs[1]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--speed", type=float, default=1000.0, help="edge speed of the throughput stream, px/s")
    parser.add_argument("--duration-ms", type=float, default=200.0, help="length of the throughput stream, ms")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs (the best is reported)")
    parser.add_argument("--jitter-us", type=float, default=20.0, help="timestamp jitter (Gaussian sigma), µs")
    parser.add_argument("--travel-px", type=float, default=40.0, help="distance each accuracy case's edges travel, px")
    parser.add_argument("--events-per-crossing", type=int, default=1,
                        help="accuracy cases: events each edge fires per pixel (a high-contrast edge fires several)")
    parser.add_argument("--compile-check", action="store_true", help="also time the first compile and a cached start")
    flow_real.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.real is not None:
        return flow_real.run_real(args)
    if args.repeats < 1 or args.duration_ms <= 0 or args.speed <= 0 or args.travel_px <= 0 or args.events_per_crossing < 1:
        print("faithpilot bench flow: --repeats, --duration-ms, --speed, --travel-px, --events-per-crossing must be "
              "positive", file=sys.stderr)
        return 2
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, as the target is stated
    camera = CameraModel()
    settings = FlowSettings()
    events = moving_edges(camera, 0.4, args.speed, int(args.duration_ms * 1000), jitter_us=args.jitter_us, seed=1)
    rate = throughput_events_per_s(events, settings, camera, args.repeats)
    table = accuracy_table(settings, camera, args.jitter_us, args.travel_px, args.events_per_crossing)
    overall = float(np.median([err for err, _ in table.values()]))
    if args.events_per_crossing > 1:
        # What the burst rule buys: the same edges with every pixel stamped by its newest event.
        stamped_last = accuracy_table(settings.model_copy(update={"burst_gap_us": 0}), camera, args.jitter_us,
                                      args.travel_px, args.events_per_crossing)
        overall_last = float(np.median([err for err, _ in stamped_last.values()]))

    print(f"plane fit on {events.shape[0]} events ({args.speed:g} px/s edges, jitter {args.jitter_us:g} µs), one core")
    print(f"{'':28}{'faithpilot':>14}{'baseline':>14}{'target':>12}")
    baseline, target = BASELINE_EVENTS_PER_S / 1e6, TARGET_EVENTS_PER_S / 1e6
    print(f"{'throughput, M events/s':28}{rate / 1e6:14.2f}{baseline:14.2f}{target:>12.1f}")
    print(f"{'median speed error, %':28}{overall * 100:14.2f}{'n/a':>14}{TARGET_MEDIAN_SPEED_ERROR * 100:>12.1f}")
    if args.events_per_crossing > 1:
        print(f"  ({args.events_per_crossing} events per pixel crossing; without the burst rule, each pixel stamped by "
              f"its newest event: {overall_last * 100:.2f} %)")
    print("  (baseline: the authors' C++ dvs_of plane fit, ~1.1 M events/s on these machines; no accuracy figure)")
    print()
    print("median speed error % (fraction of events with a vector) per speed and normal direction")
    print(f"{'px/s':>7}" + "".join(f"{a:>13.0f}°" for a in ANGLES_DEG))
    for speed in SPEEDS_PX_PER_S:
        cells = "".join(f"{table[speed, a][0] * 100:7.2f} ({table[speed, a][1]:.2f})" for a in ANGLES_DEG)
        print(f"{speed:7.0f}{cells}")
    if args.compile_check:
        first_s, cached_s = compile_check()
        print()
        print(f"first call of the noise/flow/derotation kernels: {first_s:.2f} s with an empty numba cache, "
              f"{cached_s:.2f} s in a second process (cache loaded)")
    return 0
