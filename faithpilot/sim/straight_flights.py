"""The decision on straight flights: each family trial's camera batches recorded once on its straight course, then
the pipeline re-run over the recordings with any flight config or with decision rules left out (issue 14's ablation).

    python -m faithpilot.sim.straight_flights record --family textured --seeds 100 101 --trials 20 --out DIR
    python -m faithpilot.sim.straight_flights score DIR [--config FILE] [--without RULE ...]

Rendering is most of a closed-loop trial's cost, and the vision pipeline does not see the decision: until the first
avoidance, a closed-loop flight is this straight flight. A recording is flown with a negligible avoidance roll, so
every variant meets the same events. What a closed loop adds after the first call is modelled, not flown:

- a collision course counts as avoided when the first collision call with a side (roll != 0) comes at least
  `lag_s + sqrt(2 shift / (g tan(control.avoid_roll_deg)))` before the straight path's contact, `shift` being the
  sideways way out: the pole's radius plus half the vehicle, minus the lateral offset for a roll away from the pole
  or plus it for a roll towards it; lag_s (default 0.3 s) covers the decision latency and the roll-in;
- a near pass is misread by any call before the vehicle passes the first pole.
It does not model a second avoidance (a later pole after a first call) or a wall ahead: closed-loop campaigns
(faithpilot sim --family) stay the measure, this is the fast way to compare variants on the same flights.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from faithpilot.sim.trajectory import GRAVITY_MPS2

#: What a closed loop needs between the call and the roll acting, s (decision latency, roll-in).
DEFAULT_LAG_S = 0.3


@dataclass(frozen=True)
class Course:
    """What the verdict needs of a recorded trial."""

    kind: str
    #: The straight path ends in contact with a pole.
    contact: bool
    #: Of the pole the straight path meets (else of the first pole): signed offset from the course (+ = left) and
    #: radius, m.
    lateral_offset_m: float
    pole_radius_m: float
    vehicle_width_m: float

    @property
    def away_roll(self) -> int:
        """The roll direction away from the pole (+1 = right; + offset = the pole left of the course)."""
        return 1 if self.lateral_offset_m > 0.0 else -1


def needed_lead_s(course: Course, roll_direction: int, avoid_roll_deg: float, lag_s: float) -> float:
    """How long before contact a call rolling `roll_direction` (+1 right) must come to clear the pole, s."""
    away = roll_direction == course.away_roll
    reach_m = course.pole_radius_m + 0.5 * course.vehicle_width_m
    shift_m = reach_m - abs(course.lateral_offset_m) if away else reach_m + abs(course.lateral_offset_m)
    return lag_s + math.sqrt(2.0 * max(shift_m, 0.0) / (GRAVITY_MPS2 * math.tan(math.radians(avoid_roll_deg))))


def verdict(course: Course, call: tuple[float, int] | None, avoid_roll_deg: float, lag_s: float) -> str:
    """"avoided" / "late" / "wrong side" / "missed" for a collision course, "clear" / "misread" for a near pass.
    call: (seconds before the straight path's end, roll direction) of the first call with a side, or None."""
    if course.kind != "collision":
        return "clear" if call is None else "misread"
    if call is None:
        return "missed"
    if not course.contact:
        return "avoided"
    lead_s, roll = call
    if lead_s >= needed_lead_s(course, roll, avoid_roll_deg, lag_s):
        return "avoided"
    return "late" if roll == course.away_roll else "wrong side"


# ----- recording ---------------------------------------------------------------------------------------------------

def _path(out: Path, family: str, seed: int, index: int) -> Path:
    return out / f"{family}_{seed}_{index:03d}.npz"


def _record(packed: tuple) -> str:
    family, seed, index, out, sim_config = packed
    from faithpilot.logs import configure_logging
    from faithpilot.sim.family import family_scenario
    from faithpilot.sim.flight_virtual import fly_virtual
    from faithpilot.sim.settings import load_sim_config

    configure_logging("console", "error")
    config = load_sim_config(None, sim_config)
    # The straight course: an avoidance's roll must be > 0, so a negligible one.
    config = config.model_copy(update={"control": config.control.model_copy(update={"avoid_roll_deg": 1e-4})})
    scenario = family_scenario(config.sim.scenario, family, seed, index)
    result = fly_virtual(scenario, config, keep_inputs=True)
    recorder = result.recorder
    meta = dict(family=family, seed=seed, index=index, sim_config=sim_config, end_reason=result.end_reason,
                batch_ms=config.pipeline.batch_ms, gyro_window_us=config.pipeline.derotation.gyro_window_us)
    path = _path(Path(out), family, seed, index)
    np.savez_compressed(path, events=np.concatenate(recorder.events), imu=np.concatenate(recorder.imu),
                        events_stop=result.batches["events_stop"], imu_stop=result.batches["imu_stop"],
                        states=result.states, meta=json.dumps(meta))
    return str(path)


def record(family: str, seeds: list[int], trials: int, out: Path, sim_config: str | None, jobs: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    todo = [(family, seed, i, str(out), sim_config) for seed in seeds for i in range(trials)
            if not _path(out, family, seed, i).exists()]
    with get_context("spawn").Pool(jobs) as pool:
        for path in pool.imap_unordered(_record, todo):
            print(f"recorded {path}", flush=True)


# ----- scoring -----------------------------------------------------------------------------------------------------

def _course(meta: dict, states: np.ndarray):
    """The trial's Course and the time its vehicle passes the first pole, µs."""
    from faithpilot.sim.family import family_scenario
    from faithpilot.sim.settings import load_sim_config
    from faithpilot.sim.verdict import pole_clearance_m

    scenario = family_scenario(load_sim_config(None, meta["sim_config"]).sim.scenario, meta["family"], meta["seed"],
                               meta["index"])
    contact = meta["end_reason"] == "contact with the pole"
    pole = scenario.poles[0]
    if contact:
        pole = min(scenario.poles, key=lambda p: float(pole_clearance_m(states[-1:], [p])[0]))
    first = scenario.poles[0]
    along = np.array([scenario.along_course_m(x, y) for x, y in zip(states["x_m"], states["y_m"])])
    i_pass = min(int(np.searchsorted(along, scenario.along_course_m(first.x_m, first.y_m))), states.size - 1)
    course = Course(scenario.kind, contact, scenario.lateral_offset_m(pole), pole.radius_m, scenario.vehicle_width_m)
    return course, int(states["t_us"][i_pass]), scenario


def _score(packed: tuple) -> dict:
    path, config_path, without, lag_s = packed
    from faithpilot.config import load_config
    from faithpilot.logs import configure_logging
    from faithpilot.pipeline import decision
    from faithpilot.pipeline.batch import PipelineState, run_batch

    configure_logging("console", "error")
    for table in ("CLUSTER_RULES", "PAIR_RULES"):
        setattr(decision, table, tuple(r for r in getattr(decision, table) if r.__name__ not in without))
    config = load_config(config_path)
    data = np.load(path)
    meta, states = json.loads(str(data["meta"])), data["states"]
    recorded = (meta["batch_ms"], meta["gyro_window_us"])
    if recorded != (config.pipeline.batch_ms, config.pipeline.derotation.gyro_window_us):
        raise SystemExit(f"{path}: recorded with batches of {recorded[0]} ms and a {recorded[1]} µs gyro window; "
                         "a config that batches otherwise needs its own recording")
    course, pass_us, scenario = _course(meta, states)
    end_us = int(states["t_us"][-1])
    state = PipelineState.create(config.pipeline, config.camera)
    call, reason = None, ""
    events_start = imu_start = 0
    for events_stop, imu_stop in zip(data["events_stop"], data["imu_stop"]):
        events = data["events"][events_start:events_stop]
        result = run_batch(events, data["imu"][imu_start:imu_stop], state, config.pipeline)
        events_start, imu_start = events_stop, imu_stop
        if not events.size:
            continue
        t_us = int(events["t_us"][-1])
        if course.kind != "collision" and t_us > pass_us:
            break
        if result.decision.collision and result.decision.roll_direction != 0:
            call = ((end_us - t_us) * 1e-6, result.decision.roll_direction)
            reason = result.decision.reason
            break
    return dict(meta=meta, verdict=verdict(course, call, config.control.avoid_roll_deg, lag_s), kind=course.kind,
                lead_s=None if call is None else call[0], diameter_m=scenario.poles[0].diameter_m,
                speed_mps=scenario.cruise_speed_mps, polarity=scenario.polarity,
                second=scenario.second_obstacle, reason=reason)


def score(paths: list[Path], config_path: str | None, without: list[str], lag_s: float, jobs: int) -> list[dict]:
    from faithpilot.pipeline import decision

    known = {r.__name__ for r in decision.CLUSTER_RULES + decision.PAIR_RULES}
    unknown = sorted(set(without) - known)
    if unknown:
        raise SystemExit(f"--without: no rule named {', '.join(unknown)}; the rules: {', '.join(sorted(known))}")
    with get_context("spawn").Pool(jobs) as pool:
        return pool.map(_score, [(str(p), config_path, tuple(without), lag_s) for p in paths])


def summary_line(results: list[dict]) -> str:
    collision = [r for r in results if r["kind"] == "collision"]
    near = [r for r in results if r["kind"] != "collision"]
    avoided = sum(r["verdict"] == "avoided" for r in collision)
    misread = sum(r["verdict"] == "misread" for r in near)
    kinds = {v: sum(r["verdict"] == v for r in collision) for v in ("missed", "late", "wrong side")}
    return (f"collision courses avoided {avoided}/{len(collision)} ({', '.join(f'{k} {n}' for k, n in kinds.items())}), "
            f"near passes misread {misread}/{len(near)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m faithpilot.sim.straight_flights", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="fly and record straight family trials")
    rec.add_argument("--family", choices=("textured", "low-texture"), required=True)
    rec.add_argument("--seeds", type=int, nargs="+", required=True)
    rec.add_argument("--trials", type=int, required=True, help="trials per seed")
    rec.add_argument("--out", type=Path, required=True)
    rec.add_argument("--sim-config", default=None, help="the simulator's settings (default: built-in)")
    rec.add_argument("--jobs", type=int, default=2)
    sco = sub.add_parser("score", help="re-run the pipeline over recordings and score the first calls")
    sco.add_argument("recordings", type=Path, nargs="+", help="recording files or folders of them")
    sco.add_argument("--config", default=None, help="flight config (default: built-in)")
    sco.add_argument("--without", nargs="*", default=[], metavar="RULE", help="decision rules to leave out")
    sco.add_argument("--lag-s", type=float, default=DEFAULT_LAG_S)
    sco.add_argument("--jobs", type=int, default=2)
    sco.add_argument("--trials", action="store_true", help="print each trial's verdict")
    args = parser.parse_args(argv)
    if args.command == "record":
        record(args.family, args.seeds, args.trials, args.out, args.sim_config, args.jobs)
        return 0
    paths = sorted(p for r in args.recordings for p in (r.glob("*.npz") if r.is_dir() else [r]))
    results = score(paths, args.config, args.without, args.lag_s, args.jobs)
    if args.trials:
        for r in results:
            m = r["meta"]
            lead = "" if r["lead_s"] is None else f" call {r['lead_s']:.2f} s before the end"
            print(f"  {m['family']} seed {m['seed']} trial {m['index']:3d} {r['kind']:9s} {r['verdict']:10s} "
                  f"pole {r['diameter_m']:.2f} m, {r['speed_mps']:.1f} m/s, {r['polarity']}, second {r['second']}{lead}")
            if r["verdict"] == "misread":
                print(f"      {r['reason']}")
    label = (args.config or "built-in config") + (f" without {', '.join(args.without)}" if args.without else "")
    print(f"{label}: {summary_line(results)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
