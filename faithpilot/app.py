"""`faithpilot run`: the flight process.

One asyncio loop; one TaskGroup owns every task: a task per device (camera, TFMini, iNav link, CRSF receiver), the
pipeline consuming event batches (a LatestQueue: the oldest batch is dropped and counted), a fixed-rate control loop
calling `FlightCore.tick` and writing its command, the status line and the stop watcher; a decision that changes the
mode has its frame written by the pipeline task at once (`FlightCore.act_on_decision`).

The pipeline runs where `pipeline.runner` says. "thread": in a worker thread of this process; numba releases the
interpreter lock inside its kernels only, so the Python glue between the stages takes it from the control loop. It
is loaded before any of those tasks starts: importing it and loading its kernels, even in a worker thread, starves
the loop of the interpreter lock for 0.1-0.4 s at a time (measured; tests/test_mavlink_start.py), and with MAVLink
that loop carries the pilot's pass-through. "process": in a worker process (faithpilot.pipeline_worker) fed through
a shared-memory ring, its results read back by the pipeline task; nothing of the pipeline holds this process's lock,
and a dead or hung worker is a stale pipeline to the failsafe. The override is released and the worker stopped on
every way out: normal stop, SIGTERM, an exception, KeyboardInterrupt.

`control.realtime_priority` above 0 puts the thread running the loop under SCHED_FIFO at that priority when the flight
starts (faithpilot.realtime), before any other thread or the worker exists, with SCHED_RESET_ON_FORK: every thread
and process started afterwards (the pipeline thread or worker process, asyncio.to_thread workers) runs SCHED_OTHER
at nice 0, so busy processes cannot delay a tick and a pipeline at 100 % of a core cannot starve the board. The
camera's USB reader thread, which carries the IMU and decodes holding the interpreter lock, puts itself under
SCHED_FIFO at the same priority (faithpilot.drivers.dvs240). Refused (no CAP_SYS_NICE, RLIMIT_RTPRIO, a seccomp
filter), the flight logs `realtime_refused` and flies at the normal policy. The thread's policy is put back at
exit, for callers that go on in this thread.

Devices come from `build_devices(config)`; tests, benchmarks and the simulator pass their own `Devices` (twins, the
fake USB backend) and may pass a clock, a pipeline function and a stop event.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import importlib
import signal
import statistics
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple, Protocol

import numpy as np
import structlog

from faithpilot import clock as process_clock
from faithpilot.config import ConfigError, FaithpilotConfig, load_config
from faithpilot.control.batching import Batch, EventBatcher
from faithpilot.control.core import FlightCore
from faithpilot.control.state_machine import Mode
from faithpilot.drivers.channels import RcFrame
from faithpilot.drivers.errors import DeviceMissing
from faithpilot.logs import configure_logging
from faithpilot.pipeline.gyro_bias import GyroBiasEstimator
from faithpilot.pipeline_worker import PipelineWorker, StreamPipeline, WorkerDied, make_pipeline
from faithpilot.queues import DROPS, LatestQueue, count_drop
from faithpilot.realtime import enter_realtime, frozen_heap, leave_realtime
from faithpilot.sdnotify import Notifier

log = structlog.get_logger()

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_CONFIG = 2
EXIT_DEVICE_MISSING = 3
#: `faithpilot run` stopped (on request) while in FAILSAFE: the flight did not end healthy.
EXIT_FAILSAFE = 4
EXIT_INTERRUPTED = 130

#: Batches waiting for the pipeline (queue or ring slots); more means the pipeline is behind and the oldest is stale
#: anyway.
BATCH_QUEUE_SIZE = 2
#: Batches given to the worker process that are kept until their result returns (its latency, the recording); a
#: result later than this many batches (over 200 ms: the failsafe has tripped) is counted as
#: pipeline_worker.result_too_late.
WORKER_BATCHES_KEPT = 16


# ----- devices ------------------------------------------------------------------------------------------------------
class CameraSource(Protocol):
    async def run(self, on_data: Callable[[np.ndarray, np.ndarray], None]) -> None: ...


class RangeSource(Protocol):
    """on_range(distance_m or None when the frame had no valid reading, host receive time µs)."""

    async def run(self, on_range: Callable[[float | None, int], None]) -> None: ...


class PilotReceiver(Protocol):
    """The pilot's CRSF receiver (MAVLink backend, or the MSP backend's receiver tap): newest CRC-valid frame and its
    host receive time."""

    latest: RcFrame | None
    latest_t_us: int | None

    async def run(self) -> None: ...


@dataclass
class Devices:
    camera: CameraSource
    rangefinder: RangeSource
    fc: Any  # drivers.fc_link.FlightControllerLink
    pilot: PilotReceiver | None = None
    #: A stand-in for the vision pipeline, (events, imu) -> result with `.decision`; None runs the real one.
    pipeline: Callable[[np.ndarray, np.ndarray], Any] | None = None


#: The config key that points faithpilot at each device, by device task name.
DEVICE_CONFIG_KEYS = {
    "camera": "drivers.dvs.vendor_id / product_id",
    "rangefinder": "drivers.tfmini.port",
    "flight_controller": "drivers.flight_controller.port",
    "pilot_receiver": "drivers.crsf.port",
}


def build_devices(config: FaithpilotConfig, usb_backend=None) -> Devices:
    """The real devices from the config. Every device is looked for now, and every missing one is named at once:
    the camera and TFMini drivers would otherwise wait for a missing device forever (they reconnect after a loss in
    flight, which is what they are for)."""
    from faithpilot.drivers.discovery import serial_port_problem
    from faithpilot.drivers.dvs240 import Dvs240Source, default_backend, find_cameras

    d = config.drivers
    ports = {"iNav": ("flight_controller", d.flight_controller.port), "TFMini": ("rangefinder", d.tfmini.port)}
    if d.reads_pilot_receiver:
        ports["CRSF receiver" if d.flight_controller.backend == "mavlink" else "CRSF receiver tap"] = (
            "pilot_receiver", d.crsf.port)
    problems = [f"{name}: serial port {port!r} {problem} (set {DEVICE_CONFIG_KEYS[device]})"
                for name, (device, port) in ports.items() if (problem := serial_port_problem(port))]
    try:
        backend = usb_backend or default_backend()
        cameras = find_cameras(backend)
    except DeviceMissing as exc:
        problems.append(f"DVS240: {exc}")
    else:
        if not any(c.supported for c in cameras):
            others = "; ".join(f"{c.product_id:04x}: {c.note}" for c in cameras)
            problems.append(f"DVS240: no supported camera (VID {d.dvs.vendor_id:04x}) on USB"
                            + (f" ({others})" if others else "")
                            + f" (check its cable and udev rule; {DEVICE_CONFIG_KEYS['camera']} name it)")
    if problems:
        raise DeviceMissing("\n".join(problems))
    from faithpilot.drivers.tfmini import TfminiSource

    camera = Dvs240Source(d.dvs, backend, reader_priority=config.control.realtime_priority)
    rangefinder = TfminiSource(d.tfmini)
    if d.flight_controller.backend == "mavlink":
        from faithpilot.drivers.inav_mavlink import MavlinkLink

        fc = MavlinkLink(d.flight_controller, d.channels)
    else:
        from faithpilot.drivers.inav_msp import MspLink

        fc = MspLink(d.flight_controller, d.channels)
    if not d.reads_pilot_receiver:
        return Devices(camera, rangefinder, fc)
    from faithpilot.drivers.crsf import CrsfReceiver

    # Each of the pilot's frames goes to the link in the callback that read it: the switch releases on its own frame.
    name = "crsf" if d.flight_controller.backend == "mavlink" else "crsf_tap"
    return Devices(camera, rangefinder, fc, CrsfReceiver(d.crsf, d.channels, on_frame=fc.on_pilot_frame, name=name))


# ----- clock and pipeline -------------------------------------------------------------------------------------------
class MonotonicClock:
    """Host monotonic µs (faithpilot.clock), the time base the drivers stamp their data with."""

    def now_us(self) -> int:
        return process_clock.monotonic_us()

    async def sleep_until_us(self, t_us: int) -> None:
        await process_clock.sleep(max(0.0, (t_us - self.now_us()) * 1e-6))


def recorded_process(config: FaithpilotConfig, devices: Devices, recorder, **kwargs) -> "FlightProcess":
    """A FlightProcess whose core calls and pipeline batches go into `recorder` (faithpilot.recording.Recorder),
    so `faithpilot replay` can re-run the flight. The thread runner's pipeline is built here, on the caller's
    thread; the process runner's batches are recorded as their results come back."""
    from faithpilot.recording import RecordingCore, recording_pipeline

    core = RecordingCore(FlightCore(config.control, config.safety, config.drivers), recorder)
    if config.pipeline.runner == "process":
        return FlightProcess(config, devices, core=core, recorder=recorder, **kwargs)
    pipeline = recording_pipeline(devices.pipeline or make_pipeline(config), recorder)
    return FlightProcess(config, devices, core=core, pipeline=pipeline, **kwargs)


