"""Logging never stops the code that logs: a dead stream is a counted drop, and the default stream is looked up at
each call (a driver's error path logs; an exception there once killed the TFMini reader in the test suite)."""

import io

import structlog

from faithpilot.logs import configure_logging
from faithpilot.queues import DROPS


def test_a_closed_stream_is_a_counted_drop_not_an_exception():
    stream = io.StringIO()
    configure_logging("json", "info", stream=stream)
    try:
        structlog.get_logger().info("first", n=1)
        assert '"event": "first"' in stream.getvalue()
        stream.close()
        before = DROPS["log.write_failed"]
        structlog.get_logger().warning("tfmini_unavailable", reason="no port")  # must not raise
        assert DROPS["log.write_failed"] == before + 1
    finally:
        configure_logging("console", "info")


def test_the_default_stream_is_whatever_stderr_is_when_a_line_is_written(monkeypatch):
    configure_logging("console", "info")
    later = io.StringIO()
    monkeypatch.setattr("sys.stderr", later)
    structlog.get_logger().info("after_the_swap")
    assert "after_the_swap" in later.getvalue()
