"""Real-time scheduling of a thread of the flight process (control.realtime_priority).

`enter_realtime` puts the calling thread under SCHED_FIFO with SCHED_RESET_ON_FORK, so every thread and process it
starts afterwards runs SCHED_OTHER at nice 0: a pipeline at 100 % of a core cannot starve the board. The flight's
loop thread calls it when the flight starts (faithpilot.app), and the camera's USB reader thread calls it for itself
(faithpilot.drivers.dvs240): the reader carries the IMU samples and holds the interpreter lock while it decodes, so
left at the normal policy it is the one thread busy processes can delay, and the loop waits on it. Refused (no
CAP_SYS_NICE, RLIMIT_RTPRIO, a seccomp filter), the thread logs `realtime_refused` and runs at the normal policy.

`frozen_heap` keeps the cyclic garbage collector off the objects alive when the flight, or the pipeline worker,
starts (the modules, the kernels' dispatchers, scikit-learn, the config): one full collection of that heap stops
every thread of the process for 50-120 ms on the bench machine (measured with gc.callbacks in bench soak), longer
than two control periods, and one comes whenever the long-lived objects have grown by a quarter.
"""

from __future__ import annotations

import contextlib
import gc
import os
import threading

import structlog

log = structlog.get_logger()


def enter_realtime(priority: int) -> tuple[int, os.sched_param] | None:
    """The calling thread to SCHED_FIFO at `priority` with SCHED_RESET_ON_FORK (control.realtime_priority; see the
    module docstring). Returns its previous policy and parameter for `leave_realtime`, or None when nothing changed:
    0 (off), or refused (logged as realtime_refused; the flight goes on at the normal policy)."""
    if not priority:
        return None
    previous = (os.sched_getscheduler(0), os.sched_getparam(0))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except OSError as exc:
        log.warning("realtime_refused", thread=threading.current_thread().name, priority=priority, error=repr(exc),
                    fix="CAP_SYS_NICE or LimitRTPRIO, and sched_setscheduler allowed (docs/service.md)")
        return None
    log.info("realtime_policy", thread=threading.current_thread().name, policy="SCHED_FIFO", priority=priority,
             reset_on_fork=True)
    return previous


def leave_realtime(previous: tuple[int, os.sched_param] | None) -> None:
    """The calling thread back to the policy `enter_realtime` found. SCHED_RESET_ON_FORK stays set: without
    CAP_SYS_NICE only a privileged thread may clear it, and a normal thread's children are normal anyway."""
    if previous is None:
        return
    policy, param = previous
    try:
        os.sched_setscheduler(0, policy | os.SCHED_RESET_ON_FORK, param)
    except OSError as exc:
        log.warning("realtime_not_restored", error=repr(exc))


@contextlib.contextmanager
def frozen_heap():
    """Move every object alive into the collector's permanent generation for the duration (gc.freeze), so that a full
    collection in flight walks only what the flight itself allocated; put back at exit (gc.unfreeze), for callers
    that go on in this process. No collection first: one costs as much as the pause avoided (0.1-1 s in a test
    process's heap, delaying the flight's start); garbage frozen with the rest waits for the unfreeze."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
