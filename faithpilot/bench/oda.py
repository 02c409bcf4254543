"""`faithpilot bench oda`: the paper's real-data case on rendered pixels. Each ODA trial is rendered along its real
motion-capture flight (faithpilot.sim.oda.render_trial: the arena with the trial's pole, the camera on the mocap
pose through OdaTrajectory's mount) and replayed through the pipeline as `faithpilot replay` plays an ODA folder
(faithpilot.replay.replay_dataset: 20 ms batches, gyro bias from the still stretch, derotation, FAITH); every
batch's FOE is scored against the mocap course.

Scoring. The onboard FAITH of the paper publishes the FOE's x only (`/FoEx`, ../shared/reference/faith_reference.md
§2), so the paper's real-data figure is a *horizontal* course error; the paper's text on how it was averaged was not
available here, so the definition used is stated: per batch, the horizontal course is the azimuth of the FOE's
ray in the camera frame, atan((x - cx) / fx) on undistorted pixels, and the horizontal error is the absolute
difference of the estimated and the true azimuth, deg; the vertical error the same with the elevation,
atan2((y - cy) / fy, hypot((x - cx) / fx, 1)). The truth is the mocap velocity in the camera frame at the batch's
end (faithpilot.sim.trajectory.foe_truth, the time replay_dataset scores at). Scored: the batches where the FOE is
estimated (not where the estimator had none, replay's "none"; FAITH keeps a clamped point when the feasible area
is open, as the paper's did, and that is scored) and
the camera moves forward at ≥ MIN_SPEED_MPS (below it the mocap course is noise: the drone hovers before its
run). Mean, std and median over those batches, per trial and over all of them. Two FOE schedules are scored: the
pipeline's FOE of every batch ("batch", what the flight decides on) and the paper's ("5 Hz": its foe_estimator ran
FAITH at most at 5 Hz on every vector since its last run, so FAITH here runs once per PAPER_FOE_PERIOD_MS on all
the derotated flow of those batches, scored against the course at the window's last batch).

IMU. `--imu trial` feeds the trial's recorded imu.csv (what `faithpilot replay` on a simulate_trial folder derotated
with until that folder's imu.csv became the rendered path's, faithpilot.sim.oda);
`--imu render` feeds an IMU simulated from the same smoothed mocap path the events were rendered along
(faithpilot.sim.imu_sim, sim.toml's noise and bias). The rendered events rotate as the *smoothed* mocap attitude
does, which the recorded gyro does not follow (on trial 3 it has no still stretch for its bias, ~2.5 °/s on two
axes, and 33 °/s std about the lens axis against the smoothed path's 5.5), so only the rendered IMU derotates
rendered events consistently; `--imu both` shows the two.

Rendered events are cached (--cache, default a folder in the system's temporary directory) under a key of the
trial's files, the start and duration, the seed, every simulator setting and the renderer's source files, so
re-scoring is cheap and a changed simulator renders afresh.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import re
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from faithpilot.camera import CameraModel

#: The paper's FAITH on the real events of the ODA dataset: horizontal course error, deg (issue 13).
PAPER_HORIZONTAL_DEG = 10.06
GOAL_HORIZONTAL_DEG = 8.0
#: Batches where the camera moves slower than this are not scored (the mocap course is noise when hovering), m/s.
MIN_SPEED_MPS = 0.3
#: The paper's foe_estimator ran FAITH at most at 5 Hz on every flow vector since its last run (its `rate_`,
#: ../shared/reference/faith_reference.md §2): its FOE is one estimate per this much flow, ms.
PAPER_FOE_PERIOD_MS = 200.0
PIXELS = ("new", "clean")
IMUS = ("render", "trial")


@dataclass(frozen=True)
class CourseScore:
    """Per-batch horizontal and vertical course errors (deg) of the scored batches, and how many batches there were."""

    horizontal_deg: np.ndarray
    vertical_deg: np.ndarray
    n_batches: int

    @staticmethod
    def merge(scores: list["CourseScore"]) -> "CourseScore":
        return CourseScore(np.concatenate([s.horizontal_deg for s in scores]),
                           np.concatenate([s.vertical_deg for s in scores]), sum(s.n_batches for s in scores))

    @property
    def n_scored(self) -> int:
        return int(self.horizontal_deg.size)

    @staticmethod
    def _stats(e: np.ndarray) -> tuple[float, float, float]:
        return (float(e.mean()), float(e.std()), float(np.median(e))) if e.size else (math.nan,) * 3

    @property
    def horizontal(self) -> tuple[float, float, float]:
        """mean, std, median, deg"""
        return self._stats(self.horizontal_deg)

    @property
    def vertical(self) -> tuple[float, float, float]:
        return self._stats(self.vertical_deg)


def course_angles_deg(x_px, y_px, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation, deg, of the rays through undistorted pixels (camera frame: x right, y down)."""
    xn = (np.asarray(x_px, dtype=np.float64) - camera.cx_px) / camera.fx_px
    yn = (np.asarray(y_px, dtype=np.float64) - camera.cy_px) / camera.fy_px
    return np.degrees(np.arctan(xn)), np.degrees(np.arctan2(yn, np.hypot(xn, 1.0)))


