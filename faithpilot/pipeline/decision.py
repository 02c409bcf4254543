"""The avoidance decision: is the vehicle heading into the most urgent obstacle, and which way to roll.

Collision: the FOE lies inside the priority obstacle's box widened by box_margin·width (x) and box_margin·height (y)
on each side, each at most margin_cap_px (box_margin_max_px, or the vehicle's half-width at the obstacle's depth when
that is more: the margin stands for that half-width beside a pole, and half the width of a wall seen obliquely held
the FOE of near passes), and that box's mean TTC is under ttc_threshold_s, for consecutive_batches batches in a row.
Any batch that fails the test resets the count (the reference keeps it on a high-TTC batch, faith_reference.md §4.5;
"consecutive" here means consecutive). What "the FOE lies inside" means is hit_test:
- "region" (default): a bounded, confident FOE (not low confidence) by its point; any other by its region: the whole
  of FAITH's feasible FOE region (FoeResult.region_px: where the FOE can be, given the vectors that agree with the
  estimate) must lie inside the widened box. A region left open towards the top by mostly vertical edges still hits
  a pole's tall box, but not the floor's; a region wider than the box is no evidence. A method without a region is
  judged as "confident". (The region alone, for bounded FOEs too, decided 0.5 s later on the analytic approach of
  tests/test_app_e2e.py: a bounded region poking a pixel out of the box restarted the count.)
- "confident": the point estimate, counted only when it is bounded and not low confidence.
- "point": the point estimate, whatever its confidence (the reference).
On recorded straight flights of campaign trials (faithpilot.sim), counting every point made nearly every near pass a
false alarm: FAITH comes back unbounded on about two thirds of a textured-pole flight's batches, and the fallback's
answer jumps by 50-100 px between batches.

Any other priority obstacle with its own expansion fitted (pipeline.obstacles.fit_priority_expansion: the FOE x and
TTC of its vertical edges' flow magnitudes) hits only when that FOE also lies in its widened x range and that TTC is
under the threshold too: FAITH's FOE pulled towards textured wall patches beside the course shortens their per-vector
TTCs, and their own fit does not lean on FAITH.

A silhouette pair (pipeline.obstacles.join_silhouettes: the two edges of a plain pole, with their own FOE x and TTC
from the flow magnitudes) as the priority obstacle is judged by its own FOE instead: inside its widened x range,
inside FAITH's feasible x range (within silhouette_region_tolerance_px), TTC under the threshold, in
consecutive_batches of the last silhouette_window_batches batches; the roll is then by the pair's FOE side. Batches
where FAITH bounded the FOE with confidence are no pair hits: FAITH has then located the course itself (on a textured
arena, stripes of the curtains pair up like silhouettes: 3 of 40 near passes of a campaign had a false alarm so).

Roll (roll_rule "foe_side", the default): away from the priority obstacle, towards the side of its box centre on
which the FOE lies (the course passes the obstacle on that side, so the shortest way out; +1 = larger image x =
right); roll_rule "ttc" (the reference's): towards the obstacle with the highest mean TTC, by the sign of the
difference of the box centres' x. On recorded collision courses "foe_side" chose the right side in 172 of 174 hit
batches, "ttc" in 120. Either is chosen at every hit and decided by a vote over the hits of the last
roll_vote_window_batches batches (a tie goes to the newest choice); the state machine commits to the side when it
enters AVOID. The reference latched the first choice, which freezes a choice made before the far side's flow had
built up (a surface with a long TTC needs several hundred ms of motion to show flow); a choice afresh every batch
follows single-batch noise instead.
A "foe_side" vote weighs each hit by the FOE's offset from the box centre in half-widths of the box (foe_side_weight):
on a straight approach to a fixed obstacle that ratio does not change with depth, so the hits of the window, misses
between them included, measure one quantity. When their mean is under roll_min_offset, the farther side ("ttc",
voted over the same hits) decides if most of them agree on it: a course through the obstacle's centre is as short
either way, and there FAITH's x error (several px; on ties between iterations its answer is the image centre) would
make the side a coin toss. On the analytic approach of tests/test_app_e2e.py (the FOE 4-7 px right of a pole's
centre) the first decision rolled right in 34 of 40 batch phases with a count of signs over the run of hits, 38 with
the weighted vote, 39 with the farther side's tie-break, and in 160 of 160 (150 with the run alone) with the window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from faithpilot.pipeline.settings import DecisionSettings

if TYPE_CHECKING:
    from faithpilot.pipeline.foe import FoeResult


@dataclass
class DecisionState:
    #: Batches in a row that passed the collision test.
    consecutive: int = 0
    #: The hits of the last roll_vote_window_batches batches, (batch number, roll vote, farther-side vote): the roll
    #: vote is, for roll_rule "foe_side", the FOE's offset from the box centre (foe_side_weight), for "ttc" the choice
    #: (+1 / -1 / 0); the farther-side vote is choose_roll's choice, for "foe_side"'s tie-break. A batch whose priority
    #: obstacle is a silhouette pair clears them, as it resets the count (the pair is judged by its own FOE).
    hit_votes: list[tuple[int, float, int]] = field(default_factory=list)
    #: Batches decided so far.
    batches: int = 0
    #: Batch numbers of the recent silhouette-pair hits (within silhouette_window_batches).
    pair_hits: list[int] = field(default_factory=list)

    @property
    def roll_votes(self) -> float:
        return sum(vote for _, vote, _ in self.hit_votes)

    @property
    def free_side_votes(self) -> int:
        return sum(free for _, _, free in self.hit_votes)


@dataclass(frozen=True)
class Decision:
    collision: bool
    roll_direction: int
    reason: str
    #: The priority obstacle (an OBSTACLE_DTYPE record), when there is one.
    priority: np.void | None = None


def _box_text(ob: np.void) -> str:
    return f"x {ob['x_min_px']:.0f}..{ob['x_max_px']:.0f} px, y {ob['y_min_px']:.0f}..{ob['y_max_px']:.0f} px"


def _centre_x_px(ob: np.void) -> float:
    return 0.5 * (float(ob["x_min_px"]) + float(ob["x_max_px"]))


def _widened(lo_px: float, hi_px: float, box_margin: float, max_pad_px: float = math.inf) -> tuple[float, float]:
    """[lo, hi] widened by box_margin times its length, at most max_pad_px, on each side."""
    pad_px = min(box_margin * (float(hi_px) - float(lo_px)), max_pad_px)
    return float(lo_px) - pad_px, float(hi_px) + pad_px


def _within_widened(value_px: float, lo_px: float, hi_px: float, box_margin: float, max_pad_px: float = math.inf) -> bool:
    """Whether value lies in [lo, hi] widened by box_margin times its length, at most max_pad_px, on each side."""
    lo, hi = _widened(lo_px, hi_px, box_margin, max_pad_px)
    return lo <= value_px <= hi


def _widened_text(ob: np.void, box_margin: float, max_pad_px: float) -> str:
    """The widened box the FOE is tested against, as the reasons name it."""
    x0, x1 = _widened(ob["x_min_px"], ob["x_max_px"], box_margin, max_pad_px)
    y0, y1 = _widened(ob["y_min_px"], ob["y_max_px"], box_margin, max_pad_px)
    return f"the widened box x {x0:.0f}..{x1:.0f} px, y {y0:.0f}..{y1:.0f} px"


def foe_in_box(foe_x_px: float, foe_y_px: float, ob: np.void, box_margin: float, max_pad_px: float = math.inf) -> bool:
    """Whether the FOE lies in the obstacle's box widened by box_margin times its width / height (at most
    max_pad_px) on each side."""
    return (_within_widened(foe_x_px, ob["x_min_px"], ob["x_max_px"], box_margin, max_pad_px)
            and _within_widened(foe_y_px, ob["y_min_px"], ob["y_max_px"], box_margin, max_pad_px))


def _bounded_and_confident(foe: "FoeResult") -> bool:
    return foe.bounded and not foe.low_confidence


def region_in_box(region_px: tuple[float, float, float, float], ob: np.void, box_margin: float,
                  max_pad_px: float = math.inf) -> bool:
    """Whether the whole region (x_min, x_max, y_min, y_max) lies in the obstacle's widened box."""
    x_min, x_max, y_min, y_max = region_px
    return foe_in_box(x_min, y_min, ob, box_margin, max_pad_px) and foe_in_box(x_max, y_max, ob, box_margin, max_pad_px)


