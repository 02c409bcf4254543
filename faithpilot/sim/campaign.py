"""Campaigns: many randomised closed-loop flights, scored like the paper's real flights.

Each trial is `random_scenario(settings, seed, index)` (a shipped scene) or `family_scenario(settings, family, seed,
index)` (a scene drawn for the trial, faithpilot.sim.family) flown in virtual time. Success rate: collision courses
that ended "avoided" (an avoidance started and the vehicle never touched any pole). False-alarm rate: near passes on
which an avoidance started. The paper avoided the pole on 20 of 25 real flights (80 %); our goals are >= 95 % success
and <= 5 % false alarms. Trials are independent and seeded, so `--jobs` changes only the wall time, not the numbers.

The held-out protocol (issue 14): the decision is tuned on the family campaigns of TUNING_SEEDS and reported on those
of HELD_OUT_SEEDS, on which nothing is tuned, at the decision latency of sim.scenario.pipeline_latency_ms (the
measured p99 of `faithpilot bench latency`). Its goal: >= 97 % of collision courses avoided, <= 3 % of near passes
misread, broken down by pole width, contrast polarity and speed so that a weak corner shows.
"""

from __future__ import annotations

import csv
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from faithpilot.sim.flight_virtual import fly_virtual
from faithpilot.sim.settings import SimConfig

PAPER_SUCCESS = (20, 25)
GOAL_SUCCESS = 0.95
GOAL_FALSE_ALARM = 0.05
#: The held-out protocol: the seeds the decision may be tuned on, and the seeds it is reported on.
TUNING_SEEDS = (1, 2)
HELD_OUT_SEEDS = (100, 101)
HELD_OUT_GOAL_SUCCESS = 0.97
HELD_OUT_GOAL_MISREAD = 0.03
#: The report's breakdowns: (title, TrialOutcome field, bin edges or None for the field's values).
BREAKDOWNS = (
    ("pole width, m", "pole_diameter_m", (0.2, 0.4, 0.6, 0.8, 1.0)),
    ("contrast polarity", "polarity", None),
    ("speed, m/s", "speed_mps", (0.5, 1.0, 1.5, 2.0, 2.5)),
    ("second pole", "second_obstacle", None),
    # below 0 through the pole, up to the vehicle's half-width (0.25 m) grazing it, a near pass from about 0.55 m
    ("course beside the pole's edge, m", "edge_offset_m", (-0.5, 0.0, 0.25, 0.75, 1.25, 1.75)),
)


@dataclass(frozen=True)
class TrialOutcome:
    index: int
    kind: str
    low_texture: bool
    verdict: str
    avoid_started: bool
    min_distance_m: float
    lateral_offset_m: float
    speed_mps: float
    heading_deg: float
    flight_s: float
    wall_s: float
    end_reason: str
    #: Distance left to the pole along the course when the first avoidance started, m (NaN without one): an
    #: avoidance long before the pole came within the TTC threshold was not caused by the pole.
    first_avoid_distance_m: float
    first_avoid_cause: str
    #: True time for the vehicle to reach the arena's walls along its velocity when the first avoidance started, s
    #: (NaN without one): under the TTC threshold, a wall was truly that close ahead.
    first_avoid_wall_s: float = math.nan
    #: The campaign's seed, the scene family ("" for a named scene), the first pole's diameter, m, the contrast
    #: polarity ("" for a named scene) and where a second pole stands ("none", "behind", "beside").
    seed: int = 0
    family: str = ""
    pole_diameter_m: float = math.nan
    polarity: str = ""
    second_obstacle: str = "none"

    @property
    def edge_offset_m(self) -> float:
        """How far beside the first pole's surface the straight course runs, m (negative: through the pole)."""
        return abs(self.lateral_offset_m) - 0.5 * self.pole_diameter_m


def trial_scenario(config: SimConfig, seed: int, index: int, low_texture: bool, family: str = ""):
    """The scenario of trial `index` of a campaign seeded `seed`: drawn from `family`, or on a shipped scene."""
    from faithpilot.sim.family import family_scenario
    from faithpilot.sim.scenario import random_scenario

    if family:
        return family_scenario(config.sim.scenario, family, seed, index)
    return random_scenario(config.sim.scenario, seed, index, low_texture)


