"""The scene family of campaigns: what each trial draws, checked against the geometry it builds; and the campaign
report's breakdowns and held-out protocol."""

import math

import numpy as np
import pytest

from faithpilot.sim.campaign import TrialOutcome, breakdown_lines, held_out_lines, run_campaign_cli
from faithpilot.cli import main
from faithpilot.sim.family import FAMILIES, family_scenario
from faithpilot.sim.scenario import Scenario, random_scenario
from faithpilot.sim.settings import SceneFamilySettings, SimSettings

SETTINGS = SimSettings().scenario


def _draws(family, n=120, seed=100):
    return [family_scenario(SETTINGS, family, seed, i) for i in range(n)]


def _course_distance_m(sc, pole):
    """Distance of the pole's axis from the straight course line, m, from the start and heading."""
    h = np.array([math.cos(sc.heading_rad), math.sin(sc.heading_rad)])
    d = np.array([pole.x_m - sc.start_xyz_m[0], pole.y_m - sc.start_xyz_m[1]])
    return abs(h[0] * d[1] - h[1] * d[0])


def test_a_trial_is_the_same_from_its_seed_and_index_and_another_elsewhere():
    a = family_scenario(SETTINGS, "textured", 100, 7)
    assert a == family_scenario(SETTINGS, "textured", 100, 7)
    assert a != family_scenario(SETTINGS, "textured", 101, 7) and a != family_scenario(SETTINGS, "textured", 100, 8)
    assert Scenario.from_dict(a.to_dict()) == a  # recordings carry the drawn scene
    with pytest.raises(ValueError, match="scene family 'plain'"):
        family_scenario(SETTINGS, "plain", 1, 0)


@pytest.mark.parametrize("family", FAMILIES)
def test_the_draws_span_the_familys_ranges(family):
    f = SETTINGS.family
    draws = _draws(family)
    diameters = [p.diameter_m for sc in draws for p in sc.poles]
    assert f.pole_diameter_range_m[0] <= min(diameters) < 0.3 and 0.9 < max(diameters) <= f.pole_diameter_range_m[1]
    speeds = [sc.cruise_speed_mps for sc in draws]
    assert 0.5 <= min(speeds) < 0.7 and 2.3 < max(speeds) <= 2.5
    headings = [math.degrees(sc.heading_rad) for sc in draws]
    assert -30.0 <= min(headings) < -25.0 and 25.0 < max(headings) <= 30.0
    assert {sc.polarity for sc in draws} == {"dark-on-light", "light-on-dark"}
    assert {sc.second_obstacle for sc in draws} == {"none", "behind", "beside"}
    scales = [sc.contrast_scale for sc in draws]
    assert min(scales) >= 0.7 and max(scales) <= 1.4 and max(scales) - min(scales) > 0.5
    assert {sc.kind for sc in draws} == {"collision", "near_pass"}
    assert all(sc.family == family and sc.low_texture == (family == "low-texture") for sc in draws)


def test_the_scene_built_holds_what_was_drawn():
    for sc in _draws("textured") + _draws("low-texture"):
        scene = sc.build_scene()
        assert [(c.x_m, c.y_m, 2 * c.radius_m) for c in scene.cylinders] == [(p.x_m, p.y_m, p.diameter_m) for p in sc.poles]
        floor = scene.planes[0]
        (x0, y0), (x1, y1) = floor.origin_m[:2], (floor.origin_m[0] + floor.size_u_m, floor.origin_m[1] + floor.size_v_m)
        assert min(x1 - x0, y1 - y0) >= 8.0 - 1e-9
        for x, y in [sc.start_xyz_m[:2]] + [(p.x_m, p.y_m) for p in sc.poles]:
            assert x0 + 1.5 - 1e-9 <= x <= x1 - 1.5 and y0 + 1.5 - 1e-9 <= y <= y1 - 1.5
        assert x1 - max(p.x_m + p.radius_m for p in sc.poles) >= 4.0 - 1e-9  # the far wall, as in the paper's arena
        pole_brightness, wall_brightness = scene.cylinders[0].brightness, scene.planes[1].brightness
        assert (pole_brightness < wall_brightness) == (sc.polarity == "dark-on-light")


def test_the_pole_textures_are_the_familys():
    textured = [c.texture for sc in _draws("textured") for c in sc.build_scene().cylinders]
    assert {t.kind for t in textured} == {"stripes", "checker", "noise"} and min(t.density for t in textured) >= 0.3
    assert max(abs(t.angle_deg) for t in textured if t.kind == "stripes") > 20.0  # slanted stripes too
    plain = [c.texture for sc in _draws("low-texture") for c in sc.build_scene().cylinders]
    assert "uniform" in {t.kind for t in plain} and max(t.density for t in plain if t.kind != "uniform") <= 0.1


