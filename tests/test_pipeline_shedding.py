"""Load shedding: at most pipeline.max_events_per_batch events per batch, pipeline.max_window_vectors vectors after
the flow window, foe.max_vectors vectors per FOE estimate and clustering.max_points vectors per DBSCAN, each excess
counted in the drop counters the status line shows."""

import numpy as np

from faithpilot.analytic_scene import ApproachScene, approach_events, still_imu
from faithpilot.bench.batch import batches
from faithpilot.camera import CameraModel
from faithpilot.config import FaithpilotConfig
from faithpilot.pipeline.batch import PipelineState, run_batch, shed_events
from faithpilot.pipeline.clustering import candidate_features, cluster
from faithpilot.pipeline.foe import estimate_flow
from faithpilot.pipeline.settings import ClusteringSettings, FoeSettings
from faithpilot.queues import DROPS
from faithpilot.types import make_events, make_flow

CONFIG = FaithpilotConfig()


def _with_cap(max_events=None, max_window_vectors=None):
    caps = {"max_events_per_batch": max_events, "max_window_vectors": max_window_vectors}
    update = {name: value for name, value in caps.items() if value is not None}
    return CONFIG.model_copy(update={"pipeline": CONFIG.pipeline.model_copy(update=update)})


def test_shed_events_keeps_an_even_stride_of_exactly_the_cap():
    n = 10_000
    events = make_events(np.arange(n) * 2, np.arange(n) % 240, np.arange(n) % 180, np.ones(n))
    before = DROPS["pipeline.events_shed"]
    kept = shed_events(events, 3_000)
    assert kept.size == 3_000 and DROPS["pipeline.events_shed"] - before == 7_000
    index = kept["t_us"] // 2
    # Even: the first event, then steps of 3 or 4 (10 000 / 3 000), in time order, the same on every call.
    assert index[0] == 0 and set(np.diff(index).tolist()) == {3, 4}
    assert np.array_equal(shed_events(events, 3_000), kept)
    assert shed_events(events, n) is events and DROPS["pipeline.events_shed"] - before == 14_000


def _dense_batch():
    """One 20 ms batch of ~4 000 events, 300 ms into an approach (the time maps warmed up by the batches before)."""
    camera = CameraModel.from_settings(CONFIG.camera)
    events = approach_events(camera, ApproachScene(cell_px=8.0), 0, 320_000, jitter_us=20.0, seed=1)
    return list(batches(events, 0, 320_000, 20_000)), still_imu(0, 320_000)


def _run(config, slices, imu):
    state = PipelineState.create(config.pipeline, config.camera)
    return [run_batch(batch, imu, state, config.pipeline) for _, batch in slices]


def test_run_batch_sheds_events_above_the_cap_and_reports_them():
    slices, imu = _dense_batch()
    sizes = [batch.size for _, batch in slices]
    assert min(sizes[5:]) > 3_000
    before = DROPS["pipeline.events_shed"]
    shed = _run(_with_cap(2_000), slices, imu)
    assert [r.events_in for r in shed] == sizes
    assert [r.events_shed for r in shed] == [max(0, n - 2_000) for n in sizes]
    assert DROPS["pipeline.events_shed"] - before == sum(r.events_shed for r in shed)
    assert all(r.events_kept <= 2_000 and r.flow.size <= 2_000 for r in shed)
    # The default cap is far above these batches: nothing is shed, and the results are those of no cap at all.
    default, uncapped = _run(CONFIG, slices, imu), _run(_with_cap(10_000_000), slices, imu)
    assert all(r.events_shed == 0 for r in default)
    for a, b in zip(default, uncapped):
        assert np.array_equal(a.flow, b.flow) and np.array_equal(a.labels, b.labels)
        assert a.decision.reason == b.decision.reason


def test_run_batch_sheds_window_vectors_above_the_cap_evenly():
    slices, imu = _dense_batch()
    uncapped = _run(_with_cap(max_window_vectors=10_000_000), slices, imu)
    window_sizes = [r.flow_derotated.size for r in uncapped]
    cap = 500
    assert max(window_sizes) > 2 * cap
    before = DROPS["pipeline.window_vectors_shed"]
    capped = _run(_with_cap(max_window_vectors=cap), slices, imu)
    assert [r.flow_derotated.size for r in capped] == [min(n, cap) for n in window_sizes]
    assert DROPS["pipeline.window_vectors_shed"] - before == sum(max(0, n - cap) for n in window_sizes)
    for full, kept in zip(uncapped, capped):
        # An even stride of the same window: the first vector and the newest ones are there, the flow itself unchanged.
        assert kept.flow_derotated["t_us"][0] == full.flow_derotated["t_us"][0]
        assert np.isin(kept.flow_derotated, full.flow_derotated).all()
    # Under the cap, the stages see the whole window.
    for full, kept in zip(uncapped, _run(_with_cap(max_window_vectors=max(window_sizes)), slices, imu)):
        assert np.array_equal(full.flow_derotated, kept.flow_derotated) and full.decision.reason == kept.decision.reason


def test_foe_and_clustering_count_the_vectors_beyond_their_caps():
    rng = np.random.default_rng(2)
    n = 3_000
    flow = make_flow(rng.uniform(0, 240, n), rng.uniform(0, 180, n), rng.normal(0, 50, n), rng.normal(0, 50, n))
    before = DROPS.copy()
    estimate_flow(flow, FoeSettings(max_vectors=2_000), 0)
    assert DROPS["foe.vectors_shed"] - before["foe.vectors_shed"] == n - 2_000
    estimate_flow(flow, FoeSettings(max_vectors=n), 0)
    assert DROPS["foe.vectors_shed"] - before["foe.vectors_shed"] == n - 2_000
    # Clustering: of the candidates, all but DBSCAN's even sample of at most max_points (here 1 in 3).
    ttc_s = rng.uniform(0.5, 5.0, n)
    settings = ClusteringSettings(max_points=1_000)
    candidates = candidate_features(flow, ttc_s, settings, 240, 180)[0].size
    assert 2_000 < candidates <= n
    cluster(flow, ttc_s, settings, 240, 180)
    assert DROPS["clustering.vectors_shed"] - before["clustering.vectors_shed"] == candidates - len(range(0, candidates, 3))
