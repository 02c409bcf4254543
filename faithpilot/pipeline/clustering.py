"""Obstacle clustering: DBSCAN on (x/width, y/height, ttc_weight · z-scored TTC).

Differences from the reference (faith_reference.md §4.2-4.3), on purpose: y takes part (a pole and the floor below
it are different objects); TTC is in seconds from both flow components; a constant TTC z-scores to 0 instead of NaN;
DBSCAN is the textbook one (border points join their cluster).

Two DBSCAN backends (pipeline.clustering.backend): "grid", an exact DBSCAN in numba over a grid of eps-wide cells
(0.3 ms for 400 points of `faithpilot bench batch`), and "sklearn", scikit-learn's, the reference its tests compare
against (a fixed cost of milliseconds per call: 4-26 ms for 40 to 400 points on the same machine).
"""

from __future__ import annotations

import numpy as np

from faithpilot.jit import njit
from faithpilot.pipeline.settings import ClusteringSettings
from faithpilot.pipeline.sums import mean_std
from faithpilot.queues import count_drop
from faithpilot.types import FLOW_DTYPE

NOISE = -1
#: Cells of the grid's bounding box at most (its lookup table: 256 kB); a wider spread gets wider cells on its
#: longest axes (never narrower than eps, so the 27 cells around a point still cover its eps-ball).
_MAX_CELLS = 1 << 15
#: Cells are this much wider than eps: floating-point rounding in (p - lo) / cell can then never put two points
#: within eps of each other two cells apart.
_CELL_MARGIN = 1.0 + 1e-6


#: The 27 cell offsets of a query's neighbourhood, its own cell first (most hits are there).
_OFFSETS = np.array(sorted(((a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)),
                           key=lambda o: o != (0, 0, 0)), dtype=np.int64)
#: Its own cell and the 13 offsets after it in key order ((c0 * d1 + c1) * d2 + c2): every pair of neighbouring
#: cells once.
_FORWARD_OFFSETS = np.array([o for o in _OFFSETS if tuple(o) >= (0, 0, 0)], dtype=np.int64)


@njit
def _grid(points, eps):
    """Bucket points into cells at least eps wide: (lo, cell, dims, order, cell_keys, cell_start, slot).

    order sorts the points by cell; cell_keys are the occupied cells' keys (c0 * d1 + c1) * d2 + c2, ascending; the
    points of occupied cell k are order[cell_start[k]:cell_start[k + 1]]; slot[key] is k, or -1 for an empty cell.
    """
    n = points.shape[0]
    lo = np.empty(3)
    spread = np.empty(3)
    cell = np.empty(3)
    cells = np.empty(3)
    for a in range(3):
        lo[a] = points[:, a].min()
        spread[a] = points[:, a].max() - lo[a]
        cell[a] = eps * _CELL_MARGIN
        cells[a] = np.floor(spread[a] / cell[a]) + 1.0
    while cells[0] * cells[1] * cells[2] > _MAX_CELLS:
        a = np.argmax(cells)  # halve the cell count of the axis with the most
        cell[a] = max(cell[a], spread[a] / np.floor(cells[a] / 2.0))
        cells[a] = np.floor(spread[a] / cell[a]) + 1.0
    dims = np.empty(3, dtype=np.int64)
    for a in range(3):
        dims[a] = np.int64(cells[a])
    keys = np.empty(n, dtype=np.int64)
    for j in range(n):
        c0 = np.int64((points[j, 0] - lo[0]) / cell[0])
        c1 = np.int64((points[j, 1] - lo[1]) / cell[1])
        c2 = np.int64((points[j, 2] - lo[2]) / cell[2])
        keys[j] = (c0 * dims[1] + c1) * dims[2] + c2
    # A counting sort by key (stable, as a merge sort; linear: the keys are below the grid's cell count).
    slot = np.zeros(dims[0] * dims[1] * dims[2], dtype=np.int64)
    for j in range(n):
        slot[keys[j]] += 1
    n_cells = 0
    for key in range(slot.shape[0]):
        n_cells += slot[key] > 0
    cell_keys = np.empty(n_cells, dtype=np.int64)
    cell_start = np.empty(n_cells + 1, dtype=np.int64)
    k = 0
    cell_start[0] = 0
    for key in range(slot.shape[0]):
        if slot[key] > 0:
            cell_keys[k] = key
            cell_start[k + 1] = cell_start[k] + slot[key]
            slot[key] = k
            k += 1
        else:
            slot[key] = -1
    order = np.empty(n, dtype=np.int64)
    filled = cell_start[:-1].copy()
    for j in range(n):
        k = slot[keys[j]]
        order[filled[k]] = j
        filled[k] += 1
    return lo, cell, dims, order, cell_keys, cell_start, slot


