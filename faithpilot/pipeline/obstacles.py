"""Obstacles from clusters: per label a Cluster (a bounding box in undistorted px, the mean TTC in s, the member
count, and for the priority one its own fitted Expansion when it has one); the two silhouettes of a plain pole
joined into a SilhouettePair, which carries the FOE and TTC of its edges' motion. What an obstacle has is its type:
the decision chooses its path by it."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from faithpilot.jit import njit
from faithpilot.pipeline.settings import ObstacleSettings
from faithpilot.pipeline.sums import median, pairwise_sum
from faithpilot.types import FLOW_DTYPE

@dataclass(frozen=True)
class Box:
    """An axis-aligned box in undistorted image coordinates, px, bounds included."""

    x_min_px: float
    x_max_px: float
    y_min_px: float
    y_max_px: float

    @property
    def width_px(self) -> float:
        return self.x_max_px - self.x_min_px

    @property
    def height_px(self) -> float:
        return self.y_max_px - self.y_min_px

    @property
    def centre_x_px(self) -> float:
        return 0.5 * (self.x_min_px + self.x_max_px)

    def union(self, other: "Box") -> "Box":
        return Box(min(self.x_min_px, other.x_min_px), max(self.x_max_px, other.x_max_px),
                   min(self.y_min_px, other.y_min_px), max(self.y_max_px, other.y_max_px))

    def widened(self, margin: float, max_pad_px: float = math.inf) -> "Box":
        """The box widened by margin times its width (x) and height (y), at most max_pad_px, on each side."""
        pad_x_px = min(margin * self.width_px, max_pad_px)
        pad_y_px = min(margin * self.height_px, max_pad_px)
        return Box(self.x_min_px - pad_x_px, self.x_max_px + pad_x_px, self.y_min_px - pad_y_px,
                   self.y_max_px + pad_y_px)

    def holds_x(self, x_px: float) -> bool:
        return self.x_min_px <= x_px <= self.x_max_px

    def holds(self, x_px: float, y_px: float) -> bool:
        return self.holds_x(x_px) and self.y_min_px <= y_px <= self.y_max_px

    def __str__(self) -> str:
        return f"x {self.x_min_px:.0f}..{self.x_max_px:.0f} px, y {self.y_min_px:.0f}..{self.y_max_px:.0f} px"


class Expansion(NamedTuple):
    """The FOE's x, px, and the TTC, s, of vertical edges at one depth, from their flow magnitudes (u = (x - x_foe) /
    TTC). A surface that does not approach has ttc_s = +inf and no FOE (foe_x_px NaN)."""

    foe_x_px: float
    ttc_s: float


@dataclass(frozen=True)
class Cluster:
    """One DBSCAN cluster: its box, the mean of its members' finite TTCs (s; NaN when none is finite) and its member
    count."""

    label: int
    box: Box
    mean_ttc_s: float
    size: int
    #: Its own expansion, fitted to its vertical edges' flow magnitudes (fit_priority_expansion): only the priority
    #: cluster's, and only with enough vectors on vertical edges.
    expansion: Expansion | None = None


@dataclass(frozen=True)
class SilhouettePair:
    """The two silhouettes of a plain upright obstacle joined into one (join_silhouettes): the union of their boxes,
    with the FOE x and TTC of the pair's edge motion, which locate the FOE where FAITH's half-planes cannot."""

    label: int
    box: Box
    size: int
    expansion: Expansion

    @property
    def mean_ttc_s(self) -> float:
        return self.expansion.ttc_s


#: What the decision judges: a cluster, judged by FAITH's FOE, or a silhouette pair, judged by its own.
Obstacle = Cluster | SilhouettePair


def by_priority(obstacles: list[Obstacle]) -> list[Obstacle]:
    """Sorted by mean TTC ascending, the priority obstacle first; NaN last, ties in the given order."""
    order = np.argsort(np.array([ob.mean_ttc_s for ob in obstacles], dtype=np.float64), kind="stable")
    return [obstacles[i] for i in order]


def detect_obstacles(flow: np.ndarray, ttc_s: np.ndarray, labels: np.ndarray) -> list[Cluster]:
    """One Cluster per label >= 0, by_priority.

    Members with a NaN TTC still shape the box but not the mean; a cluster with no finite TTC gets a NaN mean and
    sorts last. Ties keep label order.
    """
    if not isinstance(flow, np.ndarray) or flow.dtype != FLOW_DTYPE or flow.ndim != 1:
        raise ValueError(f"detect_obstacles: flow must be a 1-D FLOW_DTYPE array, got {getattr(flow, 'dtype', type(flow))}")
    ttc_s = np.asarray(ttc_s, dtype=np.float64)
    labels = np.asarray(labels)
    if ttc_s.shape != flow.shape or labels.shape != flow.shape:
        raise ValueError(f"detect_obstacles: shapes differ: flow {flow.shape}, ttc_s {ttc_s.shape}, labels {labels.shape}")
    box = np.empty((flow.shape[0], 4))
    mean_ttc_s = np.empty(flow.shape[0])
    label = np.empty(flow.shape[0], dtype=np.int64)
    size = np.empty(flow.shape[0], dtype=np.int64)
    n = _clusters_kernel(flow["x"], flow["y"], ttc_s, labels.astype(np.int64, copy=False), label, box, mean_ttc_s,
                         size)
    columns = zip(label[:n].tolist(), box[:n].tolist(), mean_ttc_s[:n].tolist(), size[:n].tolist())
    return by_priority([Cluster(lab, Box(*edges), ttc, count) for lab, edges, ttc, count in columns])


@njit
def _clusters_kernel(x, y, ttc_s, labels, label_out, box_out, mean_ttc_out, size_out):
    """Per label >= 0, ascending: the label, its members' box (x min, x max, y min, y max; NaN if one is NaN), the
    mean of their finite TTCs (NaN if none; summed in member order as numpy's add.reduceat does) and their count.
    Returns the number of labels."""
    order = _members_by_label(labels)
    ttc = np.empty(order.shape[0])
    for m in range(order.shape[0]):
        ttc[m] = ttc_s[order[m]] if np.isfinite(ttc_s[order[m]]) else 0.0
    n = 0
    start = 0
    while start < order.shape[0]:
        end = start + 1
        while end < order.shape[0] and labels[order[end]] == labels[order[start]]:
            end += 1
        i = order[start]
        x0 = x1 = np.float64(x[i])
        y0 = y1 = np.float64(y[i])
        n_finite = 0
        for m in range(start, end):
            i = order[m]
            x0, x1 = _nan_min(x0, np.float64(x[i])), _nan_max(x1, np.float64(x[i]))
            y0, y1 = _nan_min(y0, np.float64(y[i])), _nan_max(y1, np.float64(y[i]))
            n_finite += np.isfinite(ttc_s[i])
        label_out[n] = labels[order[start]]
        box_out[n, 0], box_out[n, 1], box_out[n, 2], box_out[n, 3] = x0, x1, y0, y1
        total = ttc[start] + pairwise_sum(ttc, start + 1, end - start - 1)
        mean_ttc_out[n] = total / n_finite if n_finite > 0 else np.nan
        size_out[n] = end - start
        n += 1
        start = end
    return n


@njit
def _members_by_label(labels):
    """The indices of labels >= 0, sorted by label, each label's in index order (a stable sort): counting sort when
    the labels are about as many as the members (DBSCAN's 0..K-1; numba's argsort is slow on many ties), else merge
    sort."""
    members = np.flatnonzero(labels >= 0)
    if members.shape[0] == 0:
        return members
    top = labels[members].max()
    if top > 4 * members.shape[0] + 64:
        return members[np.argsort(labels[members], kind="mergesort")]
    start = np.zeros(top + 2, dtype=np.int64)
    for i in members:
        start[labels[i] + 1] += 1
    for label in range(top + 1):
        start[label + 1] += start[label]
    order = np.empty(members.shape[0], dtype=np.int64)
    for i in members:
        order[start[labels[i]]] = i
        start[labels[i]] += 1
    return order


@njit
def _nan_min(a, b):
    """np.minimum's: NaN if either is."""
    return a if a < b or np.isnan(a) else b


@njit
def _nan_max(a, b):
    return a if a > b or np.isnan(a) else b


def _is_silhouette(ob: Obstacle, max_aspect: float) -> bool:
    return ob.box.height_px > 0.0 and ob.box.width_px <= max_aspect * ob.box.height_px


def _edge_motion(x_px: np.ndarray, u_px_per_s: np.ndarray, labels: np.ndarray, label: int,
                 min_vectors: int) -> tuple[float, float] | None:
    """(mean x px, median horizontal flow px/s) of one cluster's vectors, given only those on vertical edges; None
    if too few."""
    member = labels == label
    if np.count_nonzero(member) < min_vectors:
        return None
    return float(x_px[member].mean()), float(median(u_px_per_s[member]))


def pair_expansion(a: tuple[float, float], b: tuple[float, float]) -> Expansion | None:
    """The Expansion of two vertical edges at one depth from their (x px, horizontal flow px/s); None if the
    pair is not expanding.

    Under translation the flow of a point at depth Z is u = (x - x_foe) / TTC: two edges at the same depth (the
    two silhouettes of one pole) give a line through both, whose slope is 1/TTC and whose root is the FOE's x.
    Direction alone (FAITH's half-planes) cannot place an FOE that lies outside both edges: it only says which side.
    """
    (x1, u1), (x2, u2) = sorted((a, b))
    if x2 - x1 <= 0.0:
        return None
    rate_per_s = (u2 - u1) / (x2 - x1)
    if not rate_per_s > 0.0:
        return None
    return Expansion(x1 - u1 / rate_per_s, 1.0 / rate_per_s)


def _vertical_edge_vectors(flow: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x px, y px, u px/s, label) of the vectors on vertical edges, |u| > 2 |v|: their normal flow is the
    horizontal flow, whose magnitude locates the FOE in x."""
    x_edge, y_edge, u_edge = (np.empty(flow.shape[0]) for _ in range(3))
    labels_edge = np.empty(flow.shape[0], dtype=np.int64)
    n = _vertical_edge_kernel(flow["x"], flow["y"], flow["u"], flow["v"], labels, x_edge, y_edge, u_edge, labels_edge)
    return x_edge[:n], y_edge[:n], u_edge[:n], labels_edge[:n]


@njit
def _vertical_edge_kernel(x, y, u, v, labels, x_out, y_out, u_out, labels_out):
    n = 0
    for i in range(x.shape[0]):
        ui = np.float64(u[i])
        if abs(ui) > 2.0 * abs(np.float64(v[i])):
            x_out[n], y_out[n], u_out[n], labels_out[n] = x[i], y[i], ui, labels[i]
            n += 1
    return n


def fit_expansion(x_px: np.ndarray, u_px_per_s: np.ndarray, min_vectors: int) -> Expansion | None:
    """The Expansion of vertical edges at one depth from their x (px) and horizontal flow (px/s) (no FOE and an
    infinite TTC if they do not expand); None with fewer than min_vectors.

    A least-squares line u = (x - x_foe) / TTC, refitted twice without the vectors more than three robust standard
    deviations off the last fit (flow outliers, a few vectors of other things). pair_expansion for a whole cluster:
    its FOE comes from the flow magnitudes, not from FAITH's half-planes.
    """
    if x_px.size < max(min_vectors, 2):
        return None
    fitted, rate_per_s, offset_px_per_s = _fit_expansion_kernel(np.ascontiguousarray(x_px, dtype=np.float64),
                                                                np.ascontiguousarray(u_px_per_s, dtype=np.float64))
    if not fitted:
        return None
    if not rate_per_s > 1e-6:  # a TTC beyond 10^6 s is no approach
        return Expansion(math.nan, math.inf)
    return Expansion(float(-offset_px_per_s / rate_per_s), float(1.0 / rate_per_s))


@njit
def _fit_expansion_kernel(x_px, u_px_per_s):
    """fit_expansion's three least-squares line fits, each in closed form about the kept vectors' means (a
    two-parameter fit needs no SVD: LAPACK's gelsd cost 0.5 ms a call on a large cluster): (fitted, rate 1/s,
    offset px/s); not fitted when fewer than two vectors are kept or their x are all equal."""
    n = x_px.shape[0]
    kept = np.ones(n, dtype=np.bool_)
    residual = np.empty(n)
    rate_per_s = offset_px_per_s = 0.0
    for refit in range(3):
        if refit:
            for i in range(n):
                residual[i] = abs(u_px_per_s[i] - (rate_per_s * x_px[i] + offset_px_per_s))
            limit = 3.0 * 1.4826 * median(residual[kept]) + 1e-9
            for i in range(n):
                kept[i] = residual[i] <= limit
        m = 0
        sum_x = sum_u = 0.0
        x_lo, x_hi = np.inf, -np.inf
        for i in range(n):
            if kept[i]:
                m += 1
                sum_x += x_px[i]
                sum_u += u_px_per_s[i]
                x_lo, x_hi = min(x_lo, x_px[i]), max(x_hi, x_px[i])
        if m < 2 or x_hi == x_lo:
            return False, 0.0, 0.0
        mean_x, mean_u = sum_x / m, sum_u / m
        sxx = sxu = 0.0
        for i in range(n):
            if kept[i]:
                dx = x_px[i] - mean_x
                sxx += dx * dx
                sxu += dx * (u_px_per_s[i] - mean_u)
        rate_per_s = sxu / sxx
        offset_px_per_s = mean_u - rate_per_s * mean_x
    return True, rate_per_s, offset_px_per_s


def fit_priority_expansion(obstacles: list[Obstacle], flow: np.ndarray, labels: np.ndarray,
                           settings: ObstacleSettings) -> list[Obstacle]:
    """obstacles (order kept) with the priority obstacle's own expansion, when it is a Cluster: fit_expansion over
    its vectors on vertical edges (a silhouette pair has its own). Only the priority obstacle is judged by the
    decision, so only it is fitted."""
    if not settings.fit_cluster_expansion or not obstacles or not isinstance(obstacles[0], Cluster):
        return list(obstacles)
    x_edge, _, u_edge, labels_edge = _vertical_edge_vectors(flow, labels)
    member = labels_edge == obstacles[0].label
    fit = fit_expansion(x_edge[member], u_edge[member], settings.fit_min_vectors)
    return list(obstacles) if fit is None else [replace(obstacles[0], expansion=fit), *obstacles[1:]]


def join_silhouettes(obstacles: list[Obstacle], flow: np.ndarray, labels: np.ndarray, settings: ObstacleSettings,
                     view_x_px: tuple[float, float] = (-math.inf, math.inf)) -> list[Obstacle]:
    """Join the two silhouettes of each plain upright obstacle into one obstacle; priority order kept.

    A silhouette is a thin, upright box. Taken in priority order, each silhouette not yet joined pairs with the first
    later one whose height overlaps its own by silhouette_min_y_overlap of the shorter, whose horizontal gap to it
    is at most silhouette_max_gap_px, and whose edge motion with its own is an expansion (pair_expansion). The
    SilhouettePair spans the union of the boxes; its TTC and FOE x are the pair's, from the flow magnitudes (the
    per-vector TTCs assume FAITH's FOE, which the two edges alone may not bound). Wide clusters (a textured surface)
    are never joined. obstacles is detect_obstacles(flow, ..., labels), by_priority.
    """
    # One obstacle has no partner cluster; only a loose column could join it.
    if not settings.join_silhouettes or len(obstacles) < (1 if settings.silhouette_loose_edges else 2):
        return list(obstacles)
    x_edge, y_edge, u_edge, labels_edge = _vertical_edge_vectors(flow, labels)
    # At the border of the view a silhouette may be an obstacle's inner edge with its outer edge out of view; a
    # partner beside it would then be some other, farther thing, and the two no obstacle.
    motion = [
        _edge_motion(x_edge, u_edge, labels_edge, ob.label, settings.silhouette_min_vectors)
        if _is_silhouette(ob, settings.silhouette_max_aspect) and _inside(ob, view_x_px) else None
        for ob in obstacles
    ]
    loose = None
    if settings.silhouette_loose_edges:
        unclustered = labels_edge < 0
        loose = (x_edge[unclustered], y_edge[unclustered], u_edge[unclustered])
    taken = np.zeros(len(obstacles), dtype=bool)
    out = []
    for i, seed in enumerate(obstacles):
        if taken[i]:
            continue
        partner = _first_partner(i, obstacles, motion, taken, settings)
        if partner is not None:
            j, expansion = partner
            taken[j] = True
            out.append(_pair(seed, obstacles[j], expansion))
            continue
        loose_pair = None if loose is None else _loose_edge_pair(seed, motion[i], loose, settings)
        out.append(seed if loose_pair is None else loose_pair)
    return by_priority(out)


def _first_partner(i: int, obstacles: list[Obstacle], motion: list, taken: np.ndarray,
                   settings: ObstacleSettings) -> tuple[int, Expansion] | None:
    """(index, pair_expansion) of the first free later silhouette that pairs with silhouette i, or None."""
    if motion[i] is None:
        return None
    for j in range(i + 1, len(obstacles)):
        if taken[j] or motion[j] is None or not _side_by_side(obstacles[i], obstacles[j], settings):
            continue
        expansion = pair_expansion(motion[i], motion[j])
        if expansion is not None:
            return j, expansion
    return None


def _loose_edge_pair(silhouette: Obstacle, motion: tuple[float, float] | None,
                     loose: tuple[np.ndarray, np.ndarray, np.ndarray], settings: ObstacleSettings) -> SilhouettePair | None:
    """The silhouette joined with a column of unclustered vertical-edge vectors beside it, or None.

    When the course passes just outside a plain pole, the pole's edge next to the FOE barely moves in the image: it
    fires a few events a batch, too few for DBSCAN, yet their flow magnitudes are as good as the far edge's. The
    column is the densest silhouette_loose_edge_width_px wide strip of unclustered vertical-edge vectors within
    silhouette_max_gap_px of the silhouette and inside its height. Scattered floor and wall speckle is not a column:
    it needs at least silhouette_min_vectors vectors, silhouette_loose_edge_min_share of the unclustered ones beside
    the silhouette, spread over silhouette_loose_edge_min_spread of its height.
    """
    if motion is None:
        return None
    x_px, y_px, u_px_per_s = loose
    box = silhouette.box
    gap_px = np.maximum(box.x_min_px - x_px, x_px - box.x_max_px)
    beside = ((y_px >= box.y_min_px) & (y_px <= box.y_max_px)
              & (gap_px > 0.0) & (gap_px <= settings.silhouette_max_gap_px))
    if np.count_nonzero(beside) < settings.silhouette_min_vectors:
        return None
    xs = np.sort(x_px[beside])
    in_strip = np.searchsorted(xs, xs + settings.silhouette_loose_edge_width_px, side="right") - np.arange(xs.size)
    start = int(np.argmax(in_strip))
    if in_strip[start] < max(settings.silhouette_min_vectors, settings.silhouette_loose_edge_min_share * xs.size):
        return None
    column = beside & (x_px >= xs[start]) & (x_px <= xs[start] + settings.silhouette_loose_edge_width_px)
    y_col = y_px[column]
    if float(y_col.max() - y_col.min()) < settings.silhouette_loose_edge_min_spread * box.height_px:
        return None
    column_u_px_per_s = float(median(u_px_per_s[column]))
    if abs(column_u_px_per_s) > settings.silhouette_loose_edge_max_speed_ratio * abs(motion[1]):
        return None  # a column that fast is another edge (which would form a cluster of its own), not the slow one
    expansion = pair_expansion(motion, (float(x_px[column].mean()), column_u_px_per_s))
    if expansion is None:
        return None
    edge = Box(float(x_px[column].min()), float(x_px[column].max()), float(y_col.min()), float(y_col.max()))
    return SilhouettePair(silhouette.label, box.union(edge), silhouette.size + int(np.count_nonzero(column)), expansion)


def _pair(a: Obstacle, b: Obstacle, expansion: Expansion) -> SilhouettePair:
    """One obstacle spanning both silhouettes, with the pair's FOE x and TTC."""
    return SilhouettePair(a.label, a.box.union(b.box), a.size + b.size, expansion)


def _inside(ob: Obstacle, view_x_px: tuple[float, float]) -> bool:
    return view_x_px[0] <= ob.box.x_min_px and ob.box.x_max_px <= view_x_px[1]


def _side_by_side(a: Obstacle, b: Obstacle, settings: ObstacleSettings) -> bool:
    """Whether two silhouettes overlap in height and stand close enough to be one obstacle's two sides."""
    overlap_px = min(a.box.y_max_px, b.box.y_max_px) - max(a.box.y_min_px, b.box.y_min_px)
    shorter_px = min(a.box.height_px, b.box.height_px)
    if overlap_px < settings.silhouette_min_y_overlap * shorter_px:
        return False
    gap_px = max(b.box.x_min_px - a.box.x_max_px, a.box.x_min_px - b.box.x_max_px)
    return gap_px <= settings.silhouette_max_gap_px
