"""DVS240 transport: pyusb open/configure/start/stop, a reader thread on bulk IN 0x82, and reconnection.

All USB calls run in worker threads (`asyncio.to_thread` for the sequences, one dedicated reader thread for the
data), so the event loop never blocks on the camera. Decoding happens in the reader thread (the numba kernel
releases the GIL); batches reach the loop through a bounded hand-off that drops the oldest batch when the loop
falls behind. With `reader_priority` (control.realtime_priority) the reader thread puts itself under SCHED_FIFO
(faithpilot.realtime): it carries the IMU samples and holds the interpreter lock between its USB calls, so at the
normal policy a busy machine delays it, and the loop thread waiting on the lock with it. Facts:
hardware_protocols.md §A1–§A3.
"""

from __future__ import annotations

import array
import asyncio
import errno
import threading
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np
import structlog
import usb.core
import usb.util

from faithpilot import clock
from faithpilot.drivers import dvs240_codec as codec
from faithpilot.drivers.dvs240_codec import DeviceInfo, Dvs240Decoder
from faithpilot.drivers.errors import DeviceMissing
from faithpilot.drivers.settings import DvsSettings
from faithpilot.queues import count_drop
from faithpilot.realtime import enter_realtime

log = structlog.get_logger()

SOURCE = "dvs240"
_CONTROL_TIMEOUT_MS = 1000
#: events + IMU samples waiting for the loop before the oldest are dropped (~0.2 s at the sensor's peak rate)
_HANDOFF_MAX_ITEMS = 2_000_000

OnData = Callable[[np.ndarray, np.ndarray], None]


def default_backend():
    """libusb-1.0 from the libusb-package wheel (so `pip install` alone gives a working backend)."""
    import libusb_package

    backend = libusb_package.get_libusb1_backend()
    if backend is None:
        raise DeviceMissing("dvs240: no libusb-1.0 backend could be loaded (libusb-package is broken?)")
    return backend


@dataclass(frozen=True)
class CameraListing:
    """One iniVation device on the bus, for `faithpilot devices list`."""

    bus: int
    address: int
    product_id: int
    serial: str
    firmware: int
    supported: bool
    note: str


def find_cameras(backend=None) -> list[CameraListing]:
    """Every device with the iniVation vendor id; serial numbers need permission to open the device."""
    backend = backend or default_backend()
    listings = []
    for dev in usb.core.find(find_all=True, idVendor=codec.VENDOR_ID, backend=backend):
        try:
            serial = (usb.util.get_string(dev, dev.iSerialNumber) or "") if dev.iSerialNumber else ""
        except (usb.core.USBError, ValueError, NotImplementedError) as exc:
            serial = f"? ({exc})"
        try:
            codec.check_identity(dev.idProduct, dev.bcdDevice)
            supported, note = True, "DAVIS FX3"
        except DeviceMissing as exc:
            supported, note = False, str(exc).removeprefix("dvs240: ")
        listings.append(CameraListing(dev.bus or 0, dev.address or 0, dev.idProduct, serial, dev.bcdDevice & 0xFF,
                                      supported, note))
        usb.util.dispose_resources(dev)
    return listings


def _write(dev, module: int, param: int, value: int) -> None:
    request_type, request, w_value, w_index, data = codec.config_write(module, param, value)
    dev.ctrl_transfer(request_type, request, w_value, w_index, data, _CONTROL_TIMEOUT_MS)


def _read(dev, module: int, param: int) -> int:
    request_type, request, w_value, w_index, length = codec.config_read(module, param)
    return codec.parse_config_reply(dev.ctrl_transfer(request_type, request, w_value, w_index, length,
                                                      _CONTROL_TIMEOUT_MS))


def _describe_usb_error(exc: usb.core.USBError) -> str:
    if exc.errno == errno.EACCES:
        return f"{exc} (no permission: install a udev rule for idVendor 152a, or run as a user in its group)"
    return str(exc)


