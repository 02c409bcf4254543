"""iNav over MAVLink, with faithpilot as iNav's only receiver (serialrx_provider = MAVLINK).

iNav flies whatever RC_CHANNELS_OVERRIDE carries, so faithpilot must send RC all the time: its own frames while it
flies, and the pilot's CRSF channels, forwarded unchanged the moment they arrive, while released (the initial state).
The pilot's arm and override-switch channels are never generated: in faithpilot's own frames they are replaced by the
pilot's latest values. If the pilot's receiver goes silent while released, nothing is sent and iNav's own RX-loss
failsafe takes over, as it would with the receiver wired to iNav.
"""

from __future__ import annotations

import math

import structlog
from pymavlink.dialects.v20 import common as mavlink

from faithpilot.clock import monotonic_us, sleep
from faithpilot.drivers.channels import RcFrame, from_internal, to_wire
from faithpilot.drivers.fc_link import SerialFcLinkBase, Telemetry
from faithpilot.drivers.mavlink_codec import (
    MAV_MODE_FLAG_SAFETY_ARMED, STREAMS, MavlinkCodec, rc_channels_values, rc_override_fields,
)
from faithpilot.drivers.settings import ChannelSettings, FlightControllerSettings

log = structlog.get_logger()

AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
FAILSAFE_STATES = (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY)
#: Arm value sent before the pilot's receiver was ever heard: disarmed.
ARM_OFF_US = 1000
HEARTBEAT_PERIOD_S = 1.0
#: On release, the pilot's latest frame is sent at once only if younger than this (iNav's own RX timeout), µs.
PILOT_FRESH_US = 100_000
#: Stream requests are repeated this often until telemetry flows (iNav may boot after us, requests are best effort).
REQUEST_RETRY_S = 2.0


def with_pilot_switches(frame: RcFrame, pilot: RcFrame | None, channels: ChannelSettings) -> RcFrame:
    """`frame` with the arm and override-switch channels taken from the pilot (ARM_OFF_US / 1500 before any)."""
    aux = list(frame.aux_us) + [1500] * max(0, channels.count - 4 - len(frame.aux_us))
    for channel, default in ((channels.arm_channel, ARM_OFF_US), (channels.override_switch_channel, 1500)):
        index = channel - 5
        if index < len(aux):
            value = pilot.channel_us(channel) if pilot is not None else None
            aux[index] = default if value is None else value
    return frame.with_flight(aux_us=tuple(aux))


class MavlinkLink(SerialFcLinkBase):
    def __init__(self, settings: FlightControllerSettings, channels: ChannelSettings, name: str = "inav_mavlink"):
        super().__init__(settings, name)
        self.channels = channels
        # The pilot's frames keep all 16 CRSF channels when passed through.
        self._pilot_channels = channels.model_copy(update={"count": 16})
        self.codec = MavlinkCodec(settings.mavlink_system_id, settings.mavlink_component_id, name)
        self._pilot: RcFrame | None = None
        self._pilot_t_us = 0
        self._heartbeat = None
        self._attitude = None
        self._rc: RcFrame | None = None
        self.sys_status = None
        self._telemetry: Telemetry | None = None
        self.pilot_frames_forwarded = 0

    # ----- FlightControllerLink -----------------------------------------------------------------------------------
    async def run(self) -> None:
        await self._serve(self._heartbeat_loop, self._request_loop)

    async def release(self) -> None:
        if self._frame is not None:
            log.info("mavlink_rc_released", link=self.name, pilot_frame=self._pilot is not None)
        self._frame = None
        if self._pilot is not None and monotonic_us() - self._pilot_t_us < PILOT_FRESH_US:
            self._forward(self._pilot)  # hand over now rather than at the pilot's next frame

    @property
    def telemetry(self) -> Telemetry | None:
        return self._telemetry

    def on_pilot_frame(self, t_us: int, frame: RcFrame) -> None:
        """A CRC-valid frame from the pilot's CRSF receiver (`CrsfReceiver.on_frame`); forwarded at once while
        released. `t_us` is its receive time (host monotonic µs)."""
        self._pilot = frame
        self._pilot_t_us = t_us
        if self._frame is None:
            self._forward(frame)

    def _forward(self, frame: RcFrame) -> None:
        if self._write(self._override(to_wire(frame, self._pilot_channels))):
            self.rc_frames_sent += 1
            self.pilot_frames_forwarded += 1

    # ----- sending ------------------------------------------------------------------------------------------------
    def _override(self, wire_us: list[int]) -> bytes:
        return self.codec.encode(self.codec.mav.rc_channels_override_encode(
            self.settings.mavlink_target_system, AUTOPILOT_COMPONENT, *rc_override_fields(wire_us)))

    def _rc_bytes(self) -> bytes | None:
        # Released: the pilot's frames are forwarded as they arrive (on_pilot_frame), never resent stale.
        if self._frame is None:
            return None
        return self._override(to_wire(with_pilot_switches(self._frame, self._pilot, self.channels), self.channels))

    def stream_requests(self) -> bytes:
        """REQUEST_DATA_STREAM (older iNav) and SET_MESSAGE_INTERVAL (newer) for every stream we read."""
        rate_hz = self.settings.telemetry_rate_hz
        target = self.settings.mavlink_target_system
        out = b""
        for stream_id, message_id in STREAMS.values():
            out += self.codec.encode(self.codec.mav.request_data_stream_encode(
                target, AUTOPILOT_COMPONENT, stream_id, max(1, round(rate_hz)), 1))
            out += self.codec.encode(self.codec.mav.command_long_encode(
                target, AUTOPILOT_COMPONENT, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                message_id, 1e6 / rate_hz, 0, 0, 0, 0, 0))
        return out

    async def _heartbeat_loop(self) -> None:
        message = self.codec.mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        while True:
            self._write(self.codec.encode(message))
            await sleep(HEARTBEAT_PERIOD_S)

    async def _request_loop(self) -> None:
        while True:
            if self._attitude is None or not self.link_ok:
                self._write(self.stream_requests())
            await sleep(REQUEST_RETRY_S)

    # ----- receiving ----------------------------------------------------------------------------------------------
    def _on_bytes(self, data: bytes) -> None:
        for message in self.codec.feed(data):
            if message.get_srcSystem() != self.settings.mavlink_target_system:
                continue
            kind = message.get_type()
            if kind == "HEARTBEAT":
                if message.get_srcComponent() != AUTOPILOT_COMPONENT:
                    continue
                self._heartbeat = message
            elif kind == "ATTITUDE":
                self._attitude = message
            elif kind == "RC_CHANNELS":
                values = rc_channels_values(message)
                if len(values) >= 4:
                    self._rc = from_internal(values)  # iNav reports post-rcmap order: roll, pitch, yaw, throttle
            elif kind == "SYS_STATUS":
                self.sys_status = message
            else:
                continue
            self._mark_alive()
            self._telemetry = self._compose()

    def _compose(self) -> Telemetry | None:
        hb, att = self._heartbeat, self._attitude
        if hb is None or self._last_rx_us is None:
            return None
        nan = math.nan
        angles = (att.roll, att.pitch, att.yaw, att.rollspeed, att.pitchspeed, att.yawspeed) if att else (nan,) * 6
        return Telemetry(
            t_us=self._last_rx_us,
            armed=bool(hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
            override_mode_active=None,
            failsafe=hb.system_status in FAILSAFE_STATES,
            roll_rad=angles[0], pitch_rad=angles[1], yaw_rad=angles[2],
            p_radps=angles[3], q_radps=angles[4], r_radps=angles[5],
            rc=self._rc,
        )
