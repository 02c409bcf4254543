"""Pseudo-terminal pairs for driver tests: the test plays the device on `master`, the driver opens `path`."""

from __future__ import annotations

import os
import pty
import tty
from dataclasses import dataclass


@dataclass
class PtyPair:
    master: int
    slave: int
    path: str

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def open_pty_pair() -> PtyPair:
    master, slave = pty.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    return PtyPair(master, slave, os.ttyname(slave))
