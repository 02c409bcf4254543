"""`faithpilot bench foe`: the four FOE estimators on synthetic normal flow with a known FOE (the paper's Table I).

Every method sees the identical field per trial. Course error: the angle between the true and the estimated ray
through the pinhole model. Time: CPU time of this thread (one core) for the call, cleaning included, per 1000
vectors, after a warm-up (numba compiled), as the median and the minimum over trials; CPU time rather than wall
time so that other processes on the machine do not count.
`--kalman` runs FAITH along a time series of fields from a swaying course, with and without the FoeTracker.
`--rendered` hands over to faithpilot.bench.foe_rendered (event-camera simulation through the real pipeline).
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import dataclass, field

import numpy as np
import structlog

from faithpilot.bench.synthetic_flow import SCENES, FlowNoise, course_error_deg, make_field
from faithpilot.camera import CameraModel
from faithpilot.pipeline.foe import METHODS, FoeTracker, HalfplaneMemory, estimate_vectors
from faithpilot.pipeline.foe.geometry import clean_vectors
from faithpilot.pipeline.settings import FoeSettings

log = structlog.get_logger()

#: The paper's figures (simulated scenes, Table I) and its MATLAB timing, printed beside ours.
PAPER_ERROR = {"faith": "4.84 ± 2.53", "faith+fallback": "", "nesw": "9.97", "intersections": "17.39",
               "halfplanes": "5.66"}
PAPER_TIMING = "paper: MATLAB FAITH 10 ms per 1000 vectors"
#: Table rows: FAITH as the paper ran it, FAITH with our unbounded fallback, and the three baselines.
ROWS = ("faith", "faith+fallback", "nesw", "intersections", "halfplanes")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes and the estimators (default 0)")
    parser.add_argument("--scenes", nargs="+", default=None,
                        help=f"scenes to run (synthetic: {', '.join(SCENES)}; default all); passed on with --rendered")
    parser.add_argument("--trials", type=int, default=100, help="flow fields per scene (default 100)")
    parser.add_argument("--vectors", type=int, default=1000, help="flow vectors per field (default 1000)")
    parser.add_argument("--iterations", type=int, default=100, help="FAITH RANSAC iterations (default 100, the paper's)")
    parser.add_argument("--noise-deg", type=float, default=5.0, help="std of the flow-direction noise, deg (default 5)")
    parser.add_argument("--magnitude-noise", type=float, default=0.1, help="relative std of the flow speed (default 0.1)")
    parser.add_argument("--outliers", type=float, default=0.05, help="fraction of random outlier vectors (default 0.05)")
    parser.add_argument("--fail-deg", type=float, default=15.0, help="course error counted as a failure, deg (default 15)")
    parser.add_argument("--csv", metavar="OUT", default=None, help="write one row per trial and method to this CSV")
    parser.add_argument("--kalman", action="store_true", help="also show the Kalman filter on a time series of fields")
    parser.add_argument("--rendered", action="store_true",
                        help="rendered event-camera scenes through the real pipeline (faithpilot.bench.foe_rendered)")
    parser.add_argument("--trajectories", type=int, default=8, help="--rendered: trajectories per scene (default 8)")
    parser.add_argument("--jobs", type=int, default=1, help="--rendered: worker processes (default 1)")
    parser.add_argument("--plot", metavar="PATH", default=None, help="--rendered: write a PNG plot here")
    parser.add_argument("--pixels", choices=("new", "clean", "both"), default="new",
                        help="--rendered: the simulator's default, calibrated pixels (new), the ideal pixel "
                             "(EventSimSettings.clean_pixels()), or both side by side")


@dataclass
class Tally:
    errors_deg: list[float] = field(default_factory=list)
    ms_per_1000: list[float] = field(default_factory=list)
    failures: int = 0
    low_confidence: int = 0
    #: Trials where `bounded` agreed with the truth (the true FOE inside the image).
    bounded_right: int = 0


def _settings(args) -> dict[str, FoeSettings]:
    base = FoeSettings(iterations=args.iterations, max_vectors=max(args.vectors, 10), fallback_when_unbounded=False)
    out = {m: base.model_copy(update={"method": m}) for m in METHODS}
    out["faith+fallback"] = base.model_copy(update={"fallback_when_unbounded": True})
    return out


def _run_scene(scene: str, args, camera: CameraModel, settings: dict[str, FoeSettings], writer) -> dict[str, Tally]:
    rng = np.random.default_rng([args.seed, SCENES.index(scene)])
    noise = FlowNoise(args.noise_deg, args.magnitude_noise, args.outliers)
    fields = [make_field(rng, camera, scene, rng.uniform(-30.0, 30.0), rng.uniform(-10.0, 10.0), args.vectors, noise)
              for _ in range(args.trials)]
    tallies = {row: Tally() for row in ROWS}
    # Method by method over the same fields, so each one's timing runs with its own code and data warm.
    for row in ROWS:
        tally = tallies[row]
        for trial, fld in enumerate(fields):
            # Cleaning is timed too: the public path does it on every batch.
            start_ns = time.thread_time_ns()
            vec = clean_vectors(fld.flow["x"], fld.flow["y"], fld.flow["u"], fld.flow["v"])
            result = estimate_vectors(vec, settings[row], args.seed * 100_003 + trial)
            elapsed_s = (time.thread_time_ns() - start_ns) * 1e-9
            error = float(course_error_deg(camera, result.x_px, result.y_px, fld.foe_x_px, fld.foe_y_px))
            tally.errors_deg.append(error)
            tally.ms_per_1000.append(elapsed_s * 1e3 / max(result.n_vectors, 1) * 1000.0)
            tally.failures += error > args.fail_deg
            tally.low_confidence += result.low_confidence
            tally.bounded_right += result.bounded == (0.0 < fld.foe_x_px < camera.width_px
                                                      and 0.0 < fld.foe_y_px < camera.height_px)
            if writer is not None:
                writer.writerow([scene, row, trial, f"{fld.course_deg:.3f}", f"{fld.elevation_deg:.3f}",
                                 f"{fld.foe_x_px:.3f}", f"{fld.foe_y_px:.3f}", f"{result.x_px:.3f}",
                                 f"{result.y_px:.3f}", f"{error:.4f}", result.bounded, result.side or "",
                                 result.low_confidence, result.n_vectors, f"{tally.ms_per_1000[-1]:.5f}"])
    return tallies


def _warm_up(camera: CameraModel, settings: dict[str, FoeSettings]) -> None:
    fld = make_field(np.random.default_rng(0), camera, "dense", 5.0, 0.0, 200)
    vec = clean_vectors(fld.flow["x"], fld.flow["y"], fld.flow["u"], fld.flow["v"])
    for row in ROWS:
        estimate_vectors(vec, settings[row], 0)


def print_table(results: dict[str, dict[str, Tally]], args) -> None:
    print(f"FOE estimators on synthetic normal flow: {args.trials} fields per scene, {args.vectors} vectors, "
          f"direction noise {args.noise_deg}°, speed noise {args.magnitude_noise:.0%}, outliers {args.outliers:.0%}, "
          f"FAITH {args.iterations} iterations, seed {args.seed}")
    header = (f"{'scene':<12} {'method':<15} {'course error °':>16} {'median °':>9} {'fail>' + format(args.fail_deg, 'g') + '°':>9} "
              f"{'low conf':>8} {'bounded ok':>10} {'CPU ms/1000':>12} {'(min)':>7}   {'paper °':>11}")
    print(header)
    print("-" * len(header))
    for scene, tallies in results.items():
        for row in ROWS:
            t = tallies[row]
            e = np.asarray(t.errors_deg)
            ms = np.asarray(t.ms_per_1000)
            print(f"{scene:<12} {row:<15} {e.mean():>8.2f} ± {e.std():<5.2f} {np.median(e):>9.2f} {t.failures:>9d} "
                  f"{t.low_confidence:>8d} {t.bounded_right / e.size:>10.0%} {np.median(ms):>12.3f} {ms.min():>7.3f}   {PAPER_ERROR[row]:>11}")
    print("bounded ok: the method's bounded flag agrees with whether the true FOE lies inside the image")
    print(PAPER_TIMING + "; target here: FAITH ≤ 0.1 ms per 1000 vectors at 100 iterations on one core")


def run_kalman(args, camera: CameraModel, scenes: list[str]) -> None:
    """FAITH along a swaying course (batches of 20 ms over 6 s), raw and through the FoeTracker; beside it the
    half-plane map with its memory across batches, the baseline's own way of smoothing over time."""
    settings = FoeSettings(iterations=args.iterations, fallback_when_unbounded=False)
    map_settings = settings.model_copy(update={"method": "halfplanes"})
    noise = FlowNoise(args.noise_deg, args.magnitude_noise, args.outliers)
    period_us, steps = 20_000, 300
    print(f"\nKalman follow-up: course 15°·sin(2π t/4 s), elevation 3°·sin(2π t/3 s), {steps} batches of "
          f"{period_us // 1000} ms, {args.vectors // 2} vectors each; process noise "
          f"{settings.kalman_process_noise_px_per_s2:g} px/s², measurement noise {settings.kalman_measurement_noise_px:g} px; "
          f"half-plane map decay {map_settings.halfplane_decay_s:g} s")
    print(f"{'scene':<12} {'estimate':<18} {'course error °':>16} {'jitter ° (rms step)':>20}")
    for scene in scenes:
        rng = np.random.default_rng([args.seed, 7, SCENES.index(scene)])
        tracker = FoeTracker(settings)
        memory = HalfplaneMemory()
        names = ("faith", "faith+kalman", "halfplanes+memory")
        errors = {name: [] for name in names}
        courses = {name: [] for name in names}
        truth = []
        for step in range(steps):
            t_us = step * period_us
            course_deg = 15.0 * np.sin(2 * np.pi * t_us / 4e6)
            elevation_deg = 3.0 * np.sin(2 * np.pi * t_us / 3e6)
            fld = make_field(rng, camera, scene, course_deg, elevation_deg, args.vectors // 2, noise, t_us=t_us)
            vec = clean_vectors(fld.flow["x"], fld.flow["y"], fld.flow["u"], fld.flow["v"])
            raw = estimate_vectors(vec, settings, args.seed * 100_003 + step)
            filtered = tracker.update(raw, t_us)
            mapped = estimate_vectors(vec, map_settings, None, memory=memory, t_us=t_us)
            truth.append(course_deg)
            for name, res in zip(names, (raw, filtered, mapped)):
                errors[name].append(float(course_error_deg(camera, res.x_px, res.y_px, fld.foe_x_px, fld.foe_y_px)))
                courses[name].append(float(np.degrees(np.arctan((res.x_px - camera.cx_px) / camera.fx_px))))
        for name in errors:
            e = np.asarray(errors[name])
            # Jitter: frame-to-frame change of the estimated course beyond the true change.
            jitter = np.sqrt(np.mean((np.diff(courses[name]) - np.diff(truth)) ** 2))
            print(f"{scene:<12} {name:<18} {e.mean():>8.2f} ± {e.std():<5.2f} {jitter:>20.2f}")
    print("note: every batch draws a fresh texture, which flatters the accumulating map (real edges persist between "
          "batches, so their constraints repeat rather than add up)")


def run(args) -> int:
    if args.rendered:
        from faithpilot.bench import foe_rendered

        return int(foe_rendered.run_rendered(args) or 0)
    scenes = args.scenes or list(SCENES)
    unknown = [s for s in scenes if s not in SCENES]
    if unknown:
        print(f"unknown scene(s) {unknown}; synthetic scenes are {', '.join(SCENES)}")
        return 2
    if args.trials < 1 or args.vectors < 2:
        print("--trials must be ≥ 1 and --vectors ≥ 2")
        return 2
    camera = CameraModel()
    settings = _settings(args)
    _warm_up(camera, settings)
    out = open(args.csv, "w", newline="", encoding="utf-8") if args.csv else None
    try:
        writer = csv.writer(out) if out else None
        if writer:
            writer.writerow(["scene", "method", "trial", "course_deg", "elevation_deg", "true_x_px", "true_y_px",
                             "x_px", "y_px", "error_deg", "bounded", "side", "low_confidence", "n_vectors",
                             "ms_per_1000_vectors"])
        results = {scene: _run_scene(scene, args, camera, settings, writer) for scene in scenes}
    finally:
        if out:
            out.close()
    print_table(results, args)
    if args.kalman:
        run_kalman(args, camera, scenes)
    log.info("bench_foe_done", scenes=scenes, trials=args.trials, csv=args.csv)
    return 0
