"""`faithpilot bench batch`: one batch of events through every pipeline stage, timed per stage.

The events come from the analytic approach to a pole before a wall (`faithpilot.analytic_scene`), or from a real
recording (`--real`), cut into the flight's batches.

    faithpilot bench batch                 # 10 ms batches of ~20 000 events, after warm-up
    faithpilot bench batch --events 40000 --batches 50
    faithpilot bench batch --real ../shared/data/real/davis240c_roll_disk --calib 200,200,133.7,89.1
"""

from __future__ import annotations

import argparse
import sys
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from faithpilot.analytic_scene import ApproachScene, approach_events, still_imu
from faithpilot.bench.reference import reference_line
from faithpilot.camera import CameraModel
from faithpilot.config import load_config

#: The whole-batch targets of issue 15, ms (median wall): a dense synthetic batch (and its p99), a batch of a real
#: recording.
TARGET_TOTAL_MS = 5.0
TARGET_TOTAL_P99_MS = 8.0
TARGET_REAL_MS = 1.5
#: The analytic approach's batch length unless --batch-ms, ms.
APPROACH_BATCH_MS = 10.0
#: IMU samples handed to a batch from before its start, µs (the gyro history the flight's batcher hands over).
IMU_HISTORY_US = 50_000


def batches(events: np.ndarray, t0_us: int, t1_us: int, batch_us: int):
    """Consecutive [t, t + batch_us) slices of time-sorted events."""
    edges = np.arange(t0_us, t1_us + 1, batch_us)
    cuts = np.searchsorted(events["t_us"], edges)
    for lo, hi, t in zip(cuts[:-1], cuts[1:], edges[:-1]):
        yield t, events[lo:hi]