def run_trial(config: SimConfig, seed: int, index: int, low_texture: bool, family: str = "") -> TrialOutcome:
    scenario = trial_scenario(config, seed, index, low_texture, family)
    result = fly_virtual(scenario, config)
    avoid = [tr for tr in result.transitions if tr["target"] == "AVOID"]
    pole = scenario.poles[0]
    if avoid:
        i = min(int(np.searchsorted(result.states["t_us"], avoid[0]["t_us"])), result.states.size - 1)
        st = result.states[i]
        avoid_distance_m = scenario.along_course_m(pole.x_m, pole.y_m) - scenario.along_course_m(st["x_m"], st["y_m"])
        speed_mps = math.hypot(st["vx_mps"], st["vy_mps"])
        wall_m = scenario.build_scene().wall_distance_m((st["x_m"], st["y_m"], st["z_m"]), (st["vx_mps"], st["vy_mps"]))
        avoid_wall_s = wall_m / speed_mps if speed_mps > 0.0 else math.inf
    else:
        avoid_distance_m = avoid_wall_s = math.nan
    return TrialOutcome(
        index=index,
        kind=scenario.kind,
        low_texture=scenario.low_texture,
        verdict=result.verdict,
        avoid_started=result.avoid_started,
        min_distance_m=result.min_distance_m,
        lateral_offset_m=scenario.lateral_offset_m(pole),
        speed_mps=scenario.cruise_speed_mps,
        heading_deg=math.degrees(scenario.heading_rad),
        flight_s=result.flight_s,
        wall_s=result.wall_s,
        end_reason=result.end_reason,
        first_avoid_distance_m=avoid_distance_m,
        first_avoid_cause=avoid[0]["cause"] if avoid else "",
        first_avoid_wall_s=avoid_wall_s,
        seed=seed,
        family=scenario.family,
        pole_diameter_m=pole.diameter_m,
        polarity=scenario.polarity,
        second_obstacle=scenario.second_obstacle,
    )


def _run_trial_packed(packed: tuple) -> TrialOutcome:
    from faithpilot.logs import configure_logging

    config_dict, seed, index, low_texture, family = packed
    # Workers start fresh (spawn): without this every transition (and each flight's start-up freshness warning,
    # before the first batch arrives) would scroll past the bar; the CSV holds each trial's outcome.
    configure_logging("console", "error")
    return run_trial(SimConfig.model_validate(config_dict), seed, index, low_texture, family)


def _planned_flight_s(config: SimConfig, seed: int, index: int, low_texture: bool, family: str) -> float:
    """How long trial `index` flies if nothing turns it: its course's length over its cruise speed, s."""
    scenario = trial_scenario(config, seed, index, low_texture, family)
    return min(scenario.end_along_m / scenario.cruise_speed_mps, scenario.max_duration_s)


def run_campaign(
    config: SimConfig, trials: int, jobs: int = 1, seeds: tuple[int, ...] = (1,), low_texture: bool = False,
    progress: bool = True, family: str = "",
) -> list[TrialOutcome]:
    """`trials` trials on each of `seeds`, in (seed, index) order: on the shipped scene (the low-texture one with
    low_texture), or on scenes of `family` drawn per trial. With several jobs one pool flies every seed's trials,
    the longest planned flights first, so that no worker starts twice and the last flights to finish are short
    ones."""
    if trials < 1:
        raise ValueError(f"trials = {trials}: need at least one")
    if jobs < 1:
        raise ValueError(f"jobs = {jobs}: need at least one worker")
    if not seeds:
        raise ValueError("seeds: need at least one")
    from tqdm import tqdm

    config_dict = config.model_dump(mode="json")
    work = [(config_dict, seed, i, low_texture, family) for seed in seeds for i in range(trials)]
    desc = f"{family} family trials" if family else "low-texture trials" if low_texture else "trials"
    bar = tqdm(total=len(work), desc=desc, disable=not progress, unit="flight")
    outcomes: list[TrialOutcome | None] = [None] * len(work)
    try:
        if jobs == 1:
            for k, item in enumerate(work):
                outcomes[k] = _run_trial_packed(item)
                bar.update()
        else:
            longest_first = sorted(range(len(work)), key=lambda k: -_planned_flight_s(config, *work[k][1:]))
            # spawn: the parent holds tqdm's monitor thread, and forking a threaded process is unsafe.
            with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = {pool.submit(_run_trial_packed, work[k]): k for k in longest_first}
                for future in as_completed(futures):
                    outcomes[futures[future]] = future.result()
                    bar.update()
    finally:
        bar.close()
    return outcomes


