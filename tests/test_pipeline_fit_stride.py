"""Load shedding of the plane fit (pipeline.flow.max_fits_per_s): every event still stamps the time maps, only an
even stride of them is fitted, each fitted vector is the one the full fit gives for that event, and the cap is the
rate times the batch's length."""

from __future__ import annotations

import numpy as np

from faithpilot.analytic_scene import ApproachScene, approach_events
from faithpilot.camera import CameraModel
from faithpilot.config import FaithpilotConfig
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.queues import DROPS


def _dense_approach(end_us: int, seed: int):
    """(config, camera, events): the default config and a close, fast approach's events over [0, end_us)."""
    config = FaithpilotConfig()
    camera = CameraModel.from_settings(config.camera)
    events = approach_events(camera, ApproachScene(speed_mps=3.0, pole_depth_m=3.0, cell_px=6.0), 0, end_us,
                             jitter_us=20.0, seed=seed)
    return config, camera, events


def test_a_fit_stride_stamps_every_event_and_fits_the_full_fits_vectors_of_its_events():
    config, camera, events = _dense_approach(40_000, seed=3)
    n = len(events)
    stride = 3
    # No burst rule: it reads the crossing times the fits leave, which the unfitted events do not refresh.
    full_settings = config.pipeline.flow.model_copy(update={"burst_gap_us": 0})
    # A 40 ms batch: the rate that allows ceil(n / stride) fits in it.
    strided_settings = full_settings.model_copy(update={"max_fits_per_s": -(-n // stride) * 1000 / 40})
    full_state = FlowState.create(camera.width_px, camera.height_px)
    strided_state = FlowState.create(camera.width_px, camera.height_px)
    shed = DROPS["flow.fits_shed"]
    full = normal_flow(events, full_state, full_settings.model_copy(update={"max_fits_per_s": 0.0}), camera, 40.0)
    strided = normal_flow(events, strided_state, strided_settings, camera, 40.0)
    assert np.array_equal(strided_state.sae_us, full_state.sae_us)  # every event stamped its pixel
    assert DROPS["flow.fits_shed"] - shed == n - -(-n // stride)
    ux, uy = camera.undistortion_table_px
    fitted = events[::stride]
    fitted_keys = set(zip(fitted["t_us"].tolist(), ux[fitted["x"], fitted["y"]].astype(np.float32).tolist(),
                          uy[fitted["x"], fitted["y"]].astype(np.float32).tolist()))
    full_rows = {(int(f["t_us"]), float(f["x"]), float(f["y"])): (float(f["u"]), float(f["v"])) for f in full}
    expected = {key: uv for key, uv in full_rows.items() if key in fitted_keys}
    got = {(int(f["t_us"]), float(f["x"]), float(f["y"])): (float(f["u"]), float(f["v"])) for f in strided}
    assert len(expected) > 100 and got == expected


def test_no_cap_a_cap_above_the_batch_or_no_batch_length_fits_every_event():
    config = FaithpilotConfig()
    camera = CameraModel.from_settings(config.camera)
    events = approach_events(camera, ApproachScene(), 0, 30_000, jitter_us=20.0, seed=1)
    outputs = []
    low = len(events) * 1000 / 30 / 4  # a quarter of the events' own rate
    for rate, batch_ms in ((0.0, 30.0), (len(events) * 1000 / 30, 30.0), (low, None)):
        settings = config.pipeline.flow.model_copy(update={"max_fits_per_s": rate})
        outputs.append(normal_flow(events, FlowState.create(camera.width_px, camera.height_px), settings, camera,
                                   batch_ms))
    assert len(outputs[0]) > 100
    assert np.array_equal(outputs[0], outputs[1]) and np.array_equal(outputs[0], outputs[2])


def test_the_cap_is_the_rate_times_the_batch_length():
    config, camera, events = _dense_approach(20_000, seed=5)
    n = len(events)
    # ceil(n / 4) fits per 20 ms.
    settings = config.pipeline.flow.model_copy(update={"max_fits_per_s": -(-n // 4) * 1000 / 20})
    shed = []
    for batch_ms in (20.0, 40.0):
        before = DROPS["flow.fits_shed"]
        normal_flow(events, FlowState.create(camera.width_px, camera.height_px), settings, camera, batch_ms)
        shed.append(DROPS["flow.fits_shed"] - before)
    # 20 ms: a quarter of the events fitted (stride 4); 40 ms allows twice as many (stride 2).
    assert shed == [n - -(-n // 4), n - -(-n // 2)]
