"""DBSCAN clustering and obstacle boxes on planted clusters in (x, y, TTC)."""

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from faithpilot.pipeline.clustering import NOISE, cluster, core_labels_within_eps, dbscan
from faithpilot.pipeline.obstacles import Box, Cluster, detect_obstacles, join_silhouettes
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
    # Priority first: label 7 has mean TTC 1.5 s (its NaN member shapes the box but not the mean). No expansion:
    # only the priority cluster's is fitted, later (obstacles.fit_priority_expansion).
    assert obs == [Cluster(7, Box(100.0, 110.0, 10.0, 60.0), 1.5, 3), Cluster(4, Box(10.0, 20.0, 30.0, 40.0), 4.0, 3)]


def test_obstacles_on_planted_clusters_match_their_members():
    rng = np.random.default_rng(7)
    flow, ttc, truth = planted(rng)
    obs = detect_obstacles(flow, ttc, truth)
    assert [ob.label for ob in obs] == [0, 1, 2]  # by mean TTC 0.8, 6, 7
    for ob in obs:
        m = truth == ob.label
        assert ob.box.x_min_px == flow["x"][m].astype(float).min() and ob.box.y_max_px == flow["y"][m].astype(float).max()
        assert ob.mean_ttc_s == pytest.approx(ttc[m].mean(), rel=1e-12)
        assert ob.size == m.sum()


def test_all_nan_cluster_sorts_last_and_no_labels_is_empty():
    flow = make_flow([1, 2, 3], [1, 2, 3], [1, 1, 1], [0, 0, 0])
    obs = detect_obstacles(flow, np.array([np.nan, 9.0, np.nan]), np.array([0, 1, 0]))
    assert [ob.label for ob in obs] == [1, 0] and np.isnan(obs[1].mean_ttc_s)
    assert detect_obstacles(flow, np.ones(3), np.full(3, -1)) == []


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
    assert sum(ob.size for ob in obs) == (labels >= 0).sum() == sum(ob.size for ob in joined)
    for obstacles in (obs, joined):
        mean_ttc_s = np.array([ob.mean_ttc_s for ob in obstacles])
        assert (np.diff(mean_ttc_s[np.isfinite(mean_ttc_s)]) >= 0).all()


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


# ----- the grid DBSCAN against scikit-learn's ------------------------------------------------------------------------
def assert_same_dbscan(points, eps, labels, core, ref_labels, ref_core):
    """The same DBSCAN result up to border-point ties and label permutation: equal core sets, the same partition of
    the core points, the same noise, and every border point in a cluster with a core point within eps of it."""
    assert labels.shape == core.shape == ref_labels.shape == (points.shape[0],)
    differ = np.flatnonzero(core != ref_core)
    assert differ.size == 0, f"core points differ at {differ[:10]} (of {differ.size})"
    c, nc = np.flatnonzero(core), np.flatnonzero(~core)
    assert (labels[c] >= 0).all() and (ref_labels[c] >= 0).all()
    pairs = np.unique(np.c_[labels[c], ref_labels[c]], axis=0)
    assert len(pairs) == np.unique(labels[c]).size == np.unique(ref_labels[c]).size, "core partitions differ"
    assert np.array_equal(np.unique(labels[labels >= 0]), np.arange(np.unique(labels[c]).size))
    noise = labels[nc] == NOISE
    assert np.array_equal(noise, ref_labels[nc] == NOISE), "noise points differ"
    within = ((points[nc, None, :] - points[None, c, :]) ** 2).sum(axis=2) <= eps * eps
    assert np.array_equal(noise, ~within.any(axis=1)), "a point within eps of a core point is noise, or the reverse"
    own = (within & (labels[c][None, :] == labels[nc][:, None])).any(axis=1)
    assert own[~noise].all(), f"border points {nc[~noise & ~own][:10]} have no core point of their cluster within eps"


def random_scene(rng, eps, n_clumps=6, n_noise=150):
    """Clumps about eps wide, uniform noise, exact duplicates, and a lattice of points exactly eps apart (eps and the
    lattice are dyadic, so their distances are exact)."""
    parts = [rng.normal(rng.uniform(0, 2, 3), eps * rng.uniform(0.3, 1.5), (rng.integers(5, 120), 3))
             for _ in range(n_clumps)]
    parts.append(rng.uniform(0, 2, (n_noise, 3)))
    lattice = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), axis=-1).reshape(-1, 3) * eps + 3.0
    parts.append(lattice[rng.random(len(lattice)) < 0.7])
    points = np.concatenate(parts)
    points = np.concatenate([points, points[rng.integers(0, len(points), 40)]])  # duplicates
    return points[rng.permutation(len(points))]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("eps, min_samples", [(0.125, 5), (0.25, 20), (0.0625, 2), (0.5, 30)])