# ----- statistics ---------------------------------------------------------------------------------------------------
class LatencySample(NamedTuple):
    """One batch: its last event received -> its decision observed -> the first command written after that. A tuple
    of ints, which the garbage collector stops tracking: a benchmark keeps every one of a 30-minute flight."""

    last_event_host_us: int
    decision_us: int
    command_us: int


@dataclass
class FlightStats:
    """Counters and timings: per status period (reset after each status line) and, for benchmarks, the whole run."""

    #: Keep every latency sample and tick time of the run (benchmarks), not only the last period's.
    keep_all: bool = False
    start_us: int = 0
    counts: Counter = field(default_factory=Counter)
    totals: Counter = field(default_factory=Counter)
    pipeline_latency_us: list[int] = field(default_factory=list)
    tick_lateness_us: list[int] = field(default_factory=list)
    latency: list[LatencySample] = field(default_factory=list)
    #: (scheduled tick time, lateness) µs of every tick, with keep_all.
    tick_log: list[tuple[int, int]] = field(default_factory=list)

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] += n
        self.totals[key] += n

    def tick(self, scheduled_us: int, now_us: int) -> None:
        self.count("ticks")
        self.tick_lateness_us.append(now_us - scheduled_us)
        if self.keep_all:
            self.tick_log.append((scheduled_us, now_us - scheduled_us))

    def reset_period(self) -> None:
        self.counts.clear()
        self.pipeline_latency_us.clear()
        self.tick_lateness_us.clear()
        if not self.keep_all:
            self.latency.clear()


