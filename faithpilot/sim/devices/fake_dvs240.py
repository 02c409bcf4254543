"""A DVS240 on a fake pyusb backend: real pyusb (`usb.core.find(..., backend=fake)`) talks to it as to the camera.

It answers the descriptors and string descriptors, keeps the FPGA registers (SYSINFO and the other read-only ones
preset like a DAVIS240C with logic 18), records every control transfer with its time (faithpilot.clock), and streams FX3
words through `bulk_read` while MUX RUN and USB RUN are set. Words pushed before the first start after power-on
are kept (a stream encoded from t = 0 reaches a fresh decoder whole); a later restart by the host drops what is
buffered and restarts the encoder, because the host's new decoder starts from zero. Data comes from `push(events, imu)` (thread-safe, for
the closed-loop simulator), `push_bytes(raw)` (hand-made streams) or a recording played by `from_arrays` (once,
or looped until the host stops streaming). A recording is encoded as it falls due inside the host's `bulk_read`,
in the host's reader thread; after `start_device_clock()` a thread of the fake's own does it instead, standing in
for the camera's FPGA, so the host's reader only collects words as from the real device (the benchmarks).
`unplug()` / `replug()` make the device vanish and return, failing calls as libusb does (LIBUSB_ERROR_NO_DEVICE).
Facts: hardware_protocols.md §A, §E.
"""

from __future__ import annotations

import errno
import threading
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import usb.backend
import usb.core

from faithpilot import clock
from faithpilot.drivers import dvs240_codec as codec
from faithpilot.sim.devices.fx3_encoder import Fx3Encoder
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE

_LIBUSB_ERROR_NO_DEVICE = -4
_LIBUSB_ERROR_TIMEOUT = -7
_GET_DESCRIPTOR = 6
_STRING_DESCRIPTOR = 3
_LANGID_EN_US = 0x0409
_REQUEST_CONFIG_MULTIPLE = 0xC2


@dataclass(frozen=True)
class ControlTransfer:
    t_s: float  # faithpilot.clock.monotonic_s() when the device saw it
    request_type: int
    request: int
    value: int
    index: int
    data: bytes  # OUT payload, or the bytes answered to an IN request

    @property
    def is_config_write(self) -> bool:
        return self.request_type == codec.REQUEST_TYPE_VENDOR_OUT and self.request == codec.REQUEST_FPGA_CONFIG

    @property
    def config_value(self) -> int:
        return int.from_bytes(self.data, "big")


def _power_on_registers(imu_type: int, logic_version: int, logic_patch: int) -> dict[tuple[int, int], int]:
    return {
        (codec.SYSINFO, codec.SYS_LOGIC_VERSION): logic_version,
        (codec.SYSINFO, codec.SYS_LOGIC_PATCH): logic_patch,
        (codec.SYSINFO, codec.SYS_CHIP_ID): codec.CHIP_DAVIS240C,
        (codec.SYSINFO, 2): 1,  # device is master
        (codec.SYSINFO, codec.SYS_LOGIC_CLOCK): 80,
        (codec.SYSINFO, codec.SYS_ADC_CLOCK): 30,
        (codec.SYSINFO, codec.SYS_USB_CLOCK): 80,
        (codec.SYSINFO, codec.SYS_CLOCK_DEVIATION): 1000,
        (codec.DVS, codec.DVS_SIZE_COLUMNS): 240,
        (codec.DVS, codec.DVS_SIZE_ROWS): 180,
        (codec.DVS, codec.DVS_ORIENTATION): 0,
        (codec.DVS, codec.DVS_HAS_PIXEL_FILTER): 1,
        (codec.DVS, codec.DVS_HAS_BA_FILTER): 1,
        (codec.DVS, codec.DVS_HAS_ROI_FILTER): 0,
        (codec.DVS, codec.DVS_HAS_SKIP_FILTER): 0,
        (codec.DVS, codec.DVS_HAS_POLARITY_FILTER): 0,
        (codec.APS, codec.APS_HAS_GLOBAL_SHUTTER): 1,
        (codec.IMU, codec.IMU_TYPE): imu_type,
        (codec.IMU, codec.IMU_ORIENTATION): 0,
    }


