"""The process runner (faithpilot.pipeline_worker): the shared-memory ring's order, overflow, torn and oversized
batches; a dead or hung worker is a stale pipeline to the failsafe; every way out releases and stops the worker."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from faithpilot.app import EXIT_ERROR, EXIT_OK, Devices, FlightProcess
from faithpilot.config import ConfigError, FaithpilotConfig, load_config
from faithpilot.control.state_machine import Mode
from faithpilot.pipeline_worker import BatchRing
from faithpilot.queues import DROPS
from faithpilot.sdnotify import Notifier
from faithpilot.types import IMU_DTYPE, make_events
from test_app_fakes import FakeCamera, FakeFc, FakeRange, ScriptedPipeline
from test_app_process import TESTS, records, wait_for_frames


def batch(k: int, n: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Batch k: n events at times k*1000 + 0..n-1 µs, x = k, and one IMU sample."""
    events = make_events(k * 1000 + np.arange(n), np.full(n, k), np.arange(n), np.ones(n))
    imu = np.zeros(1, IMU_DTYPE)
    imu["t_us"] = k * 1000
    return events, imu


@pytest.fixture
def ring():
    ring = BatchRing.create(slots=3, max_events=100, max_imu=8)
    yield ring
    ring.close()
    ring.unlink()


def test_ring_keeps_order_and_counts_the_overwritten_oldest(ring):
    consumer = BatchRing.attach(ring.spec)
    before = DROPS["pipeline_ring.overwritten"]
    for k in range(5):  # 3 slots: batches 0 and 1 are overwritten unread
        assert ring.write(*batch(k), stream=7) == k
    assert DROPS["pipeline_ring.overwritten"] - before == 2 and ring.depth() == 3
    read = []
    while (item := consumer.read()) is not None:
        read.append(item)
    assert [seq for seq, *_ in read] == [2, 3, 4]
    for seq, events, imu, stream in read:
        expected_events, expected_imu = batch(seq)
        assert np.array_equal(events, expected_events) and np.array_equal(imu, expected_imu) and stream == 7
    ring.write(*batch(5), stream=7)  # read as it comes
    assert consumer.read()[0] == 5 and consumer.read() is None
    assert DROPS["pipeline_ring.overwritten"] - before == 2
    consumer.close()


class _OverwrittenDuringCopy(np.ndarray):
    """A slot's events whose copy first lets the producer overwrite the slot (a read torn by an overwrite)."""

    def copy(self, *args, **kwargs):
        type(self).producer.write(*batch(9), stream=0)
        return np.asarray(self).copy()


def test_ring_discards_a_read_torn_by_an_overwrite(ring):
    consumer = BatchRing.attach(ring.spec)
    for k in range(3):
        ring.write(*batch(k), stream=0)
    head, events, imu = consumer._slots[0]
    _OverwrittenDuringCopy.producer = ring
    consumer._slots[0] = (head, events.view(_OverwrittenDuringCopy), imu)
    before = DROPS["pipeline_ring.overwritten"]
    seq, got, _, _ = consumer.read()  # batch 0 was torn: the next oldest comes instead
    assert seq == 1 and np.array_equal(got, batch(1)[0])
    assert DROPS["pipeline_ring.overwritten"] - before == 1  # counted once, by the producer
    consumer._slots[0] = (head, events, imu)
    assert [consumer.read()[0], consumer.read()[0]] == [2, 3] and consumer.read() is None
    consumer.close()


