"""TTC from normal flow against an analytic expanding field with known depth per vector."""

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from faithpilot.camera import CameraModel
from faithpilot.pipeline.settings import TtcSettings
from faithpilot.pipeline.ttc import EXCLUSION_REASONS, time_to_contact, time_to_contact_with_reasons
from faithpilot.queues import DROPS
from faithpilot.types import FLOW_DTYPE, make_flow

CAM = CameraModel()


def translating_normal_flow(rng, n, translation_mps, depth_m, normal_angle_rad=None):
    """Normal flow of static points at `depth_m` seen by a camera translating at `translation_mps` (optical frame).

    Full flow is (p - FOE) / τ with τ = Z / Tz; normal flow is its projection on a random edge normal.
    """
    tx, ty, tz = translation_mps
    foe = np.array([CAM.cx_px + CAM.fx_px * tx / tz, CAM.cy_px + CAM.fy_px * ty / tz])
    p = np.column_stack((rng.uniform(0, CAM.width_px, n), rng.uniform(0, CAM.height_px, n)))
    tau_s = np.broadcast_to(depth_m, (n,)) / tz
    theta = rng.uniform(0, 2 * np.pi, n) if normal_angle_rad is None else np.broadcast_to(normal_angle_rad, (n,))
    normal = np.column_stack((np.cos(theta), np.sin(theta)))
    speed = np.einsum("ij,ij->i", p - foe, normal) / tau_s
    uv = normal * speed[:, None]
    return make_flow(p[:, 0], p[:, 1], uv[:, 0], uv[:, 1]), foe, tau_s


def test_ttc_exact_on_expanding_field_with_depths():
    rng = np.random.default_rng(1)
    depths = rng.choice([1.5, 3.0, 6.0], size=3000)
    flow, foe, tau = translating_normal_flow(rng, 3000, (0.4, -0.2, 2.0), depths)
    ttc = time_to_contact(flow, foe[0], foe[1], TtcSettings(max_s=100.0, min_foe_distance_px=0.0))
    # Skip only vectors slower than the flow stage's 1 px/s floor: float32 storage rounds their tiny u, v.
    ok = np.hypot(flow["u"], flow["v"]) > 1.0
    assert ok.mean() > 0.95
    np.testing.assert_allclose(ttc[ok], tau[ok], rtol=1e-4)
    assert np.unique(np.round(ttc[ok], 3)).size == 3


def test_ttc_mostly_vertical_flow_where_u_only_fails():
    rng = np.random.default_rng(2)
    # Horizontal edges: normals within 5° of vertical, so u is small and noisy-looking.
    angles = np.pi / 2 + rng.uniform(-0.09, 0.09, 500)
    flow, foe, tau = translating_normal_flow(rng, 500, (0.0, 0.0, 1.0), 2.5, normal_angle_rad=angles)
    keep = np.abs(flow["y"] - foe[1]) > 20  # a vertical offset, so the normal speed is not ~0
    flow, tau = flow[keep], tau[keep]
    ttc = time_to_contact(flow, foe[0], foe[1], TtcSettings(max_s=100.0))
    np.testing.assert_allclose(ttc, tau, rtol=2e-4)
    # The reference's |(x - xf)/u| is far off on the same vectors, so this test does tell the formulas apart.
    u_only = np.abs((flow["x"] - foe[0]) / flow["u"])
    assert np.median(np.abs(u_only / tau - 1)) > 0.5


def test_exclusions_are_nan_counted_and_the_clip_applies():
    s = TtcSettings(max_s=10.0, min_foe_distance_px=3.0)
    foe = (100.0, 80.0)
    flow = make_flow(
        x=[150, 150, 101, 150, 150, np.nan, 200],
        y=[80, 80, 81, 80, 80, 80, 80],
        u=[25, -25, 5, 0, 0.5, 10, 1e-3],
        v=[0, 0, 0, 0, 0, 0, 0],
    )
    before = DROPS.copy()
    ttc, reasons = time_to_contact_with_reasons(flow, *foe, s)
    assert ttc[0] == pytest.approx(2.0)  # 50 px / 25 px/s
    assert np.isnan(ttc[1:4]).all() and np.isnan(ttc[5])
    assert ttc[4] == 10.0 and ttc[6] == 10.0  # 100 s and 1e5 s clipped
    assert [EXCLUSION_REASONS[r] for r in reasons] == [
        "kept", "negative", "near_foe", "no_flow", "kept", "not_finite", "kept"
    ]
    for reason in ("negative", "near_foe", "no_flow", "not_finite"):
        assert DROPS[f"ttc.{reason}"] - before[f"ttc.{reason}"] == 1


def test_non_finite_foe_excludes_everything():
    flow = make_flow([10, 20], [10, 20], [1, 2], [3, 4])
    assert np.isnan(time_to_contact(flow, np.nan, 50.0, TtcSettings())).all()


def test_wrong_dtype_is_a_clear_error():
    with pytest.raises(ValueError, match="FLOW_DTYPE"):
        time_to_contact(np.zeros(3), 0.0, 0.0, TtcSettings())


_floats = st.floats(allow_nan=True, allow_infinity=True, width=32)


@hsettings(max_examples=150, deadline=None)
@given(
    rows=st.lists(st.tuples(_floats, _floats, _floats, _floats), max_size=40),
    same=st.booleans(),
    foe=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
)
def test_property_never_raises_and_stays_in_range(rows, same, foe):
    if same and rows:
        rows = rows[:1] * len(rows)
    flow = np.zeros(len(rows), dtype=FLOW_DTYPE)
    for name, col in zip("xyuv", zip(*rows) if rows else [[]] * 4):
        flow[name] = col
    s = TtcSettings()
    with np.errstate(over="ignore", invalid="ignore"):
        ttc = time_to_contact(flow, foe[0], foe[1], s)
    assert ttc.shape == flow.shape and ttc.dtype == np.float64
    finite = ttc[~np.isnan(ttc)]
    assert ((finite > 0) & (finite <= s.max_s)).all()
