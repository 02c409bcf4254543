"""run_batch: an analytic approach to a pole in front of a stepped wall, the stage wiring, and odd batches."""

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

import faithpilot.pipeline.batch as batch_mod
from faithpilot.bench.batch import ApproachScene, approach_events, batches, still_imu
from faithpilot.camera import CameraModel
from faithpilot.config import FaithpilotConfig, parse_config
from faithpilot.pipeline.batch import STAGES, PipelineState, run_batch
from faithpilot.pipeline.decision import Cause, DecisionState
from faithpilot.pipeline.settings import FoeInBoxSettings
from faithpilot.types import FLOW_DTYPE, empty_events, empty_imu, make_events

CONFIG = FaithpilotConfig()
#: The reference's hit test: any point estimate.
POINT_TEST = FoeInBoxSettings(hit_test="point")
CAMERA = CameraModel.from_settings(CONFIG.camera)
#: Pole straddling the course 2 m ahead (TTC 1 s at t = 0), wall 6 m ahead on the left, 12 m on the right.
SCENE = ApproachScene(speed_mps=2.0, pole_x_m=(-0.3, 0.1), pole_depth_m=2.0, wall_left_depth_m=6.0,
                      wall_right_depth_m=12.0, cell_px=8.0)
WARMUP_US, END_US = 300_000, 500_000


def _fly_approach(config):
    events = approach_events(CAMERA, SCENE, 0, END_US, jitter_us=20.0, seed=1)
    imu = still_imu(0, END_US)
    state = PipelineState.create(config.pipeline, config.camera)
    results = []
    for t_us, batch in batches(events, 0, END_US, int(config.pipeline.batch_ms * 1000)):
        if t_us == WARMUP_US:
            # The far wall (TTC 6 s) shows flow only once its texture has moved: judge decisions after warm-up.
            state.decision = DecisionState()
        results.append((t_us, run_batch(batch, imu, state, config.pipeline)))
    return [(t, r) for t, r in results if t >= WARMUP_US]


@pytest.fixture(scope="module")
def approach():
    return _fly_approach(CONFIG)


def _reference_decision_config():
    decision = CONFIG.pipeline.decision.model_copy(update={"foe_in_box": POINT_TEST, "consecutive_batches": 2})
    return CONFIG.model_copy(update={"pipeline": CONFIG.pipeline.model_copy(update={"decision": decision})})


def test_approach_to_pole_collides_and_rolls_to_the_farther_side(approach):
    decisions = [r.decision for _, r in approach]
    needed = CONFIG.pipeline.decision.consecutive_batches
    assert decisions[-1].collision, decisions[-1].reason
    # The right half of the wall is twice as far as the left: roll right (+1), and never left.
    assert decisions[-1].roll_direction == +1, decisions[-1].reason
    assert all(d.roll_direction >= 0 for d in decisions), [d.reason for d in decisions]
    # A collision takes `needed` consecutive hits: the first needed - 1 batches after the reset cannot be one.
    assert not any(d.collision for d in decisions[: needed - 1])
    # The whole feasible FOE region must lie in the widened pole box: a batch whose region pokes out (by a pixel,
    # here, once) restarts the count, so allow one such restart on top of the first needed - 1 batches.
    assert sum(d.collision for d in decisions) >= len(decisions) - 2 * needed, [d.reason for d in decisions]
    # Once collided it stays collided for the last few batches (the pole only gets closer).
    assert all(d.collision for d in decisions[-needed:]), [d.reason for d in decisions]


def test_approach_with_the_reference_point_test_collides_on_nearly_every_batch():
    decisions = [r.decision for _, r in _fly_approach(_reference_decision_config())]
    assert not decisions[0].collision
    assert sum(d.collision for d in decisions) >= len(decisions) - 2
    # Any point counts, so the roll follows each batch's FOE: it may land a pixel on the wrong side of the box centre
    # once (the default region test above never rolls left).
    assert sum(d.roll_direction < 0 for d in decisions) <= 1, [d.reason for d in decisions]


def test_approach_priority_obstacle_is_the_pole_with_its_true_ttc(approach):
    for t_us, r in approach[-3:]:
        pole = r.obstacles[0]
        true_ttc_s = SCENE.ttc_s(t_us + 10_000)["pole"]
        assert pole.mean_ttc_s == pytest.approx(true_ttc_s, rel=0.2)
        # The pole covers undistorted x from cx + fx * (-0.3 / Z) to cx + fx * (0.1 / Z); its box must overlap it.
        z_m = SCENE.pole_depth_m - SCENE.speed_mps * t_us * 1e-6
        x0, x1 = CAMERA.cx_px - CAMERA.fx_px * 0.3 / z_m, CAMERA.cx_px + CAMERA.fx_px * 0.1 / z_m
        assert pole.box.x_min_px < x1 and pole.box.x_max_px > x0
        assert pole.box.x_max_px < x1 + 10
    foe_x = np.median([r.foe.x_px for _, r in approach])
    assert foe_x == pytest.approx(CAMERA.cx_px, abs=15)