def _summary_us(values: list[int]) -> dict[str, float] | None:
    if not values:
        return None
    return {"p50_ms": round(statistics.median(values) / 1000, 2), "max_ms": round(max(values) / 1000, 2)}


# ----- the process --------------------------------------------------------------------------------------------------
class _Stop(Exception):
    """Raised by the stop watcher to end the TaskGroup on purpose."""


class DeviceLost(DeviceMissing):
    """A device task ended in flight: which device, the config key that points at it, and why."""

    def __init__(self, device: str, cause: str):
        self.device, self.config_key, self.cause = device, DEVICE_CONFIG_KEYS[device], cause
        super().__init__(f"{device} ({self.config_key}): {cause}")


def leaf_exceptions(exc: BaseException) -> list[BaseException]:
    """The exceptions inside (nested) exception groups, or `exc` itself: what a TaskGroup's failure is made of."""
    if isinstance(exc, BaseExceptionGroup):
        return [leaf for inner in exc.exceptions for leaf in leaf_exceptions(inner)]
    return [exc]


class FlightProcess:
    def __init__(
        self,
        config: FaithpilotConfig,
        devices: Devices,
        *,
        dry_run: bool = False,
        clock=None,
        pipeline: Callable[[np.ndarray, np.ndarray], Any] | None = None,
        core: FlightCore | None = None,
        notifier: Notifier | None = None,
        stats: FlightStats | None = None,
        frame_at_decision: bool = True,
        recorder=None,
    ):
        """`frame_at_decision` False leaves a mode-changing decision's frame to the next tick (the benchmarks'
        baseline, as before issue 15 item 3). With the process runner, `pipeline` is a picklable stand-in run in the
        worker and `recorder` (faithpilot.recording.Recorder) records each batch as its result returns."""
        self.config = config
        self.devices = devices
        self.dry_run = dry_run
        self.clock = clock or MonotonicClock()
        self.pipeline = pipeline or devices.pipeline
        self.core = core or FlightCore(config.control, config.safety, config.drivers)
        self.notifier = notifier or Notifier()
        self.stats = stats or FlightStats()
        self.frame_at_decision = frame_at_decision
        self.recorder = recorder
        #: The process runner's worker once started, and its batches by sequence number until their result returns.
        self.worker: PipelineWorker | None = None
        self._in_worker: dict[int, Batch] = {}
        #: The gyro's bias, gathered from the camera's IMU while telemetry says disarmed and the vehicle is still,
        #: subtracted before the samples are batched (a recording holds the samples the pipeline derotated with).
        self.gyro_bias = GyroBiasEstimator(config.pipeline.gyro_bias)
        batch_us = round(config.pipeline.batch_ms * 1000)
        self.batcher = EventBatcher(batch_us, imu_history_us=config.pipeline.derotation.gyro_window_us,
                                    reset_tolerance_us=round(config.pipeline.timestamp_reset_ms * 1000))
        self._camera_stream: int | None = None
        self.batches: LatestQueue[Batch] = LatestQueue(BATCH_QUEUE_SIZE, "pipeline_batches")
        self._pending_latency: list[tuple[int, int]] = []
        self._finished = False  # once released for good, nothing is sent again
        self._released = False
        #: The devices whose loss ended the flight (DeviceLost), for the last line of `faithpilot run`.
        self.lost_devices: list[DeviceMissing] = []
        #: Whether the loop thread ran SCHED_FIFO (control.realtime_priority set and not refused).
        self.realtime = False

    # ----- device callbacks (on the loop thread) ----------------------------------------------------------------
    def _on_camera(self, events: np.ndarray, imu: np.ndarray) -> None:
        now = self.clock.now_us()
        stream = getattr(self.devices.camera, "stream", None)  # Dvs240Source: one more after each (re)connect
        if stream != self._camera_stream:
            if self._camera_stream is not None:
                self.batcher.restart("camera reconnected")
            self._camera_stream = stream
        if len(events):
            self.core.observe_dvs(now)
            self.stats.count("events", len(events))
        if len(imu):
            self.core.observe_imu(now)
            self.stats.count("imu", len(imu))
            self.gyro_bias.update(imu)
            imu = self.gyro_bias.correct(imu)
        for batch in self.batcher.push(events, imu, now):
            if self.worker is None:
                self.batches.offer(batch)
                continue
            self._in_worker[self.worker.submit(batch.events, batch.imu, batch.stream)] = batch
            if len(self._in_worker) > WORKER_BATCHES_KEPT:
                del self._in_worker[next(iter(self._in_worker))]

    def _on_range(self, distance_m: float | None, t_us: int) -> None:
        self.core.observe_range(t_us, distance_m)
        self.stats.count("ranges")

    # ----- tasks ------------------------------------------------------------------------------------------------
    async def _pipeline_task(self, pipeline: Callable[[np.ndarray, np.ndarray], Any]) -> None:
        """The thread runner: each batch through the pipeline in a worker thread."""
        loop = asyncio.get_running_loop()
        run = StreamPipeline(pipeline)  # the camera's clock restarted or it reconnected: new time maps too
        with concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="pipeline") as executor:
            while True:
                batch = await self.batches.get()
                self.batches.task_done()
                if run.restarts(batch.stream):
                    self.stats.count("camera_stream_restarts")
                try:
                    result = await loop.run_in_executor(executor, run, batch.events, batch.imu, batch.stream)
                except Exception as exc:  # a bad batch must not end the flight; lasting failure trips pipeline_stale
                    count_drop("pipeline", type(exc).__name__)
                    log.error("pipeline_failed", error=repr(exc), events=len(batch.events), exc_info=exc)
                    continue
                await self._on_result(batch, result)

    async def _worker_task(self, worker: PipelineWorker) -> None:
        """The process runner: each result the worker sends back, with its batch (submitted by `_on_camera`)."""
        while True:
            try:
                result = await worker.next_result()
            except WorkerDied as exc:  # fly on: without decisions the pipeline-freshness failsafe trips
                count_drop("pipeline_worker", "died")
                log.error("pipeline_worker_died", error=str(exc))
                await asyncio.get_running_loop().create_future()
            if result.stream_restarted:
                self.stats.count("camera_stream_restarts")
            batch = self._in_worker.pop(result.seq, None)
            if batch is None:
                count_drop("pipeline_worker", "result_too_late")
            elif result.error is None:  # an error was counted and logged by the worker
                await self._on_result(batch, result)

    async def _on_result(self, batch: Batch, result) -> None:
        """A batch's result reaches the core; a decision that changes the mode has its frame sent at once."""
        now = self.clock.now_us()
        if self.recorder is not None:  # recorded as recording_pipeline records the thread runner's batches
            from faithpilot.recording import recording_pipeline

            recording_pipeline(lambda *_: result, self.recorder)(batch.events, batch.imu)
        self.core.observe_decision(now, result.decision)
        self.stats.count("batches")
        self.stats.pipeline_latency_us.append(now - batch.last_event_host_us)
        self._pending_latency.append((batch.last_event_host_us, now))
        command = self.core.act_on_decision(now) if self.frame_at_decision else None
        if command is not None:  # the mode changed: its frame goes out now, in this loop pass
            await self._apply(command)
            self.stats.count("rc_frames_at_decision")
            self._close_latency(self.clock.now_us())

    async def _control_task(self) -> None:
        period_us = round(1e6 / self.config.control.rate_hz)
        fc, pilot = self.devices.fc, self.devices.pilot
        last_tel = None
        last_pilot_t = None
        next_us = self.clock.now_us()
        self.stats.start_us = next_us
        ready = False
        while True:
            await self.clock.sleep_until_us(next_us)
            now = self.clock.now_us()
            self.stats.tick(next_us, now)
            tel = fc.telemetry
            if tel is not None and tel is not last_tel:
                self.core.observe_telemetry(tel)
                self.gyro_bias.set_armed(tel.armed)
                last_tel = tel
            if pilot is not None and pilot.latest is not None and pilot.latest_t_us != last_pilot_t:
                self.core.observe_pilot(pilot.latest_t_us, pilot.latest)
                last_pilot_t = pilot.latest_t_us
            command = self.core.tick(now)
            await self._apply(command)
            self._close_latency(self.clock.now_us())
            if not ready:
                ready = True
                self.notifier.ready()
                log.info("flight_ready", dry_run=self.dry_run, backend=self.config.drivers.flight_controller.backend,
                         rate_hz=self.config.control.rate_hz)
            self.notifier.watchdog(now)
            # Fixed rate on absolute deadlines; after a stall, skip the missed ticks instead of bursting.
            next_us += period_us
            if next_us < now:
                self.stats.count("ticks_skipped", (now - next_us) // period_us + 1)
                next_us += ((now - next_us) // period_us + 1) * period_us

    async def _apply(self, command) -> None:
        if self._finished:
            return
        fc = self.devices.fc
        if isinstance(command, RcFrame) and not self.dry_run:
            await fc.send_rc(command)
            self._released = False
            self.stats.count("rc_frames")
        elif not self._released:
            await fc.release()
            self._released = True
            if isinstance(command, RcFrame):
                log.info("dry_run_not_sending", roll_us=command.roll_us, pitch_us=command.pitch_us,
                         throttle_us=command.throttle_us, yaw_us=command.yaw_us)

    def _close_latency(self, command_us: int) -> None:
        for last_event_us, decision_us in self._pending_latency:
            self.stats.latency.append(LatencySample(last_event_us, decision_us, command_us))
        self._pending_latency.clear()

    async def _status_task(self) -> None:
        period_s = self.config.logging.status_period_s
        while True:
            await process_clock.sleep(period_s)
            s = self.stats
            rates = {f"{k}_per_s": round(v / period_s, 1) for k, v in sorted(s.counts.items())}
            log.info(
                "status",
                mode=self.core.mode.value,
                rates=rates,
                queue_depth=({"pipeline_ring": self.worker.ring.depth()} if self.worker is not None
                             else {self.batches.name: self.batches.qsize()}),
                drops=dict(DROPS),
                pipeline_latency=_summary_us(s.pipeline_latency_us),
                tick_lateness=_summary_us(s.tick_lateness_us),
                gyro_bias=self.gyro_bias.describe(),
            )
            s.reset_period()

    async def _release(self, why: str) -> None:
        """Hand the sticks back; no command is written afterwards."""
        self._finished = True
        try:
            await self.devices.fc.release()
            log.info("override_released", why=why)
        except Exception:  # the link may already be gone; MSP releases by silence anyway
            log.exception("release_failed", why=why)

    async def _stop_watcher(self, stop: asyncio.Event) -> None:
        await stop.wait()
        await self._release("stop requested")
        raise _Stop

    async def _device(self, name: str, coro) -> None:
        """Run a device task; when it ends, name the device and the cause (a driver's own TaskGroup wraps its
        errors in an ExceptionGroup, whose text says only "unhandled errors in a TaskGroup")."""
        try:
            await coro
        except Exception as exc:  # the TaskGroup ends the flight
            causes = leaf_exceptions(exc)
            missing = [cause for cause in causes if isinstance(cause, DeviceMissing)]
            if missing:
                raise DeviceLost(name, "; ".join(map(str, missing))) from exc
            log.exception("device_task_failed", device=name, error="; ".join(map(repr, causes)))
            raise
        raise DeviceLost(name, "its driver stopped")

    async def _worker_ready(self, stop: asyncio.Event) -> None:
        """Wait for the worker process to load its pipeline, or for a stop request (then _Stop)."""
        ready = asyncio.ensure_future(self.worker.ready())
        stopped = asyncio.ensure_future(stop.wait())
        try:
            await asyncio.wait({ready, stopped}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopped.cancel()
            ready.cancel()
        if not ready.done() or ready.cancelled():
            raise _Stop
        ready.result()  # WorkerDied if it ended while loading

    async def run(self, stop: asyncio.Event | None = None) -> int:
        """Fly until `stop` is set, SIGTERM, or an error. Returns the process exit code."""
        stop = stop or asyncio.Event()
        loop = asyncio.get_running_loop()
        handled = []
        for signum in (signal.SIGTERM, signal.SIGHUP):
            try:
                loop.add_signal_handler(signum, stop.set)
                handled.append(signum)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
                pass
        d = self.devices
        code = EXIT_ERROR
        previous_policy = None
        try:
            # First: every thread and the worker started below are started by this thread, and run SCHED_OTHER.
            previous_policy = enter_realtime(self.config.control.realtime_priority)
            self.realtime = previous_policy is not None
            if self.config.pipeline.runner == "process":
                self.worker = PipelineWorker(self.config, self.pipeline, slots=BATCH_QUEUE_SIZE)
                await self._worker_ready(stop)
            else:
                # Loaded while no device task runs yet (see the module docstring); the loop still serves the signals.
                pipeline = self.pipeline or await loop.run_in_executor(None, make_pipeline, self.config)
            # Loaded and started: what is alive now lives for the whole flight (see frozen_heap).
            with frozen_heap():
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self._stop_watcher(stop))
                    tg.create_task(self._control_task())
                    tg.create_task(self._pipeline_task(pipeline) if self.worker is None
                                   else self._worker_task(self.worker))
                    tg.create_task(self._status_task())
                    tg.create_task(self._device("camera", d.camera.run(self._on_camera)))
                    tg.create_task(self._device("rangefinder", d.rangefinder.run(self._on_range)))
                    tg.create_task(self._device("flight_controller", d.fc.run()))
                    if d.pilot is not None:
                        tg.create_task(self._device("pilot_receiver", d.pilot.run()))
        except* _Stop:
            code = EXIT_OK
        except* DeviceMissing as group:
            code = EXIT_DEVICE_MISSING
            for exc in leaf_exceptions(group):
                self.lost_devices.append(exc)
                fields = {"device": exc.device, "config_key": exc.config_key} if isinstance(exc, DeviceLost) else {}
                log.error("device_missing", error=str(exc), **fields)
        except* Exception as group:
            code = EXIT_ERROR
            for exc in leaf_exceptions(group):
                log.error("flight_failed", error=repr(exc), exc_info=exc)
        finally:
            # Every way out passes here, cancellation and KeyboardInterrupt included.
            await asyncio.shield(self._release("exit"))
            if self.worker is not None:
                self.worker.close()
            self.notifier.stopping()
            for signum in handled:
                loop.remove_signal_handler(signum)
            leave_realtime(previous_policy)
        return code


# ----- command line -------------------------------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("--config", default=None, help="config file (default: the built-in defaults)")
    parser.add_argument("--dry-run", action="store_true", help="run everything but send no RC overrides")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds (bench, tests)")
    parser.add_argument("--record", metavar="FILE", default=None,
                        help="write a replayable recording (.npz) of every input and decision at exit "
                        "(check it with `faithpilot replay FILE`)")
    parser.add_argument(
        "--devices",
        default=None,
        metavar="MODULE:FUNCTION",
        help="build the devices with FUNCTION(config) -> faithpilot.app.Devices instead of the real drivers "
        "(simulated twins on the bench)",
    )


def load_factory(spec: str) -> Callable[[FaithpilotConfig], Devices]:
    module_name, _, function = spec.partition(":")
    if not module_name or not function:
        raise ValueError(f"--devices {spec!r}: expected MODULE:FUNCTION")
    return getattr(importlib.import_module(module_name), function)


async def _main(config: FaithpilotConfig, factory, dry_run: bool, duration_s: float | None,
                record: str | None = None) -> int:
    try:
        devices = factory(config)
    except DeviceMissing as exc:
        for line in str(exc).splitlines():
            log.error("device_missing", error=line)
        print("faithpilot run: cannot start, missing:\n" + "\n".join(f"  {line}" for line in str(exc).splitlines()),
              flush=True)
        return EXIT_DEVICE_MISSING
    recorder = None
    if record is None:
        process = FlightProcess(config, devices, dry_run=dry_run)
    else:
        from faithpilot.recording import Recorder

        recorder = Recorder("app", config.model_dump(mode="json"))
        process = recorded_process(config, devices, recorder, dry_run=dry_run)
    stop = asyncio.Event()
    if duration_s is not None:  # from now: building a recorded process loads the pipeline first
        process_clock.call_later(asyncio.get_running_loop(), duration_s, stop.set)
    try:
        code = await process.run(stop)
    finally:  # whatever the exit (Ctrl-C included): the recording of a failed flight is the one worth keeping
        if recorder is not None:
            _save_recording(recorder, record, process)
    if code == EXIT_DEVICE_MISSING:
        lost = "\n".join(f"  {exc}" for exc in process.lost_devices)
        print(f"faithpilot run: the flight ended because a device was lost:\n{lost}", flush=True)
    if code == EXIT_OK:
        code, line = run_summary(process)
        print(line, flush=True)
    return code


def run_summary(process: FlightProcess) -> tuple[int, str]:
    """The exit code and last line of a flight that stopped on request: EXIT_FAILSAFE when it stopped in FAILSAFE
    (with the cause that put it there), otherwise the mode it stopped in and what it sent."""
    start_us = process.stats.start_us
    into_failsafe = [t for t in process.core.history if t.target is Mode.FAILSAFE and t.source is not Mode.FAILSAFE]
    if process.core.mode is Mode.FAILSAFE:
        last = into_failsafe[-1]
        return EXIT_FAILSAFE, (f"faithpilot run: ended in FAILSAFE, entered {(last.t_us - start_us) * 1e-6:.1f} s "
                               f"into the flight ({last.cause}); exit {EXIT_FAILSAFE}")
    failsafes = f"{len(into_failsafe)} failsafe(s)" if into_failsafe else "no failsafe"
    return EXIT_OK, (f"faithpilot run: stopped in {process.core.mode.value} after "
                     f"{(process.clock.now_us() - start_us) * 1e-6:.1f} s, {process.stats.totals['rc_frames']} RC "
                     f"frames sent, {failsafes}")


def _save_recording(recorder, path: str, process: FlightProcess) -> None:
    from faithpilot.recording import transition_dicts

    saved = recorder.save(path, transition_dicts(process.core.history))
    log.info("recording_saved", path=str(saved), batches=len(recorder.batches), ticks=len(recorder.rc_out))


def run(args) -> int:
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(exc)
        return EXIT_CONFIG
    configure_logging(config.logging.format, config.logging.level)
    factory = load_factory(args.devices) if args.devices else build_devices
    try:
        return asyncio.run(_main(config, factory, args.dry_run, args.duration_s, args.record))
    except KeyboardInterrupt:
        log.info("interrupted")
        return EXIT_INTERRUPTED
