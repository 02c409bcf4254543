"""DBSCAN clustering and obstacle boxes on planted clusters in (x, y, TTC)."""

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from faithpilot.pipeline.clustering import cluster, core_labels_within_eps
from faithpilot.pipeline.obstacles import OBSTACLE_DTYPE, detect_obstacles, join_silhouettes
from faithpilot.pipeline.settings import ClusteringSettings, ObstacleSettings
from faithpilot.types import FLOW_DTYPE, make_flow

W, H = 240, 180

#: (x centre, y centre, TTC centre, count): a near pole, a far wall patch left, a far wall patch right.
BLOBS = [(70, 90, 0.8, 400), (20, 40, 6.0, 300), (200, 120, 7.0, 300)]


def planted(rng, blobs=BLOBS, noise=0):
    xs, ys, ts, truth = [], [], [], []
    for k, (cx, cy, ct, n) in enumerate(blobs):
        xs.append(rng.normal(cx, 6, n))
        ys.append(rng.normal(cy, 8, n))
        ts.append(rng.normal(ct, 0.1, n))
        truth.append(np.full(n, k))
    if noise:
        xs.append(rng.uniform(0, W, noise))
        ys.append(rng.uniform(0, H, noise))
        ts.append(rng.uniform(0.1, 10, noise))
        truth.append(np.full(noise, -1))
    x, y, t, truth = map(np.concatenate, (xs, ys, ts, truth))
    flow = make_flow(x, y, np.full(x.size, 50.0), np.zeros(x.size))
    return flow, t, truth


def assert_recovers(labels, truth, purity=0.97):
    found = set()
    for k in np.unique(truth[truth >= 0]):
        lab = labels[truth == k]
        values, counts = np.unique(lab[lab >= 0], return_counts=True)
        assert values.size, f"blob {k} not found"
        best = values[np.argmax(counts)]
        assert counts.max() >= purity * lab.size, f"blob {k}: only {counts.max()} of {lab.size} in cluster {best}"
        # No other blob shares that cluster.
        assert best not in found
        found.add(best)


@pytest.mark.parametrize("max_points", [100_000, 300])
def test_dbscan_finds_planted_clusters(max_points):
    rng = np.random.default_rng(3)
    flow, ttc, truth = planted(rng, noise=60)
    labels = cluster(flow, ttc, ClusteringSettings(max_points=max_points), W, H)
    assert_recovers(labels, truth)
    assert np.unique(labels[labels >= 0]).size == 3
    # Sparse uniform noise stays (mostly) noise.
    assert (labels[truth == -1] == -1).mean() > 0.7


def test_ttc_axis_separates_overlapping_image_regions():
    # Same image region, different TTC: only the TTC axis can split them (the reference's y-less 2-D space could
    # not split a pole from the floor below it, this one also needs TTC for depth).
    rng = np.random.default_rng(4)
    flow, ttc, truth = planted(rng, blobs=[(120, 90, 1.0, 300), (120, 90, 6.0, 300)])
    assert_recovers(cluster(flow, ttc, ClusteringSettings(), W, H), truth)
    merged = cluster(flow, ttc, ClusteringSettings(ttc_weight=0.0), W, H)
    assert np.unique(merged[merged >= 0]).size == 1


def test_nan_ttc_and_magnitude_outliers_are_noise():
    rng = np.random.default_rng(5)
    flow, ttc, truth = planted(rng)
    ttc[:10] = np.nan
    flow["u"][10:20] = 5000.0  # far above mean + 2 std
    labels = cluster(flow, ttc, ClusteringSettings(), W, H)
    assert (labels[:20] == -1).all()
    assert_recovers(labels[20:], truth[20:])


def test_constant_ttc_gives_no_nan_and_still_clusters_by_position():
    rng = np.random.default_rng(6)
    flow, ttc, truth = planted(rng, blobs=[(40, 90, 2.0, 200), (200, 90, 2.0, 200)])
    ttc[:] = 2.0
    assert_recovers(cluster(flow, ttc, ClusteringSettings(), W, H), truth)


def test_too_few_points_is_all_noise():
    flow = make_flow(np.arange(5.0), np.arange(5.0), np.ones(5), np.ones(5))
    assert (cluster(flow, np.ones(5), ClusteringSettings(), W, H) == -1).all()


def test_bad_input_is_a_clear_error():
    flow = make_flow([1.0], [1.0], [1.0], [1.0])
    with pytest.raises(ValueError, match="shape"):
        cluster(flow, np.ones(2), ClusteringSettings(), W, H)
    with pytest.raises(ValueError, match="image size"):
        cluster(flow, np.ones(1), ClusteringSettings(), 0, H)


def test_obstacles_boxes_and_mean_ttc_exact():
    flow = make_flow(
        x=[10, 20, 15, 100, 110, 105, 50],
        y=[30, 40, 35, 10, 60, 20, 50],
        u=[1] * 7,
        v=[0] * 7,
    )
    ttc = np.array([3.0, 4.0, 5.0, 1.0, 2.0, np.nan, 0.1])
    labels = np.array([4, 4, 4, 7, 7, 7, -1])
    obs = detect_obstacles(flow, ttc, labels)
    assert obs.dtype == OBSTACLE_DTYPE
    # Priority first: label 7 has mean TTC 1.5 s (its NaN member shapes the box but not the mean).
    assert obs["label"].tolist() == [7, 4]
    assert obs[0].tolist()[:7] == (7, 100.0, 110.0, 10.0, 60.0, 1.5, 3)
    assert obs[1].tolist()[:7] == (4, 10.0, 20.0, 30.0, 40.0, 4.0, 3)
    assert np.isnan(obs["foe_x_px"]).all()  # only a joined silhouette pair has an FOE of its own


