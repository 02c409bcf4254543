"""AEDAT4 input of `faithpilot replay`: a hand-built AEDAT4 file of known events and IMU samples reads back exactly
through the `aedat` decoder and read_aedat4, and a file that is not AEDAT4 is refused with a reason, not a traceback.

Format facts the writer follows (iniVation's AEDAT4 as the `aedat` package decodes it):
- the ASCII line "#!AER-DAT4.0\\r\\n", then a size-prefixed FlatBuffers IOHeader table: compression (int32 enum,
  0 = none), dataTablePosition (int64, -1 = no data table: packets run to the end of the file), infoNode (an XML
  string: <dv><node name="outInfo"> with one <node name="ID"> per stream, its attr typeIdentifier, and for events an
  <node name="info"> with attrs sizeX, sizeY);
- then packets: int32 stream id, int32 byte size, a size-prefixed FlatBuffers table whose 4-char file identifier
  must be the stream's type: "EVTS" = EventPacket {elements: [Event]}, Event a 16-byte struct
  {int64 t; int16 x; int16 y; bool on} (3 bytes of padding); "IMUS" = ImuPacket {elements: [Imu]}, Imu a table of
  (int64 t, float temperature, accelerometer_x/y/z in g, gyroscope_x/y/z in deg/s, magnetometer_x/y/z).
"""

from __future__ import annotations

import math
import struct

import flatbuffers
import numpy as np
import pytest

from faithpilot.cli import main
from faithpilot.event_io import read_aedat4
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE, SENSOR_HEIGHT_PX, SENSOR_WIDTH_PX

MAGIC = b"#!AER-DAT4.0\r\n"
EVENTS_ID, IMU_ID = 0, 1
DESCRIPTION = (
    '<dv version="2.0"><node name="outInfo" path="/outInfo/">'
    f'<node name="{EVENTS_ID}" path="/outInfo/{EVENTS_ID}/">'
    '<attr key="typeIdentifier" type="string">EVTS</attr>'
    f'<node name="info" path="/outInfo/{EVENTS_ID}/info/">'
    f'<attr key="sizeX" type="int">{SENSOR_WIDTH_PX}</attr><attr key="sizeY" type="int">{SENSOR_HEIGHT_PX}</attr>'
    '<attr key="source" type="string">DVS240_00000001</attr></node></node>'
    f'<node name="{IMU_ID}" path="/outInfo/{IMU_ID}/">'
    '<attr key="typeIdentifier" type="string">IMUS</attr>'
    f'<node name="info" path="/outInfo/{IMU_ID}/info/"><attr key="source" type="string">DVS240_00000001</attr>'
    "</node></node></node></dv>"
)


def _finish(builder: flatbuffers.Builder, root: int, identifier: bytes) -> bytes:
    builder.FinishSizePrefixed(root, file_identifier=identifier)
    return bytes(builder.Output())


def _packet_table(builder: flatbuffers.Builder, elements: int, identifier: bytes) -> bytes:
    builder.StartObject(1)
    builder.PrependUOffsetTRelativeSlot(0, elements, 0)
    return _finish(builder, builder.EndObject(), identifier)


def ioheader(description: str) -> bytes:
    b = flatbuffers.Builder(0)
    info = b.CreateString(description)
    b.StartObject(3)
    b.PrependInt32Slot(0, 0, -99)  # compression none, written explicitly (the defaults are not the values)
    b.PrependInt64Slot(1, -1, 0)  # no data table
    b.PrependUOffsetTRelativeSlot(2, info, 0)
    return _finish(b, b.EndObject(), b"IOHE")


def event_packet(t_us, x, y, on) -> bytes:
    b = flatbuffers.Builder(0)
    b.StartVector(16, len(t_us), 8)
    for i in reversed(range(len(t_us))):  # FlatBuffers builds back to front: last element and last field first
        b.Prep(8, 16)
        b.Pad(3)
        b.PrependBool(bool(on[i]))
        b.PrependInt16(int(y[i]))
        b.PrependInt16(int(x[i]))
        b.PrependInt64(int(t_us[i]))
    return _packet_table(b, b.EndVector(), b"EVTS")


def imu_packet(rows) -> bytes:
    """rows: (t_us, temperature °C, ax, ay, az g, gx, gy, gz deg/s); magnetometer left at its default 0."""
    b = flatbuffers.Builder(0)
    tables = []
    for t_us, *values in rows:
        b.StartObject(11)
        b.PrependInt64Slot(0, int(t_us), 0)
        for slot, value in enumerate(values, start=1):
            b.PrependFloat32Slot(slot, value, math.nan)  # NaN default: every value is written
        tables.append(b.EndObject())
    b.StartVector(4, len(tables), 4)
    for table in reversed(tables):
        b.PrependUOffsetTRelative(table)
    return _packet_table(b, b.EndVector(), b"IMUS")


def framed(stream_id: int, table: bytes) -> bytes:
    return struct.pack("<iI", stream_id, len(table)) + table


# A few hundred events with times beyond 32 bits (dv stamps are µs since the Unix epoch), both sensor corners,
# both polarities; and IMU samples whose conversions are exact by hand: 1 g = 9.80665 m/s², 180 deg/s = π rad/s.
T0_US = 1_700_000_000_000_000
IMU_ROWS = [
    (T0_US + 500, 36.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0),
    (T0_US + 1500, 36.5, -0.5, 0.25, 2.0, 180.0, -90.0, 45.0),
    (T0_US + 2500, 37.25, 0.125, -1.0, 0.0, -360.0, 22.5, 0.0),
    (T0_US + 3500, 38.0, 0.0, 0.0, -4.0, 1.5, 0.0, -720.0),
]


