"""`faithpilot bench batch`: one batch of events through every pipeline stage, timed per stage.

The events come from an analytic scene (`approach_events`): the camera flies straight along its optical axis towards
a textured pole standing in front of a textured wall whose left half is nearer than its right half. Every surface is
a fronto-parallel plane with a checkerboard texture, so each raw pixel's events are the instants a checker edge
(or the pole's silhouette) sweeps over its undistorted ray: exact, fast, and with known TTC per surface.

    faithpilot bench batch                 # 10 ms batches of ~20 000 events, after warm-up
    faithpilot bench batch --events 40000 --batches 50
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.config import load_config
from faithpilot.types import IMU_DTYPE, make_events

#: The whole-batch target of the task, ms.
TARGET_TOTAL_MS = 5.0


@dataclass(frozen=True)
class ApproachScene:
    """Forward flight at speed_mps; depths are along the optical axis at t = 0, lateral extents in optical x (m)."""

    speed_mps: float = 2.0
    #: The pole: a vertical strip from pole_x_m[0] to pole_x_m[1] (it must straddle the course, x = 0).
    pole_x_m: tuple[float, float] = (-0.20, 0.04)
    pole_depth_m: float = 2.0
    #: The wall behind: x < 0 at wall_left_depth_m, x >= 0 at wall_right_depth_m.
    wall_left_depth_m: float = 6.0
    wall_right_depth_m: float = 12.0
    #: Checker cell size as seen at t = 0, px (each surface's cell in metres follows from its depth).
    cell_px: float = 6.0

    def __post_init__(self):
        if not self.pole_x_m[0] < 0.0 < self.pole_x_m[1]:
            raise ValueError(f"pole_x_m = {self.pole_x_m}: the pole must straddle the course (x = 0)")
        if not 0.0 < self.pole_depth_m < min(self.wall_left_depth_m, self.wall_right_depth_m):
            raise ValueError("the pole must stand in front of the wall")

    def ttc_s(self, t_us: float) -> dict[str, float]:
        """True time to contact of each surface at t_us."""
        t_s = t_us * 1e-6
        return {
            name: depth / self.speed_mps - t_s
            for name, depth in (("pole", self.pole_depth_m), ("wall_left", self.wall_left_depth_m), ("wall_right", self.wall_right_depth_m))
        }


def _checker_light(x_m: np.ndarray, y_m: np.ndarray, cell_m: float) -> np.ndarray:
    return (np.floor(x_m / cell_m) + np.floor(y_m / cell_m)) % 2 == 0


def _line_crossings(s: np.ndarray, other: np.ndarray, depth_m: float, cell_m: float, speed_mps: float,
                    t0_s: float, t1_s: float, ok: np.ndarray):
    """Instants the lines {coordinate = k cell} of a plane at depth_m sweep over rays of slope s (x/z or y/z).

    The ray meets the plane at coordinate s (depth - V t), so line k crosses at t = (depth - k cell / s) / V.
    Yields (pixel indices, t_s, light after the crossing), `other` being the ray's slope on the other axis.
    """
    a = s * (depth_m - speed_mps * t0_s)
    b = s * (depth_m - speed_mps * t1_s)
    k_lo = np.ceil(np.minimum(a, b) / cell_m)
    k_hi = np.floor(np.maximum(a, b) / cell_m)
    count = np.where(ok & (s != 0.0), k_hi - k_lo + 1, 0).astype(np.int64)
    for j in range(int(count.max(initial=0))):
        idx = np.flatnonzero(count > j)
        k = k_lo[idx] + j
        t = (depth_m - k * cell_m / s[idx]) / speed_mps
        # |coordinate| shrinks as the camera approaches: the cell entered is k - 1 for s > 0, k for s < 0.
        entered = k - (s[idx] > 0)
        across = np.floor(other[idx] * (depth_m - speed_mps * t) / cell_m)
        yield idx, t, (entered + across) % 2 == 0


def approach_events(camera: CameraModel, scene: ApproachScene, t0_us: int, t1_us: int, jitter_us: float = 0.0,
                    seed: int = 0) -> np.ndarray:
    """EVENT_DTYPE events in [t0_us, t1_us), time-sorted; ON when a pixel turns light, OFF when it turns dark."""
    xs, ys = np.meshgrid(np.arange(camera.width_px), np.arange(camera.height_px), indexing="ij")
    xs, ys = xs.ravel(), ys.ravel()
    xn, yn = camera.undistort_normalised(xs, ys)
    t0_s, t1_s, v = t0_us * 1e-6, t1_us * 1e-6, scene.speed_mps
    zp = scene.pole_depth_m
    # The pole grows over the image: a pixel sees it from t_enter on (always, if the pole covers it at t0).
    bound = np.where(xn < 0, scene.pole_x_m[0], scene.pole_x_m[1])
    with np.errstate(divide="ignore"):
        t_enter = np.where(xn == 0, -np.inf, (zp - bound / xn) / v)
    t_enter = np.where(np.abs(xn * (zp - v * t0_s)) <= np.abs(bound), -np.inf, t_enter)

    pieces = []
    wall_depth = np.where(xn < 0, scene.wall_left_depth_m, scene.wall_right_depth_m)
    always = np.full(xn.size, np.inf)
    surfaces = [(zp, t_enter, always)]
    surfaces += [(depth, -always, t_enter) for depth in sorted({scene.wall_left_depth_m, scene.wall_right_depth_m})]
    for depth, visible_from, visible_to in surfaces:
        cell_m = scene.cell_px * depth / camera.fx_px
        on_plane = np.ones(xn.size, bool) if depth == zp else wall_depth == depth
        for s, other in ((xn, yn), (yn, xn)):
            for idx, t, light in _line_crossings(s, other, depth, cell_m, v, t0_s, t1_s, on_plane):
                seen = (t >= visible_from[idx]) & (t < visible_to[idx])
                pieces.append((idx[seen], t[seen], light[seen]))
    # The silhouette: where the pole's cell differs from the wall cell it covers, the pixel changes when it enters.
    entering = np.flatnonzero((t_enter >= t0_s) & (t_enter < t1_s))
    te = t_enter[entering]
    wall_cell = scene.cell_px * wall_depth[entering] / camera.fx_px
    pole_cell = scene.cell_px * zp / camera.fx_px
    zw = wall_depth[entering] - v * te
    was = _checker_light(xn[entering] * zw, yn[entering] * zw, wall_cell)
    now = _checker_light(xn[entering] * (zp - v * te), yn[entering] * (zp - v * te), pole_cell)
    change = was != now
    pieces.append((entering[change], te[change], now[change]))

    idx = np.concatenate([p[0] for p in pieces]).astype(np.int64)
    t_us = np.concatenate([p[1] for p in pieces]) * 1e6
    pol = np.where(np.concatenate([p[2] for p in pieces]), 1, -1)
    if jitter_us > 0:
        t_us = t_us + np.random.default_rng(seed).normal(0.0, jitter_us, t_us.size)
    t_us = np.clip(np.rint(t_us), t0_us, t1_us - 1).astype(np.int64)
    order = np.argsort(t_us, kind="stable")
    return make_events(t_us[order], xs[idx[order]], ys[idx[order]], pol[order])


def still_imu(t0_us: int, t1_us: int, rate_hz: float = 1000.0) -> np.ndarray:
    """IMU samples of a camera flying straight and level: no rotation, gravity along the IMU's -y (libcaer y up)."""
    t = np.arange(t0_us, t1_us, int(1e6 / rate_hz), dtype=np.int64)
    imu = np.zeros(t.size, dtype=IMU_DTYPE)
    imu["t_us"] = t
    imu["ay_mps2"] = -9.81
    return imu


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


