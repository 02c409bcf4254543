"""The DVS240 flying through a scene: log-intensity renders at adaptive steps, fed to the pixel model.

The renderer (sim.render) gives the scene's log-irradiance at every raw pixel; sim.pixel_model turns the frames
into events (the lens's blur, the photoreceptor's low-pass, threshold crossings with mismatch, refractory period,
leak, timestamp jitter, background activity and hot pixels). Between two renders the level is taken as linear in
time, so events carry interpolated timestamps.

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
from faithpilot.sim.pixel_model import PixelArray
from faithpilot.sim.scene import Scene
from faithpilot.sim.settings import EventSimSettings
from faithpilot.sim.trajectory import CAMERA_FROM_BODY
from faithpilot.types import EVENT_DTYPE, concat_records

PoseAt = Callable[[int], tuple[np.ndarray, np.ndarray]]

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
        self.pixels = PixelArray(camera.width_px, camera.height_px, settings, np.random.default_rng(seed))
        self.t_us: int | None = None
        self.renders = 0
        self._dt_us = settings.max_render_dt_us
        self._log = np.empty(camera.width_px * camera.height_px)

    def _render(self, pose_world_from_body) -> np.ndarray:
        position_m, r_world_from_body = pose_world_from_body
        self.renders += 1
        r_world_from_camera = np.asarray(r_world_from_body) @ self.body_from_camera
        return self.renderer.render(np.asarray(position_m), r_world_from_camera).ravel()

    def reset(self, t_us: int, pose_world_from_body) -> None:
        """First render at `t_us`; each pixel's reference is its current log-intensity, so no events yet."""
        self._log = self.pixels.optics(self._render(pose_world_from_body)).copy()
        self.pixels.reset(t_us, self._log)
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
            l1 = self.pixels.optics(self._render(pose_at(t1)))
            change = self._step_change(l1)
            if change > 2.0 * s.max_log_step and dt > s.min_render_dt_us:
                self._dt_us = max(s.min_render_dt_us, int(dt * s.max_log_step / change))
                continue
            chunks.append(self.pixels.step(t1, l1))
            self._log[:] = l1
            self.t_us = t1
            grow = s.max_log_step / max(change, 1e-12)
            self._dt_us = int(min(s.max_render_dt_us, max(s.min_render_dt_us, dt * min(grow, 2.0))))
        return concat_records(chunks, EVENT_DTYPE)

    def _step_change(self, l1: np.ndarray) -> float:
        """The step's log-intensity change that sets the render step, as the pixels see it (after the lens's blur,
        which spreads an edge's jump over several pixels): the largest over the pixels, ignoring the top 0.1 % (a
        single sub-ray crossing a hard edge jumps a sharp pixel by up to ~1 however short the step, so the strict
        maximum would pin every step at the minimum)."""
        return _change_quantile(self._log, l1, self._log.size // 1000)


def simulate(scene: Scene, trajectory, camera: CameraModel, settings: EventSimSettings, seed: int,
             t_start_us: int, t_end_us: int, slice_us: int = 10_000) -> np.ndarray:
    """Events of a whole trajectory between two times (advanced in slices, as the closed loop does)."""
    sim = EventCameraSim(scene, camera, settings, seed)
    sim.reset(t_start_us, trajectory.pose_at(t_start_us))
    chunks = [sim.advance(min(t, t_end_us), trajectory.pose_at)
              for t in range(t_start_us + slice_us, t_end_us + slice_us, slice_us)]
    return concat_records(chunks, EVENT_DTYPE)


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