def test_stage_times_and_counts_are_reported(approach):
    _, r = approach[-1]
    assert set(r.stage_times_s) == {*STAGES, "total"}
    assert r.stage_times_s["total"] >= sum(r.stage_times_s[s] for s in STAGES) - 1e-9
    assert r.events_in > r.events_kept > 0 and r.flow.size > 100
    assert r.ttc_s.shape == r.labels.shape == r.flow_derotated.shape
    np.testing.assert_array_equal(r.omega_cam_radps, np.zeros(3))


def test_wiring_with_stub_stages(monkeypatch):
    calls = []
    sentinel_flow = np.zeros(3, dtype=FLOW_DTYPE)
    derotated = sentinel_flow.copy()
    derotated["x"] = [1, 2, 3]

    def stub(name, value):
        def f(*args, **kwargs):
            calls.append((name, args))
            return value(*args) if callable(value) else value
        return f

    foe = batch_mod.FoeResult(5.0, 6.0, 1.0, True, None, "faith", False, 3)
    monkeypatch.setattr(batch_mod, "filter_noise", stub("noise", lambda ev, *_: ev[:1]))
    monkeypatch.setattr(batch_mod, "normal_flow", stub("flow", sentinel_flow))
    monkeypatch.setattr(batch_mod, "camera_rates_radps", stub("rates", np.array([0.1, 0.2, 0.3])))
    monkeypatch.setattr(batch_mod, "derotate", stub("derotate", derotated))
    monkeypatch.setattr(batch_mod, "estimate_flow", stub("foe", foe))
    monkeypatch.setattr(batch_mod, "time_to_contact", stub("ttc", np.ones(3)))
    monkeypatch.setattr(batch_mod, "cluster", stub("cluster", np.zeros(3, dtype=np.int64)))

    # One batch's flow through the stages (the flow window has its own tests: tests/test_flow_window.py).
    config = parse_config({"pipeline": {"foe": {"seed": 100}, "flow_window_ms": 0.0}})
    state = PipelineState.create(config.pipeline, config.camera)
    events = make_events([30, 10, 20], [5, 6, 7], [5, 6, 7], [1, -1, 1])
    r = run_batch(events, empty_imu(), state, config.pipeline)
    run_batch(events, empty_imu(), state, config.pipeline)

    names = [c[0] for c in calls]
    assert names[:7] == ["noise", "flow", "rates", "derotate", "foe", "ttc", "cluster"]
    args = dict((c[0], c[1]) for c in calls[:7])
    assert args["noise"][0]["t_us"].tolist() == [10, 20, 30]  # sorted before the time-ordered stages
    assert args["rates"][1:3] == (10, 30)  # the batch's time span
    assert args["foe"][0] is derotated and args["foe"][2] == 100  # derotated flow, seed = base + batch index
    second_foe_call = [c for c in calls if c[0] == "foe"][1]
    assert second_foe_call[1][2] == 101
    assert args["ttc"][0] is derotated and args["ttc"][1:3] == (5.0, 6.0)
    assert r.flow is sentinel_flow and r.flow_derotated is derotated
    np.testing.assert_array_equal(r.omega_cam_radps, [0.1, 0.2, 0.3])
    assert len(r.obstacles) == 1 and r.obstacles[0].mean_ttc_s == 1.0
    assert r.events_in == 3 and r.events_kept == 1


def test_derotation_disabled_passes_flow_through(monkeypatch):
    monkeypatch.setattr(batch_mod, "derotate", lambda *a: pytest.fail("derotate called while disabled"))
    config = parse_config({"pipeline": {"derotation": {"enabled": False}, "flow_window_ms": 0.0}})
    events = approach_events(CAMERA, SCENE, 0, 60_000, seed=2)
    state = PipelineState.create(config.pipeline, config.camera)
    for _, b in batches(events, 0, 60_000, 20_000):
        r = run_batch(b, still_imu(0, 60_000), state, config.pipeline)
    assert r.flow_derotated is r.flow and r.flow.size > 0


def test_kalman_path_and_empty_batch():
    config = parse_config({"pipeline": {"foe": {"kalman_enabled": True}, "decision": {"warmup_ms": 0.0},
                                        "flow_window_ms": 0.0}})
    state = PipelineState.create(config.pipeline, config.camera)
    assert state.foe_tracker is not None
    events = approach_events(CAMERA, SCENE, 0, 100_000, seed=3)
    for _, b in batches(events, 0, 100_000, 20_000):
        r = run_batch(b, still_imu(0, 100_000), state, config.pipeline)
    assert np.isfinite(r.foe.x_px) and state.foe_tracker.state is not None
    r = run_batch(empty_events(), empty_imu(), state, config.pipeline)
    assert not r.decision.collision and r.decision.cause is Cause.NO_FLOW
    assert r.events_in == 0 and r.flow.size == 0 and not r.obstacles