@pytest.fixture()
def written(tmp_path):
    rng = np.random.default_rng(1234)
    n = 300
    t = T0_US + np.cumsum(rng.integers(1, 30, n))
    x = rng.integers(0, SENSOR_WIDTH_PX, n)
    y = rng.integers(0, SENSOR_HEIGHT_PX, n)
    on = rng.random(n) < 0.5
    x[0], y[0], x[-1], y[-1] = 0, 0, SENSOR_WIDTH_PX - 1, SENSOR_HEIGHT_PX - 1
    on[0], on[-1] = True, False
    cuts = [0, 120, 200, n]  # three event packets, two IMU packets between them, as a recording interleaves
    body = b""
    for k in range(3):
        sl = slice(cuts[k], cuts[k + 1])
        body += framed(EVENTS_ID, event_packet(t[sl], x[sl], y[sl], on[sl]))
        if k < 2:
            body += framed(IMU_ID, imu_packet(IMU_ROWS[2 * k: 2 * k + 2]))
    path = tmp_path / "trial.aedat4"
    path.write_bytes(MAGIC + ioheader(DESCRIPTION) + body)
    return path, (t, x, y, on)


def test_every_event_reads_back_exactly(written):
    path, (t, x, y, on) = written
    events, _ = read_aedat4(path)
    assert events.dtype == EVENT_DTYPE and events.size == t.size
    np.testing.assert_array_equal(events["t_us"], t)
    np.testing.assert_array_equal(events["x"], x)
    np.testing.assert_array_equal(events["y"], y)
    np.testing.assert_array_equal(events["p"], np.where(on, 1, -1))  # ON (brighter) = +1
    assert set(np.unique(events["p"])) == {-1, 1}


def test_imu_samples_read_back_in_si_units_and_the_camera_imu_frame(written):
    path, _ = written
    _, imu = read_aedat4(path)
    assert imu.dtype == IMU_DTYPE
    expected = np.array(IMU_ROWS)
    np.testing.assert_array_equal(imu["t_us"], expected[:, 0].astype(np.int64))
    np.testing.assert_array_equal(imu["temp_c"], expected[:, 1].astype(np.float32))
    # Axes are kept as the sensor gives them (no sign change), like imu.csv of an ODA folder: the pipeline's
    # pipeline.derotation.camera_from_imu maps them to the optical frame later.
    for k, axis in enumerate("xyz"):
        np.testing.assert_allclose(imu[f"a{axis}_mps2"], expected[:, 2 + k] * 9.80665, rtol=1e-12, atol=0)
        np.testing.assert_allclose(imu[f"g{axis}_radps"], expected[:, 5 + k] * math.pi / 180, rtol=1e-12, atol=0)
    assert imu["ay_mps2"][0] == pytest.approx(9.80665, rel=1e-12)
    assert imu["gx_radps"][1] == pytest.approx(math.pi, rel=1e-12)


def _header_with_info_past_the_end() -> bytes:
    """An IOHeader whose infoNode offset points far outside the table (the decoder panics on it, not errs)."""
    header = bytearray(ioheader(DESCRIPTION))
    table = 4 + struct.unpack_from("<I", header, 4)[0]  # after the size prefix: the root table's offset
    vtable = table - struct.unpack_from("<i", header, table)[0]
    info_field = table + struct.unpack_from("<H", header, vtable + 4 + 2 * 2)[0]  # field 2 = infoNode
    struct.pack_into("<I", header, info_field, 0x7FFF0000)
    return MAGIC + bytes(header)


def _bad_files() -> dict[str, bytes]:
    good = MAGIC + ioheader(DESCRIPTION) + framed(EVENTS_ID, event_packet([T0_US, T0_US + 5], [1, 2], [3, 4], [1, 0]))
    return {
        "aedat3": b"#!AER-DAT3.1\r\n" + good[len(MAGIC):],  # an older AEDAT version's magic line
        "csv": b"timestamp,x,y,polarity\n1,2,3,1\n",
        "empty": b"",
        "cut_in_header": good[: len(MAGIC) + 20],
        "cut_in_packet": good[:-7],
        "info_past_the_end": _header_with_info_past_the_end(),
    }


@pytest.mark.parametrize("kind", ["aedat3", "csv", "empty", "cut_in_header", "cut_in_packet", "info_past_the_end"])
def test_a_file_that_is_not_aedat4_is_refused_with_a_reason(tmp_path, kind, capsys):
    path = tmp_path / f"{kind}.aedat4"
    path.write_bytes(_bad_files()[kind])
    with pytest.raises(ValueError, match="not a readable AEDAT4 file") as info:
        read_aedat4(path)
    assert str(path) in str(info.value)
    if kind == "aedat3":
        assert "wrong magic number" in str(info.value)
    # The command reports it as it reports other bad inputs: one line on stderr, exit status 2. It tells the format
    # by the magic line, so an AEDAT 3.1 magic line is read (and refused) as AEDAT 3.1, whatever the suffix.
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    expected = "AEDAT 3.1 header without its #!END-HEADER line" if kind == "aedat3" else "not a readable AEDAT4 file"
    assert err.startswith(f"faithpilot replay: {path}: ") and expected in err and "Traceback" not in err


def test_a_missing_file_is_refused_with_a_reason(tmp_path, capsys):
    path = tmp_path / "absent.aedat4"
    assert main(["replay", str(path)]) == 2
    assert "No such file" in capsys.readouterr().err
