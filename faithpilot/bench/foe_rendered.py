"""`faithpilot bench foe --rendered`: the four FOE estimators on flow from *rendered* event-camera flights.

Per scene, N trajectories (courses spread over −30°…30°, alternately straight and swaying) fly toward the scene's
first pole at 1.5 m/s. The event simulator and the IMU simulator feed the real pipeline front end (noise filter ->
plane-fit normal flow -> gyro derotation, with the project's default config), batch by batch; every method then
estimates the FOE from the *same* derotated flow of each batch. The error is the angle between the estimated ray and
the true course (the camera-frame velocity at the batch's middle, through the pinhole model), as in the paper's
Table I. Time per 1000 vectors is the estimator call alone. The low-texture arena is shown as its own block.
"""

from __future__ import annotations

import csv
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The paper's course errors in simulation (Table I), printed beside ours.
PAPER_ERROR_DEG = {"faith": "4.84 ± 2.53", "nesw": "9.97", "intersections": "17.39", "halfplanes": "5.66"}
DEFAULT_SCENES = ("arena_one_pole", "arena_two_poles", "cluttered_shelves", "textured_warehouse", "arena_low_texture")
LOW_TEXTURE_SCENES = ("arena_low_texture",)

SPEED_MPS = 1.5
START_DISTANCE_M = 4.0
FLIGHT_US = 600_000
BATCH_US = 50_000
#: Batches before this are dropped: the plane fit needs a history of events first.
WARM_UP_US = 100_000
SWAY_AMPLITUDE_M = 0.2
SWAY_FREQUENCY_HZ = 0.5


@dataclass(frozen=True)
class Run:
    scene: str
    index: int
    course_deg: float
    sway: bool
    seed: int
    #: The ideal pixel (EventSimSettings.clean_pixels()) instead of the simulator's default, calibrated one.
    clean: bool = False


#: --pixels: which pixel models fly, and the tables' names for them.
PIXELS = {"new": (False,), "clean": (True,), "both": (False, True)}
PIXEL_NAMES = {False: "new pixels", True: "clean pixel"}


def plan_runs(scenes, n_per_scene: int, seed: int, pixels: str = "new") -> list[Run]:
    """n_per_scene flights per scene and pixel model; the same courses and seeds for both pixel models."""
    courses = np.linspace(-30.0, 30.0, n_per_scene) if n_per_scene > 1 else np.array([0.0])
    return [Run(s, i, float(c), bool(i % 2), seed * 1000 + k * 100 + i, clean)
            for clean in PIXELS[pixels] for k, s in enumerate(scenes) for i, c in enumerate(courses)]


def _trajectory(run: Run, scene):
    from faithpilot.sim.trajectory import StraightTrajectory, SwayTrajectory

    pole = scene.cylinders[0]
    start = [pole.x_m - START_DISTANCE_M, pole.y_m, 1.0]
    duration_s = FLIGHT_US * 1e-6 + 0.1
    if run.sway:
        return SwayTrajectory(start, 0.0, run.course_deg, SPEED_MPS, duration_s, SWAY_AMPLITUDE_M, SWAY_FREQUENCY_HZ)
    return StraightTrajectory(start, 0.0, run.course_deg, SPEED_MPS, duration_s)


