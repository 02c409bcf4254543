"""DVS240 (DAVIS FX3, logic 18) protocol, sans-I/O: the vendor control requests and the USB event-word stream.

Nothing here touches USB. The transport (`drivers/dvs240.py`) turns the request tuples into control transfers and
feeds the bulk data to `Dvs240Decoder.feed`. Facts: hardware_protocols.md §A (libcaer's davis/davis_common/timestamps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from faithpilot.drivers.errors import DeviceMissing, LocalProtocolError, RemoteProtocolError
from faithpilot.drivers.settings import DvsSettings
from faithpilot.jit import njit
from faithpilot.queues import count_drop
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE

VENDOR_ID = 0x152A
PID_DAVIS_FX3 = 0x841A
#: iniVation products that share the vendor id but not this protocol (fact sheet §A1).
UNSUPPORTED_PIDS = {
    0x841B: "DAVIS FX2 not supported (USB2 DAVIS; this driver speaks the DAVIS FX3 protocol)",
    0x8419: "DVXplorer not supported (different sensor and event format)",
    0x841D: "Dynap-se not supported (neuromorphic processor, not a camera)",
    0x841E: "DVS132S not supported (different sensor and event format)",
}
REQUIRED_LOGIC_VERSION = 18
MIN_LOGIC_PATCH = 1
MIN_FIRMWARE = 6

DATA_ENDPOINT = 0x82
INTERFACE = 0
CONFIGURATION = 1

REQUEST_FPGA_CONFIG = 0xBF
REQUEST_TYPE_VENDOR_OUT = 0x40
REQUEST_TYPE_VENDOR_IN = 0xC0

# Module addresses and the parameters this driver uses (libcaer include/libcaer/devices/davis.h).
MUX, DVS, APS, IMU, EXTINPUT, CHIP, SYSINFO, USB = 0, 1, 2, 3, 4, 5, 6, 9
MUX_RUN, MUX_TIMESTAMP_RUN, MUX_RUN_CHIP = 0, 1, 3
MUX_DROP_EXTINPUT_ON_STALL, MUX_DROP_DVS_ON_STALL = 4, 5
DVS_SIZE_COLUMNS, DVS_SIZE_ROWS, DVS_ORIENTATION, DVS_RUN = 0, 1, 2, 3
DVS_WAIT_ON_STALL, DVS_EXTERNAL_AER = 4, 5
DVS_HAS_PIXEL_FILTER, DVS_HAS_BA_FILTER, DVS_HAS_ROI_FILTER = 10, 30, 40
DVS_HAS_SKIP_FILTER, DVS_HAS_POLARITY_FILTER = 50, 60
APS_RUN, APS_WAIT_ON_STALL, APS_HAS_GLOBAL_SHUTTER, APS_GLOBAL_SHUTTER = 4, 5, 6, 7
APS_EXPOSURE, APS_FRAME_INTERVAL = 12, 13
IMU_TYPE, IMU_ORIENTATION = 0, 1
IMU_RUN_ACCEL, IMU_RUN_GYRO, IMU_RUN_TEMP = 2, 3, 4
IMU_SAMPLE_RATE_DIVIDER, IMU_ACCEL_DLPF, IMU_ACCEL_FULL_SCALE, IMU_GYRO_DLPF, IMU_GYRO_FULL_SCALE = 5, 6, 7, 9, 10
EXTINPUT_RUN_DETECTOR = 0
SYS_LOGIC_VERSION, SYS_CHIP_ID, SYS_LOGIC_CLOCK, SYS_ADC_CLOCK, SYS_USB_CLOCK = 0, 1, 3, 4, 5
SYS_CLOCK_DEVIATION, SYS_LOGIC_PATCH = 6, 7
USB_RUN, USB_EARLY_PACKET_DELAY = 0, 1

IMU_TYPE_MPU9250 = 2
CHIP_DAVIS240C = 2

#: The 22 DAVIS240 bias words of libcaer's default config, parameter 0..21 of module CHIP (fact sheet §A3).
DAVIS240_BIASES = (
    0x427F, 0x5FFF, 0x400F, 0x5B9B, 0x573B, 0x6DBF, 0x5A4F, 0x690F, 0x23AD, 0x110D, 0x419D,
    0x65BF, 0x531F, 0x450D, 0x798D, 0x5FFF, 0x5FFF, 0x7D7F, 0x6FDF, 0x5FEF, 0x8410, 0x8410,
)

#: The run flags, in libcaer's order: all are cleared first at start, and cleared in this order at stop.
RUN_FLAGS = (
    (DVS, DVS_RUN), (APS, APS_RUN), (IMU, IMU_RUN_ACCEL), (IMU, IMU_RUN_GYRO), (IMU, IMU_RUN_TEMP),
    (EXTINPUT, EXTINPUT_RUN_DETECTOR), (MUX, MUX_RUN), (MUX, MUX_TIMESTAMP_RUN), (USB, USB_RUN), (MUX, MUX_RUN_CHIP),
)
#: Start, after the clearing writes and the 10 ms pause: chip on, 200 ms, then these, 50 ms, then the sensors.
START_POWER = ((MUX, MUX_RUN_CHIP),)
START_STREAM = ((USB, USB_RUN), (MUX, MUX_TIMESTAMP_RUN), (MUX, MUX_RUN))
START_SENSORS = ((DVS, DVS_RUN), (IMU, IMU_RUN_ACCEL), (IMU, IMU_RUN_GYRO), (IMU, IMU_RUN_TEMP))
START_PAUSES_S = (0.010, 0.200, 0.050)

#: Read-only registers read at open; `DeviceInfo.from_registers` names them.
IDENTITY_READS = (
    (SYSINFO, SYS_LOGIC_VERSION), (SYSINFO, SYS_LOGIC_PATCH), (SYSINFO, SYS_CHIP_ID), (SYSINFO, SYS_LOGIC_CLOCK),
    (SYSINFO, SYS_ADC_CLOCK), (SYSINFO, SYS_USB_CLOCK), (SYSINFO, SYS_CLOCK_DEVIATION),
    (DVS, DVS_SIZE_COLUMNS), (DVS, DVS_SIZE_ROWS), (DVS, DVS_ORIENTATION),
    (DVS, DVS_HAS_PIXEL_FILTER), (DVS, DVS_HAS_BA_FILTER), (DVS, DVS_HAS_ROI_FILTER),
    (DVS, DVS_HAS_SKIP_FILTER), (DVS, DVS_HAS_POLARITY_FILTER),
    (APS, APS_HAS_GLOBAL_SHUTTER), (IMU, IMU_TYPE), (IMU, IMU_ORIENTATION),
)

STANDARD_GRAVITY_MPS2 = 9.80665
_ACCEL_RANGES_G = (2, 4, 8, 16)
_GYRO_RANGES_DPS = (250, 500, 1000, 2000)


# ---------------------------------------------------------------------------------------------- control requests
def config_write(module: int, param: int, value: int) -> tuple[int, int, int, int, bytes]:
    """(bmRequestType, bRequest, wValue, wIndex, data) of one 0xBF write: value as big-endian uint32."""
    if not (0 <= module <= 0xFF and 0 <= param <= 0xFF):
        raise LocalProtocolError(f"config address ({module}, {param}) outside 0..255")
    if not 0 <= value <= 0xFFFFFFFF:
        raise LocalProtocolError(f"config value {value} of ({module}, {param}) does not fit a uint32")
    return REQUEST_TYPE_VENDOR_OUT, REQUEST_FPGA_CONFIG, module, param, value.to_bytes(4, "big")


def config_read(module: int, param: int) -> tuple[int, int, int, int, int]:
    """(bmRequestType, bRequest, wValue, wIndex, wLength) of one 0xBF read."""
    return REQUEST_TYPE_VENDOR_IN, REQUEST_FPGA_CONFIG, module, param, 4


def parse_config_reply(data: bytes) -> int:
    if len(data) != 4:
        raise RemoteProtocolError(f"dvs240: config read returned {len(data)} bytes, expected 4")
    return int.from_bytes(bytes(data), "big")


@dataclass(frozen=True)
class DeviceInfo:
    """What the camera reports about itself at open (SYSINFO, DVS, APS and IMU read-only registers)."""

    logic_version: int
    logic_patch: int
    chip_id: int
    logic_clock_mhz: int
    adc_clock_mhz: int
    usb_clock_mhz: int
    clock_deviation: int
    columns: int
    rows: int
    invert_xy: bool
    has_pixel_filter: bool
    has_ba_filter: bool
    has_roi_filter: bool
    has_skip_filter: bool
    has_polarity_filter: bool
    has_global_shutter: bool
    imu_type: int
    imu_flip_xyz: tuple[bool, bool, bool]

    @classmethod
    def from_registers(cls, regs: dict[tuple[int, int], int]) -> "DeviceInfo":
        imu_orientation = regs[(IMU, IMU_ORIENTATION)]
        return cls(
            logic_version=regs[(SYSINFO, SYS_LOGIC_VERSION)],
            logic_patch=regs[(SYSINFO, SYS_LOGIC_PATCH)],
            chip_id=regs[(SYSINFO, SYS_CHIP_ID)],
            logic_clock_mhz=regs[(SYSINFO, SYS_LOGIC_CLOCK)],
            adc_clock_mhz=regs[(SYSINFO, SYS_ADC_CLOCK)],
            usb_clock_mhz=regs[(SYSINFO, SYS_USB_CLOCK)],
            clock_deviation=regs[(SYSINFO, SYS_CLOCK_DEVIATION)],
            columns=regs[(DVS, DVS_SIZE_COLUMNS)],
            rows=regs[(DVS, DVS_SIZE_ROWS)],
            invert_xy=bool(regs[(DVS, DVS_ORIENTATION)] & 0b100),
            has_pixel_filter=bool(regs[(DVS, DVS_HAS_PIXEL_FILTER)]),
            has_ba_filter=bool(regs[(DVS, DVS_HAS_BA_FILTER)]),
            has_roi_filter=bool(regs[(DVS, DVS_HAS_ROI_FILTER)]),
            has_skip_filter=bool(regs[(DVS, DVS_HAS_SKIP_FILTER)]),
            has_polarity_filter=bool(regs[(DVS, DVS_HAS_POLARITY_FILTER)]),
            has_global_shutter=bool(regs[(APS, APS_HAS_GLOBAL_SHUTTER)]),
            imu_type=regs[(IMU, IMU_TYPE)],
            # ORIENTATION_INFO: bit2 flip X, bit1 flip Y, bit0 flip Z
            imu_flip_xyz=(bool(imu_orientation & 4), bool(imu_orientation & 2), bool(imu_orientation & 1)),
        )

    @property
    def usb_clock_actual_mhz(self) -> float:
        return self.usb_clock_mhz * self.clock_deviation / 1000.0


def check_identity(product_id: int, bcd_device: int | None = None, logic_version: int | None = None,
                   logic_patch: int | None = None) -> None:
    """Refuse what libcaer refuses: another product, old firmware, logic other than 18 or patch < 1."""
    if product_id in UNSUPPORTED_PIDS:
        raise DeviceMissing(f"dvs240: iniVation device 0x{product_id:04X}: {UNSUPPORTED_PIDS[product_id]}")
    if product_id != PID_DAVIS_FX3:
        raise DeviceMissing(f"dvs240: product id 0x{product_id:04X} is not a DAVIS FX3 (0x{PID_DAVIS_FX3:04X})")
    if bcd_device is not None and (bcd_device & 0xFF) < MIN_FIRMWARE:
        raise DeviceMissing(f"dvs240: firmware {bcd_device & 0xFF} is too old (need >= {MIN_FIRMWARE}; update it with "
                            "iniVation's flashy)")
    if logic_version is not None and logic_version != REQUIRED_LOGIC_VERSION:
        raise DeviceMissing(f"dvs240: FPGA logic version {logic_version}, need exactly {REQUIRED_LOGIC_VERSION}")
    if logic_patch is not None and logic_patch < MIN_LOGIC_PATCH:
        raise DeviceMissing(f"dvs240: FPGA logic patch {logic_patch}, need >= {MIN_LOGIC_PATCH}")


def default_config(settings: DvsSettings, info: DeviceInfo) -> list[tuple[int, int, int]]:
    """(module, param, value) writes of libcaer's default config for a DAVIS240, DVS + IMU only.

    Order as libcaer: chip biases, chip register, then the FPGA modules. The APS is configured but never started;
    the external-input detector is left at its power-on state because it is never started either.
    """
    writes = [(CHIP, param, word) for param, word in enumerate(DAVIS240_BIASES)]
    writes += [(CHIP, param, 0) for param in range(128, 136)]  # output muxes
    writes += [(CHIP, 136, 1), (CHIP, 137, 0), (CHIP, 138, 1)]  # calib neuron reset/type, test pixel reset
    if info.chip_id != CHIP_DAVIS240C:
        writes.append((CHIP, 139, 0))  # special pixel control exists on 240A/B only
    writes += [(CHIP, 140, 0), (CHIP, 141, 0), (CHIP, 142, int(info.has_global_shutter))]

    writes += [(MUX, MUX_DROP_EXTINPUT_ON_STALL, 1), (MUX, MUX_DROP_DVS_ON_STALL, 1)]
    writes += [(DVS, DVS_WAIT_ON_STALL, 0), (DVS, DVS_EXTERNAL_AER, 0)]
    if info.has_pixel_filter:  # eight hot-pixel slots, parked outside the array
        for k in range(8):
            writes += [(DVS, 11 + 2 * k, info.rows), (DVS, 12 + 2 * k, info.columns)]
    if info.has_ba_filter:  # background-activity filter on, 8 x 250 us; refractory filter off
        writes += [(DVS, 31, 1), (DVS, 32, 8), (DVS, 33, 0), (DVS, 34, 1)]
    if info.has_roi_filter:
        writes += [(DVS, 41, 0), (DVS, 42, 0), (DVS, 43, info.columns - 1), (DVS, 44, info.rows - 1)]
    if info.has_skip_filter:
        writes.append((DVS, 51, 0))
    if info.has_polarity_filter:
        writes += [(DVS, 61, 0), (DVS, 62, 0)]

    writes += [(APS, APS_WAIT_ON_STALL, 1), (APS, APS_GLOBAL_SHUTTER, int(info.has_global_shutter)),
               (APS, APS_EXPOSURE, 4000 * info.adc_clock_mhz), (APS, APS_FRAME_INTERVAL, 40000 * info.adc_clock_mhz)]

    writes += [(IMU, IMU_SAMPLE_RATE_DIVIDER, 0), (IMU, IMU_ACCEL_DLPF, 1),
               (IMU, IMU_ACCEL_FULL_SCALE, _ACCEL_RANGES_G.index(settings.accel_full_scale_g))]
    if info.imu_type == IMU_TYPE_MPU9250:
        writes.append((IMU, IMU_GYRO_DLPF, 1))
    writes.append((IMU, IMU_GYRO_FULL_SCALE, _GYRO_RANGES_DPS.index(settings.gyro_full_scale_dps)))

    # 8 x 125 us = 1 ms, in cycles of the measured USB clock
    writes.append((USB, USB_EARLY_PACKET_DELAY, round(8 * 125 * info.usb_clock_actual_mhz)))
    return writes


# ---------------------------------------------------------------------------------------------- event stream
# Decoder state slots (int64), kept between feeds so packets torn anywhere decode the same as whole ones.
_S_WRAP, _S_TS, _S_LAST_Y, _S_OVERFLOW, _S_IMU_IGNORE, _S_IMU_COUNT, _S_IMU_MASK = 0, 1, 2, 3, 4, 5, 6
_S_ACCEL_FS, _S_GYRO_FS, _S_IMU_HI_BYTE, _S_IMU_RAW = 7, 8, 9, 10  # raw: 7 slots ax ay az t gx gy gz
_STATE_SIZE = 17

#: Counter slots of the kernel; the first ones are drops (bad input), the rest informational.
COUNTER_NAMES = (
    "x_out_of_range", "y_out_of_range", "imu_incomplete", "imu_extra_bytes",
    "timestamp_resets", "timestamp_overflows",
)
_C_X_RANGE, _C_Y_RANGE, _C_IMU_INCOMPLETE, _C_IMU_EXTRA, _C_TS_RESET, _C_TS_OVERFLOW = range(6)
_DROP_COUNTERS = 4

IMU_BYTES = 14
_INT32_MAX = 2147483647
_TWO_POW_31 = 2147483648


@njit
def _decode_words(words, state, counters, columns, rows, invert_xy, imu_sign, temp_div, temp_offset_c,
                  ev_t, ev_x, ev_y, ev_p,
                  imu_t, imu_ax, imu_ay, imu_az, imu_gx, imu_gy, imu_gz, imu_temp):
    wrap = state[_S_WRAP]
    ts = state[_S_TS]
    last_y = state[_S_LAST_Y]
    overflow = state[_S_OVERFLOW]
    n_ev = 0
    n_imu = 0
    deg = math.pi / 180.0
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        if w & 0x8000:  # timestamp: low 15 bits on top of the wrap base
            ts = wrap + (w & 0x7FFF)
            continue
        code = (w >> 12) & 7
        data = w & 0x0FFF
        if code == 2 or code == 3:  # X address, polarity OFF/ON: one event at (x, last Y)
            if data >= columns:
                counters[_C_X_RANGE] += 1
                continue
            ev_t[n_ev] = (overflow << 31) + ts
            if invert_xy:
                ev_x[n_ev] = last_y
                ev_y[n_ev] = data
            else:
                ev_x[n_ev] = data
                ev_y[n_ev] = last_y
            ev_p[n_ev] = 1 if code == 3 else -1
            n_ev += 1
        elif code == 1:  # Y address
            if data >= rows:
                counters[_C_Y_RANGE] += 1
            else:
                last_y = data
        elif code == 7:  # timestamp wrap by data x 2^15; past INT32_MAX the 32-bit counter overflows
            total = wrap + 0x8000 * data
            if total > _INT32_MAX:
                wrap = total - _TWO_POW_31
                overflow += 1
                counters[_C_TS_OVERFLOW] += 1
                state[_S_IMU_IGNORE] = 1
                state[_S_IMU_COUNT] = 0
            else:
                wrap = total
            ts = wrap
        elif code == 0:
            if data == 1:  # timestamp reset
                wrap = 0
                ts = 0
                overflow = 0
                counters[_C_TS_RESET] += 1
                state[_S_IMU_IGNORE] = 1
                state[_S_IMU_COUNT] = 0
            elif data == 5:  # IMU6 start
                if state[_S_IMU_IGNORE] == 0 and state[_S_IMU_COUNT] != 0:
                    counters[_C_IMU_INCOMPLETE] += 1
                state[_S_IMU_IGNORE] = 0
                state[_S_IMU_COUNT] = 0
                state[_S_IMU_MASK] = 0
                for k in range(7):
                    state[_S_IMU_RAW + k] = 0
            elif data == 7:  # IMU end: a sample only with all 14 byte slots accounted for
                if state[_S_IMU_IGNORE] == 0:
                    if state[_S_IMU_COUNT] == IMU_BYTES:
                        a_div = 16384.0 / (1 << state[_S_ACCEL_FS])
                        g_div = 65536.0 / (500.0 * (1 << state[_S_GYRO_FS]))
                        mask = state[_S_IMU_MASK]
                        # groups the scale word declares absent are NaN, not a fake zero (no word: accel only)
                        a_div = a_div if mask == 0 or mask & 4 else np.nan
                        g_div = g_div if mask & 2 else np.nan
                        t_div = temp_div if mask & 1 else np.nan
                        imu_t[n_imu] = (overflow << 31) + ts
                        imu_ax[n_imu] = imu_sign[0] * state[_S_IMU_RAW + 0] / a_div * STANDARD_GRAVITY_MPS2
                        imu_ay[n_imu] = imu_sign[1] * state[_S_IMU_RAW + 1] / a_div * STANDARD_GRAVITY_MPS2
                        imu_az[n_imu] = imu_sign[2] * state[_S_IMU_RAW + 2] / a_div * STANDARD_GRAVITY_MPS2
                        imu_temp[n_imu] = state[_S_IMU_RAW + 3] / t_div + temp_offset_c
                        imu_gx[n_imu] = imu_sign[0] * state[_S_IMU_RAW + 4] / g_div * deg
                        imu_gy[n_imu] = imu_sign[1] * state[_S_IMU_RAW + 5] / g_div * deg
                        imu_gz[n_imu] = imu_sign[2] * state[_S_IMU_RAW + 6] / g_div * deg
                        n_imu += 1
                    else:
                        counters[_C_IMU_INCOMPLETE] += 1
                state[_S_IMU_COUNT] = 0
                state[_S_IMU_MASK] = 0
        elif code == 5:  # misc8
            if state[_S_IMU_IGNORE] != 0:
                continue
            sub = (data >> 8) & 0xF
            byte = data & 0xFF
            if sub == 0:  # one IMU data byte, big-endian int16 pairs
                count = state[_S_IMU_COUNT]
                if count >= IMU_BYTES:
                    counters[_C_IMU_EXTRA] += 1
                    continue
                if count & 1 == 0:
                    state[_S_IMU_HI_BYTE] = byte
                else:
                    value = (state[_S_IMU_HI_BYTE] << 8) | byte
                    state[_S_IMU_RAW + count // 2] = value - 65536 if value >= 32768 else value
                count += 1
                mask = state[_S_IMU_MASK]
                if count == 6 and mask & 1 == 0:  # no temperature: skip it (and gyro too if absent)
                    count = 8 if mask & 2 else IMU_BYTES
                elif count == 8 and mask & 2 == 0:  # no gyro
                    count = IMU_BYTES
                state[_S_IMU_COUNT] = count
            elif sub == 3:  # scale config: full scales and which groups follow
                state[_S_ACCEL_FS] = (data >> 2) & 3
                state[_S_GYRO_FS] = data & 3
                mask = (data >> 5) & 7  # bit0 temp, bit1 gyro, bit2 accel
                state[_S_IMU_MASK] = mask
                if mask & 4:
                    state[_S_IMU_COUNT] = 0
                elif mask & 1:
                    state[_S_IMU_COUNT] = 6
                elif mask & 2:
                    state[_S_IMU_COUNT] = 8
                else:
                    state[_S_IMU_COUNT] = 0
        # codes 4 and 6 (APS samples, exposure info) and the other specials carry nothing for DVS + IMU use
    state[_S_WRAP] = wrap
    state[_S_TS] = ts
    state[_S_LAST_Y] = last_y
    state[_S_OVERFLOW] = overflow
    return n_ev, n_imu


def temperature_formula(imu_type: int) -> tuple[float, float]:
    """(divisor, offset °C): MPU-9250 raw/333.87 + 21, MPU-6050/6150 raw/340 + 35."""
    return (333.87, 21.0) if imu_type == IMU_TYPE_MPU9250 else (340.0, 35.0)


class Dvs240Decoder:
    """Bytes of the bulk IN endpoint -> (events EVENT_DTYPE, imu IMU_DTYPE), keeping every bit of state between feeds.

    `t_us` is the device clock in µs, 64-bit: (overflow count << 31) + the 32-bit libcaer timestamp. IMU samples are
    ignored until the first IMU start word (as libcaer); a sample's time is the current time at its end word, and
    the groups its scale word marks absent are NaN. Drops are counted in `counters` and `faithpilot.queues.DROPS`.
    """

    def __init__(self, settings: DvsSettings, *, columns: int = 240, rows: int = 180, invert_xy: bool = False,
                 imu_type: int = 1, device_imu_flip_xyz: tuple[bool, bool, bool] = (False, False, False),
                 source: str = "dvs240"):
        if not (1 <= columns <= 0x0FFF and 1 <= rows <= 0x0FFF):
            raise ValueError(f"sensor size {columns}x{rows} outside the 12-bit address range")
        self._columns = columns
        self._rows = rows
        self._invert_xy = invert_xy
        # the device's mounting flips and the configured ones both negate, so they cancel when both are set
        flips = [dev != cfg for dev, cfg in zip(device_imu_flip_xyz, settings.imu_flip_xyz)]
        self._imu_sign = np.array([-1.0 if f else 1.0 for f in flips])
        self._temp_div, self._temp_offset_c = temperature_formula(imu_type)
        self._source = source
        self._state = np.zeros(_STATE_SIZE, dtype=np.int64)
        self._state[_S_IMU_IGNORE] = 1
        self._counters = np.zeros(len(COUNTER_NAMES), dtype=np.int64)
        self._carry = b""
        self.events_total = 0
        self.imu_total = 0

    @classmethod
    def for_device(cls, settings: DvsSettings, info: DeviceInfo, source: str = "dvs240") -> "Dvs240Decoder":
        return cls(settings, columns=info.columns, rows=info.rows, invert_xy=info.invert_xy,
                   imu_type=info.imu_type, device_imu_flip_xyz=info.imu_flip_xyz, source=source)

    @property
    def counters(self) -> dict[str, int]:
        return {name: int(v) for name, v in zip(COUNTER_NAMES, self._counters)} | {
            "events": self.events_total, "imu_samples": self.imu_total}

    def feed(self, data: bytes | bytearray | memoryview) -> tuple[np.ndarray, np.ndarray]:
        if self._carry:
            data = self._carry + bytes(data)
        usable = len(data) & ~1
        # an odd byte is the first half of a word torn at a transfer boundary
        self._carry = bytes(data[usable:])
        words = np.frombuffer(data, dtype="<u2", count=usable // 2)
        words.flags.writeable = False  # one kernel signature whether the bytes came from bytes or a buffer
        # Two rows at least: numba types a column of a 0- or 1-row array as contiguous, of a longer one as strided,
        # so the open's `feed(b"")` would load a signature no transfer uses, and the first one would compile.
        events = np.empty(max(words.shape[0], 2), dtype=EVENT_DTYPE)
        imu = np.zeros(words.shape[0] // 4 + 2, dtype=IMU_DTYPE)  # a valid sample takes >= 5 words
        before = self._counters[:_DROP_COUNTERS].copy()
        n_ev, n_imu = _decode_words(
            words, self._state, self._counters, self._columns, self._rows, self._invert_xy, self._imu_sign,
            self._temp_div, self._temp_offset_c,
            events["t_us"], events["x"], events["y"], events["p"],
            imu["t_us"], imu["ax_mps2"], imu["ay_mps2"], imu["az_mps2"],
            imu["gx_radps"], imu["gy_radps"], imu["gz_radps"], imu["temp_c"],
        )
        for k in np.flatnonzero(self._counters[:_DROP_COUNTERS] != before):
            count_drop(self._source, COUNTER_NAMES[k], int(self._counters[k] - before[k]))
        self.events_total += n_ev
        self.imu_total += n_imu
        return events[:n_ev], imu[:n_imu]
