"""`faithpilot replay FILE`: re-run the pipeline and the state machine on a recording, or the pipeline on a dataset.

Inputs it reads:
- a faithpilot recording (.npz, faithpilot.recording): every call the flight logic saw is fed again, in order, to a
  fresh FlightCore and PipelineState built from the recorded config; the replayed transitions and RC frames are
  compared with the recorded ones (they must be identical: both are deterministic and seeded);
- an ODA trial folder (dvs.csv, imu.csv, optionally optitrack.csv, ODA dataset layout): events are cut into
  pipeline.batch_ms batches with their IMU samples; with mocap, each batch's FOE is scored against the true course
  (faithpilot.sim.trajectory.foe_truth, undistorted pixels);
- an AEDAT4 file (.aedat4, read with the `aedat` package): events (and IMU when present) as the ODA folder.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from faithpilot.config import ConfigError, FaithpilotConfig, load_config
from faithpilot.recording import (
    BATCH_DTYPE,
    KIND,
    RC_DTYPE,
    Recording,
    batch_summary,
    frame_from_row,
    load_recording,
    rc_row,
    telemetry_from_row,
    transition_dicts,
)
from faithpilot.types import EVENT_DTYPE, IMU_DTYPE

G_MPS2 = 9.80665


# ----- recordings --------------------------------------------------------------------------------------------------
@dataclass
class ReplayResult:
    transitions: list[dict]
    rc_out: np.ndarray
    batches: np.ndarray


def replay_recording(recording: Recording, config: FaithpilotConfig | None = None) -> ReplayResult:
    """Feed every recorded call to a fresh FlightCore and pipeline; returns what they did."""
    from faithpilot.control.core import FlightCore
    from faithpilot.pipeline.batch import PipelineState, run_batch

    config = config or FaithpilotConfig.model_validate(recording.header["config"])
    core = FlightCore(config)
    pipeline = PipelineState.create(config)
    batches = np.array(recording["batches"], copy=True)
    tables = {"range": recording["range"], "telemetry": recording["telemetry"], "pilot": recording["pilot"]}
    rc_out = []
    decisions = []
    for kind, t_us, index in recording["calls"].tolist():
        if kind == KIND["dvs"]:
            core.observe_dvs(t_us)
        elif kind == KIND["imu"]:
            core.observe_imu(t_us)
        elif kind == KIND["range"]:
            d = float(tables["range"][index]["distance_m"])
            core.observe_range(t_us, None if math.isnan(d) else d)
        elif kind == KIND["telemetry"]:
            core.observe_telemetry(telemetry_from_row(tables["telemetry"][index]))
        elif kind == KIND["pilot"]:
            core.observe_pilot(t_us, frame_from_row(tables["pilot"][index]))
        elif kind == KIND["decision"]:
            # The pipeline's state depends on every earlier batch, so run them all in order.
            while len(decisions) <= index:
                result = run_batch(*recording.batch_inputs(len(decisions)), pipeline, config)
                for key, value in batch_summary(result).items():
                    batches[len(decisions)][key] = value
                decisions.append(result.decision)
            core.observe_decision(t_us, decisions[index])
        elif kind == KIND["tick"]:
            rc_out.append(rc_row(t_us, core.tick(t_us)))
        else:
            raise ValueError(f"recording call of unknown kind {kind} at t_us={t_us}")
    return ReplayResult(transition_dicts(core.history), np.array(rc_out, dtype=RC_DTYPE), batches)


def compare(recording: Recording, replayed: ReplayResult) -> list[str]:
    """Differences between a recording's outputs and a replay's; empty when the replay reproduced the flight."""
    problems = []
    recorded = recording.header["transitions"]
    if recorded != replayed.transitions:
        problems.append(f"transitions differ: recorded {len(recorded)}, replayed {len(replayed.transitions)}")
        for a, b in zip(recorded, replayed.transitions):
            if a != b:
                problems.append(f"  first difference: recorded {a} / replayed {b}")
                break
    rc = recording["rc_out"]
    if rc.shape != replayed.rc_out.shape or not np.array_equal(rc, replayed.rc_out):
        differing = np.flatnonzero(rc != replayed.rc_out) if rc.shape == replayed.rc_out.shape else []
        first = f", first at tick {differing[0]} (t_us={rc[differing[0]]['t_us']})" if len(differing) else ""
        problems.append(f"RC frames differ: {len(rc)} recorded, {len(replayed.rc_out)} replayed{first}")
    mine = recording["batches"][["collision", "roll_direction"]]
    theirs = replayed.batches[["collision", "roll_direction"]]
    if not np.array_equal(mine, theirs):
        problems.append(f"batch decisions differ in {int(np.sum(mine != theirs))} of {len(mine)} batches")
    return problems


# ----- datasets ----------------------------------------------------------------------------------------------------
def _decoder_failure(exc: BaseException) -> bool:
    """The `aedat` decoder reports a bad file as RuntimeError, or, for some corrupt headers, as a Rust panic
    (pyo3's PanicException, a BaseException so that `except Exception` misses it)."""
    return isinstance(exc, RuntimeError) or type(exc).__name__ == "PanicException"


def read_aedat4(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """An AEDAT4 file -> (EVENT_DTYPE, IMU_DTYPE), times in µs; IMU converted from g and deg/s, axes kept in the
    camera IMU's frame (as imu.csv of an ODA folder); ValueError naming the file when the decoder refuses it."""
    import aedat

    events, imus = [], []
    try:
        for packet in aedat.Decoder(Path(path)):
            if "events" in packet:
                e = packet["events"]  # fields t (u8 µs), x, y (u2), on (bool, titled "p")
                out = np.empty(len(e), dtype=EVENT_DTYPE)
                out["t_us"], out["x"], out["y"] = e["t"], e["x"], e["y"]
                out["p"] = np.where(e["on"], 1, -1)
                events.append(out)
            elif "imus" in packet:
                m = packet["imus"]  # float32 fields in g, deg/s and °C; widen before scaling
                out = np.empty(len(m), dtype=IMU_DTYPE)
                out["t_us"] = m["t"]
                for axis in "xyz":
                    out[f"a{axis}_mps2"] = m[f"accelerometer_{axis}"].astype(np.float64) * G_MPS2
                    out[f"g{axis}_radps"] = np.radians(m[f"gyroscope_{axis}"].astype(np.float64))
                out["temp_c"] = m["temperature"]
                imus.append(out)
    except BaseException as exc:
        if not _decoder_failure(exc):
            raise
        raise ValueError(f"{path}: not a readable AEDAT4 file ({exc})") from exc
    ev = np.concatenate(events) if events else np.zeros(0, EVENT_DTYPE)
    imu = np.concatenate(imus) if imus else np.zeros(0, IMU_DTYPE)
    return ev[np.argsort(ev["t_us"], kind="stable")], imu[np.argsort(imu["t_us"], kind="stable")]


@dataclass
class DatasetReplay:
    batches: np.ndarray  # BATCH_DTYPE, t_us = batch end
    true_foe_px: np.ndarray | None  # (n, 2) undistorted px, NaN where undefined
    course_error_deg: np.ndarray | None


def replay_dataset(events: np.ndarray, imu: np.ndarray, config: FaithpilotConfig, mocap=None) -> DatasetReplay:
    """Run the pipeline over fixed batch_ms slices of a recorded stream (as the flight process slices it)."""
    from faithpilot.pipeline.batch import PipelineState, run_batch

    if events.dtype != EVENT_DTYPE or imu.dtype != IMU_DTYPE:
        raise ValueError("replay_dataset needs EVENT_DTYPE events and IMU_DTYPE samples")
    if events.size == 0:
        raise ValueError("the dataset holds no events")
    batch_us = round(config.pipeline.batch_ms * 1000)
    t0 = int(events["t_us"][0])
    edges = np.arange(t0, int(events["t_us"][-1]) + batch_us, batch_us)
    ev_idx = np.searchsorted(events["t_us"], edges, side="right")
    imu_idx = np.searchsorted(imu["t_us"], edges, side="right")
    state = PipelineState.create(config)
    rows = np.zeros(len(edges) - 1, dtype=BATCH_DTYPE)
    for i in range(len(edges) - 1):
        result = run_batch(events[ev_idx[i]: ev_idx[i + 1]], imu[imu_idx[i]: imu_idx[i + 1]], state, config)
        rows[i]["t_us"] = edges[i + 1]
        rows[i]["events_start"], rows[i]["events_stop"] = ev_idx[i], ev_idx[i + 1]
        rows[i]["imu_start"], rows[i]["imu_stop"] = imu_idx[i], imu_idx[i + 1]
        for key, value in batch_summary(result).items():
            rows[i][key] = value
    if mocap is None:
        return DatasetReplay(rows, None, None)
    from faithpilot.camera import CameraModel
    from faithpilot.sim.trajectory import course_error_deg, foe_truth

    camera = CameraModel.from_settings(config.camera)
    t_s = np.clip((rows["t_us"] - mocap.t0_us) * 1e-6, 0.0, mocap.duration_s)
    tx, ty, _ = foe_truth(mocap.states(t_s), camera)
    error = course_error_deg(rows["foe_x_px"], rows["foe_y_px"], tx, ty, camera)
    return DatasetReplay(rows, np.column_stack([tx, ty]), error)


def load_oda_folder(folder: Path) -> tuple[np.ndarray, np.ndarray, object]:
    """An ODA trial folder -> (events from dvs.csv, imu from imu.csv, mocap trajectory or None)."""
    from faithpilot.sim.oda import read_dvs_csv, read_imu_csv

    dvs = folder / "dvs.csv"
    if not dvs.is_file():
        raise ValueError(f"{folder}: no dvs.csv (the ODA layout needs dvs.csv, imu.csv and optionally optitrack.csv)")
    events = read_dvs_csv(dvs)
    imu = read_imu_csv(folder / "imu.csv") if (folder / "imu.csv").is_file() else np.zeros(0, IMU_DTYPE)
    mocap = None
    if (folder / "optitrack.csv").is_file():
        from faithpilot.sim.trajectory import OdaTrajectory

        mocap = OdaTrajectory.from_csv(folder / "optitrack.csv")
    return events, imu, mocap


# ----- CLI ---------------------------------------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("path", help="recording (.npz), ODA trial folder (dvs.csv, imu.csv, optitrack.csv) or .aedat4")
    parser.add_argument("--config", help="config file for a dataset replay (recordings carry their own config)")
    parser.add_argument("--use-config", action="store_true", help="replay a recording with --config instead of its own")


def _print_dataset(result: DatasetReplay) -> None:
    b = result.batches
    print(f"batches: {len(b)}, flow vectors: {int(b['n_flow'].sum())}, collision batches: {int(b['collision'].sum())}")
    if result.course_error_deg is not None:
        err = result.course_error_deg[np.isfinite(result.course_error_deg)]
        if err.size:
            print(f"FOE course error vs mocap: {err.mean():.2f} ± {err.std():.2f} deg over {err.size} batches "
                  f"(median {np.median(err):.2f}); paper FAITH: 4.84 ± 2.53 deg")
        else:
            print("FOE course error vs mocap: no batch with both an estimate and a forward course")


def run(args) -> int:
    from faithpilot.logs import configure_logging

    configure_logging("console", "warning")
    path = Path(args.path)
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        if path.is_dir():
            events, imu, mocap = load_oda_folder(path)
            _print_dataset(replay_dataset(events, imu, config, mocap))
            return 0
        if path.suffix == ".aedat4":
            events, imu = read_aedat4(path)
            _print_dataset(replay_dataset(events, imu, config))
            return 0
        recording = load_recording(path)
    except (ValueError, OSError) as exc:
        print(f"faithpilot replay: {exc}", file=sys.stderr)
        return 2
    result = replay_recording(recording, config if args.use_config else None)
    for tr in result.transitions:
        print(f"{tr['t_us'] * 1e-6:8.3f} s  {tr['source']:>8} -> {tr['target']:<8} {tr['cause']}")
    if args.use_config:
        print("replayed with --config: differences from the recording are expected")
        return 0
    problems = compare(recording, result)
    if problems:
        print("replay DIFFERS from the recording:", *problems, sep="\n")
        return 1
    print(f"replay identical: {len(result.transitions)} transitions, {len(result.rc_out)} RC commands, "
          f"{len(result.batches)} batches")
    return 0
