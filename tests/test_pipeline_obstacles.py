"""Joining the silhouettes of a plain pole into one obstacle, and what it changes in the decision."""

import numpy as np
import pytest

from faithpilot.pipeline.decision import DecisionState, decide
from faithpilot.pipeline.foe import FoeResult
from faithpilot.pipeline.obstacles import OBSTACLE_DTYPE, join_silhouettes
from faithpilot.pipeline.settings import DecisionSettings, ObstacleSettings

JOIN = ObstacleSettings()


def obstacles(*rows):
    """(label, x_min, x_max, y_min, y_max, mean TTC s, size) rows, in priority order."""
    return np.array(list(rows), dtype=OBSTACLE_DTYPE)


# A plain 0.5 m pole 1.5 m ahead, straddling the course: only its two silhouettes show flow (106..110 px and
# 134..138 px), both at TTC ~1 s; a wide textured wall patch far behind.
LEFT_EDGE = (0, 106, 110, 10, 170, 1.00, 100)
RIGHT_EDGE = (1, 134, 138, 15, 172, 1.10, 300)
WALL = (2, 0, 90, 0, 179, 6.0, 500)


def test_the_two_silhouettes_of_a_pole_join_into_one_box():
    joined = join_silhouettes(obstacles(LEFT_EDGE, RIGHT_EDGE, WALL), JOIN)
    assert joined.size == 2
    pole, wall = joined
    assert pole.tolist()[:5] == (0, 106.0, 138.0, 10.0, 172.0)
    assert pole["size"] == 400
    assert pole["mean_ttc_s"] == pytest.approx((1.0 * 100 + 1.1 * 300) / 400)
    assert wall.tolist() == WALL


@pytest.mark.parametrize(
    "other, why",
    [
        ((1, 134, 138, 15, 172, 1.50, 300), "TTC 50 % apart: another object"),
        ((1, 134, 138, 140, 300, 1.10, 300), "heights overlap by 30 px of the shorter's 160"),
        ((1, 300, 304, 15, 172, 1.10, 300), "190 px apart"),
        ((1, 134, 200, 15, 172, 1.10, 300), "66 px wide: a textured surface, not a silhouette"),
        ((1, 134, 138, 175, 179, 1.10, 300), "no height in common"),
    ],
)
def test_silhouettes_that_do_not_belong_together_stay_apart(other, why):
    joined = join_silhouettes(obstacles(LEFT_EDGE, other), JOIN)
    assert joined.size == 2, why
    assert sorted(joined.tolist()) == sorted(obstacles(LEFT_EDGE, other).tolist())


def test_joining_can_be_switched_off_and_keeps_odd_input_alone():
    off = ObstacleSettings(join_silhouettes=False)
    both = obstacles(LEFT_EDGE, RIGHT_EDGE)
    assert join_silhouettes(both, off).tolist() == both.tolist()
    assert join_silhouettes(obstacles(LEFT_EDGE), JOIN).tolist() == obstacles(LEFT_EDGE).tolist()
    assert join_silhouettes(obstacles(), JOIN).size == 0
    nan_ttc = (1, 134, 138, 15, 172, float("nan"), 300)
    assert join_silhouettes(obstacles(LEFT_EDGE, nan_ttc), JOIN).size == 2


def test_joined_obstacles_are_sorted_by_their_new_mean_ttc():
    # The far pole's edges (TTC 2.0 and 2.2) join to 2.1 s; a lone near edge at 2.05 s then comes first.
    far_left, far_right = (0, 20, 24, 10, 170, 2.0, 100), (1, 60, 64, 10, 170, 2.2, 100)
    near = (2, 200, 204, 10, 170, 2.05, 100)
    joined = join_silhouettes(obstacles(far_left, near, far_right), JOIN.model_copy(update={"silhouette_ttc_tolerance": 0.2}))
    assert joined["label"].tolist() == [2, 0]
    assert joined[1]["mean_ttc_s"] == pytest.approx(2.1)


def test_a_course_between_the_silhouettes_collides_only_once_they_are_joined():
    # The FOE straddled by the silhouettes: FAITH's feasible region is their gap, open towards the top (vertical
    # edges say nothing of y). It lies in neither thin box, but in the pole's joined box.
    foe = FoeResult(126.0, 60.0, score=1.0, bounded=False, side="up", method="faith", low_confidence=False,
                    n_vectors=400, region_px=(110.0, 134.0, 0.0, 120.0))
    settings = DecisionSettings(consecutive_batches=1)
    split = obstacles(LEFT_EDGE, RIGHT_EDGE, WALL)
    assert not decide(foe, split, DecisionState(), settings).collision
    d = decide(foe, join_silhouettes(split, JOIN), DecisionState(), settings)
    assert d.collision, d.reason
    assert d.roll_direction == +1  # the FOE is 4 px right of the joined box's centre (122 px): pass it on the right
