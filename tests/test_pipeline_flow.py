import numpy as np
import pytest
from hypothesis import given, settings as hsettings
from hypothesis import strategies as st

from edges import moving_edges
from faithpilot.camera import CameraModel
from faithpilot.pipeline.flow import FlowState, normal_flow
from faithpilot.pipeline.noise import NEVER_US
from faithpilot.pipeline.settings import FlowSettings
from faithpilot.queues import DROPS
from faithpilot.types import FLOW_DTYPE, empty_events, make_events

CAMERA = CameraModel()
SETTINGS = FlowSettings()
#: The burst rule on (the default), and off.
BURST = FlowSettings(burst_gap_us=15_000)
NO_BURST = FlowSettings(burst_gap_us=0)


def flow_of(events, settings=SETTINGS, state=None):
    state = state or FlowState.create(CAMERA.width_px, CAMERA.height_px)
    return normal_flow(events, state, settings, CAMERA)


def errors(flow, normal_angle_rad, speed_px_per_s):
    """Relative speed error and direction error (degrees) of each vector against the true normal flow."""
    speed = np.hypot(flow["u"], flow["v"])
    angle = np.arctan2(flow["v"], flow["u"])
    angle_err = np.degrees(np.abs(np.angle(np.exp(1j * (angle - normal_angle_rad)))))
    return np.abs(speed - speed_px_per_s) / speed_px_per_s, angle_err


def edge_events(angle_deg, speed, travel_px=40.0, jitter_us=None, seed=0):
    # Jitter of 2 % of the time an edge takes per pixel, at least 5 us: "a little", scale-free across speeds.
    jitter = max(5.0, 0.02e6 / speed) if jitter_us is None else jitter_us
    return moving_edges(CAMERA, np.radians(angle_deg), speed, int(travel_px / speed * 1e6), jitter_us=jitter, seed=seed)


def test_state_starts_empty():
    state = FlowState.create(240, 180)
    assert state.sae_us.shape == (2, 240, 180) and (state.sae_us == NEVER_US).all()
    assert state.seen_us.shape == (2, 240, 180) and (state.seen_us == NEVER_US).all()
    assert state.sweep_us.shape == (2, 240, 180) and (state.sweep_us == 0.0).all()


@pytest.mark.parametrize("speed", [20.0, 50.0, 300.0, 1500.0])
def test_a_high_contrast_edge_that_fires_several_events_per_pixel_is_measured_at_its_speed(speed):
    # Five events per crossing, spread over the time the edge takes to sweep a pixel (a brightness step of five
    # contrast thresholds): each pixel is dated by the first of them, as if it had fired once.
    events = moving_edges(CAMERA, np.radians(30.0), speed, int(30.0 / speed * 1e6), jitter_us=20.0, seed=2,
                          events_per_crossing=5)
    speed_err, angle_err = errors(flow_of(events, BURST), np.radians(30.0), speed)
    assert np.median(speed_err) < 0.03 and np.median(angle_err) < 3.0


def test_without_the_burst_rule_a_slow_high_contrast_edge_comes_out_too_fast():
    events = moving_edges(CAMERA, np.radians(30.0), 50.0, 600_000, jitter_us=20.0, seed=2, events_per_crossing=5)
    stamped_by_the_last = flow_of(events, NO_BURST)
    speed = np.hypot(stamped_by_the_last["u"], stamped_by_the_last["v"])
    assert np.median(speed) > 1.15 * 50.0


def test_the_burst_rule_keeps_a_fast_textures_next_edge():
    # 16 px stripes at 1500 px/s: a pixel's next same-polarity edge comes 10.7 ms after the last, inside
    # burst_gap_us (15 ms) but many sweep times (0.7 ms) later: a new crossing, fitted.
    events = moving_edges(CAMERA, np.radians(30.0), 1500.0, 40_000, jitter_us=5.0, seed=2)
    flow = flow_of(events, BURST)
    assert len(flow) > 0.6 * len(events)
    assert np.median(errors(flow, np.radians(30.0), 1500.0)[0]) < 0.03


@pytest.mark.parametrize(
    "angle_deg, speed",
    [(0, 300), (17, 1500), (45, 80), (90, 600), (133, 3000), (200, 1000), (260, 150), (321, 2200)],
)
def test_moving_edge_normal_flow_matches_truth(angle_deg, speed):
    events = edge_events(angle_deg, speed, seed=angle_deg)
    flow = flow_of(events)
    assert flow.dtype == FLOW_DTYPE
    # Most events give a vector: the first passage of each edge and patches crossed by two edges are the losses.
    assert len(flow) > 0.6 * len(events)
    speed_err, angle_err = errors(flow, np.radians(angle_deg), speed)
    assert np.median(speed_err) < 0.05 and np.median(angle_err) < 5.0
    assert np.mean((speed_err < 0.05) & (angle_err < 5.0)) > 0.9