def _side(roll: int) -> str:
    return "right" if roll > 0 else "left"


def choose_roll(obstacles: np.ndarray) -> tuple[int, str]:
    """Roll towards the obstacle with the highest mean TTC, relative to the priority one (obstacles[0])."""
    others = obstacles[1:][np.isfinite(obstacles["mean_ttc_s"][1:])]
    if others.size == 0:
        # A single cluster measures no free side. Rolling away from the box centre's side of the image centre (or
        # towards the box edge nearest the FOE) would assume that the unseen side is free: not justified here, so
        # the collision stands with roll 0 and the manoeuvre is left to the state machine.
        return 0, "one cluster: cannot choose a side"
    safest = others[int(np.argmax(others["mean_ttc_s"]))]
    offset_px = _centre_x_px(safest) - _centre_x_px(obstacles[0])
    if offset_px == 0.0:
        return 0, "the farthest cluster is centred on the priority obstacle: cannot choose a side"
    roll = 1 if offset_px > 0.0 else -1
    return roll, f"roll {_side(roll)} towards cluster {int(safest['label'])} (mean TTC {safest['mean_ttc_s']:.2f} s)"


def roll_from_foe_side(foe_x_px: float, ob: np.void) -> tuple[int, str]:
    """Roll towards the side of the obstacle's box centre on which the FOE lies."""
    offset_px = foe_x_px - _centre_x_px(ob)
    if offset_px == 0.0:
        return 0, "the FOE is on the obstacle's centre: cannot choose a side"
    roll = 1 if offset_px > 0.0 else -1
    return roll, f"roll {_side(roll)}: the FOE is {abs(offset_px):.0f} px on that side of the obstacle's centre"