def _at_least_one(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: at least 1")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="config file (default: built-in defaults)")
    parser.add_argument("--events", type=int, default=20_000, help="events per batch to aim for (default 20000)")
    parser.add_argument("--batch-ms", type=float, default=None,
                        help="batch length, ms (default 10; with --real the config's pipeline.batch_ms)")
    parser.add_argument("--warmup", type=int, default=10, help="batches run before timing (default 10)")
    parser.add_argument("--batches", type=int, default=None,
                        help="timed batches (default 20; with --real every batch after the warm-up)")
    parser.add_argument("--seed", type=int, default=0, help="timestamp jitter seed (default 0)")
    parser.add_argument("--repeats", type=_at_least_one, default=5,
                        help="the batches through a fresh pipeline this many times, the timed ones pooled (default "
                        "5: a p99 of 100 batches)")
    parser.add_argument("--real", default=None, help="time the batches of this recording instead (any format "
                        "`faithpilot replay` reads; target <= %g ms median)" % TARGET_REAL_MS)
    parser.add_argument("--calib", default=None, help="--real: camera intrinsics, a calib.txt or fx,fy,cx,cy px "
                        "(default: the recording's calib.txt, else the config's [camera])")


#: Point counts of the DBSCAN backend comparison, and the calls timed per backend and count.
DBSCAN_POINTS = (40, 400, 4000)
DBSCAN_REPEATS = 7


def _slices(events, imu, t0_us: int, count: int, batch_us: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The first `count` batch_us batches from t0_us: (events, IMU samples from IMU_HISTORY_US before the batch to
    its end)."""
    out = []
    for t, batch in batches(events, t0_us, t0_us + count * batch_us, batch_us):
        out.append((batch, imu[(imu["t_us"] >= t - IMU_HISTORY_US) & (imu["t_us"] < t + batch_us)]))
    return out


def _time_batches(slices, config, warmup: int, repeats: int = 1):
    """Every batch through a fresh pipeline, `repeats` times; per timed batch (pooled) its stage times, CPU time and
    sizes, and the last result."""
    from faithpilot.pipeline.batch import PipelineState, run_batch

    rows, sizes, cpu_s = [], [], []
    for _ in range(repeats):
        state = PipelineState.create(config.pipeline, config.camera)
        for i, (batch, imu_batch) in enumerate(slices):
            cpu0 = time.process_time()
            result = run_batch(batch, imu_batch, state, config.pipeline)
            if i >= warmup:
                # CPU time beside wall time: on a shared machine the wall clock also counts other processes' turns.
                cpu_s.append(time.process_time() - cpu0)
                rows.append(result.stage_times_s)
                sizes.append((result.events_in, result.events_kept, result.flow.size,
                              int((result.labels >= 0).sum()), len(result.obstacles)))
    return rows, np.array(sizes), np.array(cpu_s), result


@contextmanager
def _kernel_clock():
    """Every numba kernel the pipeline's Python code calls (the dispatchers in faithpilot.pipeline modules' globals)
    timed while inside: yields a one-item list accumulating those seconds of the thread's CPU time (CPU, not wall:
    on a shared machine the wall clock also counts other processes' turns). The kernels are compiled with
    nogil=True, so that is the time the pipeline thread lets go of the interpreter lock; the rest of a batch (the
    Python glue between the kernels, numpy calls and numba's argument dispatch included) holds it. Use it after
    the kernels are compiled: a kernel compiled meanwhile would see the wrappers."""
    from numba.core.dispatcher import Dispatcher

    inside_s = [0.0]

    def timed(kernel):
        def call(*args, **kwargs):
            t0 = time.thread_time()
            try:
                return kernel(*args, **kwargs)
            finally:
                inside_s[0] += time.thread_time() - t0
        return call

    patched = [(module, name, value) for module_name, module in list(sys.modules.items())
               if module_name.startswith("faithpilot.pipeline") and module is not None
               for name, value in vars(module).items() if isinstance(value, Dispatcher)]
    try:
        for module, name, kernel in patched:
            setattr(module, name, timed(kernel))
        yield inside_s
    finally:
        for module, name, kernel in patched:
            setattr(module, name, kernel)


def _lock_split(slices, config, warmup: int) -> tuple[float, float]:
    """Median per timed batch of (CPU ms, CPU ms inside numba kernels, i.e. without the interpreter lock)."""
    from faithpilot.pipeline.batch import PipelineState, run_batch

    state = PipelineState.create(config.pipeline, config.camera)
    totals, kernels = [], []
    with _kernel_clock() as inside_s:
        for i, (batch, imu_batch) in enumerate(slices):
            inside_s[0] = 0.0
            t0 = time.thread_time()
            run_batch(batch, imu_batch, state, config.pipeline)
            if i >= warmup:
                totals.append(time.thread_time() - t0)
                kernels.append(inside_s[0])
    return float(np.median(totals) * 1e3), float(np.median(kernels) * 1e3)


def _with_backend(config, backend):
    clustering = config.pipeline.clustering.model_copy(update={"backend": backend})
    return config.model_copy(update={"pipeline": config.pipeline.model_copy(update={"clustering": clustering})})


def _dbscan_comparison(result, config, camera) -> None:
    """Both DBSCAN backends on even subsets of the last batch's clustering features, same eps and min_samples."""
    from faithpilot.pipeline.clustering import candidate_features, dbscan

    settings = config.pipeline.clustering
    _, points = candidate_features(result.flow_derotated, result.ttc_s, settings, camera.width_px, camera.height_px,
                                   ~result.under_flight_level)
    print(f"DBSCAN on the last batch's features (eps {settings.eps:g}, min_samples {settings.min_samples}), "
          f"median of {DBSCAN_REPEATS} calls:")
    print(f"{'points':>8} {'sklearn ms':>11} {'grid ms':>9} {'speed-up':>9}  same labels")
    for n in DBSCAN_POINTS:
        sample = points if len(points) <= n else points[np.arange(n) * len(points) // n]  # an even subset
        ms, out = {}, {}
        for backend in ("sklearn", "grid"):
            times = []
            for _ in range(DBSCAN_REPEATS):
                t0 = time.perf_counter()
                out[backend] = dbscan(sample, settings.eps, settings.min_samples, backend)
                times.append(time.perf_counter() - t0)
            ms[backend] = float(np.median(times) * 1e3)
        same = all(np.array_equal(a, b) for a, b in zip(out["sklearn"], out["grid"]))
        print(f"{len(sample):>8} {ms['sklearn']:>11.3f} {ms['grid']:>9.3f} {ms['sklearn'] / ms['grid']:>8.0f}x  "
              f"{'yes' if same else 'NO'}")


def _approach_slices(args, camera) -> tuple[list, str]:
    """Batches of the analytic approach sized to about args.events events each, and the source's description."""
    batch_us = round((args.batch_ms or APPROACH_BATCH_MS) * 1000)
    # A faster, closer scene than the test's, so that one batch carries up to ~args.events events. Each pixel's event
    # rate is proportional to the speed (fixed depths and cell size), so one probe of the last batch sets the speed;
    # it is capped so that the camera stays short of the pole. Finer checkers would add events but starve the plane
    # fit (a 5x5 patch then straddles checker corners), so the cell stays at 6 px.
    n_total = args.warmup + (20 if args.batches is None else args.batches)
    end_us = n_total * batch_us
    scene = ApproachScene(speed_mps=3.0, pole_depth_m=3.0, wall_left_depth_m=3.3, wall_right_depth_m=4.5, cell_px=6.0)
    n_probe = approach_events(camera, scene, end_us - batch_us, end_us).size
    max_speed_mps = 0.85 * scene.pole_depth_m / (end_us * 1e-6)
    scene = replace(scene, speed_mps=min(max_speed_mps, scene.speed_mps * args.events / max(n_probe, 1)))
    events = approach_events(camera, scene, 0, end_us, jitter_us=20.0, seed=args.seed)
    source = (f"{batch_us / 1000:g} ms batches of the analytic approach: {scene.speed_mps:.1f} m/s, pole at "
              f"{scene.pole_depth_m:g} m, wall at {scene.wall_left_depth_m:g} m (left) / "
              f"{scene.wall_right_depth_m:g} m (right), {scene.cell_px:g} px checker")
    return _slices(events, still_imu(0, end_us), 0, n_total, batch_us), source


def _real_slices(args, config) -> tuple[list, object, str]:
    """The recording's batches (the config's batch_ms unless --batch-ms), the config with its camera, and the
    source's description. ValueError, OSError or ConfigError for a recording or calibration it cannot use."""
    from faithpilot.bench.flow_real import calib_from_spec
    from faithpilot.event_io import read_any
    from faithpilot.replay import dataset_config

    events, imu, extras = read_any(args.real)
    if events.size == 0:
        raise ValueError(f"{args.real}: no events")
    calib, calib_source = calib_from_spec(args.calib, extras.get("calib"))
    config, _ = dataset_config(config, calib, calib_source, None)
    batch_us = round((args.batch_ms or config.pipeline.batch_ms) * 1000)
    t0_us = int(events["t_us"][0])
    available = (int(events["t_us"][-1]) - t0_us) // batch_us
    count = available if args.batches is None else min(available, args.warmup + args.batches)
    if count <= args.warmup:
        raise ValueError(f"{args.real}: {available} whole {batch_us / 1000:g} ms batches, not more than the "
                         f"{args.warmup} of the warm-up")
    source = (f"{batch_us / 1000:g} ms batches of {args.real} ({extras['format']}, camera from "
              f"{calib_source or 'the config [camera] section'})")
    return _slices(events, imu, t0_us, count, batch_us), config, source


def run(args: argparse.Namespace) -> int:
    from faithpilot.config import ConfigError
    from faithpilot.logs import configure_logging
    from faithpilot.pipeline.batch import STAGES

    configure_logging("console", "warning")  # not the decisions' transitions between the table's lines
    config = load_config(args.config)
    if args.real:
        try:
            slices, config, source = _real_slices(args, config)
        except (ValueError, OSError, ConfigError) as exc:
            print(f"faithpilot bench batch: {exc}", file=sys.stderr)
            return 2
        camera = CameraModel.from_settings(config.camera)  # the recording's
        target_ms = TARGET_REAL_MS
    else:
        camera = CameraModel.from_settings(config.camera)
        slices, source = _approach_slices(args, camera)
        target_ms = TARGET_TOTAL_MS
    batch_ms = args.batch_ms or (None if args.real else APPROACH_BATCH_MS)
    if batch_ms:
        # The pipeline as it runs with the slices' length (the fit's load shedding is a rate per batch_ms); a
        # recording without --batch-ms is cut at the config's own.
        config = config.model_copy(update={"pipeline": config.pipeline.model_copy(update={"batch_ms": batch_ms})})

    # The configured DBSCAN backend, then the other one on the same events, for the figures side by side.
    backend = config.pipeline.clustering.backend
    other = "sklearn" if backend == "grid" else "grid"
    rows, sizes, cpu_s, result = _time_batches(slices, config, args.warmup, args.repeats)
    other_rows, _, other_cpu_s, _ = _time_batches(slices, _with_backend(config, other), args.warmup, args.repeats)
    # The same run without the plane fit's load shedding, the figures it is there to beat.
    unshed = config.pipeline.flow.model_copy(update={"max_fits_per_s": 0.0})
    unshed_rows, unshed_sizes, _, _ = _time_batches(
        slices, config.model_copy(update={"pipeline": config.pipeline.model_copy(update={"flow": unshed})}),
        args.warmup, args.repeats)
    print(f"faithpilot bench batch: {len(rows)} timed batches ({args.repeats} x {len(rows) // args.repeats} after "
          f"{args.warmup} warm-up each), one core; {source}")
    print(f"per batch (median): events {np.median(sizes[:, 0]):.0f}, kept {np.median(sizes[:, 1]):.0f}, "
          f"flow vectors {np.median(sizes[:, 2]):.0f}, clustered {np.median(sizes[:, 3]):.0f}, "
          f"obstacles {np.median(sizes[:, 4]):.0f}")
    print(f"last decision: {result.decision.reason}")
    print(f"{'':<12} {'DBSCAN ' + backend + ' (configured)':>21} {'DBSCAN ' + other:>21}")
    print(f"{'stage':<12} {'median ms':>10} {'p99 ms':>10} {'median ms':>10} {'p99 ms':>10}")
    for stage in (*STAGES, "total"):
        ms, other_ms = (np.array([r[stage] for r in rs]) * 1e3 for rs in (rows, other_rows))
        print(f"{stage:<12} {np.median(ms):>10.3f} {np.percentile(ms, 99):>10.3f} {np.median(other_ms):>10.3f} "
              f"{np.percentile(other_ms, 99):>10.3f}")
    cpu_ms, other_cpu_ms = cpu_s * 1e3, other_cpu_s * 1e3
    print(f"{'total CPU':<12} {np.median(cpu_ms):>10.3f} {np.percentile(cpu_ms, 99):>10.3f} "
          f"{np.median(other_cpu_ms):>10.3f} {np.percentile(other_cpu_ms, 99):>10.3f}")
    unshed_ms = np.array([r["total"] for r in unshed_rows]) * 1e3
    print(f"without the fit's load shedding (flow.max_fits_per_s = 0; configured "
          f"{config.pipeline.flow.max_fits_per_s:g}/s at batch_ms {config.pipeline.batch_ms:g}): total "
          f"{np.median(unshed_ms):.3f} ms median, p99 {np.percentile(unshed_ms, 99):.3f} ms, flow vectors "
          f"{np.median(unshed_sizes[:, 2]):.0f}")
    _dbscan_comparison(result, config, camera)
    cpu_ms, kernel_ms = _lock_split(slices, config, args.warmup)
    print(f"interpreter lock ({backend}, CPU, median per batch): held {cpu_ms - kernel_ms:.2f} ms of {cpu_ms:.2f} ms "
          f"({(cpu_ms - kernel_ms) / cpu_ms:.0%}: the Python glue, numpy calls included), released "
          f"{kernel_ms:.2f} ms inside numba kernels")
    print(reference_line())
    totals_ms = np.array([r["total"] for r in rows]) * 1e3
    total_ms, p99_ms = float(np.median(totals_ms)), float(np.percentile(totals_ms, 99))
    verdict = "met" if total_ms <= target_ms else "NOT met"
    print(f"target: total <= {target_ms:g} ms per batch (wall, median, {backend}): {verdict} ({total_ms:.2f} ms)")
    if not args.real:
        verdict = "met" if p99_ms <= TARGET_TOTAL_P99_MS else "NOT met"
        print(f"target: total <= {TARGET_TOTAL_P99_MS:g} ms per batch (wall, p99): {verdict} ({p99_ms:.2f} ms)")
    return 0
