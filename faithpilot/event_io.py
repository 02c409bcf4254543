"""Readers and writers for the file formats real event-camera recordings come in, shared by `faithpilot replay`,
the benchmarks and the tests.

- The Event Camera Dataset text layout (Mueggler et al. 2017), a folder of whitespace-separated text files:
  `events.txt` `t x y p` (t seconds, x 0..width-1 left to right, y 0..height-1 rows top-down, p 1 = ON, 0 = OFF),
  `imu.txt` `t ax ay az gx gy gz` (m/s², rad/s), `groundtruth.txt` `t px py pz qx qy qz qw` (m, unit quaternion
  scalar last) and `calib.txt` `fx fy cx cy k1 k2 p1 p2 k3` (px, OpenCV's distortion coefficients). events.txt is
  required, the others are optional. Read and written (`read_ecd_folder`, `write_ecd_folder`).

Every reader refuses bad input with a ValueError naming the file and the line (text) or byte offset (binary):
a partial read is never returned.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE, SENSOR_HEIGHT_PX, SENSOR_WIDTH_PX

#: Poses of groundtruth.txt: µs, metres, unit quaternion (x, y, z, w), in the dataset's world frame.
GROUNDTRUTH_DTYPE = np.dtype(
    [("t_us", np.int64), ("px", np.float64), ("py", np.float64), ("pz", np.float64),
     ("qx", np.float64), ("qy", np.float64), ("qz", np.float64), ("qw", np.float64)]
)

ECD_EVENTS, ECD_IMU, ECD_GROUNDTRUTH, ECD_CALIB = "events.txt", "imu.txt", "groundtruth.txt", "calib.txt"

_IMU_FIELDS = ("ax_mps2", "ay_mps2", "az_mps2", "gx_radps", "gy_radps", "gz_radps")
#: Lossless text for a float64 (17 significant digits read back to the same double).
_FLOAT_FMT = "%.17g"


@dataclass(frozen=True)
class EcdCalib:
    """calib.txt: pinhole intrinsics (px, 0-based) and OpenCV distortion (k1, k2, k3 radial; p1, p2 tangential)."""

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0


@dataclass
class EcdRecording:
    events: np.ndarray  # EVENT_DTYPE
    imu: np.ndarray  # IMU_DTYPE (empty without imu.txt); temp_c NaN: the layout carries no temperature
    groundtruth: np.ndarray | None  # GROUNDTRUTH_DTYPE
    calib: EcdCalib | None


# ----- text tables -------------------------------------------------------------------------------------------------
def _first_bad_line(path: Path, n_columns: int) -> str:
    """Why `path` is not a table of n_columns numbers a line: the first offending line, as loadtxt reads it
    (`#` starts a comment, blank lines are skipped). Only called once loadtxt has refused the file."""
    data = path.read_bytes()
    if data.startswith(b"#!AER-DAT"):
        return f"it is an AEDAT file ({data[:13].decode('ascii', 'replace').strip()}), not a text table"
    for number, raw in enumerate(data.splitlines(), start=1):
        try:
            line = raw.decode("utf-8")
        except UnicodeDecodeError:
            line = "\x00"
        if "\x00" in line:
            return f"line {number} is not text (binary data)"
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) != n_columns:
            return f"line {number} has {len(fields)} columns, expected {n_columns}: {line.strip()[:80]!r}"
        for field in fields:
            try:
                float(field)
            except ValueError:
                return f"line {number}: {field[:40]!r} is not a number"
    return "numpy's text parser refused it"


def _line_of_row(path: Path, row: int) -> int:
    """The 1-based file line holding data row `row` (comments and blank lines do not count as rows)."""
    seen = -1
    with path.open("rb") as f:
        for number, raw in enumerate(f, start=1):
            if raw.split(b"#", 1)[0].strip():
                seen += 1
                if seen == row:
                    return number
    raise IndexError(f"{path}: no data row {row}")


def _read_table(path: Path, n_columns: int, what: str) -> np.ndarray:
    """A text table of n_columns finite numbers a line -> float64 (n, n_columns), at least one row; ValueError
    naming the file and the line otherwise. numpy's C parser reads; the slow scan runs only on a refused file."""
    if not path.is_file():
        raise ValueError(f"{path}: no such file ({what})")
    try:
        with warnings.catch_warnings():  # an empty file is refused below, not warned about
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, ndmin=2, dtype=np.float64)
    except (ValueError, UnicodeDecodeError):
        raise ValueError(f"{path}: not an Event Camera Dataset {what} file: {_first_bad_line(path, n_columns)}") from None
    if data.shape[0] == 0:
        raise ValueError(f"{path}: empty file, expected {what} lines of {n_columns} numbers")
    if data.shape[1] != n_columns:
        raise ValueError(f"{path}: line {_line_of_row(path, 0)} has {data.shape[1]} columns, expected {n_columns} "
                         f"({what})")
    bad = ~np.isfinite(data).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: line {_line_of_row(path, int(np.argmax(bad)))} holds a non-finite number")
    return data


