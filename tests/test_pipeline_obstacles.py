"""The silhouettes of a plain pole: joined into one obstacle, its FOE and TTC from the flow magnitudes of its two
edges, and the decision it feeds; against the analytic flow of a translating camera."""

import numpy as np
import pytest

from faithpilot.camera import CameraModel
from faithpilot.config import FaithpilotConfig
from faithpilot.pipeline.decision import Cause, DecisionState, decide
from faithpilot.pipeline.foe import FoeResult
from faithpilot.pipeline.obstacles import (Cluster, Expansion, SilhouettePair, detect_obstacles, fit_expansion,
                                          fit_priority_expansion, join_silhouettes, pair_expansion)
from faithpilot.pipeline.settings import DecisionSettings, ObstacleSettings, SilhouettePairSettings
from faithpilot.types import make_flow

JOIN = ObstacleSettings()
#: Loose-edge pairing on (the default), and off.
LOOSE = ObstacleSettings(silhouette_loose_edges=True)
NO_LOOSE = ObstacleSettings(silhouette_loose_edges=False)
FX_PX, CX_PX = 213.0, 124.0


def pole_edges(foe_x_px, ttc_s, depth_m, left_m, right_m, rows=range(20, 160, 2), label_base=0):
    """Normal flow on the two vertical silhouettes of a plain pole at depth_m spanning [left_m, right_m] (optical x):
    under translation u = (x - x_foe) / TTC and v = 0 on a vertical edge. Returns (flow, labels) with one label per
    edge, as DBSCAN leaves them."""
    xs, us, labels = [], [], []
    for k, x_m in enumerate((left_m, right_m)):
        x_px = CX_PX + FX_PX * x_m / depth_m
        for _ in rows:
            xs.append(x_px)
            us.append((x_px - foe_x_px) / ttc_s)
            labels.append(label_base + k)
    ys = [float(y) for _ in (0, 1) for y in rows]
    return make_flow(x=xs, y=ys, u=us, v=[0.0] * len(xs)), np.array(labels)


def obstacles_of(flow, labels, ttc_per_vector):
    return detect_obstacles(flow, ttc_per_vector, labels)


def same(a, b):
    return list(a) == list(b)


def no_pair(obs):
    return not any(isinstance(ob, SilhouettePair) for ob in obs)


@pytest.mark.parametrize("foe_x_px", [124.0, 90.0, 175.0])  # between the edges; left of both; right of both
def test_pair_expansion_recovers_the_foe_and_ttc_of_two_edges_at_one_depth(foe_x_px):
    ttc_s = 1.3
    left_px, right_px = 110.0, 160.0
    got = pair_expansion((left_px, (left_px - foe_x_px) / ttc_s), (right_px, (right_px - foe_x_px) / ttc_s))
    assert got == pytest.approx((foe_x_px, ttc_s))


def test_pair_expansion_refuses_a_contracting_or_degenerate_pair():
    assert pair_expansion((110.0, 10.0), (160.0, -10.0)) is None  # edges closing in: moving away from the pole
    assert pair_expansion((110.0, 10.0), (160.0, 10.0)) is None  # no expansion: a translating pattern
    assert pair_expansion((110.0, 10.0), (110.0, 30.0)) is None  # one x: no baseline


def test_a_pole_passed_just_outside_is_joined_with_its_true_foe_and_ttc():
    # A 0.5 m pole 2 m ahead whose left edge is 0.1 m right of the course: both edges move right, so FAITH's
    # half-planes leave the FOE unbounded to the left; the per-vector TTCs (from a wrong FOE) disagree.
    foe_x_px, ttc_s = CX_PX, 1.3
    flow, labels = pole_edges(foe_x_px, ttc_s, 2.0, 0.1, 0.6)
    wrong_ttc = np.where(labels == 0, 4.0, 1.0)
    joined = join_silhouettes(obstacles_of(flow, labels, wrong_ttc), flow, labels, JOIN)
    assert len(joined) == 1
    pole = joined[0]
    assert isinstance(pole, SilhouettePair)
    assert pole.box.x_min_px == pytest.approx(CX_PX + FX_PX * 0.1 / 2.0, abs=1e-3)
    assert pole.box.x_max_px == pytest.approx(CX_PX + FX_PX * 0.6 / 2.0, abs=1e-3)
    assert pole.expansion.foe_x_px == pytest.approx(foe_x_px, abs=1e-3)
    assert pole.mean_ttc_s == pytest.approx(ttc_s, rel=1e-4)
    assert pole.size == labels.size


