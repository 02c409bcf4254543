"""`faithpilot bench flow --real DIR`: the plane fit and the derotation on a real pure-rotation recording.

When the camera only rotates, the gyro gives the true optic flow of every pixel (Rueckauer & Delbruck 2016): the
rate at each flow vector's time, mapped to the optical frame by pipeline.derotation.camera_from_imu, through the
camera intrinsics. Against that truth, per configuration:
- yield: flow vectors per event, over all events;
- against: the fraction of vectors pointing against the true flow, and the median direction error (deg) between
  a vector and the true flow's component along it;
- speed ratio: median |flow| / |true flow . n| (n the vector's direction) per true-normal-speed bin, px/s;
- endpoint error: median |flow - (true flow . n) n| / |true flow . n|;
- derotation: per batch of pipeline.batch_ms, the median derotated speed over the median raw speed (0 when the
  gyro cancels the rotation exactly), the median over batches with at least MIN_BATCH_VECTORS vectors.
Direction, speed and endpoint error count the vectors between radius_px[0] and radius_px[1] from the principal
point (near it a roll's flow is too slow to measure; far out, a lens's unmodelled distortion dominates).
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.config import ConfigError, FaithpilotConfig, load_config, parse_config
from faithpilot.pipeline.derotation import camera_from_imu, camera_rates_radps, derotate, rotational_flow_each
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.pipeline.noise import NoiseState, filter_noise

#: True-normal-speed bins of the speed ratio, px/s.
SPEED_BINS_PX_PER_S = ((0.0, 20.0), (20.0, 40.0), (40.0, 60.0), (60.0, np.inf))
MIN_BATCH_VECTORS = 10
#: The authors' C++ plane fit (tudelft/faith dvs_of) on the same events of davis240c_roll_disk, measured once
#: (issue 12): yield, against, speed ratio per bin, endpoint error. Printed beside that recording's figures.
AUTHORS_ROLL_DISK = {"yield": 0.063, "against": 0.001, "ratios": (0.70, 0.67, 0.67, 0.68), "endpoint": 0.33}
GOAL = {"yield": ">= 0.06", "against": "<= 0.01", "ratio": "0.90-1.10", "endpoint": "<= 0.25", "derotated": "<= 0.15"}


@dataclass
class RotationFigures:
    events: int
    vectors: int
    yield_per_event: float
    against: float
    direction_error_deg: float
    ratios: tuple[float, ...]  # per SPEED_BINS_PX_PER_S, NaN where a bin is empty
    bin_counts: tuple[int, ...]
    endpoint_error: float
    derotated_over_raw: float
    derotation_batches: int


def true_flow(flow: np.ndarray, imu: np.ndarray, config: FaithpilotConfig, camera: CameraModel,
              imu_offset_us: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The gyro's rotational flow (px/s) at every flow vector: rates interpolated at t_us + imu_offset_us."""
    t = flow["t_us"].astype(np.float64) + imu_offset_us
    gyro = np.stack([np.interp(t, imu["t_us"], imu[f"g{axis}_radps"]) for axis in "xyz"], axis=1)
    omega = gyro @ camera_from_imu(config.pipeline.derotation.camera_from_imu).T
    return rotational_flow_each(flow["x"], flow["y"], omega, camera)


def front_end(events: np.ndarray, config: FaithpilotConfig, camera: CameraModel) -> np.ndarray:
    """Noise filter and plane fit over the whole stream from empty state (the same as batch by batch)."""
    kept = filter_noise(events, NoiseState.create(camera.width_px, camera.height_px), config.pipeline.noise)
    return normal_flow(kept, FlowState.create(camera.width_px, camera.height_px), config.pipeline.flow, camera)


def derotation_ratio(flow: np.ndarray, imu: np.ndarray, config: FaithpilotConfig,
                     camera: CameraModel) -> tuple[float, int]:
    """Median over batches of (median derotated speed / median raw speed), and how many batches counted."""
    batch_us = round(config.pipeline.batch_ms * 1000)
    if flow.shape[0] == 0:
        return float("nan"), 0
    starts = np.arange(int(flow["t_us"][0]), int(flow["t_us"][-1]) + 1, batch_us)
    bounds = np.searchsorted(flow["t_us"], np.append(starts, starts[-1] + batch_us))
    ratios = []
    for start_us, lo, hi in zip(starts, bounds[:-1], bounds[1:]):
        if hi - lo < MIN_BATCH_VECTORS:
            continue
        batch = flow[lo:hi]
        omega = camera_rates_radps(imu, int(start_us), int(start_us) + batch_us, config.pipeline.derotation)
        derotated = derotate(batch, omega, camera)
        raw = np.median(np.hypot(batch["u"], batch["v"]))
        ratios.append(np.median(np.hypot(derotated["u"], derotated["v"])) / raw)
    return (float(np.median(ratios)) if ratios else float("nan")), len(ratios)


