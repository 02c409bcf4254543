"""MavlinkLink over a real pty against the iNav twin (faithpilot is iNav's receiver), with the CRSF twin as pilot."""

from __future__ import annotations

import asyncio
import contextlib
import math

import pytest

from faithpilot.drivers.channels import RcFrame
from faithpilot.drivers.crsf import CrsfReceiver
from faithpilot.drivers.inav_mavlink import ARM_OFF_US, MavlinkLink, with_pilot_switches
from faithpilot.drivers.settings import ChannelSettings, CrsfSettings, FlightControllerSettings
from faithpilot.queues import DROPS
from faithpilot.sim.devices.crsf_twin import CrsfTwin
from faithpilot.sim.devices.inav_twin import InavTwin

from test_inav_twin_msp import commanding, running, wait_until

CH = ChannelSettings()


def _link(twin, **overrides) -> MavlinkLink:
    return MavlinkLink(FlightControllerSettings(backend="mavlink", port=twin.path, **overrides), CH)


def test_rc_reaches_the_twin_in_wire_order_and_arm_stays_off_without_a_pilot():
    ours = RcFrame(roll_us=1600, pitch_us=1450, throttle_us=1380, yaw_us=1520, aux_us=(2000, 2000, 1700, 1300))

    async def main():
        twin = InavTwin("mavlink")
        link = _link(twin)
        async with running(twin, link):
            asyncio.create_task(commanding(link, ours))
            assert await wait_until(lambda: not twin.failsafe, 2.0)  # 0.7 s of frames to leave RX failsafe
            overrides = [c.message for c in twin.commands if c.name == "RC_CHANNELS_OVERRIDE"]
            return twin.flying, overrides[-1], [c.t_s for c in twin.commands if c.name == "RC_CHANNELS_OVERRIDE"]

    flying, last, times = asyncio.run(main())
    # AETR on the wire: ch1 roll, ch2 pitch, ch3 throttle, ch4 yaw; channels 9-18 "no change" (0).
    assert [last.chan1_raw, last.chan2_raw, last.chan3_raw, last.chan4_raw] == [1600, 1450, 1380, 1520]
    assert last.chan9_raw == 0 and last.chan18_raw == 0
    # The arm channel (5) is never generated: without a pilot frame it is sent as "off"; the override
    # switch (6) likewise gets a neutral value instead of ours.
    assert (last.chan5_raw, last.chan6_raw, last.chan7_raw, last.chan8_raw) == (ARM_OFF_US, 1500, 1700, 1300)
    assert (flying.roll_us, flying.pitch_us, flying.throttle_us, flying.yaw_us) == (1600, 1450, 1380, 1520)
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert sum(gaps) / len(gaps) == pytest.approx(1 / 50, rel=0.3) and max(gaps) < 0.1  # 50 Hz, never lost


def test_telemetry_streams_heartbeat_and_requests():
    async def main():
        twin = InavTwin("mavlink")
        twin.set_armed(True)
        twin.set_attitude(0.1, -0.2, 2.5)
        twin.set_rates(0.3, -0.4, 0.05)
        link = _link(twin, telemetry_rate_hz=20.0)
        async with running(twin, link):
            asyncio.create_task(commanding(link, RcFrame(throttle_us=1300)))
            assert await wait_until(lambda: link.telemetry is not None and link.telemetry.rc is not None
                                    and not math.isnan(link.telemetry.roll_rad), 2.0)
            await asyncio.sleep(1.1)
            names = [c.name for c in twin.commands]
            return link.telemetry, dict(twin.stream_rates_hz), names, link.link_ok

    tel, rates, names, ok = asyncio.run(main())
    assert ok and tel.armed and not tel.failsafe and tel.override_mode_active is None
    assert (tel.roll_rad, tel.pitch_rad, tel.yaw_rad) == pytest.approx((0.1, -0.2, 2.5))
    assert (tel.p_radps, tel.q_radps, tel.r_radps) == pytest.approx((0.3, -0.4, 0.05))
    assert tel.rc.throttle_us == 1300
    assert rates == {"ATTITUDE": 20.0, "RC_CHANNELS": 20.0, "SYS_STATUS": 20.0}
    assert "REQUEST_DATA_STREAM" in names and "COMMAND_LONG" in names and names.count("HEARTBEAT") >= 1


def test_release_passes_the_pilots_crsf_channels_through_unchanged():
    pilot = RcFrame(roll_us=1400, pitch_us=1600, throttle_us=1250, yaw_us=1550,
                    aux_us=(2000, 1000, 1111, 1222, 1333, 1444, 1555, 1666, 1777, 1888, 1999, 1010))

    async def main():
        inav = InavTwin("mavlink")
        radio = CrsfTwin(rate_hz=150.0)
        radio.set_frame(pilot)
        link = _link(inav)
        receiver = CrsfReceiver(CrsfSettings(port=radio.path), CH, on_frame=link.on_pilot_frame)
        radio.start()
        rx_task = asyncio.create_task(receiver.run())
        try:
            async with running(inav, link):
                assert await wait_until(lambda: not inav.failsafe, 2.0)  # released from the start: pilot flies
                assert inav.flying == pilot
                control = asyncio.create_task(commanding(link, RcFrame(throttle_us=1450, aux_us=(1000, 1000))))
                assert await wait_until(lambda: inav.flying.throttle_us == 1450, 0.5)
                assert inav.flying.channel_us(5) == 2000  # still armed: the pilot's arm switch passes through
                assert inav.armed
                radio.silent = True  # no new pilot frame: release() itself must hand the latest one over
                control.cancel()
                await link.release()
                assert await wait_until(lambda: inav.flying == pilot, 0.5)
                radio.silent = False
                radio.signal_loss(True)  # pilot's radio silent while released: nothing is sent, iNav failsafes
                assert await wait_until(lambda: inav.failsafe, 1.5)
                return link.pilot_frames_forwarded
        finally:
            rx_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await rx_task
            radio.close()

    assert asyncio.run(main()) > 50


def test_garbage_and_silence_from_the_fc():
    async def main():
        twin = InavTwin("mavlink")
        link = _link(twin, link_timeout_ms=300)
        async with running(twin, link):
            asyncio.create_task(commanding(link, RcFrame()))
            assert await wait_until(lambda: link.link_ok, 2.0)
            before = sum(v for k, v in DROPS.items() if k.startswith("inav_mavlink."))
            for _ in range(20):
                twin.write(bytes([0xFD, 0x09, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(range(1, 200, 3)))
                await asyncio.sleep(0.01)
            assert sum(v for k, v in DROPS.items() if k.startswith("inav_mavlink.")) > before
            assert await wait_until(lambda: link.link_ok, 1.0)
            twin.silent = True
            assert await wait_until(lambda: not link.link_ok, 1.5)
            twin.silent = False
            assert await wait_until(lambda: link.link_ok, 1.5)

    asyncio.run(main())


def test_pilot_switches_replace_ours():
    ours = RcFrame(aux_us=(2000, 2000))
    assert with_pilot_switches(ours, None, CH).aux_us == (ARM_OFF_US, 1500, 1500, 1500)
    pilot = RcFrame(aux_us=(1800, 1100, 1000))
    assert with_pilot_switches(ours, pilot, CH).aux_us == (1800, 1100, 1500, 1500)
