"""DVS240 codec against hand-computed FX3 word streams (hardware_protocols.md §A4/§A5) and the encoder round trip."""

import math

import numpy as np
import pytest

from faithpilot.drivers import dvs240_codec as codec
from faithpilot.drivers.dvs240_codec import DeviceInfo, Dvs240Decoder
from faithpilot.drivers.errors import DeviceMissing, LocalProtocolError
from faithpilot.drivers.settings import DvsSettings
from faithpilot.queues import DROPS
from faithpilot.sim.devices.fx3_encoder import Fx3Encoder, imu_to_raw, words_to_bytes
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE, make_events

G = 9.80665
DEG = math.pi / 180

# Hand-built stream; expected values worked out from the fact sheet's rules.
HAND_WORDS = [
    0x8064,  # timestamp: 0 + 100
    0x1005,  # Y 5
    0x3007,  # X 7 ON  -> (7, 5, +1, 100)
    0x2008,  # X 8 OFF -> (8, 5, -1, 100)
    0x7001,  # wrap x1: base 32768, current time = base
    0x3009,  # X 9 ON  -> (9, 5, +1, 32768)
    0x8010,  # timestamp 32768 + 16
    0x10B3,  # Y 179
    0x30EF,  # X 239 ON -> (239, 179, +1, 32784)
    0x10B4,  # Y 180: out of range, dropped, Y stays 179
    0x30F0,  # X 240: out of range, dropped
    0x2000,  # X 0 OFF -> (0, 179, -1, 32784)
    0x0005,  # IMU start
    0x53E5,  # scale: present 7 (accel gyro temp), accel fs 1 (±4 g), gyro fs 1 (±500 °/s)
    0x5020, 0x5000,  # AX  8192 -> 1 g
    0x50F0, 0x5000,  # AY -4096 -> -0.5 g
    0x5000, 0x5000,  # AZ  0
    0x5001, 0x5054,  # T   340 -> 340/340 + 35 = 36 °C
    0x5040, 0x5000,  # GX  16384 -> 250 °/s
    0x5080, 0x5000,  # GY -32768 -> -500 °/s
    0x5002, 0x508F,  # GZ  655 -> 655 / 65.536 °/s
    0x8020,  # timestamp 32768 + 32
    0x0007,  # IMU end: sample at 32800
]
HAND_EVENTS = [(100, 7, 5, 1), (100, 8, 5, -1), (32768, 9, 5, 1), (32784, 239, 179, 1), (32784, 0, 179, -1)]
HAND_IMU = (32800, 1.0 * G, -0.5 * G, 0.0, 250 * DEG, -500 * DEG, 655 / 65.536 * DEG, 36.0)


def decoder(**kwargs) -> Dvs240Decoder:
    settings = DvsSettings(**{k: kwargs.pop(k) for k in list(kwargs) if k in DvsSettings.model_fields})
    return Dvs240Decoder(settings, **kwargs)


def as_tuples(events):
    return [(int(e["t_us"]), int(e["x"]), int(e["y"]), int(e["p"])) for e in events]


def imu_tuple(sample):
    return tuple(float(sample[name]) for name in IMU_DTYPE.names)


def test_hand_computed_stream():
    dec = decoder()
    events, imu = dec.feed(words_to_bytes(HAND_WORDS))
    assert events.dtype == EVENT_DTYPE and imu.dtype == IMU_DTYPE
    assert as_tuples(events) == HAND_EVENTS
    assert len(imu) == 1
    assert imu_tuple(imu[0]) == pytest.approx(HAND_IMU, abs=1e-9)
    assert dec.counters["x_out_of_range"] == 1 and dec.counters["y_out_of_range"] == 1


def test_drops_are_counted_process_wide():
    before = DROPS["dvs240-test.x_out_of_range"]
    Dvs240Decoder(DvsSettings(), source="dvs240-test").feed(words_to_bytes(HAND_WORDS))
    assert DROPS["dvs240-test.x_out_of_range"] == before + 1


