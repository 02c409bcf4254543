"""The interface both iNav backends (MSP and MAVLink) implement, and the telemetry they report."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from faithpilot.drivers.channels import RcFrame


@dataclass(frozen=True)
class Telemetry:
    """What iNav last told us. `t_us` is the host's monotonic receive time (time.monotonic_ns() // 1000)."""

    t_us: int
    armed: bool
    #: MSP: the "MSP RC OVERRIDE" mode is active (faithpilot may fly). MAVLink: None (the pilot's switch is on CRSF).
    override_mode_active: bool | None
    #: iNav reports its own RX/override failsafe.
    failsafe: bool
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    #: Body rates, rad/s (roll p, pitch q, yaw r); NaN when the backend does not report them.
    p_radps: float
    q_radps: float
    r_radps: float
    #: The RC channels iNav sees, by name; None until first reported.
    rc: RcFrame | None


class FlightControllerLink(Protocol):
    """One iNav connection. `run()` is the long-lived task (reads, polls, heartbeats); the rest never block long."""

    async def run(self) -> None: ...

    async def send_rc(self, frame: RcFrame) -> None:
        """Write one RC override frame (clamped, in the configured wire order)."""

    async def release(self) -> None:
        """Hand control back: MSP stops overriding; MAVLink passes the pilot's last CRSF channels through."""

    @property
    def telemetry(self) -> Telemetry | None:
        """The newest telemetry, or None before the first message."""

    @property
    def link_ok(self) -> bool:
        """Telemetry arrived within the configured link timeout."""