def test_noise_free_edge_is_nearly_exact():
    flow = flow_of(edge_events(30, 700, jitter_us=0))
    speed_err, angle_err = errors(flow, np.radians(30), 700)
    assert np.median(speed_err) < 1e-3 and np.median(angle_err) < 0.1


def test_positions_are_undistorted_pixels_of_the_event():
    events = edge_events(60, 500)
    flow = flow_of(events)
    ux, uy = CAMERA.undistortion_table_px
    table = set(zip(ux.ravel().tolist(), uy.ravel().tolist()))
    assert all((fx, fy) in table for fx, fy in zip(flow["x"].tolist(), flow["y"].tolist()))
    # The barrel distortion's corners undistort well outside the raw sensor, and border pixels give flow too.
    assert flow["x"].min() < -20 and flow["y"].max() > CAMERA.height_px + 5
    assert set(flow["t_us"].tolist()) <= set(events["t_us"].tolist())


def test_gap_cut_rejects_the_previous_edge():
    # Same-polarity edges 8 px apart: each patch still holds the previous edge's times ahead of the current one.
    events = moving_edges(CAMERA, 0.5, 800, 40_000, period_px=8.0, jitter_us=10, seed=4)
    with_cut = errors(flow_of(events), 0.5, 800)[0]
    without_cut = errors(flow_of(events, FlowSettings(gap_factor=100.0, outlier_refits=0, max_nmse=10.0, min_plane_r2=0.0)),
                         0.5, 800)[0]
    assert np.median(with_cut) < 0.05
    assert np.median(without_cut) > 0.1


def test_state_carries_across_batches():
    events = edge_events(75, 900)
    whole = flow_of(events)
    state = FlowState.create(240, 180)
    parts = np.concatenate([flow_of(events[i : i + 5000], state=state) for i in range(0, len(events), 5000)])
    assert np.array_equal(parts, whole)


def test_polarities_use_separate_surfaces():
    # Alternating ON/OFF edges 8 px apart: on its own polarity's surface each edge sees only itself; relabelled to
    # one polarity, the edge half a period back sits in every patch and most fits fail.
    events = edge_events(10, 400, jitter_us=0)
    one_polarity = events.copy()
    one_polarity["p"] = -1
    separate = flow_of(events)
    merged = flow_of(one_polarity)
    assert np.median(errors(separate, np.radians(10), 400)[0]) < 0.01
    assert len(separate) > 0.9 * len(events)
    assert len(merged) < 0.5 * len(separate)


def test_out_of_range_and_out_of_order_are_counted():
    before = dict(DROPS)
    ev = make_events([10, 5, 20, 30], [240, 3, 3, 3], [0, 3, 3, 180], [1, 1, 1, 1])
    state = FlowState.create(240, 180)
    flow_of(make_events([100], [3], [3], [1]), state=state)
    flow_of(ev, state=state)
    assert DROPS["flow.out_of_range"] - before.get("flow.out_of_range", 0) == 2
    assert DROPS["flow.out_of_order"] - before.get("flow.out_of_order", 0) == 2


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="EVENT_DTYPE"):
        flow_of(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"\(2, 240, 180\)"):
        normal_flow(empty_events(), FlowState.create(100, 100), SETTINGS, CAMERA)
    bad = FlowState.create(240, 180)
    bad.sweep_us = bad.sweep_us.astype(np.float32)
    with pytest.raises(ValueError, match="sweep_us"):
        normal_flow(empty_events(), bad, SETTINGS, CAMERA)
    with pytest.raises(ValueError, match="min_points = 10"):
        FlowSettings(radius_px=1, min_points=10)


positions = st.integers(0, 260)


@hsettings(max_examples=80, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 3_000_000), positions, positions, st.sampled_from([-1, 1])), max_size=200),
    st.integers(1, 3),
)
def test_random_input_never_raises_and_stays_in_bounds(rows, radius):
    events = make_events(*zip(*sorted(rows))) if rows else empty_events()
    settings = FlowSettings(radius_px=radius, min_points=min(8, (2 * radius + 1) ** 2), min_determinant_px4=0.0)
    flow = flow_of(events, settings)
    assert flow.dtype == FLOW_DTYPE and len(flow) <= len(events)
    speed = np.hypot(flow["u"].astype(float), flow["v"].astype(float))
    assert np.isfinite(speed).all()
    assert ((speed >= settings.min_speed_px_per_s * 0.999) & (speed <= settings.max_speed_px_per_s * 1.001)).all()


@hsettings(max_examples=40, deadline=None)
@given(st.integers(0, 60), positions, positions)
def test_one_pixel_alone_gives_no_flow(n, x, y):
    # Empty, single-event and all-same-pixel input (on or off the sensor): a lone pixel has no plane to fit.
    events = make_events(np.arange(n) * 1000, [x] * n, [y] * n, np.where(np.arange(n) % 2, 1, -1))
    assert len(flow_of(events)) == 0