def _no_device() -> usb.core.USBError:
    return usb.core.USBError("No such device (it may have been disconnected)", _LIBUSB_ERROR_NO_DEVICE, errno.ENODEV)


class FakeDvs240Backend(usb.backend.IBackend):
    """One simulated camera. All public methods are thread-safe."""

    def __init__(self, *, product_id: int = codec.PID_DAVIS_FX3, bcd_device: int = 0x0306, serial: str = "00000216",
                 logic_version: int = codec.REQUIRED_LOGIC_VERSION, logic_patch: int = 1, imu_type: int = 1,
                 accel_fs: int = 1, gyro_fs: int = 1, max_transfer_bytes: int | None = None,
                 max_buffer_bytes: int = 64 * 1024 * 1024):
        self.product_id = product_id
        self.bcd_device = bcd_device
        self.serial = serial
        self._power_on = _power_on_registers(imu_type, logic_version, logic_patch)
        self.registers: dict[tuple[int, int], int] = dict(self._power_on)
        #: every control transfer (including string-descriptor requests), in order
        self.control_log: list[ControlTransfer] = []
        #: other handle operations in order: (t_s, name, argument), e.g. (t, "clear_halt", 0x82)
        self.operations: list[tuple[float, str, int]] = []
        self.encoder = Fx3Encoder(accel_fs, gyro_fs, imu_type)
        #: cap on one bulk_read's answer, to tear words and IMU samples at chosen transfer boundaries
        self.max_transfer_bytes = max_transfer_bytes
        self.max_buffer_bytes = max_buffer_bytes
        self.dropped_bytes = 0
        self.bulk_reads = 0
        self._cond = threading.Condition()
        self._buffer = bytearray()
        self._present = True
        self._generation = 0
        self._configuration = 0
        self._started_since_plug = False
        self._playback: _Playback | None = None
        self._device_clock: threading.Thread | None = None
        self._device_clock_stop = threading.Event()

    # ------------------------------------------------------------------ simulation controls
    @classmethod
    def from_arrays(cls, events: np.ndarray, imu: np.ndarray | None = None, realtime: bool = True,
                    loop_us: int | None = None, **kwargs) -> "FakeDvs240Backend":
        """A camera that plays a recording once streaming starts; realtime paces it by the recording's t_us.
        With `loop_us` (realtime only) it plays the recording again and again, each pass `loop_us` later on the
        device clock than the one before, so it streams until stopped."""
        fake = cls(**kwargs)
        fake._playback = _Playback(events, np.zeros(0, IMU_DTYPE) if imu is None else imu, realtime, loop_us)
        return fake

    def start_device_clock(self, period_s: float = 0.001) -> threading.Thread:
        """From now on a thread of the fake's own ("fake-dvs-clock") releases the playing recording every `period_s`
        while streaming, instead of the host's `bulk_read` (see the module docstring); `stop_device_clock()` ends it."""
        if self._playback is None or self._device_clock is not None:
            raise RuntimeError("start_device_clock: needs a recording (from_arrays) and is started once")

        def run() -> None:
            while not clock.wait(self._device_clock_stop, period_s):
                with self._cond:
                    if self._present and self.streaming:
                        self._release_due()

        self._device_clock = threading.Thread(target=run, name="fake-dvs-clock", daemon=True)
        self._device_clock.start()
        return self._device_clock

    @property
    def device_clock(self) -> threading.Thread | None:
        """The thread `start_device_clock` started, if any."""
        return self._device_clock

    def stop_device_clock(self) -> None:
        self._device_clock_stop.set()
        if self._device_clock is not None:
            self._device_clock.join(timeout=1.0)

    def push(self, events: np.ndarray | None = None, imu: np.ndarray | None = None) -> None:
        """Queue events/IMU samples (device-clock t_us, in time order across calls) for the host to read."""
        with self._cond:
            self._append(self.encoder.encode(events, imu))

    def push_bytes(self, data: bytes) -> None:
        """Queue raw bytes exactly as given (hand-written word streams, garbage)."""
        with self._cond:
            self._append(bytes(data))

    def pending_bytes(self) -> int:
        with self._cond:
            return len(self._buffer)

    def unplug(self) -> None:
        with self._cond:
            self._present = False
            self._cond.notify_all()

    def replug(self) -> None:
        """The camera comes back powered up afresh: registers at power-on, nothing buffered, a new device."""
        with self._cond:
            self._present = True
            self._generation += 1
            self._configuration = 0
            self._started_since_plug = False
            self.registers = dict(self._power_on)
            self._buffer.clear()
            self.encoder.reset()
            self._cond.notify_all()

    @property
    def streaming(self) -> bool:
        return bool(self.registers.get((codec.MUX, codec.MUX_RUN)) and self.registers.get((codec.USB, codec.USB_RUN)))

    def config_writes(self) -> list[tuple[float, int, int, int]]:
        """(t_s, module, param, value) of every 0xBF register write, in order."""
        with self._cond:
            return [(c.t_s, c.value, c.index, c.config_value) for c in self.control_log if c.is_config_write]

    # ------------------------------------------------------------------ internals
    def _append(self, data: bytes) -> None:
        room = self.max_buffer_bytes - len(self._buffer)
        if len(data) > room:  # the FPGA drops what the host does not collect
            self.dropped_bytes += len(data) - max(room, 0)
            data = data[: max(room, 0)]
        self._buffer += data
        self._cond.notify_all()

    def _release_due(self) -> None:
        """The recording's words whose time has come, into the buffer (the caller holds the condition)."""
        self._append(self._playback.due(self.encoder))

    def _check(self, handle) -> None:
        if not self._present or handle.generation != self._generation:
            raise _no_device()

    def _log(self, name: str, arg: int) -> None:
        self.operations.append((clock.monotonic_s(), name, arg))

    def _write_register(self, module: int, param: int, value: int) -> None:
        key = (module, param)
        if key == (codec.MUX, codec.MUX_TIMESTAMP_RUN) and value and not self.registers.get(key):
            if self._started_since_plug:
                # a host restarting the stream has a fresh decoder: drop stale data and start the words afresh
                self._buffer.clear()
                self.encoder.reset()
            # the first start keeps what was pushed since power-on, so a stream encoded from t = 0 stays whole
            self._started_since_plug = True
            if self._playback is not None:
                self._playback.restart()
        self.registers[key] = value
        self._cond.notify_all()

    def _string(self, index: int) -> bytes:
        if index == 0:
            return bytes([4, _STRING_DESCRIPTOR]) + _LANGID_EN_US.to_bytes(2, "little")
        text = {1: "iniVation", 2: "DAVIS FX3", 3: self.serial}.get(index)
        if text is None:
            raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
        body = text.encode("utf-16-le")
        return bytes([2 + len(body), _STRING_DESCRIPTOR]) + body

    # ------------------------------------------------------------------ IBackend
    def enumerate_devices(self):
        with self._cond:
            if self._present:
                yield SimpleNamespace(generation=self._generation)

    def get_device_descriptor(self, dev):
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0300, bDeviceClass=0xEF, bDeviceSubClass=2, bDeviceProtocol=1,
            bMaxPacketSize0=9, idVendor=codec.VENDOR_ID, idProduct=self.product_id, bcdDevice=self.bcd_device,
            iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1,
            bus=1, address=2 + dev.generation, port_number=1, port_numbers=(1,), speed=5,
        )

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(config)
        return SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=1,
                               bConfigurationValue=codec.CONFIGURATION, iConfiguration=0, bmAttributes=0x80,
                               bMaxPower=112, extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError((intf, alt, config))
        return SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=codec.INTERFACE, bAlternateSetting=0,
                               bNumEndpoints=2, bInterfaceClass=0xFF, bInterfaceSubClass=0, bInterfaceProtocol=0,
                               iInterface=0, extra_descriptors=[])

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        endpoints = [(0x81, 3, 64, 1), (codec.DATA_ENDPOINT, 2, 1024, 0)]  # debug interrupt IN, data bulk IN
        if ep >= len(endpoints) or (intf, alt, config) != (0, 0, 0):
            raise IndexError(ep)
        address, attributes, size, interval = endpoints[ep]
        return SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=address, bmAttributes=attributes,
                               wMaxPacketSize=size, bInterval=interval, bRefresh=0, bSynchAddress=0,
                               extra_descriptors=[])

    def open_device(self, dev):
        with self._cond:
            if not self._present or dev.generation != self._generation:
                raise _no_device()
            self._log("open", 0)
            return SimpleNamespace(generation=dev.generation)

    def close_device(self, dev_handle):
        with self._cond:
            self._log("close", 0)

    def set_configuration(self, dev_handle, config_value):
        with self._cond:
            self._check(dev_handle)
            self._configuration = config_value
            self._log("set_configuration", config_value)

    def get_configuration(self, dev_handle):
        with self._cond:
            self._check(dev_handle)
            return self._configuration

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        with self._cond:
            self._check(dev_handle)

    def claim_interface(self, dev_handle, intf):
        with self._cond:
            self._check(dev_handle)
            self._log("claim_interface", intf)

    def release_interface(self, dev_handle, intf):
        with self._cond:
            self._check(dev_handle)
            self._log("release_interface", intf)

    def clear_halt(self, dev_handle, ep):
        with self._cond:
            self._check(dev_handle)
            self._log("clear_halt", ep)

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):  # noqa: N803
        with self._cond:
            self._check(dev_handle)
            now = clock.monotonic_s()
            if bmRequestType & 0x80:  # IN: fill the caller's buffer
                if bmRequestType == 0x80 and bRequest == _GET_DESCRIPTOR and wValue >> 8 == _STRING_DESCRIPTOR:
                    answer = self._string(wValue & 0xFF)
                elif bmRequestType == codec.REQUEST_TYPE_VENDOR_IN and bRequest == codec.REQUEST_FPGA_CONFIG:
                    answer = self.registers.get((wValue, wIndex), 0).to_bytes(4, "big")
                else:
                    raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
                answer = answer[: len(data)]
                memoryview(data).cast("B")[: len(answer)] = answer
                self.control_log.append(ControlTransfer(now, bmRequestType, bRequest, wValue, wIndex, answer))
                return len(answer)
            payload = bytes(data)
            self.control_log.append(ControlTransfer(now, bmRequestType, bRequest, wValue, wIndex, payload))
            if bmRequestType == codec.REQUEST_TYPE_VENDOR_OUT and bRequest == codec.REQUEST_FPGA_CONFIG:
                if len(payload) != 4:
                    raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
                self._write_register(wValue, wIndex, int.from_bytes(payload, "big"))
            elif bmRequestType == codec.REQUEST_TYPE_VENDOR_OUT and bRequest == _REQUEST_CONFIG_MULTIPLE:
                for k in range(wValue):
                    record = payload[6 * k: 6 * k + 6]
                    self._write_register(record[0], record[1], int.from_bytes(record[2:], "big"))
            return len(payload)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        deadline = None if timeout == 0 else clock.monotonic_s() + timeout / 1000.0
        with self._cond:
            self._check(dev_handle)
            if ep != codec.DATA_ENDPOINT:
                raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
            if self.bulk_reads == 0:
                self._log("first_bulk_read", ep)
            self.bulk_reads += 1
            # a recording without its own device clock is released here, polled as its clock advances
            polling = self._playback is not None and self._device_clock is None
            while True:
                self._check(dev_handle)
                if self.streaming:
                    if polling:
                        self._release_due()
                    if self._buffer:
                        break
                remaining = None if deadline is None else deadline - clock.monotonic_s()
                if remaining is not None and remaining <= 0:
                    raise usb.core.USBTimeoutError("Operation timed out", _LIBUSB_ERROR_TIMEOUT, errno.ETIMEDOUT)
                self._cond.wait(clock.real_s(0.001 if polling else remaining))
            n = min(len(buff), len(self._buffer), self.max_transfer_bytes or len(self._buffer))
            memoryview(buff).cast("B")[:n] = self._buffer[:n]
            del self._buffer[:n]
            return n


