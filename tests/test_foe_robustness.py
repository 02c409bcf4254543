"""No estimator raises on degenerate input; each answers low_confidence instead (property tests)."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from faithpilot.pipeline.foe import METHODS, HalfplaneMemory, estimate, estimate_flow
from faithpilot.pipeline.settings import FoeSettings
from faithpilot.types import empty_flow, make_flow

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                   st.sampled_from([0.0, -0.0, 1e-30, 1e30, 120.0, math.nan]))


def _check(result, width=240, height=180):
    assert math.isfinite(result.x_px) and math.isfinite(result.y_px)
    assert 0.0 <= result.score <= 1.0
    assert result.side in (None, "left", "right", "up", "down")
    assert result.bounded == (result.side is None) or result.low_confidence


@pytest.mark.parametrize("method", METHODS)
def test_empty_input(method):
    result = estimate([], [], [], [], method=method, seed=0)
    _check(result)
    assert result.low_confidence and result.n_vectors == 0 and (result.x_px, result.y_px) == (120.0, 90.0)


@pytest.mark.parametrize("method", METHODS)
def test_one_vector(method):
    result = estimate([100.0], [50.0], [3.0], [1.0], method=method, seed=0)
    _check(result)
    assert result.low_confidence and result.n_vectors == 1


@pytest.mark.parametrize("method", METHODS)
def test_all_parallel(method):
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 240, 200), rng.uniform(0, 180, 200)
    result = estimate(x, y, np.full(200, 5.0), np.zeros(200), method=method, seed=0)
    _check(result)
    # Flow all to the right: only "FOE left of every vector" is known, so the area is open on the left.
    if method == "faith":
        assert not result.bounded and result.side == "left"


@pytest.mark.parametrize("method", METHODS)
def test_rotational_field_with_every_line_through_one_point(method):
    # Flow perpendicular to (p − Q): every half-plane edge passes through Q, the degenerate case for FAITH's hull.
    rng = np.random.default_rng(1)
    angle = rng.uniform(0, 2 * np.pi, 300)
    radius = rng.uniform(10, 80, 300)
    x, y = 120 + radius * np.cos(angle), 90 + radius * np.sin(angle)
    result = estimate(x, y, -(y - 90), x - 120, method=method, seed=0)
    _check(result)
    if method == "faith":
        # Long iterations add a point at Q for every pair of lines: past the hull-point capacity.
        _check(estimate(x, y, -(y - 90), x - 120, seed=0, max_failures=100, iterations=3))


@pytest.mark.parametrize("method", METHODS)
def test_nan_and_zero_vectors_are_dropped(method):
    x = np.array([np.nan, 10.0, 20.0, 30.0])
    u = np.array([1.0, np.inf, 0.0, 2.0])
    v = np.array([1.0, 1.0, 0.0, np.nan])
    result = estimate(x, x, u, v, method=method, seed=0)
    _check(result)
    assert result.low_confidence and result.n_vectors == 0


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(method=st.sampled_from(METHODS), rows=st.lists(st.tuples(floats, floats, floats, floats), max_size=30),
       seed=st.integers(0, 2**32 - 1))
def test_never_raises_on_arbitrary_rows(method, rows, seed):
    cols = [np.array([r[i] for r in rows], dtype=np.float64) for i in range(4)]
    result = estimate(*cols, method=method, seed=seed, min_vectors=10, memory=HalfplaneMemory(), t_us=0)
    _check(result)
    if len(rows) < 10:
        assert result.low_confidence


def test_estimate_flow_on_empty_batch_and_bad_dtype():
    assert estimate_flow(empty_flow(), FoeSettings(), 1, 240, 180).low_confidence
    with pytest.raises(ValueError, match="FLOW_DTYPE"):
        estimate_flow(np.zeros(3), FoeSettings(), 1, 240, 180)


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="equal lengths"):
        estimate([1.0], [1.0, 2.0], [1.0], [1.0])
    with pytest.raises(ValueError, match="iteratons"):
        estimate([1.0], [1.0], [1.0], [1.0], iteratons=3)
    with pytest.raises(ValueError, match="method"):
        estimate([1.0], [1.0], [1.0], [1.0], method="magic")


def test_float32_flow_batch_runs_every_method():
    rng = np.random.default_rng(2)
    flow = make_flow(rng.uniform(0, 240, 50), rng.uniform(0, 180, 50), rng.normal(size=50), rng.normal(size=50))
    for method in METHODS:
        _check(estimate_flow(flow, FoeSettings(method=method), 4, 240, 180, memory=HalfplaneMemory()))
