"""The vision pipeline in a worker process (`pipeline.runner = "process"`), so that the flight process's control loop
never waits for the interpreter lock the pipeline's Python glue holds between its numba kernels.

The flight process (one producer) writes each batch of events and IMU samples into a `BatchRing` in shared memory
and rings a doorbell (one byte on a socket pair); the worker (one consumer) copies the oldest unread batch out, runs
the pipeline on it and sends a `WorkerResult` back (length-prefixed pickle on a second socket pair), which the
flight process's asyncio loop reads without blocking.

Overflow policy of the ring (`BatchRing.write`), as `LatestQueue`'s: when every slot holds an unread batch, the
oldest is overwritten (latency beats completeness) and counted as `pipeline_ring.overwritten` by the producer; a
batch with more events than a slot holds (pipeline.max_events_per_batch) is thinned by the pipeline's own load
shedding (`shed_events`, counted as pipeline.events_shed, as the pipeline would have); IMU samples beyond a slot's
capacity keep the newest, the rest counted as `pipeline_ring.imu_truncated`. A read torn by an overwrite (the
slot's sequence number changed during the copy) is discarded; the producer has counted it already. The worker's own
drop counters (load shedding, FOE and clustering caps, pipeline errors) come back with each result and are added to
the flight process's, so the status line shows them all.

A dead or hung worker sends no more results: the flight process logs it (`pipeline_worker_died`, counted as
pipeline_worker.died) and flies on, and the pipeline-freshness failsafe trips as for a stalled pipeline thread. The
worker ends when the flight process closes its doorbell (or dies: the doorbell then reads EOF); `close()` waits
for it, then terminates and kills it, within about 3 s (the unit's TimeoutStopSec is 5 s).
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import pickle
import signal
import socket
import struct
from collections import Counter
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any, Callable

import numpy as np
import structlog

from faithpilot.queues import DROPS, count_drop, shed_events
from faithpilot.realtime import frozen_heap
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE

log = structlog.get_logger()

#: IMU samples a ring slot holds (the derotation's gyro window plus a batch, at up to 8 kHz, fit many times over).
MAX_IMU_PER_BATCH = 4096
#: How long `close()` waits for the worker to end on its own, then after SIGTERM, s.
STOP_WAIT_S = 1.0

_HEADER = 2  # int64 words: batches written, next sequence number the consumer reads
_SLOT_HEADER = 4  # int64 words: committed sequence number (-1 while written), events, IMU samples, camera stream
_LENGTH = struct.Struct("<I")


# ----- the ring -----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RingSpec:
    """What the consumer needs to attach to a ring the producer created."""

    name: str
    slots: int
    max_events: int
    max_imu: int


class BatchRing:
    """A bounded single-producer / single-consumer ring of batches in shared memory (overflow policy: see the
    module docstring). Slot k holds the batch of sequence number s with s % slots == k, committed seqlock-style:
    its header's sequence number is -1 while the producer writes it and s once written, and the consumer's copy
    counts only when the number is s before and after it."""

    def __init__(self, spec: RingSpec, create: bool):
        self.spec = spec
        self._slot_bytes = 8 * _SLOT_HEADER + spec.max_events * EVENT_DTYPE.itemsize + spec.max_imu * IMU_DTYPE.itemsize
        size = 8 * _HEADER + spec.slots * self._slot_bytes
        self._shm = shared_memory.SharedMemory(spec.name or None, create=create, size=size if create else 0)
        self.spec = spec = RingSpec(self._shm.name, spec.slots, spec.max_events, spec.max_imu)
        self.header = np.ndarray(_HEADER, np.int64, self._shm.buf)
        self._slots = []
        for k in range(spec.slots):
            offset = 8 * _HEADER + k * self._slot_bytes
            head = np.ndarray(_SLOT_HEADER, np.int64, self._shm.buf, offset)
            events = np.ndarray(spec.max_events, EVENT_DTYPE, self._shm.buf, offset + 8 * _SLOT_HEADER)
            imu = np.ndarray(spec.max_imu, IMU_DTYPE, self._shm.buf, offset + 8 * _SLOT_HEADER + events.nbytes)
            self._slots.append((head, events, imu))
        if create:
            self.header[:] = 0
            for head, _, _ in self._slots:
                head[:] = (-1, 0, 0, 0)

    @classmethod
    def create(cls, slots: int, max_events: int, max_imu: int = MAX_IMU_PER_BATCH) -> "BatchRing":
        if slots < 1:
            raise ValueError(f"a BatchRing needs slots >= 1, got {slots}")
        return cls(RingSpec("", slots, max_events, max_imu), create=True)

    @classmethod
    def attach(cls, spec: RingSpec) -> "BatchRing":
        return cls(spec, create=False)

    def depth(self) -> int:
        """Unread batches."""
        return int(min(self.header[0] - self.header[1], self.spec.slots))

    def write(self, events: np.ndarray, imu: np.ndarray, stream: int) -> int:
        """Put a batch in the ring (never blocks); returns its sequence number."""
        seq = int(self.header[0])
        if seq - int(self.header[1]) >= self.spec.slots:  # the oldest unread batch is overwritten
            count_drop("pipeline_ring", "overwritten")
        events = shed_events(events, self.spec.max_events)
        if len(imu) > self.spec.max_imu:
            count_drop("pipeline_ring", "imu_truncated", len(imu) - self.spec.max_imu)
            imu = imu[-self.spec.max_imu:]
        head, slot_events, slot_imu = self._slots[seq % self.spec.slots]
        head[0] = -1
        slot_events[:len(events)] = events
        slot_imu[:len(imu)] = imu
        head[1:] = (len(events), len(imu), stream)
        head[0] = seq
        self.header[0] = seq + 1
        return seq

    def read(self) -> tuple[int, np.ndarray, np.ndarray, int] | None:
        """The oldest unread batch, copied out: (sequence number, events, imu, stream); None when there is none.
        Batches overwritten before they were read are skipped."""
        while True:
            written, seq = int(self.header[0]), int(self.header[1])
            if seq >= written:
                return None
            seq = max(seq, written - self.spec.slots)
            head, slot_events, slot_imu = self._slots[seq % self.spec.slots]
            if int(head[0]) != seq:  # being overwritten: the next one is the oldest now
                self.header[1] = seq + 1
                continue
            n_events, n_imu, stream = (int(v) for v in head[1:])
            events, imu = slot_events[:n_events].copy(), slot_imu[:n_imu].copy()
            torn = int(head[0]) != seq
            self.header[1] = seq + 1
            if not torn:
                return seq, events, imu, stream

    def close(self) -> None:
        self.header = None
        self._slots = []
        self._shm.close()

    def unlink(self) -> None:
        self._shm.unlink()


# ----- what runs in the worker --------------------------------------------------------------------------------------
def make_pipeline(config) -> Callable[[np.ndarray, np.ndarray], Any]:
    """The vision pipeline as one function of a batch (events, imu) -> BatchResult, keeping its state (both
    runners build it with this: the thread runner in the flight process, the process runner in the worker).

    Every kernel is loaded first (compiled on a cold cache), so none compiles mid-flight; until then no decision
    arrives and the pipeline-freshness failsafe holds."""
    from faithpilot.pipeline.batch import Pipeline
    from faithpilot.pipeline.warmup import warm_up

    log.info("pipeline_ready", warm_up_s=round(warm_up(config.pipeline, config.camera), 2))
    return Pipeline(config.pipeline, config.camera)


class StreamPipeline:
    """The pipeline as the flight process feeds it: a batch of a new camera stream (its clock restarted, or it
    reconnected) resets the pipeline's state first. Used by both runners."""

    def __init__(self, pipeline: Callable[[np.ndarray, np.ndarray], Any]):
        self.pipeline = pipeline
        self.stream = 0

    def restarts(self, stream: int) -> bool:
        """Whether a batch of `stream` starts a new stream."""
        return stream != self.stream

    def __call__(self, events: np.ndarray, imu: np.ndarray, stream: int):
        if self.restarts(stream):
            self.stream = stream
            reset = getattr(self.pipeline, "reset", None)  # stand-ins and recording wrappers may have none
            if reset is not None:
                reset(f"camera stream {stream}")
        return self.pipeline(events, imu)