@pytest.mark.parametrize("cut", range(1, 2 * len(HAND_WORDS)))
def test_torn_at_every_byte_decodes_the_same(cut):
    data = words_to_bytes(HAND_WORDS)
    dec = decoder()
    e1, i1 = dec.feed(data[:cut])
    e2, i2 = dec.feed(data[cut:])
    assert as_tuples(np.concatenate([e1, e2])) == HAND_EVENTS
    imu = np.concatenate([i1, i2])
    assert len(imu) == 1 and imu_tuple(imu[0]) == pytest.approx(HAND_IMU, abs=1e-9)


def test_byte_by_byte_feed():
    dec = decoder()
    parts = [dec.feed(bytes([b])) for b in words_to_bytes(HAND_WORDS)]
    assert as_tuples(np.concatenate([p[0] for p in parts])) == HAND_EVENTS
    assert sum(len(p[1]) for p in parts) == 1


def test_imu_is_ignored_until_the_first_start():
    stream = HAND_WORDS[14:]  # data bytes and end without start: libcaer ignores them
    _, imu = decoder().feed(words_to_bytes(stream))
    assert len(imu) == 0


def test_incomplete_imu_sample_is_dropped_and_counted():
    dec = decoder()
    words = HAND_WORDS[12:20] + [0x0007]  # start, scale, 6 data bytes, end
    _, imu = dec.feed(words_to_bytes(words))
    assert len(imu) == 0 and dec.counters["imu_incomplete"] == 1


def test_absent_groups_are_skipped_and_nan():
    # present = accel only (bit2): after AZ the counter jumps past temp and gyro
    scale = 0x5000 | 0x300 | (0b100 << 5) | (2 << 2) | 3  # accel fs 2 (±8 g): 4096 LSB/g
    words = [0x0005, scale, 0x5010, 0x5000, 0x5000, 0x5000, 0x50F0, 0x5000, 0x0007]
    _, imu = decoder().feed(words_to_bytes(words))
    assert len(imu) == 1
    assert (imu["ax_mps2"][0], imu["ay_mps2"][0], imu["az_mps2"][0]) == pytest.approx((G, 0.0, -G))
    assert np.isnan(imu["gx_radps"][0]) and np.isnan(imu["temp_c"][0])
    # temperature only: starts at slot 6, then skips the absent gyro
    temp_only = [0x0005, 0x5000 | 0x300 | (0b001 << 5), 0x5000, 0x5000, 0x0007]
    _, imu = decoder().feed(words_to_bytes(temp_only))
    assert len(imu) == 1 and imu["temp_c"][0] == pytest.approx(35.0) and np.isnan(imu["ax_mps2"][0])


def test_mpu9250_temperature_formula():
    _, imu = decoder(imu_type=codec.IMU_TYPE_MPU9250).feed(words_to_bytes(HAND_WORDS))
    assert imu["temp_c"][0] == pytest.approx(340 / 333.87 + 21, abs=1e-5)


def test_axis_flips_from_settings_and_device_combine():
    _, imu = decoder(imu_flip_xyz=(True, False, True)).feed(words_to_bytes(HAND_WORDS))
    assert imu["ax_mps2"][0] == pytest.approx(-G) and imu["ay_mps2"][0] == pytest.approx(-0.5 * G)
    assert imu["gx_radps"][0] == pytest.approx(-250 * DEG) and imu["gz_radps"][0] == pytest.approx(-655 / 65.536 * DEG)
    # the device flips X as well: the two negations cancel on X
    _, imu = decoder(imu_flip_xyz=(True, False, False), device_imu_flip_xyz=(True, True, False)).feed(
        words_to_bytes(HAND_WORDS))
    assert imu["ax_mps2"][0] == pytest.approx(G) and imu["gy_radps"][0] == pytest.approx(500 * DEG)