def test_grid_dbscan_matches_sklearn_on_random_scenes(seed, eps, min_samples):
    points = random_scene(np.random.default_rng(seed), eps)
    labels, core = dbscan(points, eps, min_samples, "grid")
    ref_labels, ref_core = dbscan(points, eps, min_samples, "sklearn")
    assert ref_core.any() and (~ref_core).any()
    assert_same_dbscan(points, eps, labels, core, ref_labels, ref_core)


def test_grid_dbscan_counts_points_exactly_eps_apart_and_duplicates():
    # A row of points 0.25 apart: each has 3 within eps (itself and both neighbours; the ends 2). Duplicates count.
    row = np.c_[np.arange(6) * 0.25, np.zeros(6), np.zeros(6)]
    labels, core = dbscan(row, 0.25, 3, "grid")
    assert core.tolist() == [False, True, True, True, True, False] and labels.tolist() == [0] * 6
    labels, core = dbscan(np.r_[row[:1], row[:1], row[3:4]], 0.25, 2, "grid")
    assert core.tolist() == [True, True, False] and labels.tolist() == [0, 0, NOISE]


@pytest.mark.parametrize("points", [np.zeros((0, 3)), np.zeros((1, 3)), np.ones((30, 3)),
                                    np.c_[np.zeros(50), np.zeros(50), np.linspace(0, 1e9, 50)]])
def test_grid_dbscan_degenerate_inputs_match_sklearn(points):
    # One spot, one point, none, and a spread too wide for eps-wide cells (the grid widens its cells).
    for eps, min_samples in ((0.1, 2), (3e7, 3)):
        assert_same_dbscan(points, eps, *dbscan(points, eps, min_samples, "grid"),
                           *dbscan(points, eps, min_samples, "sklearn"))


def test_same_dbscan_check_can_fail():
    points = random_scene(np.random.default_rng(9), 0.125)
    labels, core = dbscan(points, 0.125, 5, "sklearn")
    two = [np.flatnonzero(core & (labels == k))[0] for k in (0, 1)]
    border = np.flatnonzero(~core & (labels >= 0))[0]
    demoted, merged, stray = core.copy(), labels.copy(), labels.copy()
    demoted[two[0]] = False
    merged[labels == 1] = 0
    merged[labels > 1] -= 1
    stray[border] = next(k for k in range(labels.max() + 1) if k != labels[border]
                         and not (core & (labels == k) & (((points - points[border]) ** 2).sum(axis=1) <= 0.125 ** 2)).any())
    for bad_labels, bad_core, message in ((labels, demoted, "core points differ"), (merged, core, "partitions"),
                                          (stray, core, "border points")):
        with pytest.raises(AssertionError, match=message):
            assert_same_dbscan(points, 0.125, bad_labels, bad_core, labels, core)


def test_dbscan_backend_is_validated():
    with pytest.raises(ValueError, match="backend"):
        ClusteringSettings(backend="kdtree")
    with pytest.raises(ValueError, match="backend"):
        dbscan(np.zeros((3, 3)), 0.1, 2, "kdtree")


def _with_clustering(**update):
    from faithpilot.config import FaithpilotConfig

    config = FaithpilotConfig()
    pipeline = config.pipeline.model_copy(update={"clustering": config.pipeline.clustering.model_copy(update=update)})
    return config.model_copy(update={"pipeline": pipeline})


def _recorded_dbscan_calls(monkeypatch, events, imu, batch_us, config):
    """The (points, eps, min_samples) of every DBSCAN call of a pipeline run over the events."""
    import faithpilot.pipeline.clustering as clustering_mod
    from faithpilot.bench.batch import batches
    from faithpilot.pipeline.batch import PipelineState, run_batch

    calls = []

    def recording(points, eps, min_samples, backend):
        calls.append((points.copy(), eps, min_samples))
        return real(points, eps, min_samples, backend)

    real = clustering_mod.dbscan
    monkeypatch.setattr(clustering_mod, "dbscan", recording)
    state = PipelineState.create(config.pipeline, config.camera)
    t0, t1 = int(events["t_us"][0]), int(events["t_us"][-1]) + 1
    for _, batch in batches(events, t0, t1, batch_us):
        run_batch(batch, imu, state, config.pipeline)
    return calls


