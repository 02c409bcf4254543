"""structlog set-up: JSON lines for journald and files, a readable console format for the bench."""

from __future__ import annotations

import logging
import sys

import structlog

from faithpilot.queues import count_drop


class SafePrintLogger:
    """Prints each rendered line to `stream`, or to whatever sys.stderr is at the time of the call.

    A line that cannot be written (the stream closed or broken: journald restarted, a pipe gone, a test's captured
    stream released) is a counted drop ("log.write_failed"), never an exception: a log call sits in every driver's
    error path, and raising there would stop the driver instead of reporting its error.
    """

    def __init__(self, stream=None):
        self._stream = stream

    def msg(self, message: str) -> None:
        try:
            print(message, file=self._stream or sys.stderr, flush=True)
        except (OSError, ValueError):
            count_drop("log", "write_failed")

    debug = info = warning = warn = error = critical = exception = fatal = failure = err = log = msg


def configure_logging(fmt: str = "console", level: str = "info", stream=None) -> None:
    renderer = structlog.processors.JSONRenderer() if fmt == "json" else structlog.dev.ConsoleRenderer(colors=False)
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(getattr(logging, level.upper())),
        logger_factory=lambda *args: SafePrintLogger(stream),
        cache_logger_on_first_use=False,
    )
