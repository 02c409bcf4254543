"""systemd's notify protocol (sd_notify): one datagram per message to the unix socket in $NOTIFY_SOCKET.

Used for READY=1 once the control loop ticks, WATCHDOG=1 from the control loop (so a stuck loop gets the service
restarted), and STOPPING=1 on the way out. Without $NOTIFY_SOCKET (not started by systemd) every call is a no-op.
"""

from __future__ import annotations

import os
import socket

import structlog

log = structlog.get_logger()


def socket_address(value: str) -> str | bytes:
    """$NOTIFY_SOCKET -> address for connect(); a leading '@' names the abstract namespace."""
    return b"\0" + value[1:].encode() if value.startswith("@") else value


def watchdog_period_us(environ=os.environ) -> int | None:
    """Half of systemd's WatchdogSec (from $WATCHDOG_USEC), the usual ping period; None when no watchdog is set.
    $WATCHDOG_PID, when present, must name this process."""
    usec = environ.get("WATCHDOG_USEC")
    pid = environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        return max(int(usec) // 2, 1)
    except ValueError:
        return None


class Notifier:
    def __init__(self, environ=os.environ):
        path = environ.get("NOTIFY_SOCKET")
        self._sock: socket.socket | None = None
        if path:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            try:
                self._sock.connect(socket_address(path))
            except OSError as exc:
                log.warning("sd_notify_unavailable", socket=path, error=str(exc))
                self._sock.close()
                self._sock = None
        self.watchdog_period_us = watchdog_period_us(environ) if self._sock else None
        self._last_watchdog_us: int | None = None

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, message: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.send(message.encode())
            return True
        except OSError as exc:  # systemd gone or the socket full: never worth stopping the flight for
            log.warning("sd_notify_failed", message=message, error=str(exc))
            return False

    def ready(self) -> bool:
        return self.notify("READY=1")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def watchdog(self, now_us: int) -> bool:
        """Ping the watchdog if its period is due (call it every control tick)."""
        period = self.watchdog_period_us
        if period is None:
            return False
        if self._last_watchdog_us is not None and now_us - self._last_watchdog_us < period // 2:
            return False
        self._last_watchdog_us = now_us
        return self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
