"""A closed-loop flight in virtual time: the real flight code in the simulated world, deterministic and seeded.

The flight code is the real one: `FlightCore` (state machine, altitude hold, failsafe) and `run_batch` (the vision
pipeline), driven in virtual time as the flight process (faithpilot.app) drives them: camera reads every
sim.scenario.camera_read_ms cut into batches by the app's own EventBatcher (pipeline.batch_ms slices of event time
with their gyro history), DVS/IMU freshness marked at each read, TFMini frames at sim.scenario.tfmini_rate_hz
observed on arrival, telemetry (drivers.flight_controller.telemetry_rate_hz) and pilot frames handed to the core at
the next control tick (control.rate_hz), and a batch's decision reaching the core sim.scenario.pipeline_latency_ms
after the read that completed it. The same scenario and config give the same flight, faster than real time.
"""

from __future__ import annotations

import heapq
import time

from faithpilot.control.commands import Release
from faithpilot.control.core import FlightCore
from faithpilot.recording import Recorder, RecordingCore, transition_dicts
from faithpilot.sim.scenario import Scenario
from faithpilot.sim.settings import SimConfig
from faithpilot.sim.verdict import FlightResult, end_of_flight, flight_result
from faithpilot.sim.world import World

# Stream order at equal times: sensors first, then the pipeline, then the control tick that uses them.
_RANGE, _TELEMETRY, _PILOT, _CAMERA, _DECISION, _TICK = range(6)
# Sensors report from the first instant (they were running before faithpilot took over); batches and ticks follow
# after one period, as in the flight process.
_SENSORS = (_RANGE, _TELEMETRY, _PILOT)


def fly_virtual(scenario: Scenario, config: SimConfig, keep_inputs: bool = False) -> FlightResult:
    """One deterministic flight in virtual time. keep_inputs=True keeps everything `faithpilot replay` needs."""
    wall0 = time.perf_counter()
    flight = _VirtualFlight(scenario, config, keep_inputs)
    end_reason = flight.fly()
    states = flight.world.all_states()
    return flight_result(scenario, states, transition_dicts(flight.core.history), flight.recorder.batch_log(),
                         (int(states["t_us"][-1]) - flight.t0_us) * 1e-6, wall0, end_reason, flight.recorder,
                         reasons=flight.reasons)


def _periods_us(config: SimConfig) -> dict[int, int]:
    """The period of each periodic stream, µs (the pilot's frames only where a receiver sends them: MAVLink)."""
    periods_us = {
        _RANGE: round(1e6 / config.sim.scenario.tfmini_rate_hz),
        _TELEMETRY: round(1e6 / config.drivers.flight_controller.telemetry_rate_hz),
        _CAMERA: round(config.sim.scenario.camera_read_ms * 1000),
        _TICK: round(1e6 / config.control.rate_hz),
    }
    if config.drivers.flight_controller.backend == "mavlink":
        periods_us[_PILOT] = round(1e6 / 150.0)  # a CRSF receiver's frame rate
    return periods_us