def test_grid_dbscan_matches_sklearn_on_the_features_of_a_simulated_approach(monkeypatch):
    from faithpilot.analytic_scene import ApproachScene, approach_events, still_imu
    from faithpilot.camera import CameraModel
    from faithpilot.config import FaithpilotConfig

    config = FaithpilotConfig()
    events = approach_events(CameraModel.from_settings(config.camera), ApproachScene(cell_px=8.0), 0, 300_000,
                             jitter_us=20.0, seed=1)
    calls = _recorded_dbscan_calls(monkeypatch, events, still_imu(0, 300_000), 20_000, config)
    assert len(calls) >= 10 and max(len(p) for p, _, _ in calls) >= 500
    for points, eps, min_samples in calls:
        assert_same_dbscan(points, eps, *dbscan(points, eps, min_samples, "grid"),
                           *dbscan(points, eps, min_samples, "sklearn"))


def test_grid_dbscan_matches_sklearn_on_the_features_of_a_real_recording(monkeypatch, shared_data):
    from faithpilot.types import IMU_DTYPE, make_events

    folder = shared_data / "real" / "davis240c_roll_disk"
    raw = np.loadtxt(folder / "events.txt", max_rows=60_000)
    events = make_events(np.rint(raw[:, 0] * 1e6).astype(np.int64), raw[:, 1], raw[:, 2], np.where(raw[:, 3] > 0, 1, -1))
    raw_imu = np.loadtxt(folder / "imu.txt")
    imu = np.zeros(len(raw_imu), dtype=IMU_DTYPE)
    imu["t_us"] = np.rint(raw_imu[:, 0] * 1e6)
    for k, name in enumerate(("ax_mps2", "ay_mps2", "az_mps2", "gx_radps", "gy_radps", "gz_radps")):
        imu[name] = raw_imu[:, k + 1]
    # 20 ms batches of ~2 000 events give 10-40 candidate vectors: smaller clusters than the default's too.
    clustered = 0
    for min_samples in (20, 4):
        calls = _recorded_dbscan_calls(monkeypatch, events, imu, 20_000, _with_clustering(min_samples=min_samples))
        assert len(calls) >= 10
        for points, eps, ms in calls:
            labels, core = dbscan(points, eps, ms, "grid")
            assert_same_dbscan(points, eps, labels, core, *dbscan(points, eps, ms, "sklearn"))
            clustered += core.any()
    assert clustered >= 5


def test_bench_batch_prints_both_backends_and_their_dbscan_times(capsys):
    import argparse

    from faithpilot.bench import batch as bench_batch

    args = argparse.Namespace(config=None, events=8_000, batch_ms=10.0, warmup=3, batches=2, seed=0, real=None,
                              calib=None, repeats=2)
    assert bench_batch.run(args) == 0
    out = capsys.readouterr().out
    assert "DBSCAN grid (configured)" in out and "DBSCAN sklearn" in out
    assert "4 timed batches (2 x 2 after 3 warm-up each)" in out
    # the baseline without the fit's load shedding (300 000 fits/s: 3 000 in a 10 ms batch), and both targets
    assert "without the fit's load shedding (flow.max_fits_per_s = 0; configured 300000/s at batch_ms 10)" in out
    assert "target: total <= 5 ms per batch (wall, median" in out
    assert "target: total <= 8 ms per batch (wall, p99)" in out
    rows = [line.split() for line in out.splitlines() if line.split()[-1:] in (["yes"], ["NO"])]
    assert [int(r[0]) for r in rows][:2] == [40, 400] and all(r[-1] == "yes" for r in rows), out


def _bench_batch_args(**overrides):
    import argparse

    args = dict(config=None, events=20_000, batch_ms=None, warmup=2, batches=3, seed=0, real=None, calib=None,
                repeats=1)
    return argparse.Namespace(**{**args, **overrides})