def foe_side_weight(foe_x_px: float, ob: np.void) -> float:
    """The FOE's offset from the obstacle's box centre in half-widths of the box, clipped to -1..1: a batch's vote
    for the roll side, as sure as the FOE is far from the centre (an FOE within FAITH's error of the centre says
    little about the shorter way out; one beyond the box's edge is sure)."""
    half_width_px = 0.5 * (float(ob["x_max_px"]) - float(ob["x_min_px"]))
    offset_px = foe_x_px - _centre_x_px(ob)
    if half_width_px <= 0.0:
        return float(np.sign(offset_px))
    return float(np.clip(offset_px / half_width_px, -1.0, 1.0))


def decide(foe: "FoeResult | None", obstacles: np.ndarray, state: DecisionState, settings: DecisionSettings,
           focal_px: float | None = None) -> Decision:
    """One batch's decision; updates `state` (the consecutive-hit count, the roll votes, the pair hits). focal_px,
    the camera's focal length, lets the margin cap grow to the vehicle's half-width at the obstacle's depth
    (margin_cap_px); without it the cap is box_margin_max_px."""
    state.batches += 1
    state.pair_hits = [b for b in state.pair_hits if b > state.batches - settings.silhouette_window_batches]
    if obstacles is not None and obstacles.size and math.isfinite(float(obstacles[0]["foe_x_px"])):
        # A silhouette pair locates its own FOE from its flow magnitudes: better evidence than FAITH's region, which
        # the pair's wide joined box would hold on near passes too.
        state.consecutive = 0
        state.hit_votes.clear()
        by_pair = _decide_by_silhouette_pair(foe, obstacles, state, settings)
        return by_pair if by_pair is not None else Decision(False, 0, _pair_text(obstacles[0], state, settings), obstacles[0])
    return _decide_by_foe(foe, obstacles, state, settings, focal_px)


def _pair_text(pair: np.void, state: DecisionState, settings: DecisionSettings) -> str:
    return (f"silhouette pair {int(pair['label'])} ({_box_text(pair)}, FOE x {float(pair['foe_x_px']):.0f} px, TTC "
            f"{float(pair['mean_ttc_s']):.2f} s): {len(state.pair_hits)} hit(s) in the last "
            f"{settings.silhouette_window_batches} batches, {settings.consecutive_batches} needed")


