"""The twin rig: the flight process's devices as simulated twins, for the benchmarks, the end-to-end tests and the
real-time closed loop.

`TwinRig` assembles them: the DVS240 on the fake pyusb backend fed live by a feeder thread (events released as the
device clock passes them), the iNav twin speaking MSP or MAVLink on a pseudo-terminal with the real link, the TFMini
twin on a pty with the real TfminiSource, and the pilot's CRSF receiver when faithpilot reads it. `fly_rig` runs the
flight process on it.

Where the twins run: the iNav and CRSF twins are tasks on the flight process's own asyncio loop (they share its
thread, its scheduling policy and its delays); the event feeder and the TFMini twin are threads of this process; a
camera played by FakeDvs240Backend.from_arrays encodes its stream in the flight's own USB reader thread, unless the
caller started its device clock (`start_device_clock`), a thread of its own. Real devices are separate hardware
that the companion computer's load cannot delay: `fly_rig(twin_priority=P)` (benchmarks only) runs the feeder, the
TFMini twin's and the camera's device clock threads SCHED_FIFO at P so that busy processes do not starve them
either.
"""

from __future__ import annotations

import asyncio
import os
import threading

import numpy as np
import structlog

from faithpilot import clock
from faithpilot.app import FlightProcess, FlightStats
from faithpilot.config import FaithpilotConfig
from faithpilot.drivers.channels import RcFrame
from faithpilot.sdnotify import Notifier
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE

log = structlog.get_logger()

MSP_SET_RAW_RC = 200


def encode_chunks(encoder, events: np.ndarray, imu: np.ndarray, chunk_us: int = 1000) -> list[bytes]:
    """FX3 words of the stream, one bytes object per `chunk_us` of device time, encoded up front: the camera's own
    encoder then costs the flight process nothing while it is measured."""
    if events.dtype != EVENT_DTYPE or imu.dtype != IMU_DTYPE:
        raise TypeError("encode_chunks needs EVENT_DTYPE events and IMU_DTYPE samples")
    end_us = int(max(events["t_us"][-1] if len(events) else 0, imu["t_us"][-1] if len(imu) else 0)) + 1
    edges = np.arange(0, end_us + chunk_us, chunk_us)
    ev_cut = np.searchsorted(events["t_us"], edges)
    imu_cut = np.searchsorted(imu["t_us"], edges)
    return [encoder.encode(events[ev_cut[k]:ev_cut[k + 1]], imu[imu_cut[k]:imu_cut[k + 1]]) for k in range(len(edges) - 1)]