def rotation_figures(events: np.ndarray, imu: np.ndarray, config: FaithpilotConfig,
                     radius_px: tuple[float, float] = (10.0, 110.0), imu_offset_us: int = 0) -> RotationFigures:
    camera = CameraModel.from_settings(config.camera)
    flow = front_end(events, config, camera)
    tu, tv = true_flow(flow, imu, config, camera, imu_offset_us)
    speed = np.hypot(flow["u"], flow["v"]).astype(np.float64)
    nu, nv = flow["u"] / speed, flow["v"] / speed
    true_normal = tu * nu + tv * nv
    radius = np.hypot(flow["x"] - camera.cx_px, flow["y"] - camera.cy_px)
    inside = (radius >= radius_px[0]) & (radius <= radius_px[1]) & (np.hypot(tu, tv) > 0)
    tn, sp = true_normal[inside], speed[inside]
    magnitude = np.abs(tn)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = sp / magnitude
        endpoint = np.hypot(flow["u"][inside] - tn * nu[inside], flow["v"][inside] - tn * nv[inside]) / magnitude
        cosine = tn / np.hypot(tu[inside], tv[inside])
    ratios, counts = [], []
    for lo, hi in SPEED_BINS_PX_PER_S:
        in_bin = (magnitude >= lo) & (magnitude < hi)
        counts.append(int(in_bin.sum()))
        ratios.append(float(np.median(ratio[in_bin])) if in_bin.any() else float("nan"))
    derotated, batches = derotation_ratio(flow, imu, config, camera)
    median = (lambda a: float(np.median(a)) if a.size else float("nan"))
    return RotationFigures(
        events=int(events.shape[0]), vectors=int(flow.shape[0]),
        yield_per_event=flow.shape[0] / max(events.shape[0], 1),
        against=float(np.mean(tn < 0)) if tn.size else float("nan"),
        direction_error_deg=median(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))),
        ratios=tuple(ratios), bin_counts=tuple(counts), endpoint_error=median(endpoint),
        derotated_over_raw=derotated, derotation_batches=batches,
    )


def with_overrides(config: FaithpilotConfig, overrides: list[str]) -> FaithpilotConfig:
    """`section.sub.key=value` items (value in TOML syntax) applied to config; ConfigError names a bad key."""
    data = config.model_dump()
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--against {item!r}: write KEY=VALUE, e.g. pipeline.flow.burst_gap_us=15000")
        *parents, leaf = key.strip().split(".")
        node = data
        for part in parents:
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"--against {item!r}: no section {part!r} in the config")
            node = node[part]
        if leaf not in node:
            raise ConfigError(f"--against {item!r}: no key {key.strip()!r} in the config")
        try:
            node[leaf] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--against {item!r}: the value is not TOML ({exc})") from exc
    return parse_config(data, "faithpilot bench flow --against")


def _cell(value: float, percent: bool = False) -> str:
    if not np.isfinite(value):
        return "-"
    return f"{value * 100:.2f} %" if percent else f"{value:.2f}"