def test_invert_xy_swaps_the_address_roles():
    events, _ = decoder(columns=180, rows=240, invert_xy=True).feed(words_to_bytes([0x8001, 0x1005, 0x3007]))
    assert as_tuples(events) == [(1, 5, 7, 1)]


def test_big_wrap_overflows_into_64_bits():
    # 17 wraps of 4095 x 2^15 pass INT32_MAX: base becomes sum - 2^31 and the overflow counter 1
    words = [0x7FFF] * 17 + [0x8005, 0x1002, 0x3003]
    dec = decoder()
    events, _ = dec.feed(words_to_bytes(words))
    assert int(events["t_us"][0]) == 17 * 4095 * 32768 + 5
    assert dec.counters["timestamp_overflows"] == 1


def test_timestamp_reset_restarts_the_clock_and_ignores_imu():
    words = [0x7010, 0x8100, 0x1001, 0x3001, 0x0001, 0x3002] + HAND_WORDS[14:]
    dec = decoder()
    events, imu = dec.feed(words_to_bytes(words))
    assert as_tuples(events) == [(16 * 32768 + 256, 1, 1, 1), (0, 2, 1, 1)]
    assert len(imu) == 0 and dec.counters["timestamp_resets"] == 1


def test_encoder_round_trip_with_overflow_and_torn_transfers():
    rng = np.random.default_rng(7)
    n = 20_000
    t = np.cumsum(rng.integers(0, 300, n)) + 2**31 - 1_000_000  # crosses the 2^31 overflow
    events = make_events(t, rng.integers(0, 240, n), rng.integers(0, 180, n), rng.choice([-1, 1], n))
    imu = np.zeros(50, IMU_DTYPE)
    imu["t_us"] = np.sort(rng.integers(t[0], t[-1], 50))
    for name, scale in (("ax_mps2", 30), ("ay_mps2", 30), ("az_mps2", 30), ("gx_radps", 8), ("gy_radps", 8),
                        ("gz_radps", 8)):
        imu[name] = rng.uniform(-scale, scale, 50)
    imu["temp_c"] = rng.uniform(-20, 80, 50)
    encoder = Fx3Encoder(accel_fs=1, gyro_fs=1)
    k = int(np.searchsorted(imu["t_us"], t[n // 2]))  # both streams split at the same time
    data = encoder.encode(events[: n // 2], imu[:k]) + encoder.encode(events[n // 2:], imu[k:])
    dec = decoder()
    cuts = np.sort(rng.choice(len(data), 40, replace=False))
    parts = [dec.feed(chunk) for chunk in np.split(np.frombuffer(data, np.uint8), cuts)]
    got_events = np.concatenate([p[0] for p in parts])
    got_imu = np.concatenate([p[1] for p in parts])
    np.testing.assert_array_equal(got_events, events)
    assert len(got_imu) == len(imu)
    np.testing.assert_array_equal(got_imu["t_us"], imu["t_us"])
    clipped = imu_to_raw(imu, 1, 1)  # ±4 g saturates; compare against what the sensor could represent
    np.testing.assert_allclose(got_imu["ax_mps2"], clipped[:, 0] / 8192 * G)
    np.testing.assert_allclose(got_imu["gz_radps"], imu["gz_radps"], atol=0.5 / 65.536 * DEG)
    np.testing.assert_allclose(got_imu["temp_c"], imu["temp_c"], atol=0.5 / 340 + 1e-4)


def test_encoder_refuses_time_going_backwards():
    encoder = Fx3Encoder()
    encoder.encode(make_events([100], [1], [1], [1]))
    with pytest.raises(ValueError, match="sorted"):
        encoder.encode(make_events([50], [1], [1], [1]))


def test_config_write_matches_the_fact_sheet_setup_packets():
    assert codec.config_write(codec.DVS, codec.DVS_RUN, 1) == (0x40, 0xBF, 1, 3, bytes([0, 0, 0, 1]))
    assert codec.config_write(codec.CHIP, 0, codec.DAVIS240_BIASES[0]) == (0x40, 0xBF, 5, 0, bytes([0, 0, 0x42, 0x7F]))
    with pytest.raises(LocalProtocolError):
        codec.config_write(1, 3, 2**32)


def test_bias_words_follow_the_generator_rule():
    def coarse_fine(coarse, fine, n_type, normal=True):
        return 0x1 | (0x2 if n_type else 0) | (0x4 if normal else 0) | 0x8 | fine << 4 | coarse << 12

    assert codec.DAVIS240_BIASES[0] == coarse_fine(4, 39, True)  # DIFFBN
    assert codec.DAVIS240_BIASES[8] == coarse_fine(2, 58, False)  # PRBP
    assert codec.DAVIS240_BIASES[3] == coarse_fine(5, 185, True, normal=False)  # APSCASEPC
    assert codec.DAVIS240_BIASES[20] == 1 << 4 | 33 << 10  # SSP
    assert len(codec.DAVIS240_BIASES) == 22


def _info(**overrides) -> DeviceInfo:
    regs = {key: 0 for key in codec.IDENTITY_READS}
    regs.update({(codec.SYSINFO, codec.SYS_LOGIC_VERSION): 18, (codec.SYSINFO, codec.SYS_LOGIC_PATCH): 1,
                 (codec.SYSINFO, codec.SYS_CHIP_ID): 2, (codec.SYSINFO, codec.SYS_USB_CLOCK): 80,
                 (codec.SYSINFO, codec.SYS_CLOCK_DEVIATION): 1000, (codec.SYSINFO, codec.SYS_ADC_CLOCK): 30,
                 (codec.DVS, codec.DVS_SIZE_COLUMNS): 240, (codec.DVS, codec.DVS_SIZE_ROWS): 180,
                 (codec.DVS, codec.DVS_HAS_BA_FILTER): 1, (codec.IMU, codec.IMU_TYPE): 1,
                 (codec.IMU, codec.IMU_ORIENTATION): 0b101})
    regs.update(overrides)
    return DeviceInfo.from_registers(regs)


def test_default_config_contents():
    info = _info()
    assert info.imu_flip_xyz == (True, False, True)
    writes = codec.default_config(DvsSettings(accel_full_scale_g=8, gyro_full_scale_dps=2000), info)
    assert writes[:22] == [(5, i, w) for i, w in enumerate(codec.DAVIS240_BIASES)]
    as_dict = {(m, p): v for m, p, v in writes}
    assert as_dict[(codec.IMU, codec.IMU_ACCEL_FULL_SCALE)] == 2
    assert as_dict[(codec.IMU, codec.IMU_GYRO_FULL_SCALE)] == 3
    assert (codec.IMU, codec.IMU_GYRO_DLPF) not in as_dict  # MPU-6x50: libcaer sends no gyro DLPF
    assert as_dict[(codec.DVS, 32)] == 8  # background-activity filter 8 x 250 us
    assert as_dict[(codec.USB, codec.USB_EARLY_PACKET_DELAY)] == 80_000  # 1 ms of an 80 MHz clock
    assert (codec.CHIP, 139) not in as_dict  # DAVIS240C has no special pixel control


def test_identity_checks_name_the_problem():
    with pytest.raises(DeviceMissing, match="DAVIS FX2 not supported"):
        codec.check_identity(0x841B)
    with pytest.raises(DeviceMissing, match="DVXplorer"):
        codec.check_identity(0x8419)
    with pytest.raises(DeviceMissing, match="firmware 5"):
        codec.check_identity(0x841A, 0x0305)
    with pytest.raises(DeviceMissing, match="logic version 17"):
        codec.check_identity(0x841A, 0x0306, 17, 1)
    with pytest.raises(DeviceMissing, match="patch 0"):
        codec.check_identity(0x841A, 0x0306, 18, 0)
    codec.check_identity(0x841A, 0x0306, 18, 1)