class _Camera:
    """One opened camera: the open, start and stop sequences and the reader thread. Methods run in threads."""

    def __init__(self, settings: DvsSettings, dev, info: DeviceInfo, serial: str):
        self.settings = settings
        self.dev = dev
        self.info = info
        self.serial = serial
        self.decoder = Dvs240Decoder.for_device(settings, info, SOURCE)
        self.bytes_read = 0
        self._lock = threading.Lock()  # start and close never overlap (close may come from a cancelled start)
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._started = False
        self._closed = False

    @classmethod
    def open(cls, settings: DvsSettings, backend) -> "_Camera":
        dev = usb.core.find(idVendor=settings.vendor_id, idProduct=settings.product_id, backend=backend)
        if dev is None:
            others = list(usb.core.find(find_all=True, idVendor=codec.VENDOR_ID, backend=backend))
            for other in others:
                codec.check_identity(other.idProduct)  # names the unsupported product
            raise DeviceMissing(f"dvs240: no camera {settings.vendor_id:04x}:{settings.product_id:04x} on USB")
        try:
            codec.check_identity(dev.idProduct, dev.bcdDevice)
            try:
                active = dev.get_active_configuration().bConfigurationValue
            except usb.core.USBError:
                active = None
            if active != codec.CONFIGURATION:
                dev.set_configuration(codec.CONFIGURATION)
            usb.util.claim_interface(dev, codec.INTERFACE)
            info = DeviceInfo.from_registers({key: _read(dev, *key) for key in codec.IDENTITY_READS})
            codec.check_identity(dev.idProduct, dev.bcdDevice, info.logic_version, info.logic_patch)
            try:
                serial = usb.util.get_string(dev, dev.iSerialNumber) or ""
            except (usb.core.USBError, ValueError):
                serial = ""
            for module, param, value in codec.default_config(settings, info):
                _write(dev, module, param, value)
        except usb.core.USBError as exc:
            usb.util.dispose_resources(dev)
            raise DeviceMissing(f"dvs240: USB error while opening the camera: {_describe_usb_error(exc)}") from None
        except BaseException:
            usb.util.dispose_resources(dev)
            raise
        camera = cls(settings, dev, info, serial)
        camera.decoder.feed(b"")  # load (or compile) the kernel now, not on the first transfer
        return camera

    def start(self, on_batch: OnData, on_lost: Callable[[str], None], reader_priority: int = 0) -> None:
        """libcaer's davisDataStart for DVS + IMU (no APS, no external input); the reader thread SCHED_FIFO at
        `reader_priority` (0: the normal policy)."""
        pause_clear_s, pause_power_s, pause_stream_s = codec.START_PAUSES_S
        with self._lock:
            if self._closed:
                return
            for module, param in codec.RUN_FLAGS:
                _write(self.dev, module, param, 0)
            clock.sleep_blocking(pause_clear_s)
            self.dev.clear_halt(codec.DATA_ENDPOINT)
            self._reader = threading.Thread(target=self._read_loop, args=(on_batch, on_lost, reader_priority),
                                            name="dvs240-reader", daemon=True)
            self._reader.start()
            self._started = True
            for module, param in codec.START_POWER:
                _write(self.dev, module, param, 1)
            clock.sleep_blocking(pause_power_s)  # biases settle
            for module, param in codec.START_STREAM:
                _write(self.dev, module, param, 1)
            clock.sleep_blocking(pause_stream_s)
            for module, param in codec.START_SENSORS:
                _write(self.dev, module, param, 1)

    def _read_loop(self, on_batch: OnData, on_lost: Callable[[str], None], priority: int) -> None:
        enter_realtime(priority)  # the thread ends with the stream, so its policy is never put back
        buffer = array.array("B", bytes(self.settings.read_size_bytes))
        view = memoryview(buffer)
        while not self._stop.is_set():
            try:
                n = self.dev.read(codec.DATA_ENDPOINT, buffer, self.settings.read_timeout_ms)
            except usb.core.USBTimeoutError:
                continue
            except usb.core.USBError as exc:
                if not self._stop.is_set():
                    on_lost(_describe_usb_error(exc))
                return
            if n:
                self.bytes_read += n
                events, imu = self.decoder.feed(view[:n])
                if len(events) or len(imu):
                    on_batch(events, imu)

    def close(self) -> None:
        """libcaer's davisDataStop + close: run flags off, reader stopped, interface released; safe if unplugged."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._started:
                try:
                    for module, param in codec.RUN_FLAGS:
                        _write(self.dev, module, param, 0)
                except usb.core.USBError as exc:
                    log.info("dvs240_stop_skipped", reason=_describe_usb_error(exc))
            self._stop.set()
            if self._reader is not None:
                self._reader.join(timeout=clock.real_s(self.settings.read_timeout_ms / 1000.0) + 2.0)
            try:
                usb.util.release_interface(self.dev, codec.INTERFACE)
            except usb.core.USBError:
                pass  # the device is gone; libusb forgets the claim with the handle
            usb.util.dispose_resources(self.dev)


class _Handoff:
    """Reader thread -> loop thread, bounded by pending events: when the loop lags that far behind, the oldest
    batches are dropped and counted. What piled up between two loop wake-ups is delivered as one batch."""

    def __init__(self, loop: asyncio.AbstractEventLoop, on_data: OnData):
        self._loop = loop
        self._on_data = on_data
        self._lock = threading.Lock()
        self._batches: deque[tuple[np.ndarray, np.ndarray]] = deque()
        self._pending = 0
        self._scheduled = False

    def put(self, events: np.ndarray, imu: np.ndarray) -> None:
        with self._lock:
            self._batches.append((events, imu))
            self._pending += len(events) + len(imu)
            while self._pending > _HANDOFF_MAX_ITEMS and len(self._batches) > 1:
                old_events, old_imu = self._batches.popleft()
                self._pending -= len(old_events) + len(old_imu)
                count_drop(SOURCE, "loop_backlog_events", len(old_events))
                count_drop(SOURCE, "loop_backlog_imu", len(old_imu))
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:
            pass  # the loop is closing; the batches die with it

    def _drain(self) -> None:
        with self._lock:
            batches = list(self._batches)
            self._batches.clear()
            self._pending = 0
            self._scheduled = False
        if len(batches) == 1:
            self._on_data(*batches[0])
        elif batches:
            self._on_data(np.concatenate([b[0] for b in batches]), np.concatenate([b[1] for b in batches]))


class Dvs240Source:
    """The camera as an asyncio source: `await run(on_data)` streams until cancelled, reconnecting after unplugs."""

    def __init__(self, settings: DvsSettings, backend=None, reader_priority: int = 0):
        """`reader_priority`: the reader thread's SCHED_FIFO priority, 0 for the normal policy (see the module
        docstring)."""
        self.settings = settings
        self._backend = backend
        self.reader_priority = reader_priority
        self.connected = False
        self.device_info: DeviceInfo | None = None
        #: why the camera is not streaming (None while connected): missing, refused, unplugged
        self.last_error: str | None = None
        self._counters = {"connects": 0, "disconnects": 0, "open_failures": 0, "events": 0, "imu_samples": 0}
        self._bytes_closed = 0
        self._camera: _Camera | None = None
        #: One more each time the camera starts streaming: a new stream whose clock starts again near 0.
        self.stream = 0

    @property
    def counters(self) -> dict[str, int]:
        """Connection counts, delivered events/IMU samples, bytes read, and the current decoder's counters."""
        camera = self._camera
        live = {"bytes": self._bytes_closed + (camera.bytes_read if camera else 0)}
        return self._counters | live | ({f"decoder.{k}": v for k, v in camera.decoder.counters.items()}
                                        if camera else {})

    async def run(self, on_data: OnData) -> None:
        loop = asyncio.get_running_loop()
        backend = self._backend or await asyncio.to_thread(default_backend)
        while True:
            try:
                camera = await asyncio.to_thread(_Camera.open, self.settings, backend)
            except DeviceMissing as exc:
                self._counters["open_failures"] += 1
                if str(exc) != self.last_error:  # log a changed reason once, not every retry
                    log.warning("dvs240_unavailable", reason=str(exc), retry_s=self.settings.reconnect_interval_s)
                    self.last_error = str(exc)
                await clock.sleep(self.settings.reconnect_interval_s)
                continue
            self._camera = camera
            lost: asyncio.Future[str] = loop.create_future()

            def on_lost(reason: str) -> None:
                loop.call_soon_threadsafe(lambda: lost.done() or lost.set_result(reason))

            def on_batch(events: np.ndarray, imu: np.ndarray) -> None:
                self._counters["events"] += len(events)
                self._counters["imu_samples"] += len(imu)
                on_data(events, imu)

            try:
                self.stream += 1  # before the first data of the new stream can reach on_data
                await asyncio.to_thread(camera.start, _Handoff(loop, on_batch).put, on_lost, self.reader_priority)
                self.connected = True
                self.last_error = None
                self.device_info = camera.info
                self._counters["connects"] += 1
                log.info("dvs240_connected", serial=camera.serial, logic=camera.info.logic_version,
                         patch=camera.info.logic_patch, imu_type=camera.info.imu_type,
                         size=f"{camera.info.columns}x{camera.info.rows}")
                self.last_error = "lost: " + await lost
                self._counters["disconnects"] += 1
                log.warning("dvs240_lost", reason=self.last_error, retry_s=self.settings.reconnect_interval_s)
            except usb.core.USBError as exc:  # unplugged during the start sequence
                self.last_error = "lost during start: " + _describe_usb_error(exc)
                self._counters["disconnects"] += 1
                log.warning("dvs240_lost", reason=self.last_error)
            finally:
                self.connected = False
                # shielded: a second cancel must not leave the camera running
                await asyncio.shield(asyncio.to_thread(camera.close))
                self._bytes_closed += camera.bytes_read
                self._camera = None
            await clock.sleep(self.settings.reconnect_interval_s)