def _two_silhouettes(**change):
    left = dict(label=0, x_min_px=106, x_max_px=110, y_min_px=10, y_max_px=170)
    right = dict(label=1, x_min_px=134, x_max_px=138, y_min_px=15, y_max_px=172)
    right.update(change)
    return left, right


@pytest.mark.parametrize(
    "change, why",
    [
        (dict(y_min_px=140, y_max_px=300), "heights overlap by 30 px of the shorter's 160"),
        (dict(x_min_px=300, x_max_px=304), "190 px apart"),
        (dict(x_max_px=200), "66 px wide: a textured surface, not a silhouette"),
        (dict(y_min_px=175, y_max_px=179), "no height in common"),
    ],
)
def test_edges_that_are_not_one_poles_silhouettes_stay_apart(change, why):
    boxes = _two_silhouettes(**change)
    xs, ys, us, labels = [], [], [], []
    for box, u in zip(boxes, (-10.0, 12.0)):  # an expansion: the pair fit alone would accept it
        for y in np.linspace(box["y_min_px"], box["y_max_px"], 20):
            for x in (box["x_min_px"], box["x_max_px"]):
                xs.append(x), ys.append(y), us.append(u), labels.append(box["label"])
    flow, labels = make_flow(x=xs, y=ys, u=us, v=[0.0] * len(xs)), np.array(labels)
    obs = obstacles_of(flow, labels, np.ones(labels.size))
    joined = join_silhouettes(obs, flow, labels, JOIN)
    assert len(joined) == 2 and no_pair(joined), why


def test_joining_needs_vertical_edges_and_can_be_switched_off():
    flow, labels = pole_edges(CX_PX, 1.3, 2.0, -0.2, 0.3)
    obs = obstacles_of(flow, labels, np.ones(labels.size))
    assert same(join_silhouettes(obs, flow, labels, ObstacleSettings(join_silhouettes=False)), obs)
    slanted = flow.copy()
    slanted["v"] = slanted["u"]  # |u| = |v|: not the normal flow of a vertical edge
    assert len(join_silhouettes(obs, slanted, labels, JOIN)) == 2
    assert same(join_silhouettes(obs[:1], flow, labels, JOIN), obs[:1])
    assert join_silhouettes([], flow, labels, JOIN) == []


def _region_foe(x_range_px):
    """FAITH's answer for two vertical edges: a feasible region open upward (they say nothing of y)."""
    x0, x1 = x_range_px
    return FoeResult(0.5 * (x0 + x1), 60.0, score=1.0, bounded=False, side="up", method="faith",
                     low_confidence=False, n_vectors=280, region_px=(x0, x1, 0.0, 120.0))


def _fly(foe_for_batch, flow, labels, batches, settings=DecisionSettings(), join=JOIN):
    state = DecisionState()
    obs = join_silhouettes(obstacles_of(flow, labels, np.ones(labels.size)), flow, labels, join)
    return [decide(foe_for_batch(k), obs if k in batches else obs[:0], state, settings) for k in range(12)]


def test_a_course_just_outside_a_plain_pole_collides_on_its_silhouettes_and_rolls_away():
    # FOE 0.1 m left of the pole's left edge at 2 m: FAITH can only say "left of the left edge" (unbounded), which
    # no box holds; the pair locates the FOE inside the widened box. The pair shows in batches 0, 4 and 7 only.
    flow, labels = pole_edges(CX_PX, 1.3, 2.0, 0.1, 0.6)
    left_edge_px = CX_PX + FX_PX * 0.1 / 2.0
    decisions = _fly(lambda k: _region_foe((0.0, left_edge_px)), flow, labels, batches={0, 4, 7})
    assert [d.collision for d in decisions].index(True) == 7, [d.reason for d in decisions]
    assert decisions[7].roll_direction == -1  # the FOE is left of the pole: pass it on the left
    assert decisions[7].cause is Cause.PAIR_COLLISION
    assert [decisions[k].cause for k in (0, 4)] == [Cause.PAIR_COUNTING] * 2
    # Spread wider than silhouette_pair.window_batches (15): never three within the window.
    wide = _fly(lambda k: _region_foe((0.0, left_edge_px)), flow, labels, batches={0, 4, 7},
                settings=DecisionSettings(silhouette_pair=SilhouettePairSettings(window_batches=7)))
    assert not any(d.collision for d in wide)