def score_course(foe_x_px, foe_y_px, true_x_px, true_y_px, camera: CameraModel, speed_mps=None,
                 min_speed_mps: float = MIN_SPEED_MPS) -> CourseScore:
    """Score estimated FOEs against true ones (all undistorted pixels, one per batch): the batches with a finite
    estimate and a finite truth (the camera moving forward), and with speed_mps ≥ min_speed_mps when given."""
    foe_x, foe_y = np.asarray(foe_x_px, dtype=np.float64), np.asarray(foe_y_px, dtype=np.float64)
    true_x, true_y = np.asarray(true_x_px, dtype=np.float64), np.asarray(true_y_px, dtype=np.float64)
    keep = np.isfinite(foe_x) & np.isfinite(foe_y) & np.isfinite(true_x) & np.isfinite(true_y)
    if speed_mps is not None:
        keep &= np.asarray(speed_mps, dtype=np.float64) >= min_speed_mps
    est_az, est_el = course_angles_deg(foe_x[keep], foe_y[keep], camera)
    true_az, true_el = course_angles_deg(true_x[keep], true_y[keep], camera)
    return CourseScore(np.abs(est_az - true_az), np.abs(est_el - true_el), int(foe_x.size))


# ----- trials ------------------------------------------------------------------------------------------------------
def default_trials() -> list[Path]:
    """Trial 3: the shared data's folder when it sits beside the checkout, else the excerpt vendored with the tests."""
    repo = Path(__file__).resolve().parents[2]
    for folder in (repo.parent / "shared" / "data" / "oda_sample_3", repo / "tests" / "data" / "oda_sample_3"):
        if (folder / "optitrack.csv").is_file():
            return [folder]
    return []


def trial_sequence(folder: Path) -> int:
    """The sequence number a trial folder's name ends with (oda_sample_3 -> 3)."""
    match = re.search(r"(\d+)$", Path(folder).name)
    if match is None:
        raise ValueError(f"{folder}: the folder's name does not end with the trial's sequence number; "
                         "give --sequence")
    return int(match.group(1))


#: The renderer's code and the trial's base scene, part of the cache key: a render is redone when the simulator changes.
_SIM_DIR = Path(__file__).resolve().parents[1] / "sim"
SIM_SOURCES = tuple(_SIM_DIR / name for name in ("event_sim.py", "pixel_model.py", "render.py", "scene.py",
                                                 "trajectory.py", "oda.py", "scenes/arena_one_pole.toml"))


def _cache_key(trial: Path, overview: Path, sequence: int, duration_s: float, seed: int, settings,
               start_s: float) -> str:
    h = hashlib.sha256()
    for path in (trial / "optitrack.csv", overview, *SIM_SOURCES):
        h.update(path.read_bytes())
    h.update(f"{sequence}|{start_s!r}|{duration_s!r}|{seed}|{settings.model_dump_json()}".encode())
    return h.hexdigest()[:16]


def rendered_events(trial: Path, overview: Path, sequence: int, duration_s: float, seed: int, settings,
                    cache: Path | None, start_s: float = 0.0) -> tuple[np.ndarray, bool]:
    """The trial's events rendered from start_s to duration_s, from the cache when an identical render is there;
    (events, from_cache)."""
    from faithpilot.oda_io import read_events_npz, write_events_npz
    from faithpilot.sim.oda import render_trial

    path = None
    if cache is not None:
        key = _cache_key(trial, overview, sequence, duration_s, seed, settings, start_s)
        path = cache / f"oda_{sequence}_{key}.npz"
        if path.is_file():
            return read_events_npz(path), True
    events = render_trial(trial, overview, sequence, duration_s, seed, settings, start_s=start_s)
    if path is not None:
        cache.mkdir(parents=True, exist_ok=True)
        write_events_npz(path, events)
    return events, False