@dataclass(frozen=True)
class WorkerResult:
    """What the flight process needs of a batch's BatchResult (the core: decision; the recording and the logs:
    foe, obstacles, flow, the counters), or the error the pipeline raised on it."""

    seq: int
    stream_restarted: bool
    decision: Any = None
    foe: Any = None
    obstacles: Any = None
    flow: np.ndarray | None = None
    events_in: int = 0
    events_kept: int = 0
    events_shed: int = 0
    stage_times_s: dict | None = None
    error: str | None = None

    @classmethod
    def of(cls, seq: int, stream_restarted: bool, result) -> "WorkerResult":
        fields = {name: getattr(result, name, None) for name in ("decision", "foe", "obstacles", "flow",
                                                                  "stage_times_s")}
        counts = {name: getattr(result, name, 0) for name in ("events_in", "events_kept", "events_shed")}
        return cls(seq, stream_restarted, **fields, **counts)


def _send(sock: socket.socket, message) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(_LENGTH.pack(len(data)) + data)


def _worker_main(config, spec: RingSpec, doorbell: socket.socket, results: socket.socket, pipeline) -> None:
    """The worker process: build the pipeline (loading its kernels), say ready, then run every batch the doorbell
    announces until the doorbell closes."""
    from faithpilot.logs import configure_logging

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the flight process decides
    configure_logging(config.logging.format, config.logging.level)
    log.info("pipeline_worker_started", pid=multiprocessing.current_process().pid)
    if config.pipeline.worker_niceness:
        try:
            os.nice(config.pipeline.worker_niceness)
        except OSError as exc:  # a seccomp filter without setpriority (the unit's): the worker runs at the same nice
            log.warning("pipeline_worker_nice_refused", niceness=config.pipeline.worker_niceness, error=repr(exc))
    ring = BatchRing.attach(spec)
    run = StreamPipeline(pipeline or make_pipeline(config))
    try:
        with frozen_heap():  # its kernels loaded: a full collection of them would stall a batch for 50-120 ms
            _send(results, ("ready", None, {}))
            _serve(run, ring, doorbell, results)
    except (BrokenPipeError, ConnectionError):  # the flight process is gone
        pass
    ring.close()
    log.info("pipeline_worker_stopped")


