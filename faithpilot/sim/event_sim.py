"""The DVS240 as ESIM / v2e model it: log-intensity renders at adaptive steps, threshold crossings in between.

Per pixel the simulator keeps a reference log-intensity (the level of its last event). Between two renders the
log-intensity is taken as linear in time; every crossing of reference ± C emits one event (several per step if the
change spans several thresholds) at the linearly interpolated time, and moves the reference by C. C differs per
pixel and per polarity (Gaussian mismatch, drawn once per seed). A crossing within the refractory period of the
pixel's previous event moves the reference but emits nothing (the pixel is blind, then resumes from the new level).
Background activity is Poisson per pixel with random polarity; hot pixels fire at their own (higher) rate.

Render steps adapt as in ESIM: the next step is sized so the per-pixel change (the 99.9th percentile, see
`_step_change`) stays near settings.max_log_step, within [min_render_dt_us, max_render_dt_us]; a step whose change
exceeds twice that is redone shorter.

    python -m faithpilot.sim.event_sim --bench     # 1 s of flight in the arena: wall time and events/s
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.jit import njit
from faithpilot.sim.render import Renderer
from faithpilot.sim.scene import Scene
from faithpilot.sim.settings import EventSimSettings
from faithpilot.sim.trajectory import CAMERA_FROM_BODY
from faithpilot.types import EVENT_DTYPE, empty_events

PoseAt = Callable[[int], tuple[np.ndarray, np.ndarray]]

#: Smallest C a mismatch draw may give (a C near zero would fire without bound).
_MIN_THRESHOLD = 0.01


@njit
def _crossings(l0, l1, ref, c_on, c_off, last_us, t0_us, t1_us, refractory_us, height):
    """Threshold crossings of every pixel between two renders (l0 at t0, l1 at t1, flat [x*height + y] arrays).
    Updates ref and last_us in place; returns unsorted (t_us, x, y, p) columns."""
    n_pix = l0.shape[0]
    bound = 0
    for i in range(n_pix):
        d = l1[i] - ref[i]
        if d > 0.0:
            bound += int(d / c_on[i])
        else:
            bound += int(-d / c_off[i])
    t_out = np.empty(bound, np.int64)
    x_out = np.empty(bound, np.uint16)
    y_out = np.empty(bound, np.uint16)
    p_out = np.empty(bound, np.int8)
    dt = float(t1_us - t0_us)
    n = 0
    for i in range(n_pix):
        a, b = l0[i], l1[i]
        slope = b - a
        if slope == 0.0:
            continue
        sign = 1 if slope > 0.0 else -1
        c = c_on[i] if sign > 0 else c_off[i]
        while (b - ref[i]) * sign >= c:
            level = ref[i] + sign * c
            ref[i] = level
            # the invariant |l0 - ref| < C puts every crossing strictly after t0
            t = t0_us + (level - a) / slope * dt
            t_us = min(max(np.int64(round(t)), t0_us + 1), t1_us)
            if t_us - last_us[i] >= refractory_us:
                last_us[i] = t_us
                t_out[n] = t_us
                x_out[n] = i // height
                y_out[n] = i % height
                p_out[n] = sign
                n += 1
    return t_out[:n], x_out[:n], y_out[:n], p_out[:n]


@njit
def _change_quantile(l0, l1, skip):
    """The (skip+1)-th largest |l1 - l0|, rounded up to a 1/256 bin (changes beyond 4 count as 4): a one-pass
    histogram instead of a sort."""
    n_bins, top = 1024, 4.0
    hist = np.zeros(n_bins + 1, np.int64)
    for i in range(l0.shape[0]):
        d = abs(l1[i] - l0[i])
        hist[min(int(d * (n_bins / top)), n_bins)] += 1
    seen = 0
    for b in range(n_bins, -1, -1):
        seen += hist[b]
        if seen > skip:
            return (b + 1) * (top / n_bins) if b < n_bins else top
    return 0.0


class EventCameraSim:
    """Simulated DVS240 flying through `scene`; the closed loop drives it with `reset` then repeated `advance`.

    `camera_from_body` is the 3x3 rotation optical-from-body (default: looking along body +x,
    trajectory.CAMERA_FROM_BODY); the camera sits at the body origin."""

    def __init__(
        self,
        scene: Scene,
        camera: CameraModel,
        settings: EventSimSettings,
        seed: int,
        camera_from_body: np.ndarray | None = None,
    ):
        cfb = CAMERA_FROM_BODY if camera_from_body is None else np.asarray(camera_from_body, dtype=np.float64)
        if cfb.shape != (3, 3) or np.abs(cfb @ cfb.T - np.eye(3)).max() > 1e-6:
            raise ValueError("camera_from_body must be a 3x3 rotation matrix")
        self.camera = camera
        self.settings = settings
        self.body_from_camera = cfb.T
        self.renderer = Renderer(scene, camera, settings.supersample, threads=settings.render_threads)
        self.rng = np.random.default_rng(seed)
        n_pix = camera.width_px * camera.height_px
        c, c_std = settings.contrast_threshold, settings.contrast_threshold_std
        self.c_on = np.maximum(self.rng.normal(c, c_std, n_pix), _MIN_THRESHOLD)
        self.c_off = np.maximum(self.rng.normal(c, c_std, n_pix), _MIN_THRESHOLD)
        self.hot_pixels = self.rng.choice(n_pix, size=min(settings.hot_pixel_count, n_pix), replace=False)
        self.t_us: int | None = None
        self.renders = 0
        self._dt_us = settings.max_render_dt_us
        self._log = np.empty(n_pix)
        self._ref = np.empty(n_pix)
        self._last_us = np.empty(n_pix, dtype=np.int64)

    def _render(self, pose_world_from_body) -> np.ndarray:
        position_m, r_world_from_body = pose_world_from_body
        self.renders += 1
        r_world_from_camera = np.asarray(r_world_from_body) @ self.body_from_camera
        return self.renderer.render(np.asarray(position_m), r_world_from_camera).ravel()

    def reset(self, t_us: int, pose_world_from_body) -> None:
        """First render at `t_us`; each pixel's reference is its current log-intensity, so no events yet."""
        self._log = self._render(pose_world_from_body).copy()
        self._ref = self._log.copy()
        self._last_us = np.full(self._log.shape[0], np.iinfo(np.int64).min // 2, dtype=np.int64)
        self.t_us = int(t_us)
        self._dt_us = self.settings.max_render_dt_us

    def advance(self, t_end_us: int, pose_at: PoseAt) -> np.ndarray:
        """Events in (last time, t_end_us], EVENT_DTYPE sorted by time; pose_at(t_us) -> (position_m, R_wb)."""
        if self.t_us is None:
            raise RuntimeError("EventCameraSim.advance before reset")
        t_end_us = int(t_end_us)
        if t_end_us < self.t_us:
            raise ValueError(f"advance to {t_end_us} µs is before the simulator's time {self.t_us} µs")
        s = self.settings
        chunks = []
        while self.t_us < t_end_us:
            dt = min(self._dt_us, t_end_us - self.t_us)
            t1 = self.t_us + dt
            l1 = self._render(pose_at(t1))
            change = self._step_change(l1)
            if change > 2.0 * s.max_log_step and dt > s.min_render_dt_us:
                self._dt_us = max(s.min_render_dt_us, int(dt * s.max_log_step / change))
                continue
            cols = _crossings(self._log, l1, self._ref, self.c_on, self.c_off, self._last_us, self.t_us, t1,
                              s.refractory_us, self.camera.height_px)
            chunks.append(self._sorted(cols, self._noise(self.t_us, t1)))
            self._log[:] = l1
            self.t_us = t1
            grow = s.max_log_step / max(change, 1e-12)
            self._dt_us = int(min(s.max_render_dt_us, max(s.min_render_dt_us, dt * min(grow, 2.0))))
        return np.concatenate(chunks) if chunks else empty_events()

    def _step_change(self, l1: np.ndarray) -> float:
        """The step's log-intensity change that sets the render step: the largest over the pixels, ignoring the
        top 0.1 % (a single sub-ray crossing a hard edge jumps a pixel by up to ~1 however short the step, so the
        strict maximum would pin every step at the minimum)."""
        return _change_quantile(self._log, l1, self._log.size // 1000)

    def _noise(self, t0_us: int, t1_us: int) -> tuple[np.ndarray, ...]:
        """Background activity and hot pixels in (t0, t1]: Poisson counts, uniform times, random polarity."""
        s, dt_s = self.settings, (t1_us - t0_us) * 1e-6
        n_pix = self._log.shape[0]
        n_ba = self.rng.poisson(s.noise_rate_hz * n_pix * dt_s)
        pix = self.rng.integers(0, n_pix, n_ba)
        if self.hot_pixels.size:
            hot_counts = self.rng.poisson(s.hot_pixel_rate_hz * dt_s, self.hot_pixels.size)
            pix = np.concatenate([pix, np.repeat(self.hot_pixels, hot_counts)])
        t = self.rng.integers(t0_us + 1, t1_us + 1, pix.size, dtype=np.int64)
        p = self.rng.choice(np.array([-1, 1], dtype=np.int8), pix.size)
        h = self.camera.height_px
        return t, (pix // h).astype(np.uint16), (pix % h).astype(np.uint16), p

    @staticmethod
    def _sorted(*column_sets) -> np.ndarray:
        t = np.concatenate([c[0] for c in column_sets])
        out = np.empty(t.size, dtype=EVENT_DTYPE)
        order = np.argsort(t, kind="stable")
        for name, k in (("t_us", 0), ("x", 1), ("y", 2), ("p", 3)):
            out[name] = np.concatenate([c[k] for c in column_sets])[order]
        return out


def simulate(scene: Scene, trajectory, camera: CameraModel, settings: EventSimSettings, seed: int,
             t_start_us: int, t_end_us: int, slice_us: int = 10_000) -> np.ndarray:
    """Events of a whole trajectory between two times (advanced in slices, as the closed loop does)."""
    sim = EventCameraSim(scene, camera, settings, seed)
    sim.reset(t_start_us, trajectory.pose_at(t_start_us))
    chunks = [sim.advance(min(t, t_end_us), trajectory.pose_at)
              for t in range(t_start_us + slice_us, t_end_us + slice_us, slice_us)]
    return np.concatenate(chunks) if chunks else empty_events()


def _bench(args: argparse.Namespace) -> int:
    from faithpilot.sim.scene import load_scene
    from faithpilot.sim.trajectory import SwayTrajectory

    scene = load_scene(args.scene)
    camera = CameraModel()
    overrides = {} if args.max_log_step is None else {"max_log_step": args.max_log_step}
    settings = EventSimSettings(render_threads=args.threads, **overrides)
    traj = SwayTrajectory([-4.0, 0.0, 1.0], 0.0, 5.0, args.speed_mps, args.duration_s + 0.1, amplitude_m=0.2,
                          frequency_hz=0.5)
    simulate(scene, traj, camera, settings, 0, 0, 20_000)  # warm-up: numba compile or cache load
    sim = EventCameraSim(scene, camera, settings, args.seed)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sim.reset(0, traj.pose_at(0))
    n = sum(sim.advance(t, traj.pose_at).size for t in range(10_000, int(args.duration_s * 1e6) + 1, 10_000))
    wall_s, cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
    per_s = 1.0 / args.duration_s
    print(f"scene {args.scene}: {args.duration_s:.2f} s of flight at {args.speed_mps} m/s (0.2 m / 0.5 Hz sway), "
          f"{args.threads or 'all'} render thread(s), max_log_step {settings.max_log_step}")
    print(f"  wall {wall_s * per_s:.2f} s and CPU {cpu_s * per_s:.2f} s per simulated second "
          f"(target <= 2.0 s on one core; CPU time is the figure others' processes disturb least)")
    print(f"  renders {sim.renders * per_s:.0f} per simulated s, {wall_s / sim.renders * 1e3:.2f} ms wall each; "
          f"events {n * per_s / 1e6:.2f} M per simulated s, generated at {n / wall_s / 1e6:.3f} M/s wall")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m faithpilot.sim.event_sim", description=__doc__.splitlines()[0])
    parser.add_argument("--bench", action="store_true", help="time 1 s of simulated flight")
    parser.add_argument("--scene", default="arena_one_pole")
    parser.add_argument("--duration-s", type=float, default=1.0)
    parser.add_argument("--speed-mps", type=float, default=1.5)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="renderer threads (0 = every core)")
    parser.add_argument("--max-log-step", type=float, default=None, help="override settings.max_log_step")
    args = parser.parse_args(argv)
    if not args.bench:
        parser.print_help()
        return 2
    return _bench(args)


if __name__ == "__main__":
    raise SystemExit(main())
