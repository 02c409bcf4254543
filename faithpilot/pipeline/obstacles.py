"""Obstacles from clusters: per label a bounding box (undistorted px), the mean TTC (s) and the member count."""

from __future__ import annotations

import math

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
        #: The FOE's x located by the flow magnitudes of a plain obstacle's two silhouettes (join_silhouettes), px;
        #: NaN for every other obstacle.
        ("foe_x_px", np.float64),
        #: The priority obstacle's own FOE x, px, and TTC, s, fitted to the flow magnitudes of its vertical edges
        #: (fit_priority_expansion; TTC +inf when they do not expand); NaN for the others, for a silhouette pair,
        #: or with too few vectors.
        ("fit_foe_x_px", np.float64),
        ("fit_ttc_s", np.float64),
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
    out["foe_x_px"] = out["fit_foe_x_px"] = out["fit_ttc_s"] = np.nan
    # argsort puts NaN last.
    return out[np.argsort(out["mean_ttc_s"], kind="stable")]


def _is_silhouette(ob: np.void, max_aspect: float) -> bool:
    width = float(ob["x_max_px"]) - float(ob["x_min_px"])
    height = float(ob["y_max_px"]) - float(ob["y_min_px"])
    return height > 0.0 and width <= max_aspect * height


def _edge_motion(x_px: np.ndarray, u_px_per_s: np.ndarray, labels: np.ndarray, label: int,
                 min_vectors: int) -> tuple[float, float] | None:
    """(mean x px, median horizontal flow px/s) of one cluster's vectors, given only those on vertical edges; None
    if too few."""
    member = labels == label
    if np.count_nonzero(member) < min_vectors:
        return None
    return float(x_px[member].mean()), float(np.median(u_px_per_s[member]))


def pair_expansion(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float] | None:
    """(FOE x px, TTC s) of two vertical edges at one depth from their (x px, horizontal flow px/s); None if the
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
    return x1 - u1 / rate_per_s, 1.0 / rate_per_s


def _vertical_edge_vectors(flow: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x px, y px, u px/s, label) of the vectors on vertical edges, |u| > 2 |v|: their normal flow is the
    horizontal flow, whose magnitude locates the FOE in x."""
    u = flow["u"].astype(np.float64)
    on_edge = np.abs(u) > 2.0 * np.abs(flow["v"].astype(np.float64))
    return (flow["x"][on_edge].astype(np.float64), flow["y"][on_edge].astype(np.float64), u[on_edge],
            labels[on_edge])


def fit_expansion(x_px: np.ndarray, u_px_per_s: np.ndarray, min_vectors: int) -> tuple[float, float] | None:
    """(FOE x px, TTC s) of vertical edges at one depth from their x (px) and horizontal flow (px/s); (NaN, +inf)
    if they do not expand; None with fewer than min_vectors.

    A least-squares line u = (x - x_foe) / TTC, refitted twice without the vectors more than three robust standard
    deviations off the last fit (flow outliers, a few vectors of other things). pair_expansion for a whole cluster:
    its FOE comes from the flow magnitudes, not from FAITH's half-planes.
    """
    if x_px.size < max(min_vectors, 2):
        return None
    design = np.column_stack((x_px, np.ones_like(x_px)))
    kept = np.ones(x_px.size, dtype=bool)
    for refit in range(3):
        if refit:
            residual = np.abs(u_px_per_s - (rate_per_s * x_px + offset_px_per_s))
            kept = residual <= 3.0 * 1.4826 * np.median(residual[kept]) + 1e-9
        if np.count_nonzero(kept) < 2 or np.ptp(x_px[kept]) == 0.0:
            return None
        (rate_per_s, offset_px_per_s), *_ = np.linalg.lstsq(design[kept], u_px_per_s[kept], rcond=None)
    if not rate_per_s > 1e-6:  # a TTC beyond 10^6 s is no approach
        return math.nan, math.inf
    return -offset_px_per_s / rate_per_s, 1.0 / rate_per_s


def fit_priority_expansion(obstacles: np.ndarray, flow: np.ndarray, labels: np.ndarray,
                           settings: ObstacleSettings) -> np.ndarray:
    """obstacles (a copy, order kept) with the priority obstacle's fit_foe_x_px / fit_ttc_s filled in: fit_expansion
    over its vectors on vertical edges, unless it is a silhouette pair (which has its own FOE). Only the priority
    obstacle is judged by the decision, so only it is fitted."""
    out = obstacles.copy()
    if not settings.fit_cluster_expansion or out.size == 0 or math.isfinite(float(out[0]["foe_x_px"])):
        return out
    member = labels == out[0]["label"]
    x_edge, _, u_edge, _ = _vertical_edge_vectors(flow[member], labels[member])
    fit = fit_expansion(x_edge, u_edge, settings.fit_min_vectors)
    if fit is not None:
        out[0]["fit_foe_x_px"], out[0]["fit_ttc_s"] = fit
    return out