def fly(run: Run) -> list[dict]:
    """One rendered flight through the pipeline front end; one record per batch and method."""
    from faithpilot.camera import CameraModel
    from faithpilot.pipeline.derotation import camera_rates_radps, derotate
    from faithpilot.pipeline.flow import FlowState, normal_flow
    from faithpilot.pipeline.foe import METHODS, estimate_vectors
    from faithpilot.pipeline.foe.geometry import clean_vectors
    from faithpilot.pipeline.noise import NoiseState, filter_noise
    from faithpilot.sim.event_sim import EventCameraSim
    from faithpilot.sim.imu_sim import simulate_imu
    from faithpilot.sim.scene import load_scene
    from faithpilot.sim.settings import SimConfig
    from faithpilot.sim.trajectory import course_error_deg, foe_truth

    cfg = SimConfig()
    camera = CameraModel.from_settings(cfg.camera)
    scene = load_scene(run.scene)
    traj = _trajectory(run, scene)
    sim = EventCameraSim(scene, camera, cfg.sim.events.clean_pixels() if run.clean else cfg.sim.events, run.seed)
    imu = simulate_imu(traj, 0, FLIGHT_US + BATCH_US, cfg.sim.imu, run.seed)
    noise = NoiseState.create(camera.width_px, camera.height_px)
    flow_state = FlowState.create(camera.width_px, camera.height_px)
    settings = {m: cfg.pipeline.foe.model_copy(update={"method": m, "fallback_when_unbounded": False}) for m in METHODS}
    records = []
    sim.reset(0, traj.pose_at(0))
    for t0 in range(0, FLIGHT_US, BATCH_US):
        t1 = t0 + BATCH_US
        events = sim.advance(t1, traj.pose_at)
        flow = normal_flow(filter_noise(events, noise, cfg.pipeline.noise), flow_state, cfg.pipeline.flow, camera,
                           BATCH_US / 1000)
        if t0 < WARM_UP_US:
            continue
        omega = camera_rates_radps(imu, t0, t1, cfg.pipeline.derotation)
        flow = derotate(flow, omega, camera)
        fx, fy, course = foe_truth(traj.states(np.array([(t0 + t1) * 0.5e-6])), camera)
        for method in METHODS:
            start = time.perf_counter()
            vec = clean_vectors(flow["x"], flow["y"], flow["u"], flow["v"])
            result = estimate_vectors(vec, settings[method], run.seed + t0, camera.width_px, camera.height_px)
            elapsed_s = time.perf_counter() - start
            records.append({
                "scene": run.scene, "pixels": PIXEL_NAMES[run.clean], "run": run.index, "course_deg": run.course_deg,
                "sway": run.sway,
                "t_us": t0 + BATCH_US // 2, "method": method, "events": int(events.size), "vectors": result.n_vectors,
                "true_x_px": float(fx[0]), "true_y_px": float(fy[0]), "est_x_px": result.x_px, "est_y_px": result.y_px,
                "error_deg": float(course_error_deg(result.x_px, result.y_px, fx[0], fy[0], camera)),
                "ms_per_1000": elapsed_s * 1e3 * 1000.0 / max(result.n_vectors, 1),
                "bounded": result.bounded, "low_confidence": result.low_confidence,
            })
    return records


def _warm_up() -> None:
    """Compile (or load from cache) the estimators before anything is timed (the first fly() compiles the rest)."""
    from faithpilot.pipeline.foe import METHODS, estimate_vectors
    from faithpilot.pipeline.foe.geometry import clean_vectors
    from faithpilot.pipeline.settings import FoeSettings

    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 240, 200), rng.uniform(0, 180, 200)
    vec = clean_vectors(x, y, x - 120.0, y - 90.0)
    for m in METHODS:
        estimate_vectors(vec, FoeSettings(method=m), 0)


def _print_table(records: list[dict], scenes, title: str) -> None:
    from faithpilot.pipeline.foe import METHODS

    print(title)
    header = (f"{'scene':<20} {'method':<14} {'course error °':>16} {'median °':>9} {'ms/1000 vec':>12} "
              f"{'vectors/batch':>14}   {'paper °':>11}")
    print(header)
    print("-" * len(header))
    for scene in scenes:
        for method in METHODS:
            rows = [r for r in records if r["scene"] == scene and r["method"] == method]
            if not rows:
                continue
            e = np.array([r["error_deg"] for r in rows])
            ms = np.array([r["ms_per_1000"] for r in rows if r["vectors"] > 0])
            nv = np.mean([r["vectors"] for r in rows])
            ms_txt = f"{np.median(ms):>12.3f}" if ms.size else f"{'-':>12}"
            print(f"{scene:<20} {method:<14} {e.mean():>8.2f} ± {e.std():<5.2f} {np.median(e):>9.2f} {ms_txt} "
                  f"{nv:>14.0f}   {PAPER_ERROR_DEG[method]:>11}")