def test_a_trial_is_a_collision_course_when_its_course_meets_any_pole():
    half_width_m = 0.5 * SETTINGS.vehicle_width_m
    seen_second_only = False
    for sc in _draws("textured", 200):
        hits = [_course_distance_m(sc, p) < p.radius_m + half_width_m for p in sc.poles]
        assert (sc.kind == "collision") == any(hits), sc.label
        seen_second_only |= hits == [False, True]
    assert seen_second_only  # a near pass of the first pole on a course into the second


def test_a_second_pole_stands_behind_or_beside_the_first_and_the_flight_passes_both():
    f = SETTINGS.family
    for sc in _draws("textured", 200):
        if sc.second_obstacle == "none":
            assert len(sc.poles) == 1
            continue
        first, second = sc.poles
        gap_along_m = sc.along_course_m(second.x_m, second.y_m) - sc.along_course_m(first.x_m, first.y_m)
        if sc.second_obstacle == "behind":
            assert f.second_behind_along_range_m[0] <= gap_along_m <= f.second_behind_along_range_m[1]
            assert abs(sc.lateral_offset_m(second)) <= 1.0 + 1e-9
        else:
            assert abs(gap_along_m) <= 0.5 + 1e-9
            surfaces_m = abs(sc.lateral_offset_m(second) - sc.lateral_offset_m(first)) - first.radius_m - second.radius_m
            assert f.second_beside_gap_range_m[0] - 1e-9 <= surfaces_m <= f.second_beside_gap_range_m[1] + 1e-9
        farthest_m = max(sc.along_course_m(p.x_m, p.y_m) for p in sc.poles)
        assert sc.end_along_m == pytest.approx(farthest_m + sc.end_past_pole_m)


def test_the_named_scenes_are_drawn_as_before():
    # The shipped scenes' campaigns keep their draws: trial 0 of seed 1 (the recorded campaigns' first flight).
    sc = random_scenario(SETTINGS, 1, 0)
    assert sc.scene == "arena_one_pole" and sc.family == "" and sc.scene_data is None
    assert (sc.kind, sc.lateral_offset_m(sc.poles[0]), sc.cruise_speed_mps) == pytest.approx(
        ("collision", -0.06487182572383543, 1.4233264489725757))
    assert sc.end_along_m == pytest.approx(sc.along_course_m(1.0, 0.0) + 0.3)


def test_family_settings_refuse_reversed_or_out_of_range_bounds():
    with pytest.raises(ValueError, match=r"speed_range_mps = \[2.0, 1.0\]"):
        SceneFamilySettings(speed_range_mps=(2.0, 1.0))
    with pytest.raises(ValueError, match="arena_size_range_m"):
        SceneFamilySettings(arena_size_range_m=(4.0, 8.0))
    with pytest.raises(ValueError, match="light_brightness_range"):
        SceneFamilySettings(light_brightness_range=(0.5, 1.5))


def _outcome(kind, started, width_m, polarity, speed_mps, wall_s=math.nan, second="none", offset_m=0.0):
    """A trial's outcome: a collision course avoided (started) or hit, a near pass with an avoidance (started) or
    without."""
    verdict = "avoided" if started else "collided" if kind == "collision" else "no decision"
    return TrialOutcome(index=0, kind=kind, low_texture=False, verdict=verdict, avoid_started=started, min_distance_m=1.0,
                        lateral_offset_m=offset_m, speed_mps=speed_mps, heading_deg=0.0, flight_s=3.0, wall_s=10.0,
                        end_reason="", first_avoid_distance_m=1.5 if started else math.nan, first_avoid_cause="",
                        first_avoid_wall_s=wall_s, seed=100, family="textured", pole_diameter_m=width_m,
                        polarity=polarity, second_obstacle=second)