def _decide_by_silhouette_pair(foe: "FoeResult | None", obstacles: np.ndarray, state: DecisionState,
                               settings: DecisionSettings) -> Decision | None:
    """A collision when the priority obstacle, a silhouette pair, has its own FOE x in its widened box, with its
    TTC under the threshold, in consecutive_batches of the last silhouette_window_batches batches; else None.

    A window, not a run: the pair exists only in the batches where both silhouettes form a cluster, and the slow
    edge nearest the course often does not. The pair's FOE must also lie in the x range of FAITH's feasible region
    (within silhouette_region_tolerance_px) when there is one: the flow directions of the whole image constrain it
    too, and two edges at different depths taken for one pole give an FOE they exclude.
    """
    pair = obstacles[0]
    foe_x_px, ttc_s = float(pair["foe_x_px"]), float(pair["mean_ttc_s"])
    if not ttc_s < settings.ttc_threshold_s:
        return None
    if foe is not None and _bounded_and_confident(foe):
        return None  # FAITH has located the FOE itself, and put it elsewhere
    if foe is not None and foe.region_px is not None:
        tolerance_px = settings.silhouette_region_tolerance_px
        if not foe.region_px[0] - tolerance_px <= foe_x_px <= foe.region_px[1] + tolerance_px:
            return None
    if not _within_widened(foe_x_px, pair["x_min_px"], pair["x_max_px"], settings.box_margin):
        return None
    state.pair_hits.append(state.batches)
    hits = f"{len(state.pair_hits)} silhouette-pair hit(s) in the last {settings.silhouette_window_batches} batches"
    if len(state.pair_hits) < settings.consecutive_batches:
        return None
    roll, why = roll_from_foe_side(foe_x_px, pair)
    x0, x1 = _widened(pair["x_min_px"], pair["x_max_px"], settings.box_margin)
    return Decision(True, roll, f"collision ({hits}), {why}: the silhouettes' FOE x {foe_x_px:.0f} px is inside "
                                f"the widened x range {x0:.0f}..{x1:.0f} px of pole {int(pair['label'])} "
                                f"({_box_text(pair)}, TTC {ttc_s:.2f} s)", pair)


def margin_cap_px(ttc_s: float, settings: DecisionSettings, focal_px: float | None) -> float:
    """The most the box is widened by, px: box_margin_max_px, or the vehicle's half-width at the obstacle's depth
    when that is more. The depth is the obstacle's TTC times cruise_speed_mps: a guess (the flight controller knows
    no speed), which errs on the near side for a slower vehicle, so the cap only grows as the obstacle nears."""
    if focal_px is None or not ttc_s > 0.0:
        return settings.box_margin_max_px
    depth_m = ttc_s * settings.cruise_speed_mps
    return max(settings.box_margin_max_px, focal_px * settings.vehicle_half_width_m / depth_m)


