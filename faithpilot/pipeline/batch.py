"""One batch through the whole vision pipeline: noise filter -> normal flow -> derotation -> FOE -> TTC ->
clustering -> obstacles -> decision, returning every intermediate result and the time each stage took.

The state that persists between batches (per-pixel time maps, the decision counter, the FOE filter and memory,
the RNG seed counter) lives in `PipelineState`; `run_batch` is otherwise a pure function of its inputs. It does not
raise on an empty or degenerate batch: the stages accept empty input, and the decision then says why there is none.

A camera whose clock restarts (a replug) sends times near 0 against time maps that hold the old stream's times: a
batch starting more than pipeline.timestamp_reset_ms before the newest event seen restarts the state (`reset`), as
does the flight process when the camera reconnects (`Pipeline.reset`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import structlog

from faithpilot.camera import CameraModel, CameraSettings
from faithpilot.pipeline.clustering import cluster
from faithpilot.pipeline.decision import Cause, Decision, DecisionState, decide
from faithpilot.pipeline.derotation import camera_rates_radps, derotate
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.pipeline.flow_window import FlowWindow
from faithpilot.pipeline.foe import FoeResult, FoeTracker, HalfplaneMemory, estimate_flow
from faithpilot.pipeline.horizon import HorizonState, camera_down, under_flight_level
from faithpilot.pipeline.noise import NoiseState, filter_noise
from faithpilot.pipeline.obstacles import Obstacle, detect_obstacles, fit_priority_expansion, join_silhouettes
from faithpilot.pipeline.settings import PipelineSettings
from faithpilot.pipeline.ttc import time_to_contact
from faithpilot.queues import shed_even_stride, shed_events

log = structlog.get_logger()

#: Stage names in order, the keys of BatchResult.stage_times_s (plus "total").
STAGES = ("noise", "flow", "derotation", "foe", "ttc", "clustering", "obstacles", "decision")


@dataclass
class PipelineState:
    camera: CameraModel
    noise: NoiseState
    flow: FlowState
    decision: DecisionState
    #: The FOE Kalman filter, when pipeline.foe.kalman_enabled.
    foe_tracker: FoeTracker | None
    #: The half-plane map's decayed votes (used by the "halfplanes" method only).
    foe_memory: HalfplaneMemory
    #: The recent derotated flow the stages after derotation see (pipeline.flow_window_ms).
    flow_window: FlowWindow
    #: The low-passed specific force, whose opposite is "down" (pipeline.horizon).
    horizon: HorizonState
    #: pipeline.foe.seed; batch k draws with seed base_seed + k, so a replay is reproducible. None: OS entropy.
    base_seed: int | None
    batches: int = 0
    #: Event time the stream (re)started, and of its newest event, µs: the decision waits pipeline.decision.warmup_ms.
    stream_start_us: int | None = None
    last_event_us: int | None = None
    #: How many times `reset` started the state afresh.
    resets: int = 0

    @classmethod
    def create(cls, settings: PipelineSettings, camera: CameraSettings) -> "PipelineState":
        model = CameraModel.from_settings(camera)
        return cls(camera=model, base_seed=settings.foe.seed, **_stream_state(model, settings))

    def reset(self, settings: PipelineSettings, reason: str) -> None:
        """Everything built from the events afresh (time maps, decision counters, FOE filter and memory) for a new
        stream of the camera; the seed counter goes on, so a replay draws the same seeds."""
        for name, value in _stream_state(self.camera, settings).items():
            setattr(self, name, value)
        self.stream_start_us = self.last_event_us = None
        self.resets += 1
        log.warning("pipeline_reset", reason=reason, resets=self.resets)

    def clock_restarted(self, events: np.ndarray, tolerance_us: int) -> bool:
        """Whether `events` start more than `tolerance_us` before the newest event of the batches so far."""
        if not events.size or self.last_event_us is None:
            return False
        return int(events["t_us"][0]) < self.last_event_us - tolerance_us

    def warming_up(self, events: np.ndarray, warmup_us: int) -> bool:
        """Note a batch's events; whether the stream has run for less than warmup_us since it started or resumed
        after a gap of at least that long (the time surfaces are then empty or stale)."""
        if events.size:
            first_us, last_us = int(events["t_us"][0]), int(events["t_us"][-1])
            if self.last_event_us is None or first_us - self.last_event_us >= warmup_us:
                self.stream_start_us = first_us
            self.last_event_us = last_us
        return self.stream_start_us is None or self.last_event_us - self.stream_start_us < warmup_us

    def next_seed(self) -> int | None:
        seed = None if self.base_seed is None else self.base_seed + self.batches
        self.batches += 1
        return seed


def _stream_state(camera: CameraModel, settings: PipelineSettings) -> dict:
    """The parts of PipelineState that one stream of events builds up, empty."""
    foe = settings.foe
    return dict(
        noise=NoiseState.create(camera.width_px, camera.height_px),
        flow=FlowState.create(camera.width_px, camera.height_px),
        decision=DecisionState(),
        foe_tracker=FoeTracker(foe) if foe.kalman_enabled else None,
        foe_memory=HalfplaneMemory(),
        flow_window=FlowWindow(),
        horizon=HorizonState(),
    )


class Pipeline:
    """`run_batch` with its state, as the flight process calls it: (events, imu) -> BatchResult; `reset(reason)`
    when the camera starts a new stream."""

    def __init__(self, settings: PipelineSettings, camera: CameraSettings):
        self.settings = settings
        self.state = PipelineState.create(settings, camera)

    def __call__(self, events: np.ndarray, imu: np.ndarray) -> "BatchResult":
        return run_batch(events, imu, self.state, self.settings)

    def reset(self, reason: str) -> None:
        self.state.reset(self.settings, reason)


@dataclass(frozen=True)
class BatchResult:
    events_in: int
    events_kept: int
    flow: np.ndarray
    #: The derotated flow FOE, TTC, clustering and obstacles ran on (ttc_s and labels index it): this batch's, or
    #: the last pipeline.flow_window_ms of it, at most pipeline.max_window_vectors of them.
    flow_derotated: np.ndarray
    omega_cam_radps: np.ndarray
    foe: FoeResult
    ttc_s: np.ndarray
    #: Bool per vector of flow_derotated: seen more than pipeline.horizon.max_below_deg below the horizon, so left
    #: out of clustering (all False when the accelerometer gives no horizon).
    under_flight_level: np.ndarray
    labels: np.ndarray
    obstacles: list[Obstacle]
    decision: Decision
    #: Seconds per stage (STAGES) and "total".
    stage_times_s: dict[str, float]
    #: Of events_in, not processed (load shedding: pipeline.max_events_per_batch).
    events_shed: int = 0


class _StageClock:
    def __init__(self):
        self.start = self.last = time.perf_counter()
        self.times: dict[str, float] = {}

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.times[stage] = now - self.last
        self.last = now

    def finish(self) -> dict[str, float]:
        self.times["total"] = self.last - self.start
        return self.times


def run_batch(events: np.ndarray, imu: np.ndarray, state: PipelineState, settings: PipelineSettings) -> BatchResult:
    """EVENT_DTYPE events of one batch and the IMU_DTYPE samples around it -> every stage's result."""
    cfg = settings
    camera = state.camera
    clock = _StageClock()
    if events.size > 1 and np.any(np.diff(events["t_us"]) < 0):
        # The plane fit needs time order; a reordered USB read should not turn into out-of-order drops.
        events = events[np.argsort(events["t_us"], kind="stable")]
    tolerance_us = round(cfg.timestamp_reset_ms * 1000)
    if state.clock_restarted(events, tolerance_us):
        state.reset(settings, f"event time jumped back from {state.last_event_us} to {int(events['t_us'][0])} µs")
    received = int(events.size)
    events = shed_events(events, cfg.max_events_per_batch)

    kept = filter_noise(events, state.noise, cfg.noise)
    clock.lap("noise")
    flow = normal_flow(kept, state.flow, cfg.flow, camera, cfg.batch_ms)
    clock.lap("flow")
    omega_radps = np.zeros(3)
    flow_derotated = flow
    if cfg.derotation.enabled and events.size:
        omega_radps = camera_rates_radps(imu, int(events["t_us"][0]), int(events["t_us"][-1]), cfg.derotation)
        flow_derotated = derotate(flow, omega_radps, camera)
    flow_derotated = shed_even_stride(state.flow_window.push(flow_derotated, cfg.flow_window_ms),
                                      cfg.max_window_vectors, "pipeline", "window_vectors_shed")
    clock.lap("derotation")
    foe = estimate_flow(flow_derotated, cfg.foe, state.next_seed(), camera.width_px, camera.height_px, state.foe_memory)
    if state.foe_tracker is not None and foe.n_vectors > 0:
        foe = state.foe_tracker.update(foe, int(flow_derotated["t_us"].max()))
    clock.lap("foe")
    ttc_s = time_to_contact(flow_derotated, foe.x_px, foe.y_px, cfg.ttc)
    clock.lap("ttc")
    under = np.zeros(flow_derotated.shape[0], dtype=bool)
    if cfg.horizon.max_below_deg < 90.0:
        state.horizon.update(imu, cfg.derotation.camera_from_imu, cfg.horizon.time_constant_ms)
        down = camera_down(state.horizon, cfg.horizon)
        if down is not None:
            under = under_flight_level(flow_derotated, down, camera, cfg.horizon.max_below_deg)
    labels = cluster(flow_derotated, ttc_s, cfg.clustering, camera.width_px, camera.height_px, eligible=~under)
    clock.lap("clustering")
    obstacles = join_silhouettes(detect_obstacles(flow_derotated, ttc_s, labels), flow_derotated, labels, cfg.obstacles,
                                 camera.inner_x_range_px(cfg.obstacles.silhouette_border_px))
    obstacles = fit_priority_expansion(obstacles, flow_derotated, labels, cfg.obstacles)
    clock.lap("obstacles")
    was_colliding = state.decision.consecutive >= cfg.decision.consecutive_batches
    if state.warming_up(events, round(cfg.decision.warmup_ms * 1000)):
        state.decision = DecisionState()
        decision = Decision(False, 0, Cause.WARMING_UP,
                            f"warming up: the event stream has run under {cfg.decision.warmup_ms:g} ms")
    else:
        decision = decide(foe, obstacles, state.decision, cfg.decision, camera.fx_px)
    clock.lap("decision")
    if decision.collision != was_colliding:
        log.info("pipeline.collision" if decision.collision else "pipeline.clear", roll=decision.roll_direction,
                 cause=decision.cause.value, reason=decision.reason)
    return BatchResult(
        events_in=received,
        events_kept=int(kept.size),
        flow=flow,
        flow_derotated=flow_derotated,
        omega_cam_radps=omega_radps,
        foe=foe,
        ttc_s=ttc_s,
        under_flight_level=under,
        labels=labels,
        obstacles=obstacles,
        decision=decision,
        stage_times_s=clock.finish(),
        events_shed=received - int(events.size),
    )
