"""Obstacles from clusters: per label a bounding box (undistorted px), the mean TTC (s) and the member count."""

from __future__ import annotations

import numpy as np

from faithpilot.types import FLOW_DTYPE

OBSTACLE_DTYPE = np.dtype(
    [
        ("label", np.int64),
        ("x_min_px", np.float64),
        ("x_max_px", np.float64),
        ("y_min_px", np.float64),
        ("y_max_px", np.float64),
        ("mean_ttc_s", np.float64),
        ("size", np.int64),
    ]
)


def detect_obstacles(flow: np.ndarray, ttc_s: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """OBSTACLE_DTYPE, one row per label >= 0, sorted by mean_ttc_s ascending (the priority obstacle first).

    Members with a NaN TTC still shape the box but not the mean; a cluster with no finite TTC gets a NaN mean and
    sorts last. Ties keep label order.
    """
    if not isinstance(flow, np.ndarray) or flow.dtype != FLOW_DTYPE or flow.ndim != 1:
        raise ValueError(f"detect_obstacles: flow must be a 1-D FLOW_DTYPE array, got {getattr(flow, 'dtype', type(flow))}")
    ttc_s = np.asarray(ttc_s, dtype=np.float64)
    labels = np.asarray(labels)
    if ttc_s.shape != flow.shape or labels.shape != flow.shape:
        raise ValueError(f"detect_obstacles: shapes differ: flow {flow.shape}, ttc_s {ttc_s.shape}, labels {labels.shape}")
    member = labels >= 0
    if not member.any():
        return np.zeros(0, dtype=OBSTACLE_DTYPE)
    lab = labels[member].astype(np.int64)
    order = np.argsort(lab, kind="stable")
    lab = lab[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    x = flow["x"][member][order].astype(np.float64)
    y = flow["y"][member][order].astype(np.float64)
    ttc = ttc_s[member][order]
    finite = np.isfinite(ttc)
    n_finite = np.add.reduceat(finite.astype(np.int64), starts)
    ttc_sum = np.add.reduceat(np.where(finite, ttc, 0.0), starts)

    out = np.zeros(starts.size, dtype=OBSTACLE_DTYPE)
    out["label"] = lab[starts]
    out["x_min_px"] = np.minimum.reduceat(x, starts)
    out["x_max_px"] = np.maximum.reduceat(x, starts)
    out["y_min_px"] = np.minimum.reduceat(y, starts)
    out["y_max_px"] = np.maximum.reduceat(y, starts)
    out["size"] = np.diff(np.r_[starts, lab.size])
    out["mean_ttc_s"] = np.where(n_finite > 0, ttc_sum / np.maximum(n_finite, 1), np.nan)
    # argsort puts NaN last.
    return out[np.argsort(out["mean_ttc_s"], kind="stable")]