def _plot(records: list[dict], scenes, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from faithpilot.pipeline.foe import METHODS

    fig, (ax_err, ax_t) = plt.subplots(1, 2, figsize=(13, 4.8))
    width = 0.8 / len(METHODS)
    for k, method in enumerate(METHODS):
        data = [[r["error_deg"] for r in records if r["scene"] == s and r["method"] == method] for s in scenes]
        pos = np.arange(len(scenes)) + (k - (len(METHODS) - 1) / 2) * width
        ax_err.boxplot(data, positions=pos, widths=width * 0.9, showfliers=False, patch_artist=True,
                       boxprops={"facecolor": f"C{k}"}, medianprops={"color": "k"})
        ax_err.plot([], [], color=f"C{k}", lw=6, label=method)
    ax_err.set_xticks(np.arange(len(scenes)), scenes, rotation=20, fontsize=8)
    ax_err.set_ylabel("course error (°)")
    ax_err.set_title("FOE course error per method and scene (rendered events)")
    ax_err.legend(fontsize=8)
    # the time series of one typical flight: the swaying one nearest a straight-ahead course in the first scene
    runs = {(r["run"], r["course_deg"], r["sway"]) for r in records if r["scene"] == records[0]["scene"]}
    pick = min(runs, key=lambda k: (not k[2], abs(k[1])))
    one = [r for r in records if r["scene"] == records[0]["scene"] and r["run"] == pick[0]]
    first = one[0]
    t_s = sorted({r["t_us"] for r in one})
    ax_t.plot(np.array(t_s) * 1e-6, [next(r["true_x_px"] for r in one if r["t_us"] == t) for t in t_s], "k-", lw=2,
              label="truth")
    for k, method in enumerate(METHODS):
        pts = sorted((r["t_us"], r["est_x_px"]) for r in one if r["method"] == method)
        ax_t.plot([p[0] * 1e-6 for p in pts], [p[1] for p in pts], "o-", color=f"C{k}", ms=3, label=method)
    ax_t.set_xlabel("time (s)")
    ax_t.set_ylabel("FOE x (undistorted px)")
    ax_t.set_title(f"{first['scene']} run {first['run']}: course {first['course_deg']:.0f}°"
                   f"{' (sway)' if first['sway'] else ''}")
    ax_t.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_rendered(args) -> int:
    from faithpilot.sim.scene import scene_names

    scenes = list(args.scenes) if getattr(args, "scenes", None) else list(DEFAULT_SCENES)
    unknown = [s for s in scenes if s not in scene_names()]
    if unknown:
        print(f"unknown rendered scene(s) {unknown}; available: {', '.join(scene_names())}")
        return 2
    n = max(1, int(getattr(args, "trajectories", 8)))
    jobs = max(1, int(getattr(args, "jobs", 1)))
    pixels = getattr(args, "pixels", "new")
    runs = plan_runs(scenes, n, int(getattr(args, "seed", 0)), pixels)
    from tqdm import tqdm

    started = time.perf_counter()
    records: list[dict] = []
    if jobs == 1:
        _warm_up()
        for run in tqdm(runs, desc="rendered flights", unit="flight"):
            records += fly(run)
    else:
        with ProcessPoolExecutor(max_workers=jobs, initializer=_warm_up) as pool:
            for recs in tqdm(pool.map(fly, runs), total=len(runs), desc="rendered flights", unit="flight"):
                records += recs
    wall_s = time.perf_counter() - started
    print(f"\nRendered FOE benchmark: {n} flights per scene at {SPEED_MPS} m/s, courses −30°…30° "
          f"(straight / sway "
          f"{SWAY_AMPLITUDE_M} m at {SWAY_FREQUENCY_HZ} Hz), {FLIGHT_US / 1e6:.1f} s each in {BATCH_US // 1000} ms "
          f"batches, seed {getattr(args, 'seed', 0)}; {wall_s:.0f} s wall with {jobs} job(s)")
    main = [s for s in scenes if s not in LOW_TEXTURE_SCENES]
    low = [s for s in scenes if s in LOW_TEXTURE_SCENES]
    for clean in PIXELS[pixels]:
        name = PIXEL_NAMES[clean]
        of_pixels = [r for r in records if r["pixels"] == name]
        if main:
            _print_table(of_pixels, main, f"\nTextured scenes, {name}")
        if low:
            _print_table(of_pixels, low, f"\nLow-texture scene (the paper's hard case), {name}")
    print("paper (Table I, simulated): FAITH 4.84° ± 2.53°, NESW 9.97°, vector intersections 17.39°, "
          "half-planes 5.66°; MATLAB FAITH 10 ms per 1000 vectors")
    if getattr(args, "csv", None):
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=list(records[0]))
            writer.writeheader()
            writer.writerows(records)
        print(f"per-batch rows -> {args.csv}")
    if getattr(args, "plot", None):
        _plot([r for r in records if r["pixels"] == PIXEL_NAMES[PIXELS[pixels][0]]], scenes, Path(args.plot))
        print(f"plot -> {args.plot}")
    return 0