def _serve(run: StreamPipeline, ring: BatchRing, doorbell: socket.socket, results: socket.socket) -> None:
    sent = Counter()
    while doorbell.recv(4096):
        while (item := ring.read()) is not None:
            seq, events, imu, stream = item
            restarted = run.restarts(stream)
            try:
                message = WorkerResult.of(seq, restarted, run(events, imu, stream))
            except Exception as exc:  # a bad batch must not end the worker; lasting failure trips pipeline_stale
                count_drop("pipeline", type(exc).__name__)
                log.error("pipeline_failed", error=repr(exc), events=len(events), exc_info=exc)
                message = WorkerResult(seq, restarted, error=repr(exc))
            drops = Counter(DROPS)
            drops.subtract(sent)
            _send(results, ("result", message, {k: v for k, v in drops.items() if v}))
            sent = Counter(DROPS)


# ----- the flight process's side ------------------------------------------------------------------------------------
class WorkerDied(RuntimeError):
    pass


class PipelineWorker:
    """The worker process and its ring, from the flight process: `start()`, `submit()` each batch (from the loop's
    callbacks, never blocks), `next_result()` (awaits the worker's next WorkerResult; WorkerDied when it is gone),
    `close()` on the way out."""

    def __init__(self, config, pipeline=None, slots: int = 2):
        """`pipeline`: a picklable stand-in for the real pipeline (tests), built in the worker when None."""
        self.ring = BatchRing.create(slots, config.pipeline.max_events_per_batch)
        self._doorbell, doorbell_child = socket.socketpair()
        results_child, self._results = socket.socketpair()
        context = multiprocessing.get_context("spawn")  # no fork of a process with threads and a running loop
        self.process = context.Process(target=_worker_main, name="faithpilot-pipeline", daemon=True,
                                       args=(config, self.ring.spec, doorbell_child, results_child, pipeline))
        self.process.start()
        doorbell_child.close()
        results_child.close()
        self._doorbell.setblocking(False)
        self._reader: asyncio.StreamReader | None = None
        self._writer = None
        self.closed = False

    @property
    def pid(self) -> int | None:
        return self.process.pid

    async def ready(self) -> None:
        """Wait until the worker has built its pipeline (kernels loaded); WorkerDied if it ended first."""
        self._reader, self._writer = await asyncio.open_connection(sock=self._results)
        kind, _, _ = await self._receive()
        if kind != "ready":
            raise WorkerDied(f"pipeline worker sent {kind!r} before ready")

    def submit(self, events: np.ndarray, imu: np.ndarray, stream: int) -> int:
        """Put a batch in the ring and ring the doorbell; returns its sequence number."""
        seq = self.ring.write(events, imu, stream)
        try:
            self._doorbell.send(b"\x01")
        except BlockingIOError:  # the worker is not reading (hung): the ring holds the batch and counts overflow
            pass
        except OSError:  # the worker is gone; next_result() reports it
            pass
        return seq

    async def next_result(self) -> WorkerResult:
        """The worker's next result; its drop counters are added to this process's first."""
        _, message, drops = await self._receive()
        DROPS.update(drops)
        return message

    async def _receive(self):
        try:
            (n,) = _LENGTH.unpack(await self._reader.readexactly(_LENGTH.size))
            return pickle.loads(await self._reader.readexactly(n))
        except (asyncio.IncompleteReadError, ConnectionError) as exc:
            await asyncio.sleep(0.05)  # let the exit code arrive
            raise WorkerDied(f"pipeline worker ended (exit code {self.process.exitcode})") from exc

    def close(self) -> None:
        """Stop the worker (doorbell closed -> it returns; then SIGTERM; then SIGKILL) and free the ring."""
        if self.closed:
            return
        self.closed = True
        self._doorbell.close()
        for stop in (None, self.process.terminate, self.process.kill):
            if stop is not None:
                stop()
            self.process.join(STOP_WAIT_S)
            if self.process.exitcode is not None:
                break
        if self._writer is not None:
            self._writer.close()
        else:
            self._results.close()
        log.info("pipeline_worker_closed", exit_code=self.process.exitcode)
        self.ring.close()
        self.ring.unlink()
