"""control.realtime_priority: the flight process's loop thread under SCHED_FIFO with SCHED_RESET_ON_FORK, every
thread and process it starts afterwards under SCHED_OTHER, and a refused policy logged while the flight goes on.

Each flight runs in a thread of its own (asyncio.run there), so the test process's main thread never changes policy.
"""

from __future__ import annotations

import asyncio
import gc
import os
import subprocess
import sys
import threading

import pytest
from structlog.testing import capture_logs

from faithpilot.app import EXIT_OK, Devices, FlightProcess
from faithpilot.bench.latency import with_runner
from faithpilot.config import ConfigError, FaithpilotConfig, parse_config
from faithpilot.control.state_machine import Mode
from faithpilot.realtime import enter_realtime, leave_realtime
from faithpilot.sdnotify import Notifier
from test_app_fakes import FakeCamera, FakeFc, FakeRange, ScriptedPipeline

PRIORITY = 10


def policy(tid: int = 0) -> int:
    """A thread's scheduling policy without the SCHED_RESET_ON_FORK flag (0: the calling thread)."""
    return os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK


def proc_policy(tid: int) -> int:
    """The policy the kernel reports for a thread of this process in /proc (independent of os.sched_getscheduler)."""
    with open(f"/proc/self/task/{tid}/sched") as f:
        return next(int(line.split(":")[1]) for line in f if line.startswith("policy"))


def in_thread(function):
    """function() in a new thread; its result, or its exception raised here."""
    out = {}

    def target():
        try:
            out["result"] = function()
        except BaseException as exc:  # re-raised in the test's thread
            out["error"] = exc

    thread = threading.Thread(target=target)
    thread.start()
    thread.join()
    if "error" in out:
        raise out["error"]
    return out["result"]


def _fifo_allowed() -> bool:
    def attempt():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
        except OSError:
            return False
        return True  # the thread ends at once: its policy goes with it

    return in_thread(attempt)


needs_fifo = pytest.mark.skipif(not _fifo_allowed(),
                                reason="this process may not use SCHED_FIFO (no CAP_SYS_NICE, RLIMIT_RTPRIO 0 or a "
                                "seccomp filter): tried sched_setscheduler in a thread and it was refused")


def realtime_config(priority: int = PRIORITY, runner: str = "thread") -> FaithpilotConfig:
    return with_runner(FaithpilotConfig(), runner, priority)


class PolicyRecordingPipeline(ScriptedPipeline):
    """ScriptedPipeline that notes the policy of the thread each batch runs in."""

    def __init__(self):
        super().__init__()
        self.policies: set[int] = set()

    def __call__(self, events, imu):
        self.policies.add(policy())
        return super().__call__(events, imu)


def fly_in_thread(config: FaithpilotConfig, seconds: float, pipeline=None, during=None):
    """The flight on fakes for `seconds` once in CRUISE, in a thread of its own; (exit code, process, what
    `during(process)` returned, the thread's policy after the flight)."""
    process = FlightProcess(config, Devices(FakeCamera(), FakeRange(), FakeFc(), pipeline=pipeline or ScriptedPipeline()),
                            notifier=Notifier({}))

    async def main():
        stop = asyncio.Event()
        task = asyncio.create_task(process.run(stop))
        while process.core.mode is not Mode.CRUISE and not task.done():
            await asyncio.sleep(0.02)
        seen = await during(process) if during is not None else None
        asyncio.get_running_loop().call_later(seconds, stop.set)
        return await task, seen

    def flight():
        code, seen = asyncio.run(main())
        return code, process, seen, policy()

    return in_thread(flight)


@pytest.mark.parametrize("value", [-1, 100])
def test_realtime_priority_is_validated_and_the_error_names_the_key(value):
    with pytest.raises(ConfigError) as info:
        parse_config({"control": {"realtime_priority": value}})
    message = str(info.value)
    assert f"control.realtime_priority = {value}" in message and "at least 0 and at most 99" in message
    assert parse_config({"control": {"realtime_priority": 99}}).control.realtime_priority == 99
    assert FaithpilotConfig().control.realtime_priority == 0  # off unless asked for