def _decide_by_foe(foe: "FoeResult | None", obstacles: np.ndarray, state: DecisionState, settings: DecisionSettings,
                   focal_px: float | None) -> Decision:

    def clear(reason: str, priority: np.void | None = None) -> Decision:
        state.consecutive = 0
        return Decision(False, 0, reason, priority)

    if foe is None or foe.n_vectors == 0:
        return clear("no flow: no FOE this batch")
    if not (math.isfinite(foe.x_px) and math.isfinite(foe.y_px)):
        return clear(f"no FOE estimate ({foe.method})")
    if obstacles is None or obstacles.size == 0:
        return clear("no clusters")
    priority = obstacles[0]
    ttc_s = float(priority["mean_ttc_s"])
    if not math.isfinite(ttc_s):
        return clear("no cluster has a finite TTC", priority)
    fit_ttc_s = float(priority["fit_ttc_s"])
    cap_px = margin_cap_px(fit_ttc_s if math.isfinite(fit_ttc_s) else ttc_s, settings, focal_px)
    foe_text = f"FOE ({foe.x_px:.0f}, {foe.y_px:.0f}) px{' (low confidence)' if foe.low_confidence else ''}"
    box_text = (f"{_widened_text(priority, settings.box_margin, cap_px)} of priority cluster {int(priority['label'])} "
                f"({_box_text(priority)}, mean TTC {ttc_s:.2f} s)")
    bounded_point = _bounded_and_confident(foe)
    if settings.hit_test == "region" and foe.region_px is not None and not bounded_point:
        x0, x1, y0, y1 = foe.region_px
        foe_text += f", region x {x0:.0f}..{x1:.0f} px, y {y0:.0f}..{y1:.0f} px"
        if not region_in_box(foe.region_px, priority, settings.box_margin, cap_px):
            return clear(f"{foe_text} not inside {box_text}", priority)
    else:
        if settings.hit_test != "point" and not bounded_point:
            why = "low confidence" if foe.low_confidence else f"unbounded ({foe.side})"
            return clear(f"FOE ({foe.x_px:.0f}, {foe.y_px:.0f}) px {why}: no evidence of a course", priority)
        if not foe_in_box(foe.x_px, foe.y_px, priority, settings.box_margin, cap_px):
            return clear(f"{foe_text} outside {box_text}", priority)
    if ttc_s >= settings.ttc_threshold_s:
        return clear(f"{foe_text} inside {box_text}, but TTC >= {settings.ttc_threshold_s:.2f} s", priority)
    if not math.isnan(fit_ttc_s):
        fit_foe_x_px = float(priority["fit_foe_x_px"])
        fit_text = f"its own expansion (FOE x {fit_foe_x_px:.0f} px, TTC {fit_ttc_s:.2f} s)"
        if not fit_ttc_s < settings.ttc_threshold_s:
            return clear(f"{foe_text} inside {box_text}, but {fit_text} is no approach within "
                         f"{settings.ttc_threshold_s:.2f} s", priority)
        if not _within_widened(fit_foe_x_px, priority["x_min_px"], priority["x_max_px"], settings.box_margin, cap_px):
            return clear(f"{foe_text} inside {box_text}, but {fit_text} passes it", priority)

    state.consecutive += 1
    state.hit_votes = [hit for hit in state.hit_votes if hit[0] > state.batches - settings.roll_vote_window_batches]
    if settings.roll_rule == "foe_side":
        roll, why = roll_from_foe_side(foe.x_px, priority)
        state.hit_votes.append((state.batches, foe_side_weight(foe.x_px, priority), choose_roll(obstacles)[0]))
    else:
        roll, why = choose_roll(obstacles)
        state.hit_votes.append((state.batches, float(roll), 0))
    hits = f"{state.consecutive} consecutive hit(s), {settings.consecutive_batches} needed"
    if state.consecutive < settings.consecutive_batches:
        return Decision(False, 0, f"{hits}: {foe_text} inside {box_text}", priority)
    voted, why = _voted_roll(roll, why, state, settings)
    return Decision(True, voted, f"collision ({hits}), {why}: {foe_text} inside {box_text}", priority)


def _voted_roll(roll: int, why: str, state: DecisionState, settings: DecisionSettings) -> tuple[int, str]:
    """The roll voted by the hits of the window (state.hit_votes), and why: the sign of their votes (a tie goes to
    this batch's choice); for "foe_side" with the FOE's mean offset under roll_min_offset half-widths, the farther
    side when most of those hits agree on it (a course through the centre is as short either way, and FAITH's x error
    is several pixels: the free space then decides, when the clusters show it clearly; the highest-TTC cluster of
    one batch is noisy too)."""
    n_hits, roll_votes, free_votes = len(state.hit_votes), state.roll_votes, state.free_side_votes
    mean_offset = roll_votes / n_hits
    if settings.roll_rule == "foe_side" and abs(mean_offset) < settings.roll_min_offset and 2 * abs(free_votes) > n_hits:
        free = 1 if free_votes > 0 else -1
        return free, (f"roll {_side(free)} to the farther side (vote {free_votes:+d} of {n_hits} hits): the FOE is "
                      f"{mean_offset:+.2f} half-widths off the obstacle's centre on average, under "
                      f"{settings.roll_min_offset:.2f}")
    voted = roll if roll_votes == 0 else (1 if roll_votes > 0 else -1)
    if voted != roll:
        why = f"roll {_side(voted)} by the vote of {n_hits} hits ({roll_votes:+.2f}; this batch: {why})"
    return voted, why