def test_ring_thins_an_oversized_batch_and_keeps_the_newest_imu(ring):
    n = 250
    events = make_events(np.arange(n), np.arange(n) % 240, np.zeros(n), np.ones(n))
    imu = np.zeros(20, IMU_DTYPE)
    imu["t_us"] = np.arange(20)
    shed, truncated = DROPS["pipeline.events_shed"], DROPS["pipeline_ring.imu_truncated"]
    ring.write(events, imu, stream=0)
    _, got_events, got_imu, _ = BatchRing.attach(ring.spec).read()
    assert len(got_events) == 100 and np.array_equal(got_events, events[np.arange(100) * n // 100])
    assert DROPS["pipeline.events_shed"] - shed == 150
    assert np.array_equal(got_imu["t_us"], np.arange(12, 20))
    assert DROPS["pipeline_ring.imu_truncated"] - truncated == 12


def test_runner_is_validated_and_the_error_names_the_key(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text('[pipeline]\nrunner = "fork"\n')
    with pytest.raises(ConfigError, match="pipeline.runner"):
        load_config(path)
    path.write_text('[pipeline]\nrunner = "process"\n')
    assert load_config(path).pipeline.runner == "process"


# ----- the flight process with the worker ---------------------------------------------------------------------------
def process_config(**pipeline) -> FaithpilotConfig:
    config = FaithpilotConfig()
    return config.model_copy(update={"pipeline": config.pipeline.model_copy(update={"runner": "process", **pipeline})})


def fly(seconds, fc=None, during=None, scripted=None, **pipeline):
    """The flight process with the process runner (`scripted`, default a ScriptedPipeline, in the worker) on fakes;
    `during(process)` starts once the worker is up (CRUISE). `pipeline`: pipeline settings."""
    fc = fc or FakeFc()
    process = FlightProcess(process_config(**pipeline),
                            Devices(FakeCamera(), FakeRange(), fc, pipeline=scripted or ScriptedPipeline()),
                            notifier=Notifier({}))

    async def main():
        stop = asyncio.Event()
        task = asyncio.create_task(process.run(stop))
        while process.core.mode is not Mode.CRUISE and not task.done():
            await asyncio.sleep(0.02)
        if during is not None:
            await during(process)
        asyncio.get_running_loop().call_later(seconds, stop.set)
        return await task

    return asyncio.run(main()), process


def kinds(fc):
    return [kind for _, kind, _ in fc.record]


def test_the_worker_flies_decisions_and_is_stopped_at_exit():
    niceness = []

    async def during(process):
        niceness.append(os.getpriority(os.PRIO_PROCESS, process.worker.pid) - os.getpriority(os.PRIO_PROCESS, 0))

    code, process = fly(0.5, during=during, worker_niceness=3)
    assert code == EXIT_OK and process.core.mode is Mode.CRUISE
    assert process.stats.totals["batches"] > 10 and kinds(process.devices.fc)[-1] == "release"
    assert process.worker.process.exitcode is not None  # stopped (on its own once the doorbell closed, or SIGTERM)
    assert niceness == [3]  # pipeline.worker_niceness


class FreezeNotingPipeline(ScriptedPipeline):
    """ScriptedPipeline that writes, in the worker, how many objects the garbage collector has frozen."""

    def __init__(self, path: Path):
        super().__init__()
        self.path = path

    def __call__(self, events, imu):
        import gc

        self.path.write_text(str(gc.get_freeze_count()))
        return super().__call__(events, imu)


def test_the_worker_keeps_the_collector_off_its_loaded_heap(tmp_path):
    noted = tmp_path / "freeze_count"
    code, process = fly(0.3, scripted=FreezeNotingPipeline(noted))
    assert code == EXIT_OK and process.stats.totals["batches"] > 5
    assert int(noted.read_text()) > 10_000  # numpy, the kernels' modules: alive when the worker was ready


@pytest.mark.parametrize("fault", [signal.SIGKILL, signal.SIGSTOP])
def test_a_dead_or_hung_worker_is_a_stale_pipeline(fault):
    died = DROPS["pipeline_worker.died"]

    async def during(process):
        os.kill(process.worker.pid, fault)

    code, process = fly(1.0, during=during)
    assert code == EXIT_OK
    assert process.core.mode is Mode.FAILSAFE
    assert any("pipeline_stale" in t.cause for t in process.core.history if t.target is Mode.FAILSAFE)
    assert DROPS["pipeline_worker.died"] - died == (1 if fault == signal.SIGKILL else 0)
    assert kinds(process.devices.fc)[-1] == "release"
    assert process.worker.process.exitcode is not None  # the hung one too: killed on the way out


def test_an_exception_releases_and_stops_the_worker():
    fc = FakeFc(fail_after_s=0.3)
    code, process = fly(2.0, fc=fc)
    assert code == EXIT_ERROR and kinds(fc)[-1] == "release"
    assert process.worker.process.exitcode is not None


def test_sigterm_releases_and_stops_the_worker(tmp_path):
    config = tmp_path / "config.toml"
    config.write_text('[pipeline]\nrunner = "process"\n[logging]\nformat = "json"\n')
    log_path = tmp_path / "fc.jsonl"
    env = {**os.environ, "PYTHONPATH": str(TESTS), "FAITHPILOT_FAKE_FC_LOG": str(log_path)}
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([sys.executable, "-m", "faithpilot", "run", "--config", str(config), "--devices",
                             "test_app_fakes:make_devices"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_for_frames(proc, log_path)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert records(log_path)[-1]["kind"] == "release"
    lines = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    pid = next(line["pid"] for line in lines if line["event"] == "pipeline_worker_started")
    assert any(line["event"] == "pipeline_worker_closed" for line in lines)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)



def test_cancellation_releases_and_stops_the_worker():
    fc = FakeFc()
    process = FlightProcess(process_config(), Devices(FakeCamera(), FakeRange(), fc, pipeline=ScriptedPipeline()),
                            notifier=Notifier({}))

    async def main():
        task = asyncio.create_task(process.run())
        while process.core.mode is not Mode.CRUISE:
            await asyncio.sleep(0.02)
        task.cancel()  # what asyncio.run does on KeyboardInterrupt
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    assert "rc" in kinds(fc) and kinds(fc)[-1] == "release"
    assert process.worker.process.exitcode is not None
