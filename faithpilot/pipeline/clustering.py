"""Obstacle clustering: scikit-learn DBSCAN on (x/width, y/height, ttc_weight · z-scored TTC).

Differences from the reference (faith_reference.md §4.2-4.3), on purpose: y takes part (a pole and the floor below
it are different objects); TTC is in seconds from both flow components; a constant TTC z-scores to 0 instead of NaN;
DBSCAN is the textbook one (border points join their cluster).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from faithpilot.pipeline.settings import ClusteringSettings
from faithpilot.types import FLOW_DTYPE

NOISE = -1


def _candidates(flow: np.ndarray, ttc_s: np.ndarray, magnitude_outlier_std: float) -> np.ndarray:
    """Indices of the vectors that may join a cluster: finite TTC and position, speed not above mean + k·std."""
    finite = np.flatnonzero(np.isfinite(ttc_s) & np.isfinite(flow["x"]) & np.isfinite(flow["y"]))
    if finite.size == 0:
        return finite
    speed = np.hypot(flow["u"][finite].astype(np.float64), flow["v"][finite].astype(np.float64))
    # Inclusive bound so that equal speeds (std = 0) all survive; the reference's strict '<' drops them all.
    limit = speed.mean() + magnitude_outlier_std * speed.std()
    return finite[speed <= limit]


def features(flow: np.ndarray, ttc_s: np.ndarray, settings: ClusteringSettings, width_px: float, height_px: float) -> np.ndarray:
    """(n, 3) float64 points that DBSCAN sees, for the given (already filtered) vectors."""
    ttc = ttc_s.astype(np.float64)
    std = ttc.std()
    z = (ttc - ttc.mean()) / std if std > 0.0 else np.zeros_like(ttc)
    return np.column_stack(
        (flow["x"].astype(np.float64) / width_px, flow["y"].astype(np.float64) / height_px, settings.ttc_weight * z)
    )


def _validate(flow: np.ndarray, ttc_s: np.ndarray, width_px: float, height_px: float) -> None:
    if not isinstance(flow, np.ndarray) or flow.dtype != FLOW_DTYPE or flow.ndim != 1:
        raise ValueError(f"cluster: flow must be a 1-D FLOW_DTYPE array, got {getattr(flow, 'dtype', type(flow))}")
    if np.shape(ttc_s) != flow.shape:
        raise ValueError(f"cluster: ttc_s has shape {np.shape(ttc_s)}, flow has {flow.shape}")
    if not (width_px > 0 and height_px > 0):
        raise ValueError(f"cluster: image size must be positive, got {width_px} x {height_px} px")


def cluster(flow: np.ndarray, ttc_s: np.ndarray, settings: ClusteringSettings, width_px: float, height_px: float) -> np.ndarray:
    """int64 cluster label per flow vector, 0..K-1, or -1 (noise, excluded TTC, magnitude outlier).

    DBSCAN runs on an even stride of at most settings.max_points candidates, so its cost stays bounded, with
    min_samples scaled by the sampled fraction; every other candidate takes the label of its nearest sampled core
    point if that lies within eps, as a border point would.
    """
    ttc_s = np.asarray(ttc_s, dtype=np.float64)
    _validate(flow, ttc_s, width_px, height_px)
    labels = np.full(flow.shape[0], NOISE, dtype=np.int64)
    idx = _candidates(flow, ttc_s, settings.magnitude_outlier_std)
    if idx.size < settings.min_samples:
        return labels
    points = features(flow[idx], ttc_s[idx], settings, width_px, height_px)
    stride = -(-idx.size // settings.max_points)  # ceil: the sample has at most max_points
    sample = points[::stride]
    # A 1-in-stride sample has 1/stride of the points in each eps-ball: scale min_samples to keep the density cut.
    min_samples = max(2, round(settings.min_samples * sample.shape[0] / idx.size))
    db = DBSCAN(eps=settings.eps, min_samples=min_samples, algorithm="ball_tree").fit(sample)
    if stride == 1:
        labels[idx] = db.labels_
        return labels
    core = db.core_sample_indices_
    if core.size == 0:
        return labels
    dist, nearest = cKDTree(sample[core]).query(points, k=1, distance_upper_bound=settings.eps)
    hit = np.isfinite(dist)
    sub_labels = np.full(idx.size, NOISE, dtype=np.int64)
    sub_labels[hit] = db.labels_[core[nearest[hit]]]
    # Sampled points keep DBSCAN's own verdict (a sampled border point may be nearer another cluster's core).
    sub_labels[::stride] = db.labels_
    labels[idx] = sub_labels
    return labels