def test_a_pair_whose_foe_faith_excludes_is_no_evidence():
    # The same edges, but FAITH's region lies 60 px right of where the pair puts the FOE: two edges at different
    # depths taken for one pole. No collision, though the pair shows in every batch.
    flow, labels = pole_edges(CX_PX, 1.3, 2.0, 0.1, 0.6)
    decisions = _fly(lambda k: _region_foe((CX_PX + 60.0, CX_PX + 90.0)), flow, labels, batches=set(range(12)))
    assert {d.cause for d in decisions} == {Cause.PAIR_FOE_OUTSIDE_FAITH_REGION}, decisions[-1].reason


def test_a_near_pass_beside_a_plain_pole_does_not_collide():
    # Course 1.2 m left of the pole's left edge at 2 m: the pair places the FOE ~130 px left of the box.
    flow, labels = pole_edges(CX_PX, 1.3, 2.0, 1.2, 1.7)
    decisions = _fly(lambda k: _region_foe((0.0, 200.0)), flow, labels, batches=set(range(12)))
    assert {d.cause for d in decisions} == {Cause.PAIR_FOE_OUTSIDE_BOX}, decisions[-1].reason



def test_a_pair_does_not_overrule_a_bounded_confident_faith_foe():
    # Curtain stripes on a far wall pair up like a pole's silhouettes; where FAITH has bounded the FOE with
    # confidence, it has located the course itself, and the pair adds nothing.
    flow, labels = pole_edges(CX_PX, 1.3, 2.0, 0.1, 0.6)
    left_edge_px = CX_PX + FX_PX * 0.1 / 2.0

    def bounded(k):
        return FoeResult(CX_PX, 80.0, score=0.95, bounded=True, side=None, method="faith", low_confidence=False,
                         n_vectors=280, region_px=(0.0, left_edge_px, 0.0, 120.0))

    assert {d.cause for d in _fly(bounded, flow, labels, batches=set(range(12)))} == {Cause.PAIR_FAITH_LOCATED_FOE}


def slow_near_edge(n_near=12, near_rows=None, speckle=20, seed=0, near_ttc_s=1.3):
    """A course 3 cm right of a plain pole's right edge at 2 m: the left (far) edge forms a cluster, the right one,
    next to the FOE, barely moves and leaves n_near unclustered vectors (label -1) among scattered speckle.
    near_ttc_s other than the pole's 1.3 s puts that column at another depth."""
    foe_x_px, ttc_s, depth_m = CX_PX, 1.3, 2.0
    far_flow, far_labels = pole_edges(foe_x_px, ttc_s, depth_m, -0.53, -0.53)
    keep = far_labels == 0
    near_x_px = CX_PX + FX_PX * -0.03 / depth_m
    rows = np.linspace(25.0, 150.0, n_near) if near_rows is None else np.asarray(near_rows, dtype=float)
    rng = np.random.default_rng(seed)
    speckle_x = rng.uniform(150.0, 240.0, speckle)
    xs = np.r_[far_flow["x"][keep], np.full(rows.size, near_x_px), speckle_x]
    ys = np.r_[far_flow["y"][keep], rows, rng.uniform(0.0, 180.0, speckle)]
    us = np.r_[far_flow["u"][keep], np.full(rows.size, (near_x_px - foe_x_px) / near_ttc_s),
               rng.normal(0.0, 30.0, speckle)]
    labels = np.r_[np.zeros(int(keep.sum()), dtype=np.int64), np.full(rows.size + speckle, -1, dtype=np.int64)]
    return make_flow(x=xs, y=ys, u=us, v=[0.0] * xs.size), labels, near_x_px


def test_a_pole_whose_near_edge_is_too_slow_to_cluster_pairs_with_that_edges_loose_vectors():
    flow, labels, near_x_px = slow_near_edge()
    obs = obstacles_of(flow, labels, np.ones(labels.size))
    assert len(obs) == 1 and isinstance(obs[0], Cluster)  # one silhouette: no partner cluster
    assert same(join_silhouettes(obs, flow, labels, NO_LOOSE), obs)
    joined = join_silhouettes(obs, flow, labels, LOOSE)
    assert len(joined) == 1
    pole = joined[0]
    assert isinstance(pole, SilhouettePair)
    assert pole.expansion.foe_x_px == pytest.approx(CX_PX, abs=1e-3)  # 3 cm (3.2 px) right of the near edge
    assert pole.mean_ttc_s == pytest.approx(1.3, rel=1e-4)
    assert pole.box.x_max_px == pytest.approx(near_x_px)
    assert pole.size == obs[0].size + 12
    decisions = _fly(lambda k: _region_foe((near_x_px - 2.0, 240.0)), flow, labels, batches=set(range(12)), join=LOOSE)
    assert decisions[2].cause is Cause.PAIR_COLLISION and decisions[2].roll_direction == 1, decisions[2].reason


