"""faithpilot.event_io: every reader on hand-built files (good and bad), the writers' round trips, and the shipped
real DAVIS240C recordings (their licence is not stated, so they are read from ../shared only and the tests that
need them skip when it is absent)."""

import numpy as np
import pytest

from faithpilot.event_io import (
    GROUNDTRUTH_DTYPE,
    EcdCalib,
    calib_camera,
    read_ecd_calib,
    read_ecd_events,
    read_ecd_folder,
    read_ecd_imu,
    write_ecd_folder,
)
from faithpilot.types import IMU_DTYPE, make_events

from conftest import SHARED_DATA

REAL = SHARED_DATA / "real"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="licence not stated, read from ../shared only "
                                                          f"({REAL} is absent)")


def _write(path, text):
    path.write_text(text, encoding="utf-8")
    return path


def _random_recording(rng, n_events=500, n_imu=50, n_gt=20):
    t = np.sort(rng.integers(-5_000_000, 99_999_999_000_000, n_events))
    events = make_events(t, rng.integers(0, 240, n_events), rng.integers(0, 180, n_events), rng.choice([-1, 1], n_events))
    imu = np.zeros(n_imu, IMU_DTYPE)
    imu["t_us"] = np.sort(rng.integers(0, 10**12, n_imu))
    for name in ("ax_mps2", "ay_mps2", "az_mps2", "gx_radps", "gy_radps", "gz_radps"):
        imu[name] = rng.normal(0, 5, n_imu)
    gt = np.zeros(n_gt, GROUNDTRUTH_DTYPE)
    gt["t_us"] = np.sort(rng.integers(0, 10**9, n_gt))
    for name in GROUNDTRUTH_DTYPE.names[1:]:
        gt[name] = rng.normal(0, 1, n_gt)
    return events, imu, gt


# ----- Event Camera Dataset text layout ----------------------------------------------------------------------------
def test_ecd_folder_reads_a_hand_built_folder(tmp_path):
    _write(tmp_path / "events.txt", "0.000000 0 0 1\n0.000001 239 179 0\n0.0000015 10 20 1\n1.250000 5 6 0\n")
    _write(tmp_path / "imu.txt", "0.0005 -1.0 9.81 0.5 0.1 -0.2 0.3\n0.001 -1.5 9.8 0.25 0.125 -0.25 0.375\n")
    _write(tmp_path / "groundtruth.txt", "0.01 1 2 3 0 0 0 1\n")
    _write(tmp_path / "calib.txt", "199.1 198.8 132.2 110.7 -0.37 0.15 0 0 0\n")
    rec = read_ecd_folder(tmp_path)
    assert rec.events["t_us"].tolist() == [0, 1, 2, 1_250_000]  # 1.5 µs rounds half to even
    assert rec.events["x"].tolist() == [0, 239, 10, 5] and rec.events["y"].tolist() == [0, 179, 20, 6]
    assert rec.events["p"].tolist() == [1, -1, 1, -1]
    assert rec.imu["t_us"].tolist() == [500, 1000]
    assert rec.imu["ay_mps2"].tolist() == [9.81, 9.8] and rec.imu["gz_radps"].tolist() == [0.3, 0.375]
    assert np.isnan(rec.imu["temp_c"]).all()
    assert rec.groundtruth["t_us"].tolist() == [10_000] and rec.groundtruth["qw"].tolist() == [1.0]
    assert rec.calib == EcdCalib(199.1, 198.8, 132.2, 110.7, -0.37, 0.15, 0.0, 0.0, 0.0)


def test_ecd_optional_files_may_be_absent(tmp_path):
    _write(tmp_path / "events.txt", "0.5 1 2 1\n")
    rec = read_ecd_folder(tmp_path)
    assert rec.events.size == 1 and rec.imu.size == 0 and rec.imu.dtype == IMU_DTYPE
    assert rec.groundtruth is None and rec.calib is None
    with pytest.raises(ValueError, match="no events.txt"):
        read_ecd_folder(tmp_path / "nowhere")