@njit
def _cell_of(p0, p1, p2, lo, cell, dims):
    """The grid coordinates of the cell holding point p, and whether any of its 27 cells can lie in the grid."""
    f0 = np.floor((p0 - lo[0]) / cell[0])
    f1 = np.floor((p1 - lo[1]) / cell[1])
    f2 = np.floor((p2 - lo[2]) / cell[2])
    # A point more than a cell outside the grid has no neighbour cell (and its float might not fit an int64).
    inside = -1.0 <= f0 <= dims[0] and -1.0 <= f1 <= dims[1] and -1.0 <= f2 <= dims[2]
    if not inside:
        return 0, 0, 0, False
    return np.int64(f0), np.int64(f1), np.int64(f2), True


@njit
def _occupied_cell(q0, q1, q2, offsets, o, dims, slot):
    """The index of the occupied cell at grid coordinates q + offsets[o], or -1 (empty or outside the grid).

    offsets and o, not the row offsets[o]: a row is an array view, whose reference counting cost more than the
    whole lookup (half of the DBSCAN kernel's time on a real batch)."""
    c0, c1, c2 = q0 + offsets[o, 0], q1 + offsets[o, 1], q2 + offsets[o, 2]
    if c0 < 0 or c1 < 0 or c2 < 0 or c0 >= dims[0] or c1 >= dims[1] or c2 >= dims[2]:
        return -1
    return slot[(c0 * dims[1] + c1) * dims[2] + c2]


@njit
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@njit
def _dbscan_kernel(points, eps, min_samples, offsets, labels, is_core):
    """Exact DBSCAN (Euclidean, inclusive eps, min_samples counting the point itself) into labels and is_core.

    Clusters are numbered in the order of their lowest-index core point, and a border point takes the lowest label
    among the clusters whose core points reach it: both as scikit-learn's DBSCAN, which expands clusters one after
    another in that order and labels a border point when the first one reaches it.
    """
    n = points.shape[0]
    lo, cell, dims, order, cell_keys, cell_start, slot = _grid(points, eps)
    n_cells = cell_keys.shape[0]
    # Work in cell order (each cell's points contiguous); s is a point's position in that order.
    ps = np.empty((n, 3))
    for s in range(n):
        for a in range(3):  # scalars: a row view's reference counting costs more than its copy
            ps[s, a] = points[order[s], a]
    # Per occupied cell the occupied cells at its forward offsets: itself and the later half of its 26 neighbours.
    neighbours = np.empty((n_cells, offsets.shape[0]), dtype=np.int64)
    n_neighbours = np.zeros(n_cells, dtype=np.int64)
    bound = 0  # pairs to test
    for k in range(n_cells):
        key = cell_keys[k]
        q0, q1, q2 = key // (dims[1] * dims[2]), key // dims[2] % dims[1], key % dims[2]
        size = cell_start[k + 1] - cell_start[k]
        for o in range(offsets.shape[0]):
            kk = _occupied_cell(q0, q1, q2, offsets, o, dims, slot)
            if kk >= 0:
                neighbours[k, n_neighbours[k]] = kk
                n_neighbours[k] += 1
                bound += size * (size - 1) // 2 if kk == k else size * (cell_start[kk + 1] - cell_start[kk])
    # Every unordered pair within eps once, cell pair by cell pair (each point's eps-ball lies in its 27 cells):
    # its two points' neighbour counts, and the pair kept for the clusters and their borders. The distance is
    # symmetric in IEEE arithmetic (a - b = -(b - a)), so one evaluation serves both points.
    pair_s = np.empty(bound, dtype=np.int32)
    pair_t = np.empty(bound, dtype=np.int32)
    n_pairs = 0
    eps2 = eps * eps
    count = np.zeros(n, dtype=np.int64)
    for s in range(n):
        d0, d1, d2 = ps[s, 0] - ps[s, 0], ps[s, 1] - ps[s, 1], ps[s, 2] - ps[s, 2]
        count[s] = d0 * d0 + d1 * d1 + d2 * d2 <= eps2  # itself (not a NaN point)
    for k in range(n_cells):
        for b in range(n_neighbours[k]):
            kk = neighbours[k, b]
            if kk < k:  # never (forward cells only), but the bound lets LLVM drop the negative-index checks: 2x faster
                continue
            for s in range(cell_start[k], cell_start[k + 1]):
                p0, p1, p2 = ps[s, 0], ps[s, 1], ps[s, 2]
                for t in range(s + 1 if kk == k else cell_start[kk], cell_start[kk + 1]):
                    d0, d1, d2 = p0 - ps[t, 0], p1 - ps[t, 1], p2 - ps[t, 2]
                    if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                        count[s] += 1
                        count[t] += 1
                        pair_s[n_pairs] = s
                        pair_t[n_pairs] = t
                        n_pairs += 1
    core = count >= min_samples
    # Core points within eps of each other share a cluster: union-find over the core pairs.
    parent = np.arange(n)
    for e in range(n_pairs):
        s, t = pair_s[e], pair_t[e]
        if core[s] and core[t]:
            ra, rb = _find(parent, s), _find(parent, t)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    position = np.empty(n, dtype=np.int64)
    for s in range(n):
        position[order[s]] = s
    root_label = np.full(n, NOISE, dtype=np.int64)
    label_at = np.full(n, NOISE, dtype=np.int64)  # by position in cell order
    n_clusters = 0
    for i in range(n):
        s = position[i]
        is_core[i] = core[s]
        if core[s]:
            r = _find(parent, s)
            if root_label[r] == NOISE:
                root_label[r] = n_clusters
                n_clusters += 1
            label_at[s] = root_label[r]
    # A border point takes the lowest label among its core neighbours.
    for e in range(n_pairs):
        s, t = pair_s[e], pair_t[e]
        if core[s] != core[t]:
            border, label = (t, label_at[s]) if core[s] else (s, label_at[t])
            if label_at[border] == NOISE or label < label_at[border]:
                label_at[border] = label
    for s in range(n):
        labels[order[s]] = label_at[s]


