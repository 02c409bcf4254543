"""Obstacle clustering: scikit-learn DBSCAN on (x/width, y/height, ttc_weight · z-scored TTC).

Differences from the reference (faith_reference.md §4.2-4.3), on purpose: y takes part (a pole and the floor below
it are different objects); TTC is in seconds from both flow components; a constant TTC z-scores to 0 instead of NaN;
DBSCAN is the textbook one (border points join their cluster).
"""

from __future__ import annotations

import numpy as np
from sklearn.cluster import DBSCAN

from faithpilot.jit import njit
from faithpilot.pipeline.settings import ClusteringSettings
from faithpilot.types import FLOW_DTYPE

NOISE = -1
#: Cells per axis of the core-point grid at most (so at most ~1e6 cells); wider spreads get wider cells.
_MAX_CELLS_PER_AXIS = 100


#: The 27 cell offsets of a query's neighbourhood, its own cell first (most hits are there).
_OFFSETS = np.array(sorted(((a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)),
                           key=lambda o: o != (0, 0, 0)), dtype=np.int64)


@njit
def _core_within_eps_kernel(points, cores, core_labels, eps, cell, offsets, out):
    """out[i] = the label of a core point within eps of points[i] (the first found, own cell first), else NOISE.

    DBSCAN itself gives a border point the cluster of whichever core reaches it first, so any core within eps is a
    valid answer. Cores are bucketed in a dense grid of cells at least eps wide per axis: 27 cells cover the ball.
    """
    n_cores = cores.shape[0]
    lo = np.empty(3)
    dims = np.empty(3, dtype=np.int64)
    for a in range(3):
        lo[a] = cores[:, a].min()
        dims[a] = np.int64((cores[:, a].max() - lo[a]) / cell[a]) + 1
    key = np.empty(n_cores, dtype=np.int64)
    for j in range(n_cores):
        c0 = np.int64((cores[j, 0] - lo[0]) / cell[0])
        c1 = np.int64((cores[j, 1] - lo[1]) / cell[1])
        c2 = np.int64((cores[j, 2] - lo[2]) / cell[2])
        key[j] = (c0 * dims[1] + c1) * dims[2] + c2
    order = np.argsort(key)
    start = np.zeros(dims[0] * dims[1] * dims[2] + 1, dtype=np.int64)
    for j in range(n_cores):
        start[key[j] + 1] += 1
    for k in range(1, start.shape[0]):
        start[k] += start[k - 1]
    eps2 = eps * eps
    for i in range(points.shape[0]):
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        q0 = np.int64(np.floor((p0 - lo[0]) / cell[0]))
        q1 = np.int64(np.floor((p1 - lo[1]) / cell[1]))
        q2 = np.int64(np.floor((p2 - lo[2]) / cell[2]))
        label = -1
        for o in range(offsets.shape[0]):
            c0, c1, c2 = q0 + offsets[o, 0], q1 + offsets[o, 1], q2 + offsets[o, 2]
            if c0 < 0 or c1 < 0 or c2 < 0 or c0 >= dims[0] or c1 >= dims[1] or c2 >= dims[2]:
                continue
            k = (c0 * dims[1] + c1) * dims[2] + c2
            for m in range(start[k], start[k + 1]):
                j = order[m]
                d0, d1, d2 = p0 - cores[j, 0], p1 - cores[j, 1], p2 - cores[j, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                    label = core_labels[j]
                    break
            if label >= 0:
                break
        out[i] = label


def core_labels_within_eps(points: np.ndarray, cores: np.ndarray, core_labels: np.ndarray, eps: float) -> np.ndarray:
    """For every point the label of a core point within eps (Euclidean, inclusive), NOISE where there is none."""
    out = np.full(points.shape[0], NOISE, dtype=np.int64)
    if cores.shape[0] == 0 or points.shape[0] == 0:
        return out
    # Cells never narrower than eps, so a query's 27 cells cover its eps-ball; wider only to bound the grid's size.
    cell = np.maximum(float(eps), (cores.max(axis=0) - cores.min(axis=0)) / (_MAX_CELLS_PER_AXIS - 1))
    _core_within_eps_kernel(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(cores, dtype=np.float64),
                            np.ascontiguousarray(core_labels, dtype=np.int64), float(eps), cell, _OFFSETS, out)
    return out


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
        (flow["x"].astype(np.float64) / width_px, settings.y_weight * flow["y"].astype(np.float64) / height_px,
         settings.ttc_weight * z)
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
    min_samples scaled by the sampled fraction; every other candidate takes the label of a sampled core point within
    eps, as a border point would (NOISE if there is none).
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
    sub_labels = core_labels_within_eps(points, sample[core], db.labels_[core], settings.eps)
    # Sampled points keep DBSCAN's own verdict (a border point reachable from two clusters may differ).
    sub_labels[::stride] = db.labels_
    labels[idx] = sub_labels
    return labels