def _check_rows(path: Path, bad: np.ndarray, message: str) -> None:
    if bad.any():
        row = int(np.argmax(bad))
        raise ValueError(f"{path}: line {_line_of_row(path, row)}: {message}")


def _seconds_to_us(path: Path, t_s: np.ndarray) -> np.ndarray:
    """Seconds -> int64 µs, rounded; refuses times that go back. Exact to the µs for |t| < 1e8 s."""
    t_us = np.round(t_s * 1e6).astype(np.int64)
    back = np.zeros(t_us.shape, bool)
    back[1:] = t_us[1:] < t_us[:-1]
    _check_rows(path, back, "the timestamp goes back (times must not decrease)")
    return t_us


def _write_table(path: Path, t_us: np.ndarray, columns: list[np.ndarray], fmt: list[str]) -> None:
    # t_us / 1e6 is within 1e-8 µs of the decimal value for |t| < 1e8 s, so %.6f prints it exactly.
    np.savetxt(path, np.column_stack([t_us / 1e6, *columns]), fmt=["%.6f", *fmt], delimiter=" ")


def _check_array(array, dtype: np.dtype, what: str) -> None:
    if not isinstance(array, np.ndarray) or array.dtype != dtype:
        raise ValueError(f"{what}: expected a {dtype} array, got {getattr(array, 'dtype', type(array).__name__)}")


# ----- the Event Camera Dataset layout -----------------------------------------------------------------------------
def read_ecd_events(path: str | Path, sensor_px: tuple[int, int] = (SENSOR_WIDTH_PX, SENSOR_HEIGHT_PX)) -> np.ndarray:
    """events.txt -> EVENT_DTYPE: t s -> µs (rounded), x, y integer pixels inside sensor_px (width, height),
    p 1 -> +1, 0 -> -1."""
    path = Path(path)
    d = _read_table(path, 4, "events (t x y p)")
    width, height = sensor_px
    x, y, p = d[:, 1], d[:, 2], d[:, 3]
    _check_rows(path, (x != np.round(x)) | (y != np.round(y)), "x and y must be whole pixels")
    _check_rows(path, (x < 0) | (x >= width) | (y < 0) | (y >= height),
                f"pixel outside the {width} x {height} sensor")
    _check_rows(path, (p != 0) & (p != 1), "polarity must be 1 (ON) or 0 (OFF)")
    out = np.empty(d.shape[0], dtype=EVENT_DTYPE)
    out["t_us"] = _seconds_to_us(path, d[:, 0])
    out["x"], out["y"] = x, y
    out["p"] = np.where(p == 1, 1, -1)
    return out


def read_ecd_imu(path: str | Path) -> np.ndarray:
    """imu.txt -> IMU_DTYPE, axes as the file has them (no remapping); temp_c NaN (the layout has none)."""
    path = Path(path)
    d = _read_table(path, 7, "IMU (t ax ay az gx gy gz)")
    out = np.empty(d.shape[0], dtype=IMU_DTYPE)
    out["t_us"] = _seconds_to_us(path, d[:, 0])
    for k, name in enumerate(_IMU_FIELDS, start=1):
        out[name] = d[:, k]
    out["temp_c"] = np.nan
    return out


def read_ecd_groundtruth(path: str | Path) -> np.ndarray:
    """groundtruth.txt -> GROUNDTRUTH_DTYPE."""
    path = Path(path)
    d = _read_table(path, 8, "ground truth (t px py pz qx qy qz qw)")
    out = np.empty(d.shape[0], dtype=GROUNDTRUTH_DTYPE)
    out["t_us"] = _seconds_to_us(path, d[:, 0])
    for k, name in enumerate(GROUNDTRUTH_DTYPE.names[1:], start=1):
        out[name] = d[:, k]
    return out