@dataclass(frozen=True)
class CampaignRates:
    collision_courses: int
    avoided: int
    collided: int
    near_passes: int
    false_alarms: int
    #: False alarms whose avoidance started only once the vehicle had passed the pole (along the course): something
    #: else ahead (the arena's far wall) triggered them; still counted in false_alarms.
    false_alarms_past_pole: int
    #: False alarms that started with a wall truly within the TTC threshold ahead (first_avoid_wall_s): an obstacle
    #: was inside the threshold, so the avoidance was due; not near passes misread as obstacles.
    false_alarms_wall_ahead: int

    @property
    def success_rate(self) -> float:
        return self.avoided / self.collision_courses if self.collision_courses else float("nan")

    @property
    def false_alarm_rate(self) -> float:
        return self.false_alarms / self.near_passes if self.near_passes else float("nan")

    @property
    def misread_rate(self) -> float:
        """Near passes with an avoidance and no wall inside the threshold ahead: the pole's pass misread."""
        misread = self.false_alarms - self.false_alarms_wall_ahead
        return misread / self.near_passes if self.near_passes else float("nan")


def rates(outcomes: list[TrialOutcome], ttc_threshold_s: float) -> CampaignRates:
    """Counts of a campaign; ttc_threshold_s is pipeline.decision's (a wall truly closer in time was due an
    avoidance)."""
    courses = [o for o in outcomes if o.kind == "collision"]
    passes = [o for o in outcomes if o.kind == "near_pass"]
    return CampaignRates(
        collision_courses=len(courses),
        avoided=sum(o.verdict == "avoided" for o in courses),
        collided=sum(o.verdict == "collided" for o in outcomes),
        near_passes=len(passes),
        false_alarms=sum(o.avoid_started for o in passes),
        false_alarms_past_pole=sum(o.avoid_started and o.first_avoid_distance_m < 0.0 for o in passes),
        false_alarms_wall_ahead=sum(o.avoid_started and o.first_avoid_wall_s <= ttc_threshold_s for o in passes),
    )


def report_lines(outcomes: list[TrialOutcome], label: str, ttc_threshold_s: float) -> list[str]:
    r = rates(outcomes, ttc_threshold_s)
    paper = PAPER_SUCCESS[0] / PAPER_SUCCESS[1]
    wall = sum(o.wall_s for o in outcomes)
    flight = sum(o.flight_s for o in outcomes)
    return [
        f"{label}: {len(outcomes)} trials ({r.collision_courses} collision courses, {r.near_passes} near passes)",
        f"  success (collision courses avoided): {_share(r.avoided, r.collision_courses, 'no collision courses')}"
        f"   [paper: {PAPER_SUCCESS[0]}/{PAPER_SUCCESS[1]} = {100 * paper:.0f} %; goal >= {100 * GOAL_SUCCESS:.0f} %]",
        f"  near passes with an avoidance: {_share(r.false_alarms, r.near_passes, 'no near passes')}"
        + (f"; {r.false_alarms_past_pole} of them started after the pole was passed, {r.false_alarms_wall_ahead} "
           f"with the arena's wall truly under {ttc_threshold_s:g} s ahead" if r.near_passes else ""),
        f"  false alarms (near passes misread, no wall that close): "
        f"{_share(r.false_alarms - r.false_alarms_wall_ahead, r.near_passes, 'no near passes')}"
        f"   [goal <= {100 * GOAL_FALSE_ALARM:.0f} %]",
        f"  collisions (any trial): {r.collided}",
        f"  first avoidance, distance left to the pole: median {_median(o.first_avoid_distance_m for o in outcomes if o.kind == 'collision')} m "
        f"on collision courses, {_median(o.first_avoid_distance_m for o in outcomes if o.kind == 'near_pass')} m on near passes",
        f"  simulated {flight:.1f} s of flight in {wall:.1f} s of worker time",
    ]