class EventFeeder(threading.Thread):
    """Releases pre-encoded chunks into the fake camera as the process clock passes (chunk k once k·chunk_us has
    elapsed since `start()`)."""

    def __init__(self, camera, chunks: list[bytes], chunk_us: int = 1000):
        super().__init__(name="event-feeder", daemon=True)
        self.camera, self.chunks, self.chunk_us = camera, chunks, chunk_us
        self.stop_event = threading.Event()
        #: Fault: the camera goes quiet (chunks due meanwhile are skipped, as a blind sensor would).
        self.paused = False

    def run(self) -> None:
        started_s = clock.monotonic_s()
        sent = 0
        while sent < len(self.chunks) and not clock.wait(self.stop_event, self.chunk_us * 1e-6):
            due = min(int((clock.monotonic_s() - started_s) * 1e6) // self.chunk_us + 1, len(self.chunks))
            if not self.paused:
                data = b"".join(self.chunks[sent:due])
                if data:
                    self.camera.push_bytes(data)
            sent = due

    def stop(self) -> None:
        self.stop_event.set()


def pilot_frame(config: FaithpilotConfig, override_on: bool = True, armed: bool = True, throttle_us: int = 1450) -> RcFrame:
    """The pilot's sticks and switches: the arm channel, and the override switch with faithpilot allowed to fly
    (`override_on`). MSP: the switch drives iNav's MSP RC OVERRIDE box (high = on). MAVLink: faithpilot reads it on
    CRSF and high (above override_switch_pilot_above_us) means the pilot flies."""
    ch = config.drivers.channels
    high = override_on == (config.drivers.flight_controller.backend == "msp")
    aux = [1000] * (ch.count - 4)
    aux[ch.arm_channel - 5] = 1800 if armed else 1000
    aux[ch.override_switch_channel - 5] = 1800 if high else 1000
    return RcFrame(throttle_us=throttle_us, aux_us=tuple(aux))


class TwinRig:
    """The simulated devices, and `config` pointing the flight process at them; the devices come from the real
    `build_devices` with the fake USB backend. Create it inside a running loop; `close()` it afterwards.
    Faults: `camera_backend.unplug()`, `feeder.paused`, `tfmini.set_silent()`, `inav.silent`, the pilot's switch
    (`set_pilot`), bytes written to `inav.master` reach the link as garbage."""

    def __init__(self, config: FaithpilotConfig, events: np.ndarray, imu: np.ndarray, pipeline=None, camera=None):
        """`events` and `imu` go to the camera through the feeder from `feeder.start()` on; or `camera` is a fake
        DVS240 of the caller's (FakeDvs240Backend.from_arrays plays its recording once the host starts it)."""
        from faithpilot.app import build_devices
        from faithpilot.sim.devices.crsf_twin import CrsfTwin
        from faithpilot.sim.devices.fake_dvs240 import FakeDvs240Backend
        from faithpilot.sim.devices.inav_twin import MavlinkInavTwin, MspInavTwin
        from faithpilot.sim.devices.tfmini_twin import TfminiTwin

        d = config.drivers
        self.backend = d.flight_controller.backend
        self.inav = (MspInavTwin(channels=d.channels, msp_override_channels=d.flight_controller.msp_override_mask,
                                 box_channel=d.channels.override_switch_channel)
                     if self.backend == "msp" else MavlinkInavTwin(channels=d.channels))
        self.inav.start()
        #: The pilot's CRSF receiver as faithpilot reads it: its only receiver (MAVLink), or the MSP receiver tap (a
        #: Y-cable: the same frames reach iNav's receiver input, here `inav.set_pilot`).
        self.crsf = CrsfTwin(channels=d.channels) if d.reads_pilot_receiver else None
        self.height_m = config.control.altitude.target_m
        self.tfmini = TfminiTwin(lambda: self.height_m)
        ports = {"flight_controller": {"port": self.inav.path}, "tfmini": {"port": self.tfmini.start()}}
        if self.crsf is not None:
            self.crsf.start()
            ports["crsf"] = {"port": self.crsf.path}
        self.set_pilot(pilot_frame(config))
        drivers = d.model_copy(update={k: getattr(d, k).model_copy(update=v) for k, v in ports.items()})
        self.config = config.model_copy(update={"drivers": drivers})
        self.camera_backend = FakeDvs240Backend() if camera is None else camera
        self.feeder = EventFeeder(self.camera_backend, encode_chunks(self.camera_backend.encoder, events, imu))
        self.devices = build_devices(self.config, usb_backend=self.camera_backend)
        self.devices.pipeline = pipeline
        #: How `fly_rig` scheduled the twins' threads (schedule_twins), once it has.
        self.twin_policy: str | None = None

    def set_pilot(self, frame: RcFrame) -> None:
        """The pilot's transmitter: on iNav's own receiver (MSP), on faithpilot's CRSF receiver (MAVLink), or on
        both (MSP with the receiver tap)."""
        if self.backend == "msp":
            self.inav.set_pilot(frame)
        if self.crsf is not None:
            self.crsf.set_frame(frame)

    def rc_commands(self, commands=None) -> list[tuple[float, tuple[int, ...]]]:
        """(monotonic s, wire-order µs) of every RC frame the simulated iNav received (MSP_SET_RAW_RC or
        RC_CHANNELS_OVERRIDE), or of those among `commands` (some of its record)."""
        commands = list(self.inav.commands) if commands is None else commands
        if self.backend == "msp":
            return [(c.t_s, _u16_le(c.message.payload)) for c in commands if c.name == MSP_SET_RAW_RC]
        return [(c.t_s, tuple(getattr(c.message, f"chan{i}_raw") for i in range(1, 9)))
                for c in commands if c.name == "RC_CHANNELS_OVERRIDE"]

    def twin_threads(self) -> list[threading.Thread]:
        """The twins' own threads now running (the iNav and CRSF twins have none: they run on the loop)."""
        threads = (self.feeder, self.tfmini.thread, self.camera_backend.device_clock)
        return [t for t in threads if t is not None and t.is_alive()]

    def schedule_twins(self, priority: int) -> str:
        """Benchmarks only: the twins' threads SCHED_FIFO at `priority` (0: left as they are); what they run at."""
        if not priority:
            return "twin threads at the normal policy"
        names = []
        for thread in self.twin_threads():
            try:
                os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:  # it has just ended (the feeder of an empty stream)
                continue
            except OSError as exc:
                log.warning("twin_realtime_refused", priority=priority, error=repr(exc))
                return f"twin threads at the normal policy (SCHED_FIFO {priority} refused: {exc.strerror})"
            names.append(thread.name)
        return f"twin threads ({', '.join(names) or 'none running'}) SCHED_FIFO {priority}"

    def close(self) -> None:
        self.feeder.stop()
        self.camera_backend.stop_device_clock()
        self.tfmini.stop()
        if self.crsf is not None:
            self.crsf.close()
        self.inav.close()


def _u16_le(payload: bytes) -> tuple[int, ...]:
    return tuple(int.from_bytes(payload[i:i + 2], "little") for i in range(0, len(payload) - 1, 2))


async def fly_rig(rig: TwinRig, seconds: float, during=None, stats: FlightStats | None = None, dry_run: bool = False,
                  end_with_during: bool = False, frame_at_decision: bool = True, twin_priority: int = 0):
    """Run the flight process on the rig for `seconds`; `during(process)` runs alongside (and, `end_with_during`, the
    flight stops when it returns). `frame_at_decision`: see FlightProcess. `twin_priority`: see the module docstring
    (what the twins got is in `rig.twin_policy`). Returns (code, process)."""
    process = FlightProcess(rig.config, rig.devices, dry_run=dry_run, notifier=Notifier({}), stats=stats,
                            frame_at_decision=frame_at_decision)
    stop = asyncio.Event()
    clock.call_later(asyncio.get_running_loop(), seconds, stop.set)
    rig.feeder.start()
    rig.twin_policy = rig.schedule_twins(twin_priority)
    task = asyncio.create_task(process.run(stop))
    if during is not None:
        try:
            await during(process)
        except BaseException:
            stop.set()  # the script failed: end the flight (releasing) before reporting it
            await task
            raise
        if end_with_during:
            stop.set()
    return await task, process
