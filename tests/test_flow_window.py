"""The flow window of the stages after derotation: this batch only at 0, else the vectors of the last window_ms."""

import numpy as np

from faithpilot.config import FaithpilotConfig
from faithpilot.pipeline.batch import Pipeline
from faithpilot.pipeline.flow_window import FlowWindow
from faithpilot.types import FLOW_DTYPE


def batch(t0_us: int, n: int = 5) -> np.ndarray:
    flow = np.zeros(n, dtype=FLOW_DTYPE)
    flow["t_us"] = t0_us + np.arange(n) * 4_000  # a 20 ms batch
    return flow


def test_zero_window_is_this_batch_only():
    window = FlowWindow()
    first, second = batch(0), batch(20_000)
    assert window.push(first, 0.0) is first
    assert window.push(second, 0.0) is second


def test_the_window_keeps_the_vectors_of_the_last_window_ms():
    window = FlowWindow()
    for k in range(5):
        out = window.push(batch(k * 20_000), 50.0)
    # newest vector at 96 ms: the window (46, 96] ms, from the batches at 40, 60 and 80 ms
    expected = np.concatenate([batch(40_000), batch(60_000), batch(80_000)])["t_us"]
    assert np.array_equal(out["t_us"], expected[expected > 46_000])


def test_the_window_is_the_masked_concatenation_of_unordered_batches():
    # Vectors out of time order inside a batch (an old one behind new ones): each kept or cut on its own time, in
    # batch and vector order, as a mask over the concatenated batches keeps them; a fresh array every push.
    rng = np.random.default_rng(2)
    window, kept = FlowWindow(), []
    for k in range(12):
        flow = batch(k * 20_000, 8)
        flow["t_us"] = rng.permutation(flow["t_us"]) - rng.integers(0, 30_000, 8)
        flow["x"] = rng.random(8)
        kept.append(flow)
        out = window.push(flow, 50.0)
        joined = np.concatenate(kept)
        expected = joined[joined["t_us"] > int(flow["t_us"].max()) - 50_000]
        assert out.dtype == FLOW_DTYPE and out.tobytes() == expected.tobytes() and out is not flow


def test_an_empty_batch_keeps_the_window_and_a_pause_empties_it():
    window = FlowWindow()
    window.push(batch(0), 100.0)
    assert window.push(batch(20_000, 0), 100.0).size == 5
    assert window.push(batch(500_000), 100.0).size == 5  # only the new batch: the old one is 500 ms old


def test_the_pipeline_runs_its_later_stages_on_the_window():
    from faithpilot.analytic_scene import ApproachScene, approach_events, still_imu
    from faithpilot.camera import CameraModel

    config = FaithpilotConfig()
    assert config.pipeline.flow_window_ms == 100.0  # the default
    single_batch = config.pipeline.model_copy(update={"flow_window_ms": 0.0})
    windowed, single = Pipeline(config.pipeline, config.camera), Pipeline(single_batch, config.camera)
    events = approach_events(CameraModel.from_settings(config.camera), ApproachScene(), 0, 400_000, jitter_us=20.0)
    imu = still_imu(0, 400_000)
    sizes = []
    for t0 in range(0, 400_000, 20_000):
        lo, hi = np.searchsorted(events["t_us"], [t0, t0 + 20_000])
        w, s = windowed(events[lo:hi], imu), single(events[lo:hi], imu)
        assert np.array_equal(w.flow, s.flow)  # the plane fit itself is the same
        assert w.ttc_s.size == w.flow_derotated.size == w.labels.size
        if w.flow_derotated.size:
            assert np.ptp(w.flow_derotated["t_us"]) < 100_000
        sizes.append((w.flow_derotated.size, s.flow_derotated.size))
    # from the sixth batch on, the window holds five batches' vectors
    assert all(wn > 3 * sn > 0 for wn, sn in sizes[6:])