def test_obstacles_on_planted_clusters_match_their_members():
    rng = np.random.default_rng(7)
    flow, ttc, truth = planted(rng)
    obs = detect_obstacles(flow, ttc, truth)
    assert obs["label"].tolist() == [0, 1, 2]  # by mean TTC 0.8, 6, 7
    for ob in obs:
        m = truth == ob["label"]
        assert ob["x_min_px"] == flow["x"][m].astype(float).min() and ob["y_max_px"] == flow["y"][m].astype(float).max()
        assert ob["mean_ttc_s"] == pytest.approx(ttc[m].mean(), rel=1e-12)
        assert ob["size"] == m.sum()


def test_all_nan_cluster_sorts_last_and_no_labels_is_empty():
    flow = make_flow([1, 2, 3], [1, 2, 3], [1, 1, 1], [0, 0, 0])
    obs = detect_obstacles(flow, np.array([np.nan, 9.0, np.nan]), np.array([0, 1, 0]))
    assert obs["label"].tolist() == [1, 0] and np.isnan(obs[1]["mean_ttc_s"])
    assert detect_obstacles(flow, np.ones(3), np.full(3, -1)).size == 0


_f = st.floats(allow_nan=True, allow_infinity=True, width=32)


@hsettings(max_examples=100, deadline=None)
@given(
    rows=st.lists(st.tuples(_f, _f, _f, _f, st.floats(allow_nan=True, allow_infinity=False)), max_size=60),
    same=st.booleans(),
    min_samples=st.integers(2, 5),
)
def test_property_cluster_obstacles_and_joins_never_raise(rows, same, min_samples):
    if same and rows:
        rows = rows[:1] * len(rows)
    flow = np.zeros(len(rows), dtype=FLOW_DTYPE)
    cols = list(zip(*rows)) if rows else [[]] * 5
    for name, col in zip("xyuv", cols):
        flow[name] = col
    # TTC as the TTC stage produces it: NaN or in (0, max_s].
    ttc = np.clip(np.abs(np.asarray(cols[4], dtype=float)), 1e-3, 10.0)
    with np.errstate(over="ignore", invalid="ignore"):
        labels = cluster(flow, ttc, ClusteringSettings(min_samples=min_samples, max_points=50), W, H)
        obs = detect_obstacles(flow, ttc, labels)
        joined = join_silhouettes(obs, flow, labels, ObstacleSettings(silhouette_min_vectors=1))
    assert labels.shape == flow.shape and (labels >= -1).all()
    assert obs["size"].sum() == (labels >= 0).sum() == joined["size"].sum()
    assert (np.diff(obs["mean_ttc_s"][np.isfinite(obs["mean_ttc_s"])]) >= 0).all()
    assert (np.diff(joined["mean_ttc_s"][np.isfinite(joined["mean_ttc_s"])]) >= 0).all()


def _brute_core_labels(points, cores, labels, eps):
    d2 = ((points[:, None, :] - cores[None, :, :]) ** 2).sum(axis=2)
    within = d2 <= eps * eps
    return within, np.where(within.any(axis=1), 0, -1)


@pytest.mark.parametrize("z_scale", [1.0, 1e7])  # 1e7: the grid widens its TTC cells to stay bounded
def test_core_assignment_matches_brute_force(z_scale):
    rng = np.random.default_rng(8)
    cores = rng.uniform(0, 1, (300, 3)) * [1, 1, z_scale]
    cores[:150, 2] = rng.uniform(0, 1, 150)  # a dense slab too, so both sparse and crowded cells occur
    points = rng.uniform(-0.3, 1.3, (2000, 3)) * [1, 1, 1]
    labels = rng.integers(0, 5, 300)
    got = core_labels_within_eps(points, cores, labels, 0.1)
    within, expect_noise = _brute_core_labels(points, cores, labels, 0.1)
    assert ((got == -1) == (expect_noise == -1)).all()
    hit = np.flatnonzero(got >= 0)
    assert hit.size > 100
    # Each assigned label belongs to some core within eps of the point.
    assert all(got[i] in labels[within[i]] for i in hit)
    assert (core_labels_within_eps(points, cores[:0], labels[:0], 0.1) == -1).all()


def test_y_weight_joins_the_fragments_of_an_upright_obstacle():
    from faithpilot.pipeline.clustering import cluster as _cluster
    from faithpilot.pipeline.settings import ClusteringSettings as _Settings
    from faithpilot.types import FLOW_DTYPE as _FLOW

    # Two 60-point columns at x = 120 px, y 0..59 and 90..149 px: a 31 px gap = 0.172 of the height, over eps 0.15;
    # weighted by 0.7 it is 0.121, under it. Every TTC equal (z-score 0), a far cluster at x 10 px for contrast.
    ys = np.r_[np.arange(60.0), 90.0 + np.arange(60.0)]
    flow = np.zeros(ys.size + 60, dtype=_FLOW)
    flow["x"][: ys.size] = 120.0
    flow["y"][: ys.size] = ys
    flow["x"][ys.size:] = 10.0
    flow["y"][ys.size:] = np.arange(60.0)
    flow["u"] = 100.0
    ttc = np.ones(flow.size)
    split = _cluster(flow, ttc, _Settings(eps=0.15, y_weight=1.0, max_points=1000), 240.0, 180.0)
    joined = _cluster(flow, ttc, _Settings(eps=0.15, y_weight=0.7, max_points=1000), 240.0, 180.0)
    assert split[0] >= 0 and split[0] != split[ys.size - 1]
    assert joined[0] >= 0 and joined[0] == joined[ys.size - 1]
    assert joined[-1] >= 0 and joined[-1] != joined[0]
