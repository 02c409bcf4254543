"""Tunables of the device drivers ([drivers.*] in config.toml)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from faithpilot.settings_base import Section


class ChannelSettings(Section):
    #: Receiver wire order of the four flight channels, as iNav's `map` setting: A roll, E pitch, T throttle, R yaw.
    wire_order: str = Field("AETR", pattern=r"^[AETR]{4}$")
    #: Pulses outside this range are invalid for iNav (rx_min_usec / rx_max_usec), µs.
    min_us: int = Field(885, ge=700, le=1500)
    max_us: int = Field(2115, ge=1500, le=2300)
    #: Channels faithpilot writes in total (flight channels + AUX).
    count: int = Field(8, ge=4, le=18)
    #: 1-based channel of the pilot's manual override switch (MAVLink/CRSF path), and its "pilot flies" side.
    override_switch_channel: int = Field(6, ge=5, le=16)
    override_switch_pilot_above_us: int = Field(1700, ge=1000, le=2000)
    #: 1-based arm channel (passed through from the pilot, never generated).
    arm_channel: int = Field(5, ge=5, le=16)

    @model_validator(mode="after")
    def _check(self):
        if sorted(self.wire_order) != sorted("AETR"):
            raise ValueError(f"wire_order = {self.wire_order!r} must use each of A, E, T, R once")
        if self.min_us >= self.max_us:
            raise ValueError(f"min_us = {self.min_us} must be below max_us = {self.max_us}")
        if self.override_switch_channel == self.arm_channel:
            raise ValueError("override_switch_channel and arm_channel must differ")
        return self


class DvsSettings(Section):
    vendor_id: int = Field(0x152A, ge=0, le=0xFFFF)
    product_id: int = Field(0x841A, ge=0, le=0xFFFF)
    #: Size of one bulk read, bytes (large reads keep up with pyusb's single transfer in flight).
    read_size_bytes: int = Field(65536, ge=512, le=4 * 1024 * 1024)
    read_timeout_ms: int = Field(100, ge=1, le=10_000)
    #: IMU full-scale ranges uploaded to the camera.
    accel_full_scale_g: Literal[2, 4, 8, 16] = 4
    gyro_full_scale_dps: Literal[250, 500, 1000, 2000] = 500
    #: Negate these IMU axes after decoding (mounting).
    imu_flip_xyz: tuple[bool, bool, bool] = (False, False, False)
    #: Seconds between attempts to find the camera again after an unplug.
    reconnect_interval_s: float = Field(1.0, gt=0.0, le=60.0)


class TfminiSettings(Section):
    port: str = "/dev/ttyAMA1"
    baud: int = Field(115200, gt=0)
    #: "tfmini" (original: no temperature, no 5A commands), "tfmini-s" or "tfmini-plus".
    model: Literal["tfmini", "tfmini-s", "tfmini-plus"] = "tfmini-s"
    #: Frame rate to request (TFmini-S/Plus only); none leaves the sensor's setting alone, Hz.
    frame_rate_hz: int | None = Field(None, ge=1, le=1000)
    #: Frames weaker than this are rejected (datasheet: < 100 is unreliable).
    min_strength: int = Field(100, ge=0, le=65535)
    #: Distance from the lidar to the bottom of the landing gear, m (subtracted).
    mount_offset_m: float = Field(0.0, ge=-1.0, le=1.0)
    #: A reading farther from the last accepted one than this rate allows is dropped (a spike), m/s.
    max_rate_mps: float = Field(5.0, gt=0.0, le=100.0)
    #: Seconds between attempts to reopen the port after it vanished (USB-UART unplugged).
    reconnect_interval_s: float = Field(1.0, gt=0.0, le=60.0)

    @model_validator(mode="after")
    def _check(self):
        if self.frame_rate_hz is not None and self.model == "tfmini":
            raise ValueError("frame_rate_hz needs a TFmini-S or TFmini Plus (the original TFmini has no such command)")
        return self


class FlightControllerSettings(Section):
    #: "msp": MSP RC override, the pilot's receiver stays on iNav (safe default). "mavlink": faithpilot is iNav's
    #: receiver and the pilot's CRSF receiver is read by faithpilot.
    backend: Literal["msp", "mavlink"] = "msp"
    port: str = "/dev/ttyAMA0"
    baud: int = Field(115200, gt=0)
    #: Rate of RC frames sent to iNav, Hz (iNav drops the link after 100-200 ms without one).
    rc_rate_hz: float = Field(50.0, ge=20.0, le=100.0)
    #: Rate of the telemetry polls (MSP: ATTITUDE, RAW_IMU, RC; the status goes every RC period) or of the requested
    #: streams (MAVLink), Hz.
    telemetry_rate_hz: float = Field(20.0, ge=1.0, le=50.0)
    #: iNav's `msp_override_channels`: bit i = internal channel i (0 roll, 1 pitch, 2 yaw, 3 throttle, 4 AUX1...).
    msp_override_mask: int = Field(0b1111, ge=1, le=0xFFFF)
    mavlink_system_id: int = Field(255, ge=1, le=255)
    mavlink_component_id: int = Field(191, ge=1, le=255)
    mavlink_target_system: int = Field(1, ge=1, le=255)
    #: Telemetry older than this marks the link lost, ms.
    link_timeout_ms: int = Field(300, ge=50, le=5000)
    #: MAVLink: faithpilot takes over only once iNav delivers ATTITUDE (iNav's mavlink_extra1_rate) and HEARTBEAT
    #: (mavlink_extra2_rate on builds that ignore stream requests) at least this often, counted over the last
    #: rate_window_s, Hz. iNav's scheduler delivers at most 25 Hz per stream.
    min_attitude_rate_hz: float = Field(10.0, gt=0.0, le=25.0)
    min_heartbeat_rate_hz: float = Field(0.5, gt=0.0, le=25.0)
    rate_window_s: float = Field(2.0, ge=0.5, le=10.0)

    @model_validator(mode="after")
    def _check(self):
        lowest_hz = min(self.min_attitude_rate_hz, self.min_heartbeat_rate_hz)
        if self.rate_window_s * lowest_hz < 1.0:
            raise ValueError(f"rate_window_s = {self.rate_window_s} s must hold one message at the lowest minimum "
                             f"rate ({lowest_hz:g} Hz): at least {1 / lowest_hz:g} s")
        return self


class CrsfSettings(Section):
    port: str = "/dev/ttyAMA2"
    baud: int = Field(420000, gt=0)
    #: No CRC-valid RC_CHANNELS_PACKED for this long means the pilot's link is lost, ms.
    lost_after_ms: int = Field(100, ge=20, le=2000)


class DriverSettings(Section):
    channels: ChannelSettings = ChannelSettings()
    dvs: DvsSettings = DvsSettings()
    tfmini: TfminiSettings = TfminiSettings()
    flight_controller: FlightControllerSettings = FlightControllerSettings()
    crsf: CrsfSettings = CrsfSettings()