def read_ecd_calib(path: str | Path) -> EcdCalib:
    """calib.txt: one line of 9 numbers fx fy cx cy k1 k2 p1 p2 k3."""
    path = Path(path)
    d = _read_table(path, 9, "calibration (fx fy cx cy k1 k2 p1 p2 k3)")
    if d.shape[0] != 1:
        raise ValueError(f"{path}: line {_line_of_row(path, 1)}: a calibration file holds one line, found {d.shape[0]}")
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = (float(v) for v in d[0])
    if fx <= 0 or fy <= 0:
        raise ValueError(f"{path}: line {_line_of_row(path, 0)}: focal lengths must be positive (fx {fx}, fy {fy})")
    return EcdCalib(fx, fy, cx, cy, k1, k2, p1, p2, k3)


def read_ecd_folder(folder: str | Path,
                    sensor_px: tuple[int, int] = (SENSOR_WIDTH_PX, SENSOR_HEIGHT_PX)) -> EcdRecording:
    """An Event Camera Dataset folder: events.txt (required), imu.txt, groundtruth.txt, calib.txt (optional)."""
    folder = Path(folder)
    if not (folder / ECD_EVENTS).is_file():
        raise ValueError(f"{folder}: no {ECD_EVENTS} (the Event Camera Dataset layout needs events.txt, "
                         f"optionally imu.txt, groundtruth.txt, calib.txt)")
    imu_path, gt_path, calib_path = folder / ECD_IMU, folder / ECD_GROUNDTRUTH, folder / ECD_CALIB
    return EcdRecording(
        read_ecd_events(folder / ECD_EVENTS, sensor_px),
        read_ecd_imu(imu_path) if imu_path.is_file() else np.zeros(0, IMU_DTYPE),
        read_ecd_groundtruth(gt_path) if gt_path.is_file() else None,
        read_ecd_calib(calib_path) if calib_path.is_file() else None,
    )


def write_ecd_folder(folder: str | Path, events: np.ndarray, imu: np.ndarray | None = None,
                     groundtruth: np.ndarray | None = None, calib: EcdCalib | None = None) -> Path:
    """Write the Event Camera Dataset layout (times as seconds with 6 decimals: exact to the µs); an empty or
    None imu writes no imu.txt. Returns the folder."""
    folder = Path(folder)
    _check_array(events, EVENT_DTYPE, "write_ecd_folder events")
    if events.size == 0:
        raise ValueError("write_ecd_folder: no events (events.txt may not be empty)")
    folder.mkdir(parents=True, exist_ok=True)
    _write_table(folder / ECD_EVENTS, events["t_us"], [events["x"], events["y"], (events["p"] > 0).astype(int)],
                 ["%d", "%d", "%d"])
    if imu is not None and imu.size:
        _check_array(imu, IMU_DTYPE, "write_ecd_folder imu")
        _write_table(folder / ECD_IMU, imu["t_us"], [imu[name] for name in _IMU_FIELDS], [_FLOAT_FMT] * 6)
    if groundtruth is not None:
        _check_array(groundtruth, GROUNDTRUTH_DTYPE, "write_ecd_folder groundtruth")
        _write_table(folder / ECD_GROUNDTRUTH, groundtruth["t_us"],
                     [groundtruth[name] for name in GROUNDTRUTH_DTYPE.names[1:]], [_FLOAT_FMT] * 7)
    if calib is not None:
        values = [calib.fx, calib.fy, calib.cx, calib.cy, calib.k1, calib.k2, calib.p1, calib.p2, calib.k3]
        (folder / ECD_CALIB).write_text(" ".join(repr(float(v)) for v in values) + "\n", encoding="utf-8")
    return folder


def calib_camera(calib: EcdCalib, width_px: int = SENSOR_WIDTH_PX, height_px: int = SENSOR_HEIGHT_PX) -> CameraModel:
    """calib.txt -> the pipeline's CameraModel (pinhole fx, fy, cx, cy and the radial k1, k2).

    CameraModel models two radial terms only: the tangential p1, p2 and the third radial k3 are not modelled, and a
    calibration with any of them non-zero is refused (ValueError naming them) rather than flown half-applied."""
    unmodelled = {name: value for name, value in (("p1", calib.p1), ("p2", calib.p2), ("k3", calib.k3)) if value}
    if unmodelled:
        listed = ", ".join(f"{name} = {value:g}" for name, value in unmodelled.items())
        raise ValueError(f"calibration has {listed}: the camera model has radial k1, k2 only (p1, p2, k3 are not "
                         f"modelled); refit the calibration with k1, k2 alone")
    return CameraModel(width_px, height_px, calib.fx, calib.fy, calib.cx, calib.cy, calib.k1, calib.k2)
