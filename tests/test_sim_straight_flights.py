"""The straight-flight study's verdict: how long before contact a call must come, by the side it rolls to."""

from __future__ import annotations

import math

import pytest

from faithpilot.sim.straight_flights import Course, needed_lead_s, score, summary_line, verdict

ROLL_DEG = 20.0
ACCEL = 9.80665 * math.tan(math.radians(ROLL_DEG))


def course(offset_m: float, kind: str = "collision", contact: bool = True) -> Course:
    return Course(kind, contact, offset_m, pole_radius_m=0.25, vehicle_width_m=0.5)


def test_needed_lead_is_lag_plus_the_time_to_shift_sideways_at_the_roll_s_acceleration():
    # Pole 0.2 m left of the course: rolling right (away) must shift 0.25 + 0.25 - 0.2 = 0.3 m, left (towards) 0.7 m.
    assert needed_lead_s(course(0.2), +1, ROLL_DEG, 0.3) == pytest.approx(0.3 + math.sqrt(2 * 0.3 / ACCEL))
    assert needed_lead_s(course(0.2), -1, ROLL_DEG, 0.3) == pytest.approx(0.3 + math.sqrt(2 * 0.7 / ACCEL))
    # Mirrored course, mirrored sides; a steeper roll needs less time.
    assert needed_lead_s(course(-0.2), -1, ROLL_DEG, 0.0) == pytest.approx(math.sqrt(2 * 0.3 / ACCEL))
    assert needed_lead_s(course(-0.2), -1, 30.0, 0.0) < needed_lead_s(course(-0.2), -1, ROLL_DEG, 0.0)


def test_verdicts_of_collision_courses_and_near_passes():
    away_need_s = needed_lead_s(course(0.2), +1, ROLL_DEG, 0.3)
    assert verdict(course(0.2), None, ROLL_DEG, 0.3) == "missed"
    assert verdict(course(0.2), (away_need_s + 0.01, +1), ROLL_DEG, 0.3) == "avoided"
    assert verdict(course(0.2), (away_need_s - 0.01, +1), ROLL_DEG, 0.3) == "late"
    # Early enough to clear by the near side, not by the far one.
    assert verdict(course(0.2), (away_need_s + 0.01, -1), ROLL_DEG, 0.3) == "wrong side"
    # A call on a straight path that ends without contact (its course only grazes another pole's reach).
    assert verdict(course(0.2, contact=False), (0.1, -1), ROLL_DEG, 0.3) == "avoided"
    assert verdict(course(1.2, kind="near_pass", contact=False), None, ROLL_DEG, 0.3) == "clear"
    assert verdict(course(1.2, kind="near_pass", contact=False), (2.0, +1), ROLL_DEG, 0.3) == "misread"


def test_summary_counts_each_kind():
    results = [dict(kind="collision", verdict=v) for v in ("avoided", "avoided", "late", "missed", "wrong side")]
    results += [dict(kind="near_pass", verdict=v) for v in ("clear", "misread")]
    assert summary_line(results) == ("collision courses avoided 2/5 (missed 1, late 1, wrong side 1), "
                                     "near passes misread 1/2")


def test_an_unknown_rule_is_refused_by_name_before_any_flight_is_scored():
    with pytest.raises(SystemExit, match="no rule named not_a_rule.*own_expansion_agrees"):
        score([], None, ["not_a_rule"], 0.3, 1)
