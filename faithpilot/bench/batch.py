"""`faithpilot bench batch`: one batch of events through every pipeline stage, timed per stage.

The events come from the analytic approach to a pole before a wall (`faithpilot.analytic_scene`).

    faithpilot bench batch                 # 10 ms batches of ~20 000 events, after warm-up
    faithpilot bench batch --events 40000 --batches 50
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

#: The whole-batch target of the task, ms.
TARGET_TOTAL_MS = 5.0


def batches(events: np.ndarray, t0_us: int, t1_us: int, batch_us: int):
    """Consecutive [t, t + batch_us) slices of time-sorted events."""
    edges = np.arange(t0_us, t1_us + 1, batch_us)
    cuts = np.searchsorted(events["t_us"], edges)
    for lo, hi, t in zip(cuts[:-1], cuts[1:], edges[:-1]):
        yield t, events[lo:hi]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="config file (default: built-in defaults)")
    parser.add_argument("--events", type=int, default=20_000, help="events per batch to aim for (default 20000)")
    parser.add_argument("--batch-ms", type=float, default=10.0, help="batch length, ms (default 10)")
    parser.add_argument("--warmup", type=int, default=10, help="batches run before timing (default 10)")
    parser.add_argument("--batches", type=int, default=20, help="timed batches (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="timestamp jitter seed (default 0)")


#: Point counts of the DBSCAN backend comparison, and the calls timed per backend and count.
DBSCAN_POINTS = (40, 400, 4000)
DBSCAN_REPEATS = 7


def _time_batches(events, imu, config, args, batch_us):
    """Every batch through a fresh pipeline; per timed batch its stage times, CPU time and sizes, and the last result."""
    from faithpilot.pipeline.batch import PipelineState, run_batch

    state = PipelineState.create(config.pipeline, config.camera)
    rows, sizes, cpu_s = [], [], []
    for i, (t, batch) in enumerate(batches(events, 0, (args.warmup + args.batches) * batch_us, batch_us)):
        imu_batch = imu[(imu["t_us"] >= t - 50_000) & (imu["t_us"] < t + batch_us)]
        cpu0 = time.process_time()
        result = run_batch(batch, imu_batch, state, config.pipeline)
        if i >= args.warmup:
            # CPU time beside wall time: on a shared machine the wall clock also counts other processes' turns.
            cpu_s.append(time.process_time() - cpu0)
            rows.append(result.stage_times_s)
            sizes.append((result.events_in, result.events_kept, result.flow.size, int((result.labels >= 0).sum()),
                          len(result.obstacles)))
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


def _lock_split(events, imu, config, args, batch_us) -> tuple[float, float]:
    """Median per timed batch of (CPU ms, CPU ms inside numba kernels, i.e. without the interpreter lock)."""
    from faithpilot.pipeline.batch import PipelineState, run_batch

    state = PipelineState.create(config.pipeline, config.camera)
    totals, kernels = [], []
    with _kernel_clock() as inside_s:
        for i, (t, batch) in enumerate(batches(events, 0, (args.warmup + args.batches) * batch_us, batch_us)):
            imu_batch = imu[(imu["t_us"] >= t - 50_000) & (imu["t_us"] < t + batch_us)]
            inside_s[0] = 0.0
            t0 = time.thread_time()
            run_batch(batch, imu_batch, state, config.pipeline)
            if i >= args.warmup:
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


def run(args: argparse.Namespace) -> int:
    from faithpilot.pipeline.batch import STAGES

    config = load_config(args.config)
    camera = CameraModel.from_settings(config.camera)
    batch_us = int(round(args.batch_ms * 1000))
    # A faster, closer scene than the test's, so that one batch carries up to ~args.events events. Each pixel's event
    # rate is proportional to the speed (fixed depths and cell size), so one probe of the last batch sets the speed;
    # it is capped so that the camera stays short of the pole. Finer checkers would add events but starve the plane
    # fit (a 5x5 patch then straddles checker corners), so the cell stays at 6 px.
    n_total = args.warmup + args.batches
    end_us = n_total * batch_us
    scene = ApproachScene(speed_mps=3.0, pole_depth_m=3.0, wall_left_depth_m=3.3, wall_right_depth_m=4.5, cell_px=6.0)
    n_probe = approach_events(camera, scene, end_us - batch_us, end_us).size
    max_speed_mps = 0.85 * scene.pole_depth_m / (end_us * 1e-6)
    scene = replace(scene, speed_mps=min(max_speed_mps, scene.speed_mps * args.events / max(n_probe, 1)))
    events = approach_events(camera, scene, 0, end_us, jitter_us=20.0, seed=args.seed)
    imu = still_imu(0, end_us)

    # The configured DBSCAN backend, then the other one on the same events, for the figures side by side.
    backend = config.pipeline.clustering.backend
    other = "sklearn" if backend == "grid" else "grid"
    rows, sizes, cpu_s, result = _time_batches(events, imu, config, args, batch_us)
    other_rows, _, other_cpu_s, _ = _time_batches(events, imu, _with_backend(config, other), args, batch_us)
    print(f"faithpilot bench batch: {args.batches} timed {args.batch_ms:g} ms batches after {args.warmup} warm-up, "
          f"one core; scene: {scene.speed_mps:.1f} m/s, pole at {scene.pole_depth_m:g} m, wall at "
          f"{scene.wall_left_depth_m:g} m (left) / {scene.wall_right_depth_m:g} m (right), {scene.cell_px:g} px checker")
    print(f"per batch (median): events {np.median(sizes[:, 0]):.0f}, kept {np.median(sizes[:, 1]):.0f}, "
          f"flow vectors {np.median(sizes[:, 2]):.0f}, clustered {np.median(sizes[:, 3]):.0f}, "
          f"obstacles {np.median(sizes[:, 4]):.0f}")
    print(f"last decision: {result.decision.reason}")
    print(f"{'':<12} {'DBSCAN ' + backend + ' (configured)':>21} {'DBSCAN ' + other:>21}")
    print(f"{'stage':<12} {'median ms':>10} {'max ms':>10} {'median ms':>10} {'max ms':>10}")
    for stage in (*STAGES, "total"):
        ms, other_ms = (np.array([r[stage] for r in rs]) * 1e3 for rs in (rows, other_rows))
        print(f"{stage:<12} {np.median(ms):>10.3f} {ms.max():>10.3f} {np.median(other_ms):>10.3f} {other_ms.max():>10.3f}")
    cpu_ms, other_cpu_ms = cpu_s * 1e3, other_cpu_s * 1e3
    print(f"{'total CPU':<12} {np.median(cpu_ms):>10.3f} {cpu_ms.max():>10.3f} {np.median(other_cpu_ms):>10.3f} "
          f"{other_cpu_ms.max():>10.3f}")
    _dbscan_comparison(result, config, camera)
    cpu_ms, kernel_ms = _lock_split(events, imu, config, args, batch_us)
    print(f"interpreter lock ({backend}, CPU, median per batch): held {cpu_ms - kernel_ms:.2f} ms of {cpu_ms:.2f} ms "
          f"({(cpu_ms - kernel_ms) / cpu_ms:.0%}: the Python glue, numpy calls included), released "
          f"{kernel_ms:.2f} ms inside numba kernels")
    print(reference_line())
    total_ms = float(np.median([r["total"] for r in rows]) * 1e3)
    verdict = "met" if total_ms <= TARGET_TOTAL_MS else "NOT met"
    print(f"target: total <= {TARGET_TOTAL_MS:g} ms per batch (wall, median, {backend}): {verdict} ({total_ms:.2f} ms)")
    return 0