@pytest.mark.parametrize(
    "change, why",
    [
        (dict(n_near=0), "speckle only: no column"),
        (dict(n_near=4), "a column of 4 vectors, 5 needed"),
        (dict(near_rows=np.linspace(60.0, 75.0, 12)), "a column over 15 px of the silhouette's 140 px height"),
        (dict(near_ttc_s=0.1), "a column at 32 px/s, 3/4 of the silhouette's 43 px/s: not the slow edge"),
    ],
)
def test_a_lone_silhouette_without_a_column_of_loose_vectors_stays_alone(change, why):
    flow, labels, _ = slow_near_edge(**change)
    obs = obstacles_of(flow, labels, np.ones(labels.size))
    assert same(join_silhouettes(obs, flow, labels, LOOSE), obs), why




def test_a_silhouette_at_the_border_of_the_view_pairs_with_nothing():
    # The pole's left edge 4 px inside the view's border: it may be a wider obstacle's inner edge, the outer one
    # out of view, so it is no evidence of a pole between it and its partner.
    flow, labels = pole_edges(CX_PX, 1.3, 2.0, -1.1, -0.6)
    obs = obstacles_of(flow, labels, np.ones(labels.size))
    left_px = min(ob.box.x_min_px for ob in obs)
    assert len(join_silhouettes(obs, flow, labels, JOIN)) == 1
    assert same(join_silhouettes(obs, flow, labels, JOIN, view_x_px=(left_px + 4.0, 1000.0)), obs)
    assert len(join_silhouettes(obs, flow, labels, JOIN, view_x_px=(left_px, 1000.0))) == 1


def test_the_inner_view_lies_inside_the_sensor_in_every_row():
    camera = CameraModel.from_settings(FaithpilotConfig().camera)
    ux_px = camera.undistortion_table_px[0]
    lo_px, hi_px = camera.inner_x_range_px(3)
    assert ux_px[3].max() == lo_px and ux_px[camera.width_px - 4].min() == hi_px
    assert ux_px[:3].max() < lo_px < hi_px < ux_px[-3:].min()  # barrel distortion: the columns bow outwards
    assert camera.inner_x_range_px(0) == (ux_px[0].max(), ux_px[-1].min())


