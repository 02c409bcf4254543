"""After warm_up, flying compiles nothing: every kernel the pipeline calls in flight is already loaded."""

import importlib
import pkgutil

import numpy as np
from numba.core.registry import CPUDispatcher

import faithpilot.pipeline
from faithpilot.bench.batch import ApproachScene, approach_events, still_imu
from faithpilot.config import FaithpilotConfig
from faithpilot.pipeline.batch import PipelineState, run_batch
from faithpilot.pipeline.warmup import warm_up


def _compiled_signatures():
    counts = {}
    for info in pkgutil.walk_packages(faithpilot.pipeline.__path__, "faithpilot.pipeline."):
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == info.name:
                counts[f"{info.name}.{name}"] = len(obj.signatures)
    return counts


def test_a_flight_after_warm_up_compiles_nothing():
    config = FaithpilotConfig()
    warm_up(config)
    before = _compiled_signatures()
    assert len(before) >= 8  # the walk found the kernels at all
    # A different flight: a faster approach, the camera rolling and pitching, 40 batches of 10 ms.
    state = PipelineState.create(config)
    scene = ApproachScene(speed_mps=3.0, pole_depth_m=3.0, wall_left_depth_m=5.0, wall_right_depth_m=9.0)
    events = approach_events(state.camera, scene, 0, 400_000, jitter_us=30.0, seed=5)
    imu = still_imu(0, 400_000)
    imu["gx_radps"] = np.linspace(-0.5, 0.5, len(imu))
    imu["gz_radps"] = 0.1
    for k in range(40):
        in_batch = (events["t_us"] >= k * 10_000) & (events["t_us"] < (k + 1) * 10_000)
        run_batch(events[in_batch], imu, state, config)
    for n in (0, 1, 2, 3):  # nearly empty batches (the camera covered, a dark room)
        run_batch(events[-n:] if n else events[:0], imu, state, config)
    after = _compiled_signatures()
    compiled_in_flight = {name: after[name] - before[name] for name in after if after[name] != before[name]}
    assert not compiled_in_flight, f"compiled during the flight, not by warm_up: {compiled_in_flight}"