def test_ecd_round_trip_is_exact_to_the_microsecond(tmp_path):
    events, imu, gt = _random_recording(np.random.default_rng(3))
    calib = EcdCalib(199.092366542, 198.82882047, 132.192071378, 110.712660011, -0.368436311798, 0.150947243557,
                     -0.000296130534385, -0.000759431726241, 0.0)
    rec = read_ecd_folder(write_ecd_folder(tmp_path / "out", events, imu, gt, calib))
    np.testing.assert_array_equal(rec.events, events)
    for name in IMU_DTYPE.names[:-1]:
        np.testing.assert_array_equal(rec.imu[name], imu[name])
    np.testing.assert_array_equal(rec.groundtruth, gt)
    assert rec.calib == calib


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("0.1 1 2 1\n0.2 1 2\n0.3 1 2 1\n", "line 2 has 3 columns, expected 4"),
        ("0.1 1 2 1\n0.2 1 2 1\n0.3 1 two 1\n", "line 3: 'two' is not a number"),
        ("0.1 1 2 1\n0.3 1 2 1\n0.2 1 2 1\n", "line 3: the timestamp goes back"),
        ("# a comment\n\n0.1 1 2 1\n0.3 1 2 1\n0.2 1 2 1\n", "line 5: the timestamp goes back"),
        ("", "empty file"),
        ("# only a comment\n", "empty file"),
        ("0.1 1 2 1 7\n0.2 1 2 1 7\n", "line 1 has 5 columns, expected 4"),
        ("0.1 1 2 1\n0.2 240 2 1\n", "line 2: pixel outside the 240 x 180 sensor"),
        ("0.1 1 2 1\n0.2 1 2.5 1\n", "line 2: x and y must be whole pixels"),
        ("0.1 1 2 1\n0.2 1 2 -1\n", "line 2: polarity must be 1"),
        ("0.1 1 2 1\nnan 1 2 1\n", "line 2 holds a non-finite number"),
        ("time [ns],x,y,p\n100,1,2,1\n", "line 1 has 2 columns"),
        ("#!AER-DAT2.0\r\n# jAER\r\n\x00\x00\x01\x02\xff\xfe\n", "AEDAT file"),
    ],
)
def test_ecd_bad_events_name_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "events.txt"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(ValueError, match=message) as info:
        read_ecd_events(path)
    assert str(path) in str(info.value)


def test_ecd_binary_file_and_bad_imu_and_calib(tmp_path):
    path = tmp_path / "events.txt"
    path.write_bytes(b"0.1 1 2 1\n" + bytes(range(256)) * 4)
    with pytest.raises(ValueError, match=r"events.txt: .*line 2 is not text"):
        read_ecd_events(path)
    with pytest.raises(ValueError, match=r"imu.txt: .*line 2 has 6 columns, expected 7"):
        read_ecd_imu(_write(tmp_path / "imu.txt", "0 1 2 3 4 5 6\n0.1 1 2 3 4 5\n"))
    with pytest.raises(ValueError, match=r"calib.txt: line 2: a calibration file holds one line"):
        read_ecd_calib(_write(tmp_path / "calib.txt", "1 1 1 1 0 0 0 0 0\n1 1 1 1 0 0 0 0 0\n"))
    with pytest.raises(ValueError, match=r"calib.txt: line 1: focal lengths must be positive"):
        read_ecd_calib(_write(tmp_path / "calib.txt", "0 1 1 1 0 0 0 0 0\n"))
    # A bad optional file fails the whole folder read: never a partial silent read.
    _write(tmp_path / "events.txt", "0.1 1 2 1\n")
    _write(tmp_path / "imu.txt", "0 1 2 3 4 5 6\n")
    _write(tmp_path / "groundtruth.txt", "0 1 2 3 4 5 6\n")
    with pytest.raises(ValueError, match=r"groundtruth.txt: line 1 has 7 columns, expected 8"):
        read_ecd_folder(tmp_path)


def test_calib_camera_maps_radial_terms_and_refuses_unmodelled_ones():
    camera = calib_camera(EcdCalib(199.1, 198.8, 132.2, 110.7, -0.37, 0.15))
    assert (camera.width_px, camera.height_px) == (240, 180)
    assert (camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, camera.k1, camera.k2) == (
        199.1, 198.8, 132.2, 110.7, -0.37, 0.15)
    assert calib_camera(EcdCalib(300, 300, 160, 120), 320, 240).width_px == 320
    with pytest.raises(ValueError, match=r"p1 = -0.0003, k3 = 0.01.*not modelled"):
        calib_camera(EcdCalib(199.1, 198.8, 132.2, 110.7, -0.37, 0.15, p1=-0.0003, k3=0.01))


@needs_real
@pytest.mark.parametrize("name", ["davis240c_roll_disk", "davis240c_lateral_boxes"])
def test_ecd_reads_the_shipped_real_recordings(name):
    rec = read_ecd_folder(REAL / name)
    expected = {"davis240c_roll_disk": 166_357, "davis240c_lateral_boxes": 162_771}[name]
    assert rec.events.size == expected and rec.events["t_us"][0] == 0
    assert 1.5e6 < rec.events["t_us"][-1] < 2.2e6
    assert set(np.unique(rec.events["p"])) == {-1, 1}
    assert rec.events["x"].max() == 239 and rec.events["y"].max() == 179
    # About 2.4 kHz of IMU, gravity about 9.8 m/s² mostly on -y (jAER's camera-view axes, camera upright).
    assert 2.0e3 < rec.imu.size / (rec.imu["t_us"][-1] * 1e-6) < 2.8e3
    g = np.array([rec.imu[f"a{a}_mps2"].mean() for a in "xyz"])
    assert 9.5 < np.linalg.norm(g) < 10.1 and g[1] < -9.0