def breakdown_lines(outcomes: list[TrialOutcome], ttc_threshold_s: float) -> list[str]:
    """Collision courses avoided and near passes misread per bin of each of BREAKDOWNS (fields a trial does not have,
    such as the polarity of a named scene, are left out)."""
    lines = []
    for title, name, edges in BREAKDOWNS:
        values = [getattr(o, name) for o in outcomes]
        if edges is None:
            bins = [(str(v), [o for o, w in zip(outcomes, values) if w == v]) for v in sorted(set(values)) if v != ""]
        else:
            last = len(edges) - 2
            bins = [(f"{lo:g}-{hi:g}", [o for o, v in zip(outcomes, values)
                                         if lo <= v < hi or (i == last and v == hi)])
                    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))]
        parts = []
        for key, subset in bins:
            if subset:
                r = rates(subset, ttc_threshold_s)
                parts.append(f"{key}: {r.avoided}/{r.collision_courses} avoided, "
                             f"{r.false_alarms - r.false_alarms_wall_ahead}/{r.near_passes} misread")
        if parts:
            lines.append(f"  by {title}: " + "; ".join(parts))
    return lines


def held_out_lines(outcomes: list[TrialOutcome], ttc_threshold_s: float) -> list[str]:
    """The held-out protocol's verdict against its goal."""
    r = rates(outcomes, ttc_threshold_s)
    misread = r.false_alarms - r.false_alarms_wall_ahead
    return [f"  held-out goal: >= {100 * HELD_OUT_GOAL_SUCCESS:.0f} % avoided (here "
            f"{_share(r.avoided, r.collision_courses, 'no collision courses')}), <= {100 * HELD_OUT_GOAL_MISREAD:.0f} % "
            f"of near passes misread (here {_share(misread, r.near_passes, 'no near passes')})"]


def _share(count: int, total: int, none: str) -> str:
    """"2/4 = 50.0 %", or `none` when there is nothing to divide by (never "0/0 = nan %")."""
    return f"{count}/{total} = {100 * count / total:.1f} %" if total else none


def _median(values) -> str:
    finite = [v for v in values if math.isfinite(v)]
    return f"{float(np.median(finite)):.2f}" if finite else "-"


def write_csv(outcomes: list[TrialOutcome], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(TrialOutcome.__dataclass_fields__))
        writer.writeheader()
        for o in outcomes:
            writer.writerow(asdict(o))
    return path


def run_campaign_cli(
    config: SimConfig, trials: int, jobs: int, seed: int, low_texture: bool, out: Path, family: str = "",
    protocol: str = "",
) -> int:
    """A campaign of `trials` per seed: on `seed`, or on the protocol's seeds ("tune": TUNING_SEEDS, "held-out":
    HELD_OUT_SEEDS), reported over all of them with the breakdowns."""
    seeds = {"": (seed,), "tune": TUNING_SEEDS, "held-out": HELD_OUT_SEEDS}[protocol]
    outcomes = run_campaign(config, trials, jobs, seeds, low_texture, family=family)
    threshold_s = config.pipeline.decision.ttc_threshold_s
    label = f"{family} family" if family else "low-texture pole" if low_texture else "textured pole"
    seed_text = f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"
    latency_ms = config.sim.scenario.pipeline_latency_ms
    for line in report_lines(outcomes, f"{label}, {seed_text}, decision latency {latency_ms:g} ms", threshold_s):
        print(line)
    for line in breakdown_lines(outcomes, threshold_s) + (held_out_lines(outcomes, threshold_s)
                                                          if protocol == "held-out" else []):
        print(line)
    scene = f"{family.replace('-', '_')}_family_" if family else "low_texture_" if low_texture else ""
    name = f"campaign_{scene}seed{'_'.join(map(str, seeds))}_n{trials}.csv"
    print(f"per-trial results: {write_csv(outcomes, out / name)}")
    return 0