def trial_imu(trial: Path, which: str, mocap, duration_s: float, seed: int) -> np.ndarray:
    """The IMU stream a replay gets: the trial's imu.csv ("trial") or one simulated along the mocap path ("render")."""
    if which == "trial":
        from faithpilot.oda_io import read_imu_csv

        imu = read_imu_csv(trial / "imu.csv")
        return imu[imu["t_us"] <= int(duration_s * 1e6) + 100_000]
    from faithpilot.sim.oda import rendered_imu

    return rendered_imu(mocap, duration_s, seed)


def windowed_foe(flows: list[np.ndarray], settings, camera: CameraModel, per_window: int):
    """The paper's FOE schedule: FAITH (or settings.method) once per `per_window` consecutive batches, on every
    derotated flow vector (FLOW_DTYPE) of those batches, as its foe_estimator ran on every vector since its last
    run. Returns the index of each window's last batch and the estimates there (undistorted px, NaN without one)."""
    from faithpilot.pipeline.foe import estimate_flow
    from faithpilot.replay import foe_where

    ends = np.arange(per_window - 1, len(flows), per_window)
    x, y = np.full(ends.size, np.nan), np.full(ends.size, np.nan)
    for k, end in enumerate(ends):
        result = estimate_flow(np.concatenate(flows[end - per_window + 1: end + 1]), settings, settings.seed + k,
                               camera.width_px, camera.height_px)
        if foe_where(result) != "none":
            x[k], y[k] = result.x_px, result.y_px
    return ends, x, y


def score_replay(events: np.ndarray, imu: np.ndarray, mocap, config, min_speed_mps: float = MIN_SPEED_MPS):
    """replay_dataset over the events, its FOE scored against the mocap course, per batch (the pipeline's FOE, what
    the flight decides on) and on the paper's schedule (windowed_foe over PAPER_FOE_PERIOD_MS of the same derotated
    flow). Returns ({"batch": CourseScore, "5 Hz": CourseScore}, DatasetReplay)."""
    from faithpilot.replay import replay_dataset

    flows: list[np.ndarray] = []
    newest_us = [np.iinfo(np.int64).min]

    def keep_new_vectors(_index: int, result) -> None:
        # With pipeline.flow_window_ms the stages see earlier batches' vectors too: the schedule takes each once.
        flow = result.flow_derotated
        flows.append(flow[flow["t_us"] > newest_us[0]])
        if flow.size:
            newest_us[0] = max(newest_us[0], int(flow["t_us"].max()))

    replay = replay_dataset(events, imu, config, mocap, on_batch=keep_new_vectors)
    t_s = np.clip((replay.batches["t_us"] - mocap.t0_us) * 1e-6, 0.0, mocap.duration_s)
    speed = np.linalg.norm(mocap.states(t_s).velocity_mps, axis=1)
    camera = CameraModel.from_settings(config.camera)
    true_x, true_y = replay.true_foe_px[:, 0], replay.true_foe_px[:, 1]
    per_batch = score_course(replay.batches["foe_x_px"], replay.batches["foe_y_px"], true_x, true_y, camera, speed,
                             min_speed_mps)
    ends, x, y = windowed_foe(flows, config.pipeline.foe, camera,
                              max(1, round(PAPER_FOE_PERIOD_MS / config.pipeline.batch_ms)))
    paper = score_course(x, y, true_x[ends], true_y[ends], camera, speed[ends], min_speed_mps)
    return {"batch": per_batch, "5 Hz": paper}, replay


# ----- CLI ---------------------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", nargs="+", type=Path, default=None, metavar="DIR",
                        help="ODA trial folders with optitrack.csv and imu.csv, named ..._<sequence> (default: trial "
                             "3, ../shared/data/oda_sample_3, else the copy in tests/data)")
    parser.add_argument("--overview", type=Path, default=None,
                        help="oda_trial_overview.csv (default: beside each trial folder)")
    parser.add_argument("--sequence", type=int, default=None, help="the sequence of a single --trials folder "
                        "(default: the number its name ends with)")
    parser.add_argument("--duration-s", type=float, default=8.0, help="render the first this many seconds (default 8)")
    parser.add_argument("--seed", type=int, default=1, help="simulator seed (default 1)")
    parser.add_argument("--pixels", choices=("both", "new", "clean"), default="both",
                        help="the simulator's default pixels (sim.toml), the clean pixels "
                             "(EventSimSettings.clean_pixels()), or both (default)")
    parser.add_argument("--imu", choices=("render", "trial", "both"), default="both",
                        help="the IMU the pipeline derotates with: simulated along the rendered mocap path, the "
                             "trial's imu.csv, or both (default)")
    parser.add_argument("--min-speed-mps", type=float, default=MIN_SPEED_MPS,
                        help=f"score batches where the camera moves at least this fast (default {MIN_SPEED_MPS})")
    parser.add_argument("--config", default=None, help="flight config for the pipeline (default: the built-in one)")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "faithpilot_bench_oda",
                        help="folder of cached renders (default: faithpilot_bench_oda in the temporary directory)")
    parser.add_argument("--no-cache", action="store_true", help="render afresh and keep nothing")