def print_table(columns: dict[str, RotationFigures], reference: dict | None) -> None:
    names = list(columns)
    width = max(16, *(len(n) + 2 for n in names))
    header = f"{'':34}" + "".join(f"{n:>{width}}" for n in names)
    header += f"{'authors dvs_of':>{width}}" if reference else ""
    print(header + f"{'goal':>12}")

    def row(label, values, ref, goal):
        line = f"{label:34}" + "".join(f"{v:>{width}}" for v in values)
        line += f"{ref:>{width}}" if reference else ""
        print(line + f"{goal:>12}")

    figs = list(columns.values())
    ref = reference or {}
    row("flow vectors per event", [_cell(f.yield_per_event, True) for f in figs],
        _cell(ref.get("yield", np.nan), True), GOAL["yield"])
    row("against the true flow", [_cell(f.against, True) for f in figs], _cell(ref.get("against", np.nan), True),
        GOAL["against"])
    row("median direction error, deg", [_cell(f.direction_error_deg) for f in figs], "-", "")
    for i, (lo, hi) in enumerate(SPEED_BINS_PX_PER_S):
        label = f"speed ratio, true {lo:.0f}-{hi:.0f} px/s" if np.isfinite(hi) else f"speed ratio, true > {lo:.0f} px/s"
        row(label, [f"{_cell(f.ratios[i])} ({f.bin_counts[i]})" for f in figs],
            _cell(ref["ratios"][i]) if ref else "", GOAL["ratio"])
    row("endpoint error / true speed", [_cell(f.endpoint_error) for f in figs], _cell(ref.get("endpoint", np.nan)),
        GOAL["endpoint"])
    row("derotated / raw median speed", [_cell(f.derotated_over_raw) for f in figs], "-", GOAL["derotated"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--real", type=Path, metavar="DIR",
                        help="a pure-rotation recording (any format faithpilot replay reads): figures against the "
                             "gyro's true flow instead of the analytic edges")
    parser.add_argument("--config", help="config file of the first configuration (default: config.toml's defaults)")
    parser.add_argument("--against", action="append", default=[], metavar="KEY=VALUE",
                        help="--real: a second configuration, the first with this change (repeatable), e.g. "
                             "--against pipeline.flow.burst_gap_us=15000")
    parser.add_argument("--calib", help="--real: camera intrinsics, a calib.txt or 'fx,fy,cx,cy' px (default: the "
                                        "recording's calib.txt, else the config's [camera])")
    parser.add_argument("--camera-from-imu", help="--real: IMU-to-camera axes, written with '=', e.g. "
                                                  "--camera-from-imu=-x,-y,+z (default: the config's)")
    parser.add_argument("--gyro-bias-dps", help="--real: subtract this constant gyro bias, 'x,y,z' deg/s in the "
                                                "IMU's axes (a recording with no still stretch to estimate it from)")
    parser.add_argument("--radius-px", default="10,110",
                        help="--real: vectors between these distances from the principal point are scored, px")
    parser.add_argument("--imu-offset-us", type=int, default=0,
                        help="--real: the gyro is read at the vector's time plus this, µs")


def without_gyro_bias(imu: np.ndarray, spec: str | None) -> np.ndarray:
    """imu less a constant gyro bias given as 'x,y,z' deg/s in the IMU's axes (None: as it is)."""
    if spec is None:
        return imu
    try:
        bias_dps = [float(v) for v in spec.split(",")]
    except ValueError as exc:
        raise ValueError(f"--gyro-bias-dps {spec!r}: write x,y,z in deg/s") from exc
    if len(bias_dps) != 3 or not np.isfinite(bias_dps).all():
        raise ValueError(f"--gyro-bias-dps {spec!r}: write three finite rates x,y,z in deg/s")
    out = imu.copy()
    for axis, bias in zip("xyz", bias_dps):
        out[f"g{axis}_radps"] -= np.radians(bias)
    return out


def calib_from_spec(spec: str | None, recording_calib):
    """--calib (a calib.txt path or 'fx,fy,cx,cy' px; None: the recording's own calib) -> (EcdCalib or None, its
    source for the report)."""
    from faithpilot.event_io import EcdCalib, read_ecd_calib

    if spec is None:
        return recording_calib, "the recording's calib.txt" if recording_calib is not None else None
    if Path(spec).is_file():
        return read_ecd_calib(spec), spec
    try:
        fx, fy, cx, cy = (float(v) for v in spec.split(","))
    except ValueError as exc:
        raise ValueError(f"--calib {spec!r}: neither a file nor 'fx,fy,cx,cy' in px") from exc
    return EcdCalib(fx, fy, cx, cy), f"--calib {spec}"


def run_real(args: argparse.Namespace) -> int:
    from faithpilot.event_io import read_any
    from faithpilot.replay import dataset_config

    try:
        lo, hi = (float(v) for v in args.radius_px.split(","))
        events, imu, extras = read_any(args.real)
        if imu.shape[0] < 2:
            raise ValueError(f"{args.real}: no IMU samples, and the gyro is the truth here")
        imu = without_gyro_bias(imu, args.gyro_bias_dps)
        calib, source = calib_from_spec(args.calib, extras.get("calib"))
        config, notes = dataset_config(load_config(args.config), calib, source, args.camera_from_imu)
        columns = {"this config": config}
        if args.against:
            columns["with --against"] = with_overrides(config, args.against)
    except (ValueError, OSError, ConfigError) as exc:
        print(f"faithpilot bench flow: {exc}", file=sys.stderr)
        return 2
    print(f"{args.real}: {events.shape[0]} events, {imu.shape[0]} IMU samples"
          + (f", gyro bias {args.gyro_bias_dps} deg/s subtracted" if args.gyro_bias_dps else ""))
    for note in notes:
        print(f"  {note}")
    if args.against:
        print(f"  with --against: {', '.join(args.against)}")
    figures = {name: rotation_figures(events, imu, cfg, (lo, hi), args.imu_offset_us) for name, cfg in columns.items()}
    reference = AUTHORS_ROLL_DISK if Path(args.real).name == "davis240c_roll_disk" else None
    print(f"scored: vectors {lo:g}-{hi:g} px from the principal point; speed ratio cells: median (vectors)")
    print_table(figures, reference)
    return 0