@needs_fifo
def test_fifo_with_reset_on_fork_threads_and_processes_started_afterwards_run_normal():
    def check():
        before = threading.Thread(target=threading.Event().wait, args=(5,), daemon=True)
        before.start()
        previous = enter_realtime(PRIORITY)
        assert previous is not None
        me = threading.get_native_id()
        mine = (policy(), os.sched_getparam(0).sched_priority, os.sched_getscheduler(0) & os.SCHED_RESET_ON_FORK,
                proc_policy(me))
        seen = {}
        child = threading.Thread(target=lambda: seen.update(policy=policy(), tid=threading.get_native_id(),
                                                            nice=os.getpriority(os.PRIO_PROCESS, 0)))
        child.start()
        child.join()
        spawned = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                                 capture_output=True, text=True, check=True).stdout.strip()
        already = policy(before.native_id)
        leave_realtime(previous)
        return mine, seen, int(spawned), already, policy()

    mine, child, spawned, already, after = in_thread(check)
    assert mine == (os.SCHED_FIFO, PRIORITY, os.SCHED_RESET_ON_FORK, os.SCHED_FIFO)
    assert child["policy"] == os.SCHED_OTHER and child["nice"] >= 0
    assert spawned == os.SCHED_OTHER
    assert already == os.SCHED_OTHER  # a thread that existed before keeps its own policy
    assert after == os.SCHED_OTHER  # put back at exit


@needs_fifo
def test_the_flight_loop_runs_fifo_and_its_pipeline_thread_normal():
    pipeline = PolicyRecordingPipeline()

    async def during(process):
        return policy(), os.sched_getparam(0).sched_priority

    code, process, loop_policy, after = fly_in_thread(realtime_config(), 0.4, pipeline, during)
    assert code == EXIT_OK and process.stats.totals["batches"] > 5
    assert loop_policy == (os.SCHED_FIFO, PRIORITY)
    assert pipeline.policies == {os.SCHED_OTHER}  # the thread runner's pipeline thread, started after the call
    assert after == os.SCHED_OTHER
    assert process.devices.fc.record[-1][1] == "release"


@needs_fifo
def test_the_worker_process_runs_normal_beside_a_fifo_loop():
    async def during(process):
        return policy(), policy(process.worker.pid)

    code, process, (loop_policy, worker_policy), _ = fly_in_thread(realtime_config(runner="process"), 0.3,
                                                                   during=during)
    assert code == EXIT_OK and process.stats.totals["batches"] > 5
    assert (loop_policy, worker_policy) == (os.SCHED_FIFO, os.SCHED_OTHER)


def test_a_refused_policy_is_logged_and_the_flight_goes_on(monkeypatch):
    calls = []

    def refuse(pid, policy_, param):
        calls.append((pid, policy_, param.sched_priority))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with capture_logs() as logs:
        code, process, _, after = fly_in_thread(realtime_config(), 0.3)
    assert calls == [(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, PRIORITY)]  # tried once, nothing to put back
    refused = [e for e in logs if e["event"] == "realtime_refused"]
    assert len(refused) == 1 and refused[0]["log_level"] == "warning"
    assert refused[0]["priority"] == PRIORITY and "Operation not permitted" in refused[0]["error"]
    assert code == EXIT_OK and after == os.SCHED_OTHER
    assert process.core.mode is Mode.CRUISE
    kinds = [kind for _, kind, _ in process.devices.fc.record]
    assert kinds.count("rc") > 5 and kinds[-1] == "release"


def test_off_changes_nothing(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: pytest.fail("realtime_priority = 0 must not call it"))
    code, process, _, _ = fly_in_thread(realtime_config(priority=0), 0.2)
    assert code == EXIT_OK


def test_the_flight_keeps_the_collector_off_its_start_up_heap_and_gives_it_back_at_exit():
    assert gc.get_freeze_count() == 0

    async def during(process):
        gc.collect()  # a full collection in flight: it must not have put the frozen objects back
        return gc.get_freeze_count(), any(gc.is_tracked(o) and o is process.config for o in gc.get_objects(2))

    code, process, (frozen, config_in_gen2), _ = fly_in_thread(realtime_config(priority=0), 0.2, during=during)
    assert code == EXIT_OK
    assert frozen > 10_000  # modules, numba, the config: what was alive at the start
    assert not config_in_gen2  # the config, alive since before the flight, is out of the collector's walk
    assert gc.get_freeze_count() == 0  # unfrozen at exit


def test_the_benchmarks_realtime_argument_sets_the_key_for_the_run():
    import argparse

    from faithpilot.bench.latency import add_runner_arguments, policy_line

    parser = argparse.ArgumentParser()
    add_runner_arguments(parser)
    args = parser.parse_args(["--realtime", "10", "--runner", "process"])
    config = with_runner(FaithpilotConfig(), args.runner, args.realtime)
    assert (config.control.realtime_priority, config.pipeline.runner) == (10, "process")
    assert "SCHED_FIFO 10" in policy_line(config) and "normal policy" in policy_line(FaithpilotConfig())
    assert with_runner(FaithpilotConfig(), None, None).control.realtime_priority == 0  # the config's
    with pytest.raises(SystemExit):
        parser.parse_args(["--realtime", "100"])