_event = st.tuples(
    st.integers(0, 200_000), st.integers(0, 400), st.integers(0, 300), st.sampled_from([-1, 1])
)


@hsettings(max_examples=40, deadline=None)
@given(rows=st.lists(_event, max_size=60), same_pixel=st.booleans(), imu_n=st.integers(0, 3))
def test_property_run_batch_never_raises(rows, same_pixel, imu_n):
    if same_pixel and rows:
        rows = [(t, rows[0][1], rows[0][2], p) for t, _, _, p in rows]
    cols = list(zip(*rows)) if rows else [[], [], [], []]
    events = make_events(*cols)
    imu = empty_imu(imu_n)
    imu["t_us"] = np.arange(imu_n) * 1000
    r = run_batch(events, imu, PipelineState.create(CONFIG.pipeline, CONFIG.camera), CONFIG.pipeline)
    assert r.decision.reason and r.decision.roll_direction in (-1, 0, 1)
    assert not r.decision.collision  # one fresh batch can never make two consecutive hits


def test_no_collision_while_the_event_stream_warms_up():
    # The reference decision (point test, 2 hits) collides on the approach as soon as it has flow; the warm-up holds
    # it off for the first warmup_ms of events, whose time surfaces are still filling.
    def first_collision_us(warmup_ms):
        decision = CONFIG.pipeline.decision.model_copy(update={"foe_in_box": POINT_TEST, "consecutive_batches": 2,
                                                               "warmup_ms": warmup_ms})
        config = CONFIG.model_copy(update={"pipeline": CONFIG.pipeline.model_copy(update={"decision": decision})})
        events = approach_events(CAMERA, SCENE, 0, 300_000, jitter_us=20.0, seed=1)
        state = PipelineState.create(config.pipeline, config.camera)
        for t_us, batch in batches(events, 0, 300_000, int(config.pipeline.batch_ms * 1000)):
            result = run_batch(batch, still_imu(0, 300_000), state, config.pipeline)
            if result.decision.collision:
                return t_us, result.decision.reason
            if t_us < warmup_ms * 1000 - 20_000:
                assert result.decision.cause is Cause.WARMING_UP, (t_us, result.decision.reason)
        return None, ""

    cold_us, _ = first_collision_us(0.0)
    warm_us, reason = first_collision_us(200.0)
    assert cold_us is not None and cold_us < 200_000
    assert warm_us is not None and warm_us >= 200_000, reason


def test_warm_up_restarts_after_a_gap_in_the_events():
    state = PipelineState.create(CONFIG.pipeline, CONFIG.camera)
    stream = lambda t0_us: make_events(np.arange(t0_us, t0_us + 20_000, 1000), [5] * 20, [5] * 20, [1] * 20)
    assert state.warming_up(empty_events(), 200_000)  # nothing seen yet
    assert [state.warming_up(stream(t), 200_000) for t in range(0, 240_000, 20_000)][-3:] == [True, False, False]
    assert state.warming_up(stream(500_000), 200_000)  # 280 ms without an event: the surfaces are stale


def test_a_camera_clock_reset_starts_the_time_maps_afresh():
    """Issue 16 item 10: after a replug the stream restarts near 0 against time maps holding the old stream's times
    (the noise filter and the plane fit then see every new event as older than its neighbours)."""
    events = approach_events(CAMERA, SCENE, 0, 200_000, jitter_us=20.0, seed=1)
    imu = still_imu(0, 200_000)
    state = PipelineState.create(CONFIG.pipeline, CONFIG.camera)
    for _, batch in batches(events, 0, 200_000, 20_000):
        run_batch(batch, imu, state, CONFIG.pipeline)
    # The camera comes back: the same scene, its clock from 0 again (as the first 100 ms, shifted by 1 ms).
    replug = approach_events(CAMERA, SCENE, 0, 100_000, jitter_us=20.0, seed=2)
    replug["t_us"] += 1_000
    imu_replug = still_imu(0, 100_000)
    fresh = PipelineState.create(CONFIG.pipeline, CONFIG.camera)
    resets = state.resets
    for _, batch in batches(replug, 1_000, 101_000, 20_000):
        after = run_batch(batch, imu_replug, state, CONFIG.pipeline)
        alone = run_batch(batch, imu_replug, fresh, CONFIG.pipeline)
        # What the maps give is what a fresh pipeline gives (the FOE draws other seeds: the counter goes on).
        assert after.events_kept == alone.events_kept > 0
        assert np.array_equal(after.flow, alone.flow) and after.decision == alone.decision
    assert state.resets == resets + 1 and len(after.flow) > 0