def dbscan(points: np.ndarray, eps: float, min_samples: int, backend: str = "grid") -> tuple[np.ndarray, np.ndarray]:
    """DBSCAN of (n, 3) points: int64 labels 0..K-1 (NOISE for noise) and the bool core-point mask.

    backend "grid": _dbscan_kernel; "sklearn": scikit-learn's DBSCAN (ball tree), imported on first use.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"dbscan: points must have shape (n, 3), got {points.shape}")
    n = points.shape[0]
    if backend not in ("grid", "sklearn"):
        raise ValueError(f"dbscan: backend must be 'grid' or 'sklearn', got {backend!r}")
    labels = np.full(n, NOISE, dtype=np.int64)
    core = np.zeros(n, dtype=bool)
    if n == 0:
        return labels, core
    if backend == "sklearn":
        from sklearn.cluster import DBSCAN

        db = DBSCAN(eps=eps, min_samples=min_samples, algorithm="ball_tree").fit(points)
        core[db.core_sample_indices_] = True
        return db.labels_.astype(np.int64), core
    _dbscan_kernel(points, float(eps), np.int64(min_samples), _FORWARD_OFFSETS, labels, core)
    return labels, core


@njit
def _core_within_eps_kernel(points, cores, core_labels, eps, offsets, out):
    """out[i] = the label of a core point within eps of points[i] (the first found, own cell first), else NOISE.

    DBSCAN itself gives a border point the cluster of whichever core reaches it first, so any core within eps is a
    valid answer.
    """
    lo, cell, dims, order, _, cell_start, slot = _grid(cores, eps)
    eps2 = eps * eps
    for i in range(points.shape[0]):
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        q0, q1, q2, inside = _cell_of(p0, p1, p2, lo, cell, dims)
        label = NOISE
        # Cell by cell, stopping at the first hit: most points have one in their own cell.
        for o in range(offsets.shape[0] if inside else 0):
            k = _occupied_cell(q0, q1, q2, offsets, o, dims, slot)
            if k < 0:
                continue
            for m in range(cell_start[k], cell_start[k + 1]):
                j = order[m]
                d0, d1, d2 = p0 - cores[j, 0], p1 - cores[j, 1], p2 - cores[j, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 <= eps2:
                    label = core_labels[j]
                    break
            if label != NOISE:
                break
        out[i] = label


def core_labels_within_eps(points: np.ndarray, cores: np.ndarray, core_labels: np.ndarray, eps: float) -> np.ndarray:
    """For every point the label of a core point within eps (Euclidean, inclusive), NOISE where there is none."""
    out = np.full(points.shape[0], NOISE, dtype=np.int64)
    if cores.shape[0] == 0 or points.shape[0] == 0:
        return out
    _core_within_eps_kernel(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(cores, dtype=np.float64),
                            np.ascontiguousarray(core_labels, dtype=np.int64), float(eps), _OFFSETS, out)
    return out


@njit
def _candidate_features_kernel(x, y, u, v, ttc_s, eligible, magnitude_outlier_std, y_weight, ttc_weight, width_px,
                               height_px, idx_out, points_out):
    """Into idx_out the vectors that may join a cluster: eligible, finite TTC and position, speed not above mean +
    magnitude_outlier_std · std (inclusive, so that equal speeds, std 0, all survive; the reference's strict '<'
    drops them all); into points_out their DBSCAN features (x/width, y_weight · y/height, ttc_weight · z-scored TTC,
    0 for a constant TTC). Returns their count."""
    n = 0
    for i in range(x.shape[0]):
        if eligible[i] and np.isfinite(ttc_s[i]) and np.isfinite(x[i]) and np.isfinite(y[i]):
            idx_out[n] = i
            n += 1
    if n == 0:
        return 0
    speed = np.empty(n)
    scratch = np.empty(n)
    for j in range(n):
        speed[j] = np.hypot(np.float64(u[idx_out[j]]), np.float64(v[idx_out[j]]))
    mean, std = mean_std(speed, scratch)
    limit = mean + magnitude_outlier_std * std
    kept = 0
    for j in range(n):
        if speed[j] <= limit:
            idx_out[kept] = idx_out[j]
            kept += 1
    if kept == 0:
        return 0
    ttc = np.empty(kept)
    for j in range(kept):
        ttc[j] = ttc_s[idx_out[j]]
    mean, std = mean_std(ttc, scratch)
    for j in range(kept):
        i = idx_out[j]
        points_out[j, 0] = np.float64(x[i]) / width_px
        points_out[j, 1] = y_weight * np.float64(y[i]) / height_px
        points_out[j, 2] = ttc_weight * ((ttc[j] - mean) / std if std > 0.0 else 0.0)
    return kept


def _validate(flow: np.ndarray, ttc_s: np.ndarray, eligible: np.ndarray | None, width_px: float,
              height_px: float) -> None:
    if not isinstance(flow, np.ndarray) or flow.dtype != FLOW_DTYPE or flow.ndim != 1:
        raise ValueError(f"cluster: flow must be a 1-D FLOW_DTYPE array, got {getattr(flow, 'dtype', type(flow))}")
    for name, per_vector in (("ttc_s", ttc_s), ("eligible", eligible)):
        if per_vector is not None and np.shape(per_vector) != flow.shape:
            raise ValueError(f"cluster: {name} has shape {np.shape(per_vector)}, flow has {flow.shape}")
    if not (width_px > 0 and height_px > 0):
        raise ValueError(f"cluster: image size must be positive, got {width_px} x {height_px} px")


def candidate_features(flow: np.ndarray, ttc_s: np.ndarray, settings: ClusteringSettings, width_px: float,
                       height_px: float, eligible: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The indices of the vectors that may join a cluster and their (n, 3) DBSCAN features."""
    ttc_s = np.asarray(ttc_s, dtype=np.float64)
    _validate(flow, ttc_s, eligible, width_px, height_px)
    n = flow.shape[0]
    idx = np.empty(n, dtype=np.int64)
    points = np.empty((n, 3))
    kept = _candidate_features_kernel(
        flow["x"], flow["y"], flow["u"], flow["v"], ttc_s, np.ones(n, dtype=bool) if eligible is None else np.asarray(eligible, dtype=bool),
        float(settings.magnitude_outlier_std), float(settings.y_weight), float(settings.ttc_weight), float(width_px),
        float(height_px), idx, points,
    )
    return idx[:kept], points[:kept]