def test_bench_batch_times_the_batches_of_a_real_recording(capsys, shared_data):
    from faithpilot.bench import batch as bench_batch
    from faithpilot.event_io import read_any

    folder = shared_data / "real" / "davis240c_roll_disk"
    assert bench_batch.run(_bench_batch_args(real=str(folder), calib="200,200,133.7,89.1")) == 0
    out = capsys.readouterr().out
    # the flight's 20 ms batches of the recording itself: the timed ones (3 after 2 of warm-up) hold its events
    events, _, _ = read_any(folder)
    t0 = int(events["t_us"][0])
    counts = [int(((events["t_us"] >= t0 + k * 20_000) & (events["t_us"] < t0 + (k + 1) * 20_000)).sum())
              for k in (2, 3, 4)]
    assert f"per batch (median): events {int(np.median(counts))}," in out, out
    assert "3 timed batches (1 x 3 after 2 warm-up each)" in out and "20 ms batches of" in out
    assert "target: total <= 1.5 ms per batch" in out


def test_bench_batch_runs_a_recording_at_the_batch_length_it_cuts(capsys, shared_data):
    from faithpilot.bench import batch as bench_batch

    folder = shared_data / "real" / "davis240c_roll_disk"
    args = _bench_batch_args(real=str(folder), calib="200,200,133.7,89.1", batch_ms=10.0)
    assert bench_batch.run(args) == 0
    out = capsys.readouterr().out
    # 10 ms slices, and the pipeline (its fit's load shedding a rate per batch_ms) told they are 10 ms long
    assert "10 ms batches of" in out and "configured 300000/s at batch_ms 10)" in out, out


def test_bench_batch_refuses_fewer_than_one_repeat():
    import argparse

    import pytest

    from faithpilot.bench import batch as bench_batch

    parser = argparse.ArgumentParser()
    bench_batch.add_arguments(parser)
    assert parser.parse_args(["--repeats", "2"]).repeats == 2
    with pytest.raises(SystemExit):
        parser.parse_args(["--repeats", "0"])


def test_bench_batch_refuses_a_recording_it_cannot_time(capsys, tmp_path):
    from faithpilot.bench import batch as bench_batch

    assert bench_batch.run(_bench_batch_args(real=str(tmp_path / "absent"))) == 2
    assert "faithpilot bench batch:" in capsys.readouterr().err
    (tmp_path / "events.txt").write_text("0.000 10 10 1\n0.001 11 10 0\n0.030 12 10 1\n")
    assert bench_batch.run(_bench_batch_args(real=str(tmp_path), warmup=2)) == 2
    assert "not more than the 2 of the warm-up" in capsys.readouterr().err


def test_candidate_features_are_numpy_s_definition_bit_for_bit():
    # The kernel sums speeds and TTCs in numpy's pairwise order: the same candidates and float64 features as the
    # numpy expressions of the docstrings, also for constant speeds and TTCs (std 0), NaNs and ineligible vectors.
    from faithpilot.pipeline.clustering import candidate_features

    settings = ClusteringSettings()
    rng = np.random.default_rng(4)
    for trial in range(200):
        n = int(rng.integers(0, 2000))
        speed = np.full(n, 5.0) if trial % 4 == 0 else rng.standard_normal(n) * 50.0
        flow = make_flow(rng.uniform(0, W, n), rng.uniform(0, H, n), speed, rng.standard_normal(n) * 50.0)
        ttc = np.full(n, 1.5) if trial % 7 == 0 else rng.exponential(2.0, n)
        ttc[rng.random(n) < 0.1] = np.nan
        flow["x"][rng.random(n) < 0.02] = np.nan
        eligible = None if trial % 2 else rng.random(n) < 0.8
        idx, points = candidate_features(flow, ttc, settings, W, H, eligible)
        finite = np.flatnonzero(np.isfinite(ttc) & np.isfinite(flow["x"]) & np.isfinite(flow["y"])
                                & (True if eligible is None else eligible))
        speeds = np.hypot(flow["u"][finite].astype(float), flow["v"][finite].astype(float))
        want = finite[speeds <= speeds.mean() + settings.magnitude_outlier_std * speeds.std()] if finite.size else finite
        t = ttc[want]
        z = (t - t.mean()) / t.std() if t.size and t.std() > 0.0 else np.zeros_like(t)
        features = np.column_stack((flow["x"][want].astype(float) / W, settings.y_weight * flow["y"][want].astype(float) / H,
                                    settings.ttc_weight * z))
        assert np.array_equal(idx, want)
        assert points.shape == features.shape and points.tobytes() == features.tobytes()