class _VirtualFlight:
    """The flight process's streams as one queue of (virtual time, stream, sequence, payload), each stream handled
    as the app handles it."""

    def __init__(self, scenario: Scenario, config: SimConfig, keep_inputs: bool):
        from faithpilot.control.batching import EventBatcher
        from faithpilot.pipeline.batch import PipelineState, run_batch  # heavy (numba): imported only when flying

        self.scenario = scenario
        self.config = config
        self.world = World(scenario, config)
        self.backend = config.drivers.flight_controller.backend
        self.recorder = Recorder("closed_loop", config.model_dump(mode="json"), scenario.to_dict(),
                                 keep_inputs=keep_inputs)
        self.core = RecordingCore(FlightCore(config.control, config.safety, config.drivers), self.recorder)
        self.pipeline = PipelineState.create(config.pipeline, config.camera)
        self.run_batch = run_batch
        # The flight process's own slicer: batch_ms slices of event time, each with its gyro history.
        self.batcher = EventBatcher(round(config.pipeline.batch_ms * 1000), config.pipeline.derotation.gyro_window_us,
                                    round(config.pipeline.timestamp_reset_ms * 1000))
        self.latest_telemetry = self.latest_pilot = None
        self.seen_telemetry = self.seen_pilot = None
        self.periods_us = _periods_us(config)
        self.latency_us = round(config.sim.scenario.pipeline_latency_ms * 1000)
        self.t0_us = self.world.vehicle.t_us
        self.queue: list[tuple[int, int, int, object]] = [
            (self.t0_us if kind in _SENSORS else self.t0_us + period, kind, 0, None)
            for kind, period in self.periods_us.items()
        ]
        heapq.heapify(self.queue)
        self.seq = 0
        #: The decision's reason of each batch by its index in the recorder's batch log.
        self.reasons: dict[int, str] = {}
        self.handlers = {_RANGE: self._range, _TELEMETRY: self._telemetry, _PILOT: self._pilot,
                         _CAMERA: self._camera, _DECISION: self._decision, _TICK: self._tick}

    def fly(self) -> str:
        """Fly to the end of the flight; why it ended."""
        end_us = self.t0_us + round(self.scenario.max_duration_s * 1e6)
        checked_us = None  # the vehicle's time at the last end-of-flight check: its state has not changed since
        while self.queue:
            t_us, kind, _, payload = heapq.heappop(self.queue)
            if t_us > end_us:
                break
            self.world.step_to(t_us)
            if self.world.vehicle.t_us != checked_us:
                checked_us = self.world.vehicle.t_us
                end_reason = end_of_flight(self.scenario, self.world.newest_state())
                if end_reason:
                    return end_reason
            self.handlers[kind](t_us, payload)
            if kind in self.periods_us:
                self._push(t_us + self.periods_us[kind], kind, None)
        return f"max_duration_s = {self.scenario.max_duration_s} elapsed"

    def _push(self, t_us: int, kind: int, payload) -> None:
        self.seq += 1
        heapq.heappush(self.queue, (t_us, kind, self.seq, payload))

    def _range(self, t_us: int, _payload) -> None:
        self.core.observe_range(t_us, self.world.range_m())

    def _telemetry(self, t_us: int, _payload) -> None:
        self.latest_telemetry = self.world.telemetry(t_us, self.backend)

    def _pilot(self, t_us: int, _payload) -> None:
        self.latest_pilot = (t_us, self.world.pilot_frame)

    def _camera(self, t_us: int, _payload) -> None:
        # As the app's camera callback: freshness at the read, then whatever batches the read completed.
        events, imu = self.world.read_camera(t_us)
        if events.size:
            self.core.observe_dvs(t_us)
        if imu.size:
            self.core.observe_imu(t_us)
        for batch in self.batcher.push(events, imu, t_us):
            index = self.recorder.batch(batch.events, batch.imu)
            result = self.run_batch(batch.events, batch.imu, self.pipeline, self.config.pipeline)
            self._push(t_us + self.latency_us, _DECISION, (index, result))

    def _decision(self, t_us: int, payload) -> None:
        index, result = payload
        self.core.observe_batch(t_us, index, result)
        self.reasons[index] = result.decision.reason

    def _tick(self, t_us: int, _payload) -> None:
        # As the app's control task: the newest telemetry and pilot frame are handed over at the tick.
        if self.latest_telemetry is not None and self.latest_telemetry is not self.seen_telemetry:
            self.core.observe_telemetry(self.latest_telemetry)
            self.seen_telemetry = self.latest_telemetry
        if self.latest_pilot is not None and self.latest_pilot is not self.seen_pilot:
            self.core.observe_pilot(*self.latest_pilot)
            self.seen_pilot = self.latest_pilot
        command = self.core.tick(t_us)
        # iNav flies our override, or the pilot's sticks once we release.
        self.world.vehicle.set_rc(self.world.pilot_frame if isinstance(command, Release) else command)
