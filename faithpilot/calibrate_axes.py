"""`faithpilot calibrate imu-axes RECORDING`: the IMU-to-camera axes that best cancel a rotation's optic flow.

The recording should be mostly rotation (the camera turned by hand in front of a textured scene). Its normal flow
is computed once; each of the 24 signed axis permutations that is a rotation (a mirror image cannot map one right
handed frame onto another) derotates it batch by batch, and the one with the smallest median derotated speed over
the median raw speed (faithpilot.bench.flow_real.derotation_ratio) wins. Axes that carry almost no rotation cannot
be told apart; the report says how close the runner-up came, so a user knows when to record another motion.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

from faithpilot.camera import CameraModel
from faithpilot.config import ConfigError, FaithpilotConfig, load_config, parse_config
from faithpilot.pipeline.settings import _mapping_determinant


def proper_axis_maps() -> list[tuple[str, str, str]]:
    """Every signed permutation of the IMU axes that is a rotation (determinant +1): 24 of the 48."""
    maps = []
    for order in itertools.permutations("xyz"):
        for signs in itertools.product("+-", repeat=3):
            axes = tuple(s + a for s, a in zip(signs, order))
            if _mapping_determinant(axes) > 0:
                maps.append(axes)
    return maps


def _with_axes(config: FaithpilotConfig, axes: tuple[str, str, str]) -> FaithpilotConfig:
    data = config.model_dump()
    data["pipeline"]["derotation"]["camera_from_imu"] = list(axes)
    return parse_config(data, "faithpilot calibrate imu-axes")


def rank_axis_maps(events, imu, config: FaithpilotConfig) -> list[tuple[float, tuple[str, str, str]]]:
    """(median derotated / raw speed, axes) for every proper axis map, best first."""
    from faithpilot.bench.flow_real import derotation_ratio, front_end

    camera = CameraModel.from_settings(config.camera)
    flow = front_end(events, config, camera)
    ranked = []
    for axes in proper_axis_maps():
        ratio, _ = derotation_ratio(flow, imu, _with_axes(config, axes), camera)
        ranked.append((ratio, axes))
    return sorted(ranked)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=["imu-axes"], help="what to calibrate")
    parser.add_argument("recording", type=Path, help="a rotation recording in any format faithpilot replay reads")
    parser.add_argument("--config", help="config file (default: config.toml's defaults)")
    parser.add_argument("--calib", help="camera intrinsics, a calib.txt or 'fx,fy,cx,cy' px (default: the "
                                        "recording's calib.txt, else the config's [camera])")
    parser.add_argument("--gyro-bias-dps", help="subtract this constant gyro bias first, 'x,y,z' deg/s (IMU axes)")


def run(args: argparse.Namespace) -> int:
    from faithpilot.bench.flow_real import calib_from_spec, without_gyro_bias
    from faithpilot.event_io import read_any
    from faithpilot.replay import dataset_config

    try:
        events, imu, extras = read_any(args.recording)
        if imu.shape[0] < 2:
            raise ValueError(f"{args.recording}: no IMU samples to calibrate")
        imu = without_gyro_bias(imu, args.gyro_bias_dps)
        calib, source = calib_from_spec(args.calib, extras.get("calib"))
        config, notes = dataset_config(load_config(args.config), calib, source, None)
    except (ValueError, OSError, ConfigError) as exc:
        print(f"faithpilot calibrate: {exc}", file=sys.stderr)
        return 2
    print(f"{args.recording}: {events.shape[0]} events, {imu.shape[0]} IMU samples; {notes[0]}")
    ranked = rank_axis_maps(events, imu, config)
    current = tuple(config.pipeline.derotation.camera_from_imu)
    print("median derotated / raw speed per axis map (0: the gyro cancels the flow; 1: it removes nothing)")
    for ratio, axes in ranked[:6]:
        mark = "  <- the config's" if axes == current else ""
        print(f"  {', '.join(axes):>12}  {ratio:.3f}{mark}")
    if current not in [axes for _, axes in ranked[:6]]:
        print(f"  the config's {', '.join(current)}: {dict((a, r) for r, a in ranked)[current]:.3f}")
    (best, axes), (second, _) = ranked[0], ranked[1]
    if second - best < 0.02:
        print(f"the best two differ by {second - best:.3f}: an axis carried too little rotation to tell; record a "
              "motion that turns about every axis")
    print("config line ([pipeline.derotation]):")
    print(f"camera_from_imu = [{', '.join(repr(a).replace(chr(39), chr(34)) for a in axes)}]")
    return 0