def textured_patch(foe_x_px, ttc_s, x_range_px, n=300, outlier_share=0.1, seed=3):
    """Vertical-edge flow of a textured surface at one depth (u = (x - x_foe) / TTC, v = 0), a share of the vectors
    replaced by flow outliers."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(*x_range_px, n)
    u = (x - foe_x_px) / ttc_s
    bad = rng.random(n) < outlier_share
    u[bad] = rng.normal(0.0, 100.0, int(bad.sum()))
    return make_flow(x=x, y=rng.uniform(0.0, 180.0, n), u=u, v=np.zeros(n))


@pytest.mark.parametrize("foe_x_px", [124.0, 60.0, 260.0])  # inside the patch; left of it; right of it
def test_fit_expansion_recovers_the_foe_and_ttc_of_a_textured_patch_through_outliers(foe_x_px):
    flow = textured_patch(foe_x_px, 1.7, (100.0, 150.0))
    got = fit_expansion(flow["x"].astype(float), flow["u"].astype(float), 10)
    assert isinstance(got, Expansion)
    assert tuple(got) == pytest.approx((foe_x_px, 1.7), rel=2e-3)  # 0.5 px at 260: 110 px beyond the patch


def test_fit_expansion_reports_no_approach_and_refuses_too_few_vectors():
    x = np.linspace(100.0, 150.0, 40)
    assert fit_expansion(x, -(x - 124.0) / 1.7, 10).ttc_s == np.inf  # contracting: moving away
    assert fit_expansion(x, np.full(x.size, 30.0), 10).ttc_s == np.inf  # a translating pattern
    assert fit_expansion(x[:9], (x[:9] - 124.0) / 1.7, 10) is None
    assert fit_expansion(np.full(20, 120.0), np.linspace(-5.0, 5.0, 20), 10) is None  # one x: no baseline


def test_the_priority_obstacle_is_fitted_unless_it_is_a_silhouette_pair():
    pole_flow, pole_labels = pole_edges(CX_PX, 1.3, 2.0, 0.1, 0.6)
    patch = textured_patch(CX_PX, 1.0, (170.0, 230.0))
    flow = np.concatenate([pole_flow, patch])
    labels = np.r_[pole_labels, np.full(patch.size, 5)]
    fit = ObstacleSettings(fit_cluster_expansion=True)
    # The wall patch first (its per-vector TTCs the shortest), then the pole's pair.
    obs = join_silhouettes(obstacles_of(flow, labels, np.where(labels == 5, 0.5, 1.0)), flow, labels, fit)
    assert obs[0].label == 5 and isinstance(obs[0], Cluster) and isinstance(obs[1], SilhouettePair)
    assert same(fit_priority_expansion(obs, flow, labels, ObstacleSettings(fit_cluster_expansion=False)), obs)
    fitted = fit_priority_expansion(obs, flow, labels, fit)
    assert obs[0].expansion is None and tuple(fitted[0].expansion) == pytest.approx((CX_PX, 1.0), rel=1e-3)
    assert same(fitted[1:], obs[1:])
    assert same(fit_priority_expansion(obs[1:], flow, labels, fit), obs[1:])  # a pair has its own FOE


def test_detect_obstacles_gives_numpy_s_boxes_and_mean_ttcs_bit_for_bit():
    # The kernel's per-label statistics are numpy's (min/max propagate NaN, the mean sums as add.reduceat does).
    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(0, 1500))
        flow = make_flow(rng.uniform(0, 240, n), rng.uniform(0, 180, n), np.ones(n), np.zeros(n))
        flow["x"][rng.random(n) < 0.01] = np.nan
        ttc = rng.exponential(2.0, n)
        ttc[rng.random(n) < 0.3] = np.nan
        labels = rng.integers(-1, int(rng.integers(1, 30)), n) * (1, 3, 10**9)[trial % 3]  # 10**9: sparse labels
        want = []
        for label in np.unique(labels[labels >= 0]):
            member = labels == label
            x, y, t = flow["x"][member].astype(float), flow["y"][member].astype(float), ttc[member]
            finite = np.isfinite(t)
            mean = np.add.reduceat(np.where(finite, t, 0.0), [0])[0] / finite.sum() if finite.any() else np.nan
            want.append((int(label), *(float(f.reduce(v)) for v in (x, y) for f in (np.minimum, np.maximum)),
                         float(mean), int(member.sum())))
        want.sort(key=lambda row: np.inf if np.isnan(row[5]) else row[5])  # stable: ties and NaNs in label order
        got = [(c.label, c.box.x_min_px, c.box.x_max_px, c.box.y_min_px, c.box.y_max_px, c.mean_ttc_s, c.size)
               for c in detect_obstacles(flow, ttc, labels)]
        assert repr(got) == repr(want)


def test_fit_expansion_is_three_numpy_least_squares_fits():
    # The kernel's closed-form fits give numpy's least squares (LAPACK's SVD) to rounding.
    def reference(x, u, min_vectors):
        if x.size < max(min_vectors, 2):
            return None
        design, kept = np.column_stack((x, np.ones_like(x))), np.ones(x.size, dtype=bool)
        for refit in range(3):
            if refit:
                residual = np.abs(u - (rate * x + offset))
                kept = residual <= 3.0 * 1.4826 * np.median(residual[kept]) + 1e-9
            if np.count_nonzero(kept) < 2 or np.ptp(x[kept]) == 0.0:
                return None
            (rate, offset), *_ = np.linalg.lstsq(design[kept], u[kept], rcond=None)
        return Expansion(np.nan, np.inf) if not rate > 1e-6 else Expansion(float(-offset / rate), float(1.0 / rate))

    rng = np.random.default_rng(6)
    for trial in range(500):
        n = int(rng.integers(0, 300))
        x = rng.uniform(0, 240, n) if trial % 3 else np.round(rng.uniform(0, 24, n)) * 10.0
        u = (x - rng.uniform(-50, 300)) / rng.uniform(-3, 5) + rng.standard_normal(n) * rng.uniform(0, 30)
        u[rng.random(n) < 0.1] *= 20.0
        got, want = fit_expansion(x, u, 10), reference(x, u, 10)
        assert (got is None) == (want is None)
        if want is not None:
            assert tuple(got) == pytest.approx(tuple(want), rel=1e-9, abs=1e-9, nan_ok=True)
