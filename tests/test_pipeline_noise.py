import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings as hsettings
from hypothesis import strategies as st

from faithpilot.pipeline.noise import NEVER_US, NoiseState, filter_noise
from faithpilot.pipeline.settings import NoiseSettings
from faithpilot.queues import DROPS
from faithpilot.types import EVENT_DTYPE, empty_events, make_events

W, H = 240, 180


def run(events, refractory_us=0, background_window_us=0, state=None):
    state = state or NoiseState.create(W, H)
    settings = NoiseSettings(refractory_us=refractory_us, background_window_us=background_window_us)
    return filter_noise(events, state, settings)


def naive_filter(events, refractory_us, window_us, width=W, height=H):
    """Loop-level twin of the kernel: the rules exactly as documented."""
    last = {}
    kept = np.zeros(len(events), dtype=bool)
    for i, e in enumerate(events):
        x, y, t = int(e["x"]), int(e["y"]), int(e["t_us"])
        if x >= width or y >= height:
            continue
        if (x, y) in last and t - last[(x, y)] < refractory_us:
            continue
        last[(x, y)] = t
        kept[i] = window_us <= 0 or any(
            (x + dx, y + dy) in last and t - last[(x + dx, y + dy)] <= window_us
            for dx in (-1, 0, 1)
            for dy in (-1, 0, 1)
            if (dx, dy) != (0, 0)
        )
    return events[kept]


def test_state_starts_empty():
    state = NoiseState.create(W, H)
    assert state.last_t_us.shape == (W, H) and state.last_t_us.dtype == np.int64
    assert (state.last_t_us == NEVER_US).all()


def test_refractory_keeps_exactly_the_events_a_period_apart():
    # Pixel (10, 10): 0 kept; 5000 inside the period (and does not restart it); 10000 exactly one period after the
    # last kept event: kept; 12000 dropped; 20000 kept. The OFF event at 3000 shares the period (both polarities).
    ev = make_events([0, 3000, 5000, 10000, 12000, 20000], [10] * 6, [10] * 6, [1, -1, 1, 1, -1, 1])
    out = run(ev, refractory_us=10_000)
    assert out["t_us"].tolist() == [0, 10000, 20000]


def test_refractory_is_per_pixel():
    ev = make_events([0, 100, 200, 300], [10, 11, 10, 11], [10, 10, 10, 10], [1, 1, 1, 1])
    out = run(ev, refractory_us=1000)
    assert out["t_us"].tolist() == [0, 100]


def test_background_activity_keeps_only_supported_events():
    # A (10,10) t=0: no neighbour yet -> dropped, but it still supports B.
    # B (11,11) t=1000: A fired 1000 us before -> kept.
    # C (13,10) t=2000: nearest fired pixel is 2 px away -> dropped.
    # D (12,10) t=7000: C (an 8-neighbour) fired exactly 5000 before -> kept; B is 6000 old.
    # E (10,10) t=8000: its only fired neighbour B is 7000 old -> dropped; its own past event does not count.
    ev = make_events([0, 1000, 2000, 7000, 8000], [10, 11, 13, 12, 10], [10, 11, 10, 10, 10], [1, -1, 1, 1, -1])
    out = run(ev, background_window_us=5000)
    assert out["t_us"].tolist() == [1000, 7000]


def test_background_activity_at_the_sensor_corner():
    ev = make_events([0, 10, 20], [0, 1, W - 1], [0, 1, H - 1], [1, 1, 1])
    assert run(ev, background_window_us=100)["t_us"].tolist() == [10]


def test_refractory_runs_before_background_activity():
    # The second event at (5,5) is inside the refractory period, so it neither survives nor refreshes the pixel:
    # the neighbour at t=900 is 900 after (5,5)'s last accepted event, beyond the 500 us window. Without the
    # refractory period the event at 800 refreshes (5,5) (it is itself unsupported) and supports the one at 900.
    ev = make_events([0, 800, 900], [5, 5, 6], [5, 5, 5], [1, 1, 1])
    assert run(ev, refractory_us=1000, background_window_us=500)["t_us"].tolist() == []
    assert run(ev, refractory_us=0, background_window_us=500)["t_us"].tolist() == [900]


def test_state_carries_across_batches():
    rng = np.random.default_rng(7)
    n = 5000
    t_us = np.sort(rng.integers(0, 200_000, n))
    ev = make_events(t_us, rng.integers(0, 30, n), rng.integers(0, 30, n), rng.choice([-1, 1], n))
    whole = run(ev, 2000, 3000)
    state = NoiseState.create(W, H)
    parts = [run(ev[i : i + 777], 2000, 3000, state) for i in range(0, n, 777)]
    assert np.array_equal(np.concatenate(parts), whole)
    assert 0 < len(whole) < n


def test_out_of_range_is_dropped_and_counted():
    before = DROPS["noise.out_of_range"]
    ev = make_events([0, 1, 2, 3], [W, 3, 0, 65535], [0, 3, H, 2], [1, 1, 1, 1])
    out = run(ev)
    assert out["t_us"].tolist() == [1]
    assert DROPS["noise.out_of_range"] - before == 3


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="EVENT_DTYPE"):
        run(np.zeros(3))
    with pytest.raises(ValueError, match="'x' is int32"):
        run(np.zeros(3, dtype=[("t_us", "i8"), ("x", "i4"), ("y", "u2"), ("p", "i1")]))
    with pytest.raises(ValueError, match="last_t_us"):
        filter_noise(empty_events(1), NoiseState(np.zeros((W, H), dtype=np.int32)), NoiseSettings())


def test_field_order_does_not_matter():
    shuffled = np.dtype([("p", "i1"), ("y", "u2"), ("x", "u2"), ("t_us", "i8")])
    ev = make_events([0, 10], [3, 4], [3, 3], [1, 1])
    other = np.zeros(2, dtype=shuffled)
    for name in EVENT_DTYPE.names:
        other[name] = ev[name]
    assert run(other, background_window_us=100)["t_us"].tolist() == [10]


coords = st.integers(0, 300)
events_strategy = st.lists(
    st.tuples(st.integers(0, 50_000), coords, coords, st.sampled_from([-1, 1])), max_size=60
).map(lambda rows: make_events(*zip(*sorted(rows))) if rows else empty_events())


@hsettings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events_strategy, st.integers(0, 5000), st.integers(0, 5000))
def test_kernel_matches_naive_twin(events, refractory_us, window_us):
    assert np.array_equal(run(events, refractory_us, window_us), naive_filter(events, refractory_us, window_us))


@hsettings(max_examples=60, deadline=None)
@given(st.integers(0, 50), st.integers(0, 300), st.integers(0, 300), st.integers(0, 3000))
def test_degenerate_input_never_raises(n, x, y, refractory_us):
    # n events all on one pixel (possibly off the sensor), including the empty and single-event cases.
    ev = make_events(np.arange(n) * 100, [x] * n, [y] * n, [1] * n)
    out = run(ev, refractory_us, 1000)
    assert out.dtype == EVENT_DTYPE
    assert len(out) == 0  # one pixel alone has no neighbours to support it
    assert len(run(ev, refractory_us, 0)) == (0 if x >= W or y >= H else len(naive_filter(ev, refractory_us, 0)))