class _Playback:
    """A recording released as the device clock passes each item's t_us (or all at once when not realtime), once or,
    with `loop_us`, over and over: pass k is the recording shifted by k·loop_us."""

    def __init__(self, events: np.ndarray, imu: np.ndarray, realtime: bool, loop_us: int | None = None):
        if events.dtype != EVENT_DTYPE or imu.dtype != IMU_DTYPE:
            raise TypeError("from_arrays takes EVENT_DTYPE events and IMU_DTYPE samples")
        self.events = np.sort(events, order="t_us")
        self.imu = np.sort(imu, order="t_us")
        # Searched every millisecond: a structured array's field is a strided view, which searchsorted would copy
        # whole each time (0.7 ms for a pass of a million events, 70 % of a core).
        self._events_t_us = np.ascontiguousarray(self.events["t_us"])
        self._imu_t_us = np.ascontiguousarray(self.imu["t_us"])
        self.realtime = realtime
        firsts = [a["t_us"][0] for a in (self.events, self.imu) if len(a)]
        self.t0_us = int(min(firsts)) if firsts else 0
        lasts = [a["t_us"][-1] for a in (self.events, self.imu) if len(a)]
        if loop_us is not None and not (realtime and lasts and loop_us > max(lasts) - self.t0_us):
            raise ValueError(f"loop_us = {loop_us}: a loop needs realtime playback and a period longer than the "
                             f"recording ({max(lasts, default=self.t0_us) - self.t0_us} µs)")
        self.loop_us = loop_us
        self.restart()

    def restart(self) -> None:
        self.started_s = clock.monotonic_s()
        self.i_ev = 0
        self.i_imu = 0
        self.offset_us = 0

    def due(self, encoder: Fx3Encoder) -> bytes:
        if not self.realtime:
            return self._release(encoder, len(self.events), len(self.imu))
        now_us = self.t0_us + int((clock.monotonic_s() - self.started_s) * 1e6)
        data = []
        while True:
            pass_us = now_us - self.offset_us  # the device clock within this pass
            data.append(self._release(encoder, int(np.searchsorted(self._events_t_us, pass_us, side="right")),
                                      int(np.searchsorted(self._imu_t_us, pass_us, side="right"))))
            if self.loop_us is None or pass_us < self.t0_us + self.loop_us:
                return b"".join(data)
            self.offset_us += self.loop_us
            self.i_ev = self.i_imu = 0

    def _release(self, encoder: Fx3Encoder, j_ev: int, j_imu: int) -> bytes:
        """Items i..j of this pass, shifted to it."""
        if j_ev == self.i_ev and j_imu == self.i_imu:
            return b""
        events, imu = self.events[self.i_ev:j_ev], self.imu[self.i_imu:j_imu]
        if self.offset_us:
            events, imu = events.copy(), imu.copy()
            events["t_us"] += self.offset_us
            imu["t_us"] += self.offset_us
        self.i_ev, self.i_imu = j_ev, j_imu
        return encoder.encode(events, imu)