def run(args: argparse.Namespace) -> int:
    from faithpilot.pipeline.batch import STAGES, PipelineState, run_batch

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

    state = PipelineState.create(config)
    rows, sizes, cpu_s = [], [], []
    for i, (t, batch) in enumerate(batches(events, 0, end_us, batch_us)):
        imu_batch = imu[(imu["t_us"] >= t - 50_000) & (imu["t_us"] < t + batch_us)]
        cpu0 = time.process_time()
        result = run_batch(batch, imu_batch, state, config)
        if i >= args.warmup:
            # CPU time beside wall time: on a shared machine the wall clock also counts other processes' turns.
            cpu_s.append(time.process_time() - cpu0)
            rows.append(result.stage_times_s)
            sizes.append((result.events_in, result.events_kept, result.flow.size, int((result.labels >= 0).sum()),
                          result.obstacles.size))
    sizes = np.array(sizes)
    print(f"faithpilot bench batch: {args.batches} timed {args.batch_ms:g} ms batches after {args.warmup} warm-up, "
          f"one core; scene: {scene.speed_mps:.1f} m/s, pole at {scene.pole_depth_m:g} m, wall at "
          f"{scene.wall_left_depth_m:g} m (left) / {scene.wall_right_depth_m:g} m (right), {scene.cell_px:g} px checker")
    print(f"per batch (median): events {np.median(sizes[:, 0]):.0f}, kept {np.median(sizes[:, 1]):.0f}, "
          f"flow vectors {np.median(sizes[:, 2]):.0f}, clustered {np.median(sizes[:, 3]):.0f}, "
          f"obstacles {np.median(sizes[:, 4]):.0f}")
    print(f"last decision: {result.decision.reason}")
    print(f"{'stage':<12} {'median ms':>10} {'max ms':>10}")
    for stage in (*STAGES, "total"):
        ms = np.array([r[stage] for r in rows]) * 1e3
        print(f"{stage:<12} {np.median(ms):>10.3f} {ms.max():>10.3f}")
    cpu_ms = np.array(cpu_s) * 1e3
    print(f"{'total CPU':<12} {np.median(cpu_ms):>10.3f} {cpu_ms.max():>10.3f}")
    total_ms = float(np.median([r["total"] for r in rows]) * 1e3)
    verdict = "met" if total_ms <= TARGET_TOTAL_MS else "NOT met"
    print(f"target: total <= {TARGET_TOTAL_MS:g} ms per batch (wall, median): {verdict} ({total_ms:.2f} ms)")
    return 0
