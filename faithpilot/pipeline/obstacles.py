"""Obstacles from clusters: per label a bounding box (undistorted px), the mean TTC (s) and the member count."""

from __future__ import annotations

import numpy as np

from faithpilot.pipeline.settings import ObstacleSettings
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


def _is_silhouette(ob: np.void, max_aspect: float) -> bool:
    width = float(ob["x_max_px"]) - float(ob["x_min_px"])
    height = float(ob["y_max_px"]) - float(ob["y_min_px"])
    return height > 0.0 and width <= max_aspect * height


def join_silhouettes(obstacles: np.ndarray, settings: ObstacleSettings) -> np.ndarray:
    """Join the silhouettes of one plain upright obstacle into one obstacle, priority order kept.

    A silhouette is a thin, upright box. Taken in priority order, each silhouette not yet joined takes every later
    one whose mean TTC is within silhouette_ttc_tolerance of its own, whose height overlaps the joined box's by
    silhouette_min_y_overlap of the shorter, and whose horizontal gap to it is at most silhouette_max_gap_px. The
    joined obstacle keeps the first one's label, spans the union of the boxes, and its mean TTC is the members'
    mean weighted by their sizes. Wide clusters (a textured surface) are never joined.
    """
    if not settings.join_silhouettes or obstacles.size < 2:
        return obstacles
    thin = [np.isfinite(ob["mean_ttc_s"]) and _is_silhouette(ob, settings.silhouette_max_aspect) for ob in obstacles]
    taken = np.zeros(obstacles.size, dtype=bool)
    out = []
    for i, seed in enumerate(obstacles):
        if taken[i]:
            continue
        joined = seed.copy()
        if thin[i]:
            ttc_sum = float(seed["mean_ttc_s"]) * int(seed["size"])
            for j in range(i + 1, obstacles.size):
                other = obstacles[j]
                if taken[j] or not thin[j] or not _joins(joined, seed, other, settings):
                    continue
                taken[j] = True
                for key, pick in (("x_min_px", min), ("y_min_px", min), ("x_max_px", max), ("y_max_px", max)):
                    joined[key] = pick(joined[key], other[key])
                joined["size"] += other["size"]
                ttc_sum += float(other["mean_ttc_s"]) * int(other["size"])
            joined["mean_ttc_s"] = ttc_sum / int(joined["size"])
        out.append(joined)
    result = np.array(out, dtype=OBSTACLE_DTYPE)
    return result[np.argsort(result["mean_ttc_s"], kind="stable")]


def _joins(box: np.void, seed: np.void, other: np.void, settings: ObstacleSettings) -> bool:
    """Whether `other` is another silhouette of the obstacle whose first silhouette is `seed`, now spanning `box`."""
    seed_ttc_s, other_ttc_s = float(seed["mean_ttc_s"]), float(other["mean_ttc_s"])
    if abs(other_ttc_s - seed_ttc_s) > settings.silhouette_ttc_tolerance * min(seed_ttc_s, other_ttc_s):
        return False
    overlap_px = min(box["y_max_px"], other["y_max_px"]) - max(box["y_min_px"], other["y_min_px"])
    shorter_px = min(box["y_max_px"] - box["y_min_px"], other["y_max_px"] - other["y_min_px"])
    if overlap_px < settings.silhouette_min_y_overlap * shorter_px:
        return False
    gap_px = max(other["x_min_px"] - box["x_max_px"], box["x_min_px"] - other["x_max_px"])
    return gap_px <= settings.silhouette_max_gap_px