def cluster(flow: np.ndarray, ttc_s: np.ndarray, settings: ClusteringSettings, width_px: float, height_px: float,
            eligible: np.ndarray | None = None) -> np.ndarray:
    """int64 cluster label per flow vector, 0..K-1, or -1 (noise, not eligible, excluded TTC, magnitude outlier).

    eligible (bool per vector, None = all): the vectors that may join a cluster at all (pipeline.horizon).

    DBSCAN (settings.backend) runs on an even stride of at most settings.max_points candidates, so its cost stays
    bounded, with min_samples scaled by the sampled fraction; every other candidate takes the label of a sampled core
    point within eps, as a border point would (NOISE if there is none), and is counted as clustering.vectors_shed.
    """
    idx, points = candidate_features(flow, ttc_s, settings, width_px, height_px, eligible)
    labels = np.full(flow.shape[0], NOISE, dtype=np.int64)
    if idx.size < settings.min_samples:
        return labels
    stride = -(-idx.size // settings.max_points)  # ceil: the sample has at most max_points
    sample = points[::stride]
    # A 1-in-stride sample has 1/stride of the points in each eps-ball: scale min_samples to keep the density cut.
    min_samples = max(2, round(settings.min_samples * sample.shape[0] / idx.size))
    sample_labels, core = dbscan(sample, settings.eps, min_samples, settings.backend)
    if stride == 1:
        labels[idx] = sample_labels
        return labels
    count_drop("clustering", "vectors_shed", idx.size - sample.shape[0])
    sub_labels = core_labels_within_eps(points, sample[core], sample_labels[core], settings.eps)
    # Sampled points keep DBSCAN's own verdict (a border point reachable from two clusters may differ).
    sub_labels[::stride] = sample_labels
    labels[idx] = sub_labels
    return labels
