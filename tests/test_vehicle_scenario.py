"""Scenarios: the default flight is dead on the pole, campaign draws are seeded and split 60/40 as specified."""

import math

import pytest

from faithpilot.sim.scenario import (
    Scenario,
    cruise_drag_per_s,
    default_scenario,
    is_collision_course,
    offset_scenario,
    random_scenario,
)
from faithpilot.sim.settings import ScenarioSettings

S = ScenarioSettings()


def test_default_scenario_is_the_papers_flight():
    sc = default_scenario(S)
    pole = sc.poles[0]
    assert pole.diameter_m == 0.5
    assert sc.lateral_offset_m(pole) == pytest.approx(0.0, abs=1e-12)
    assert sc.along_course_m(pole.x_m, pole.y_m) == pytest.approx(S.start_distance_m)
    assert sc.kind == "collision"


@pytest.mark.parametrize("offset", [-1.2, 0.3, 0.9])
def test_offset_places_the_pole_to_the_requested_side(offset):
    sc = offset_scenario(S, offset)
    assert sc.lateral_offset_m(sc.poles[0]) == pytest.approx(offset)
    assert sc.kind == ("collision" if abs(offset) < 0.5 else "near_pass")


def test_random_scenarios_are_seeded_and_split_by_kind():
    a = [random_scenario(S, seed=3, index=i) for i in range(400)]
    b = [random_scenario(S, seed=3, index=i) for i in range(400)]
    assert a == b
    assert a != [random_scenario(S, seed=4, index=i) for i in range(400)]
    collisions = [sc for sc in a if sc.kind == "collision"]
    assert 0.52 < len(collisions) / len(a) < 0.68
    for sc in a:
        pole = sc.poles[0]
        offset = sc.lateral_offset_m(pole)
        # The label matches the geometry: collision courses cross the swept band, near passes clear it.
        assert is_collision_course(offset, pole.radius_m, sc.vehicle_width_m) == (sc.kind == "collision")
        assert S.start_distance_range_m[0] - 1e-9 <= sc.along_course_m(pole.x_m, pole.y_m) <= S.start_distance_range_m[1] + 1e-9
        assert S.speed_range_mps[0] <= sc.cruise_speed_mps <= S.speed_range_mps[1]


def test_low_texture_draws_from_its_own_range():
    for i in range(50):
        sc = random_scenario(S, seed=1, index=i, low_texture=True)
        assert S.low_texture_density_range[0] <= sc.texture_density <= S.low_texture_density_range[1]
        assert sc.low_texture


def test_scenario_round_trips_through_a_dict():
    sc = random_scenario(S, seed=9, index=2)
    assert Scenario.from_dict(sc.to_dict()) == sc


def test_cruise_drag_balances_the_cruise_pitch():
    drag = cruise_drag_per_s(2.0, 6.0)
    assert drag * 2.0 == pytest.approx(9.80665 * math.tan(math.radians(6.0)))
    with pytest.raises(ValueError):
        cruise_drag_per_s(0.0, 6.0)