def _fmt(stats: tuple[float, float, float]) -> str:
    mean, std, median = stats
    return f"{mean:6.2f} ± {std:<5.2f} {median:7.2f}"


def run(args) -> int:
    from faithpilot.config import load_config
    from faithpilot.logs import configure_logging
    from faithpilot.sim.settings import EventSimSettings
    from faithpilot.sim.trajectory import OdaTrajectory

    configure_logging("console", "warning")
    trials = args.trials or default_trials()
    if not trials:
        print("faithpilot bench oda: no trial folder found; give --trials DIR", file=sys.stderr)
        return 2
    if args.sequence is not None and len(trials) != 1:
        print("faithpilot bench oda: --sequence names the sequence of a single --trials folder", file=sys.stderr)
        return 2
    pixels = PIXELS if args.pixels == "both" else (args.pixels,)
    imus = IMUS if args.imu == "both" else (args.imu,)
    settings = {"new": EventSimSettings(), "clean": EventSimSettings().clean_pixels()}
    cache = None if args.no_cache else args.cache
    scores: dict[tuple[str, str], list] = {(p, i): [] for p in pixels for i in imus}
    try:
        config = load_config(args.config)
        for trial in trials:
            trial = Path(trial)
            sequence = args.sequence if args.sequence is not None else trial_sequence(trial)
            overview = args.overview or trial.parent / "oda_trial_overview.csv"
            mocap = OdaTrajectory.from_csv(trial / "optitrack.csv")
            duration_s = min(args.duration_s, mocap.duration_s)
            for p in pixels:
                started = time.process_time()
                events, cached = rendered_events(trial, overview, sequence, duration_s, args.seed, settings[p], cache)
                print(f"trial {sequence} ({trial}): {p} pixels, {events.size} events over {duration_s:g} s "
                      f"({'from the cache' if cached else f'rendered in {time.process_time() - started:.0f} s CPU'})")
                for i in imus:
                    imu = trial_imu(trial, i, mocap, duration_s, args.seed)
                    by_schedule, _ = score_replay(events, imu, mocap, config, args.min_speed_mps)
                    scores[(p, i)].append((sequence, by_schedule))
    except (ValueError, OSError) as exc:  # a ConfigError (a ValueError) names its key
        print(f"faithpilot bench oda: {exc}", file=sys.stderr)
        return 2
    _print_table(scores, args, config.pipeline.batch_ms)
    return 0


def _row(pixels: str, imu: str, schedule: str, trial: str, s: CourseScore) -> str:
    return (f"{pixels:<6} {imu:<7} {schedule:<6} {trial:>5} {s.n_scored:>5} / {s.n_batches:<5} {_fmt(s.horizontal):>22}"
            f"   {_fmt(s.vertical):>22}")


def _print_table(scores: dict, args, batch_ms: float) -> None:
    print(f"\nODA trials rendered along their mocap flights, first {args.duration_s:g} s, seed {args.seed}. FOE course "
          f"error over the estimates with the camera moving ≥ {args.min_speed_mps:g} m/s (mean ± std, median; deg), "
          f"the pipeline's FOE per {batch_ms:g} ms batch and the paper's schedule (FAITH once per "
          f"{PAPER_FOE_PERIOD_MS:g} ms on all of that flow, '5 Hz'). IMU: 'render' simulated along the rendered path, "
          f"'trial' the trial's imu.csv.")
    header = (f"{'pixels':<6} {'IMU':<7} {'FOE':<6} {'trial':>5} {'scored':>11}   {'horizontal °':>22}   "
              f"{'vertical °':>22}")
    print(header)
    print(" " * 39 + f"{'mean ± std   median':>22}   {'mean ± std   median':>22}")
    print("-" * len(header))
    for (p, i), rows in scores.items():
        for schedule in ("batch", "5 Hz"):
            if len(rows) > 1:
                for sequence, by_schedule in rows:
                    print(_row(p, i, schedule, str(sequence), by_schedule[schedule]))
            merged = CourseScore.merge([by_schedule[schedule] for _, by_schedule in rows])
            print(_row(p, i, schedule, "all" if len(rows) > 1 else str(rows[0][0]), merged))
    print(f"paper: FAITH on the real events of the ODA dataset, horizontal {PAPER_HORIZONTAL_DEG:.2f}°; goal on the "
          f"new pixels ≤ {GOAL_HORIZONTAL_DEG:g}°")