def test_the_breakdown_counts_each_bin_against_truth():
    outcomes = [
        _outcome("collision", True, 0.3, "dark-on-light", 0.6),
        # 2.5: the last bin, inclusive; 0.3 m from the axis of a 0.35 m pole: 0.125 m beside its edge, grazing it
        _outcome("collision", False, 0.35, "light-on-dark", 2.5, second="behind", offset_m=0.3),
        _outcome("collision", True, 1.0, "light-on-dark", 1.2, offset_m=-0.45),
        _outcome("near_pass", True, 0.9, "dark-on-light", 1.2, offset_m=1.2),  # misread
        # a wall 1 s ahead: due, not misread
        _outcome("near_pass", True, 0.5, "dark-on-light", 1.6, wall_s=1.0, offset_m=0.9),
        _outcome("near_pass", False, 0.45, "light-on-dark", 1.9, offset_m=-1.5),
    ]
    lines = breakdown_lines(outcomes, 2.5)
    assert lines[0] == ("  by pole width, m: 0.2-0.4: 1/2 avoided, 0/0 misread; 0.4-0.6: 0/0 avoided, 0/2 misread; "
                        "0.8-1: 1/1 avoided, 1/1 misread")
    assert lines[1] == ("  by contrast polarity: dark-on-light: 1/1 avoided, 1/2 misread; light-on-dark: 1/2 avoided, "
                        "0/1 misread")
    assert lines[2] == ("  by speed, m/s: 0.5-1: 1/1 avoided, 0/0 misread; 1-1.5: 1/1 avoided, 1/1 misread; "
                        "1.5-2: 0/0 avoided, 0/2 misread; 2-2.5: 0/1 avoided, 0/0 misread")
    assert lines[3] == "  by second pole: behind: 0/1 avoided, 0/0 misread; none: 2/2 avoided, 1/3 misread"
    assert lines[4] == ("  by course beside the pole's edge, m: -0.5-0: 2/2 avoided, 0/0 misread; 0-0.25: 0/1 "
                        "avoided, 0/0 misread; 0.25-0.75: 0/0 avoided, 0/1 misread; 0.75-1.25: 0/0 avoided, 1/1 "
                        "misread; 1.25-1.75: 0/0 avoided, 0/1 misread")
    assert held_out_lines(outcomes, 2.5) == [
        "  held-out goal: >= 97 % avoided (here 2/3 = 66.7 %), <= 3 % of near passes misread (here 1/3 = 33.3 %)"]


def test_the_protocol_flies_its_seeds(monkeypatch, tmp_path, capsys):
    import faithpilot.sim.campaign as campaign
    from faithpilot.sim.settings import SimConfig

    flown = []

    def fake_campaign(config, trials, jobs, seeds, low_texture, family=""):
        flown.append((seeds, family))
        return [_outcome("collision", True, 0.5, "dark-on-light", 1.0)] * (trials * len(seeds))

    monkeypatch.setattr(campaign, "run_campaign", fake_campaign)
    assert run_campaign_cli(SimConfig(), 2, 1, 7, False, tmp_path, "low-texture", "held-out") == 0
    assert flown == [((100, 101), "low-texture")]
    out = capsys.readouterr().out
    assert "low-texture family, seeds 100, 101, decision latency" in out and "held-out goal" in out
    assert (tmp_path / "campaign_low_texture_family_seed100_101_n2.csv").is_file()


@pytest.mark.slow
def test_one_pool_flies_every_seed_and_keeps_their_order():
    """Two seeds' trials in one pool of two workers (longest planned flights first) give the outcomes of one worker
    flying them in turn, in (seed, index) order."""
    from dataclasses import replace

    from faithpilot.sim.campaign import run_campaign
    from faithpilot.sim.settings import SimConfig

    config = SimConfig()
    config = config.model_copy(update={"sim": config.sim.model_copy(update={
        "scenario": config.sim.scenario.model_copy(update={"max_duration_s": 0.6})})})  # short flights
    pooled = run_campaign(config, 2, jobs=2, seeds=(100, 101), family="low-texture", progress=False)
    in_turn = run_campaign(config, 2, jobs=1, seeds=(100, 101), family="low-texture", progress=False)
    assert [(o.seed, o.index) for o in pooled] == [(100, 0), (100, 1), (101, 0), (101, 1)]
    # repr: NaN fields (no avoidance) compare equal as text
    assert [repr(replace(o, wall_s=0.0)) for o in pooled] == [repr(replace(o, wall_s=0.0)) for o in in_turn]


@pytest.mark.parametrize("argv, message", [
    (["--family", "textured"], "are for campaigns"),
    (["--trials", "2", "--family", "textured", "--low-texture"], "--family low-texture"),
    (["--trials", "2", "--protocol", "held-out", "--seed", "3"], "leave out --seed"),
])
def test_the_cli_refuses_family_and_protocol_misuse(argv, message, capsys):
    assert main(["sim", *argv]) == 2
    assert message in capsys.readouterr().err
