"""Load shedding of the plane fit (pipeline.flow.max_fits_per_batch): every event still stamps the time maps, only
an even stride of them is fitted, and each fitted vector is the one the full fit gives for that event."""

from __future__ import annotations

import numpy as np

from faithpilot.analytic_scene import ApproachScene, approach_events
from faithpilot.camera import CameraModel
from faithpilot.config import FaithpilotConfig
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.queues import DROPS


def test_a_fit_stride_stamps_every_event_and_fits_the_full_fits_vectors_of_its_events():
    config = FaithpilotConfig()
    camera = CameraModel.from_settings(config.camera)
    events = approach_events(camera, ApproachScene(speed_mps=3.0, pole_depth_m=3.0, cell_px=6.0), 0, 40_000,
                             jitter_us=20.0, seed=3)
    n = len(events)
    stride = 3
    # No burst rule: it reads the crossing times the fits leave, which the unfitted events do not refresh.
    full_settings = config.pipeline.flow.model_copy(update={"burst_gap_us": 0})
    strided_settings = full_settings.model_copy(update={"max_fits_per_batch": -(-n // stride)})
    full_state = FlowState.create(camera.width_px, camera.height_px)
    strided_state = FlowState.create(camera.width_px, camera.height_px)
    shed = DROPS["flow.fits_shed"]
    full = normal_flow(events, full_state, full_settings, camera)
    strided = normal_flow(events, strided_state, strided_settings, camera)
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


def test_no_cap_or_a_cap_above_the_batch_fits_every_event():
    config = FaithpilotConfig()
    camera = CameraModel.from_settings(config.camera)
    events = approach_events(camera, ApproachScene(), 0, 30_000, jitter_us=20.0, seed=1)
    outputs = []
    for cap in (0, len(events)):
        settings = config.pipeline.flow.model_copy(update={"max_fits_per_batch": cap})
        outputs.append(normal_flow(events, FlowState.create(camera.width_px, camera.height_px), settings, camera))
    assert len(outputs[0]) > 100 and np.array_equal(outputs[0], outputs[1])