def join_silhouettes(obstacles: np.ndarray, flow: np.ndarray, labels: np.ndarray, settings: ObstacleSettings,
                     view_x_px: tuple[float, float] = (-math.inf, math.inf)) -> np.ndarray:
    """Join the two silhouettes of each plain upright obstacle into one obstacle; priority order kept.

    A silhouette is a thin, upright box. Taken in priority order, each silhouette not yet joined pairs with the first
    later one whose height overlaps its own by silhouette_min_y_overlap of the shorter, whose horizontal gap to it
    is at most silhouette_max_gap_px, and whose edge motion with its own is an expansion (pair_expansion). The pair
    spans the union of the boxes; its mean_ttc_s is the pair's TTC and foe_x_px the pair's FOE x, both from the flow
    magnitudes (the per-vector TTCs assume FAITH's FOE, which the two edges alone may not bound). Wide clusters (a
    textured surface) are never joined. obstacles is detect_obstacles(flow, ..., labels).
    """
    # One obstacle has no partner cluster; only a loose column could join it.
    if not settings.join_silhouettes or obstacles.size < (1 if settings.silhouette_loose_edges else 2):
        return obstacles
    x_edge, y_edge, u_edge, labels_edge = _vertical_edge_vectors(flow, labels)
    # At the border of the view a silhouette may be an obstacle's inner edge with its outer edge out of view; a
    # partner beside it would then be some other, farther thing, and the two no obstacle.
    motion = [
        _edge_motion(x_edge, u_edge, labels_edge, int(ob["label"]), settings.silhouette_min_vectors)
        if _is_silhouette(ob, settings.silhouette_max_aspect) and _inside(ob, view_x_px) else None
        for ob in obstacles
    ]
    loose = None
    if settings.silhouette_loose_edges:
        unclustered = labels_edge < 0
        loose = (x_edge[unclustered], y_edge[unclustered], u_edge[unclustered])
    taken = np.zeros(obstacles.size, dtype=bool)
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
    result = np.array(out, dtype=OBSTACLE_DTYPE)
    return result[np.argsort(result["mean_ttc_s"], kind="stable")]


def _first_partner(i: int, obstacles: np.ndarray, motion: list, taken: np.ndarray,
                   settings: ObstacleSettings) -> tuple[int, tuple[float, float]] | None:
    """(index, pair_expansion) of the first free later silhouette that pairs with silhouette i, or None."""
    if motion[i] is None:
        return None
    for j in range(i + 1, obstacles.size):
        if taken[j] or motion[j] is None or not _side_by_side(obstacles[i], obstacles[j], settings):
            continue
        expansion = pair_expansion(motion[i], motion[j])
        if expansion is not None:
            return j, expansion
    return None


def _loose_edge_pair(silhouette: np.void, motion: tuple[float, float] | None,
                     loose: tuple[np.ndarray, np.ndarray, np.ndarray], settings: ObstacleSettings) -> np.void | None:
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
    gap_px = np.maximum(float(silhouette["x_min_px"]) - x_px, x_px - float(silhouette["x_max_px"]))
    beside = ((y_px >= silhouette["y_min_px"]) & (y_px <= silhouette["y_max_px"])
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
    height_px = float(silhouette["y_max_px"]) - float(silhouette["y_min_px"])
    if float(y_col.max() - y_col.min()) < settings.silhouette_loose_edge_min_spread * height_px:
        return None
    column_u_px_per_s = float(np.median(u_px_per_s[column]))
    if abs(column_u_px_per_s) > settings.silhouette_loose_edge_max_speed_ratio * abs(motion[1]):
        return None  # a column that fast is another edge (which would form a cluster of its own), not the slow one
    expansion = pair_expansion(motion, (float(x_px[column].mean()), column_u_px_per_s))
    if expansion is None:
        return None
    edge = np.zeros((), dtype=OBSTACLE_DTYPE)[()]
    edge["x_min_px"], edge["x_max_px"] = x_px[column].min(), x_px[column].max()
    edge["y_min_px"], edge["y_max_px"] = y_col.min(), y_col.max()
    edge["size"] = np.count_nonzero(column)
    return _pair(silhouette, edge, expansion)


def _pair(a: np.void, b: np.void, expansion: tuple[float, float]) -> np.void:
    """One obstacle spanning both silhouettes, with the pair's FOE x and TTC."""
    joined = a.copy()
    for key, pick in (("x_min_px", min), ("y_min_px", min), ("x_max_px", max), ("y_max_px", max)):
        joined[key] = pick(joined[key], b[key])
    joined["size"] += b["size"]
    joined["foe_x_px"], joined["mean_ttc_s"] = expansion
    return joined


def _inside(ob: np.void, view_x_px: tuple[float, float]) -> bool:
    return view_x_px[0] <= float(ob["x_min_px"]) and float(ob["x_max_px"]) <= view_x_px[1]


def _side_by_side(a: np.void, b: np.void, settings: ObstacleSettings) -> bool:
    """Whether two silhouettes overlap in height and stand close enough to be one obstacle's two sides."""
    overlap_px = min(a["y_max_px"], b["y_max_px"]) - max(a["y_min_px"], b["y_min_px"])
    shorter_px = min(a["y_max_px"] - a["y_min_px"], b["y_max_px"] - b["y_min_px"])
    if overlap_px < settings.silhouette_min_y_overlap * shorter_px:
        return False
    gap_px = max(b["x_min_px"] - a["x_max_px"], a["x_min_px"] - b["x_max_px"])
    return gap_px <= settings.silhouette_max_gap_px
