"""CrsfReceiver: named sticks from the wire, loss after lost_after_ms of no RC frame, statistics, noise."""

from __future__ import annotations

import asyncio
import contextlib
import time

from faithpilot.drivers import crsf_codec as crsf
from faithpilot.drivers.channels import RcFrame
from faithpilot.drivers.crsf import CrsfReceiver
from faithpilot.drivers.settings import ChannelSettings, CrsfSettings
from faithpilot.queues import DROPS
from faithpilot.sim.devices.crsf_twin import CrsfTwin

from test_inav_twin_msp import wait_until

SECOND_VECTOR = bytes.fromhex("C8 18 16 AC 98 38 F8 7E 01 70 F0 81 0F 7C E0 03 1F F8 C0 07 3E F0 81 0F 7C D9")


def test_wire_order_to_names_and_loss_timeline():
    got = []
    rx = CrsfReceiver(CrsfSettings(lost_after_ms=100), ChannelSettings(wire_order="AETR"),
                      on_frame=lambda t, f: got.append((t, f)))
    rx.receive(SECOND_VECTOR[:10], 1_000_000)
    assert rx.latest is None and not rx.link_ok_at(1_000_000)
    rx.receive(SECOND_VECTOR[10:], 1_000_500)
    # ch1 172 -> 988 roll, ch2 1811 -> 2012 pitch, ch3 992 -> 1500 throttle, ch4 191 -> 1000 yaw, ch5 2000.
    assert rx.latest == RcFrame(988, 2012, 1500, 1000, (2000,) + (1500,) * 11)
    assert got == [(1_000_500, rx.latest)]
    stats = crsf.LinkStatistics(60, 61, 97, 5, 0, 4, 2, 55, 99, 6)
    rx.receive(crsf.encode_link_statistics(stats), 1_050_000)
    assert rx.statistics == stats
    assert rx.link_ok_at(1_100_499)  # statistics frames do not keep the link alive ...
    assert not rx.link_ok_at(1_100_500)  # ... exactly lost_after_ms after the last RC frame
    assert rx.check_lost(1_100_500) and not rx.check_lost(1_200_000)  # reported once


def test_other_wire_order():
    rx = CrsfReceiver(CrsfSettings(), ChannelSettings(wire_order="TAER"))
    rx.receive(SECOND_VECTOR, 0)
    assert (rx.latest.throttle_us, rx.latest.roll_us, rx.latest.pitch_us, rx.latest.yaw_us) == (988, 2012, 1500, 1000)


def test_over_a_pty_sticks_statistics_garbage_and_signal_loss():
    async def main():
        radio = CrsfTwin(rate_hz=150.0)
        rx = CrsfReceiver(CrsfSettings(port=radio.path, lost_after_ms=100))
        radio.set_sticks(roll_us=1600, throttle_us=1300)
        radio.set_switch(6, 2000)
        radio.start()
        task = asyncio.create_task(rx.run())
        try:
            assert await wait_until(lambda: rx.latest is not None and rx.statistics is not None, 1.0)
            assert (rx.latest.roll_us, rx.latest.throttle_us, rx.latest.channel_us(6)) == (1600, 1300, 2000)
            frames = rx.rc_frames
            for _ in range(10):
                radio.inject(bytes([0xC8, 0x18, 0x16]) + bytes(30))  # torn frames with bad CRCs
                await asyncio.sleep(0.01)
            assert await wait_until(lambda: rx.rc_frames > frames + 10, 1.0) and rx.decoder.dropped > 0
            assert rx.link_ok
            radio.signal_loss(True)
            silent_at = time.monotonic()
            assert await wait_until(lambda: not rx.link_ok, 1.0, step_s=0.002)
            lost_after_s = time.monotonic() - silent_at
            radio.signal_loss(False)
            assert await wait_until(lambda: rx.link_ok, 1.0)
            return lost_after_s
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            radio.close()

    lost_after_s = asyncio.run(main())
    # Loss is declared after 100 ms of silence (+ one 6.7 ms frame interval and scheduling), never before.
    assert 0.09 < lost_after_s < 0.3


def test_frames_with_a_channel_iNav_would_reject_are_dropped_and_counted():
    """CRSF's 11 bits span 881..2159 µs; iNav accepts 885..2115 (drivers.channels.min_us / max_us). A frame with any
    channel outside is neither passed on nor taken as a sign of life."""
    got = []
    rx = CrsfReceiver(CrsfSettings(lost_after_ms=100), ChannelSettings(), on_frame=lambda t, f: got.append(f))
    centred = [992] * crsf.N_CHANNELS
    rx.receive(crsf.encode_rc_channels(centred), 1_000)
    before = DROPS["crsf.channel_out_of_range"]
    # 881 and 2159 µs (the codec's ends), and 884 / 2116 µs, one µs outside the valid range.
    for channel, ticks in ((0, 0), (6, crsf.MAX_TICKS), (15, 6), (2, 1977)):
        bad = list(centred)
        bad[channel] = ticks
        rx.receive(crsf.encode_rc_channels(bad), 50_000)
    assert len(got) == 1 and rx.latest_t_us == 1_000 and rx.out_of_range_frames == 4
    assert DROPS["crsf.channel_out_of_range"] - before == 4
    assert not rx.link_ok_at(101_000)  # the dropped frames did not keep the link alive
    edges = list(centred)
    edges[0], edges[1] = 7, 1976  # 885 and 2115 µs: the range's own ends pass
    rx.receive(crsf.encode_rc_channels(edges), 120_000)
    assert len(got) == 2 and (rx.latest.roll_us, rx.latest.pitch_us) == (885, 2115)
