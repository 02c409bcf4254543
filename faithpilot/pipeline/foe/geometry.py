"""Geometry shared by the FOE estimators: the half-plane of each flow vector, its support count, and border sides.

A flow vector (u, v) at (x, y) of a purely translating camera points away from the FOE, so the FOE lies in the
closed half-plane `u·(X − x) + v·(Y − y) ≤ 0` behind it. That holds for full and for normal flow alike. Every
estimator here writes it as `a·X + b·Y + c ≤ 0` with (a, b) the *unit* flow direction, so residuals and tolerances
are in pixels whatever the flow speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from faithpilot.jit import njit

#: A hull point this close to the image border lies on it (boundary intersections are exact, so any tiny value works).
BORDER_EPS_PX = 1e-6


@dataclass(frozen=True)
class Vectors:
    """Validated float64 flow columns with no NaN, no infinity and no zero vector, and each vector's half-plane
    `a·X + b·Y + c ≤ 0` with (a, b) the unit flow direction."""

    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray

    @property
    def n(self) -> int:
        return int(self.x.size)

    def subset(self, index: np.ndarray) -> "Vectors":
        return Vectors(*(getattr(self, f)[index] for f in "xyuvabc"))


@dataclass(frozen=True)
class Estimate:
    """One estimator's answer before the common fields are attached. `ok` False: no answer. `support`: the
    fraction of half-planes holding the answer, when the method counted it already."""

    x_px: float
    y_px: float
    bounded: bool
    side: str | None
    ok: bool = True
    support: float | None = None
    #: (x_min, x_max, y_min, y_max) px of the feasible region around the answer, when the method has one (FAITH).
    region: tuple[float, float, float, float] | None = None


NO_ESTIMATE = Estimate(np.nan, np.nan, False, None, ok=False)


@njit
def _clean_kernel(x, y, u, v):
    """One pass: keep finite non-zero rows, as float64, with their unit-normal half-plane."""
    n = x.size
    out = np.empty((7, n))
    m = 0
    for i in range(n):
        xi, yi, ui, vi = float(x[i]), float(y[i]), float(u[i]), float(v[i])
        if not (np.isfinite(xi) and np.isfinite(yi) and np.isfinite(ui) and np.isfinite(vi)):
            continue
        speed2 = ui * ui + vi * vi  # overflows (and is dropped) only beyond 1e154 px/s
        if speed2 == 0.0 or not np.isfinite(speed2):
            continue
        inv_speed = 1.0 / math.sqrt(speed2)
        ai, bi = ui * inv_speed, vi * inv_speed
        out[0, m], out[1, m], out[2, m], out[3, m] = xi, yi, ui, vi
        out[4, m], out[5, m], out[6, m] = ai, bi, -(ai * xi + bi * yi)
        m += 1
    return out[:, :m]  # each row stays contiguous


def _as_float(col) -> np.ndarray:
    col = np.asarray(col)
    # float32 fields of a FLOW_DTYPE batch go in as strided views; anything else becomes float64.
    return col if col.dtype in (np.float32, np.float64) else col.astype(np.float64)


def clean_vectors(x, y, u, v) -> Vectors:
    """Columns -> `Vectors`; drops rows with a non-finite value or a zero flow (they constrain nothing)."""
    cols = [_as_float(c) for c in (x, y, u, v)]
    for name, col in zip("xyuv", cols):
        if col.ndim != 1:
            raise ValueError(f"FOE input {name} must be one-dimensional, got shape {col.shape}")
    if len({col.size for col in cols}) != 1:
        raise ValueError(f"FOE input columns x, y, u, v must have equal lengths, got {[c.size for c in cols]}")
    return Vectors(*_clean_kernel(*cols))


@njit
def support_count(a: np.ndarray, b: np.ndarray, c: np.ndarray, x_px: float, y_px: float, tol_px: float) -> int:
    """Number of half-planes that contain the point (within tol_px)."""
    count = 0
    for i in range(a.size):
        if a[i] * x_px + b[i] * y_px + c[i] <= tol_px:
            count += 1
    return count


def support_fraction(vec: Vectors, x_px: float, y_px: float, tol_px: float = 1e-9) -> float:
    """Fraction (0..1) of the vectors whose half-plane contains the point; 0 for no vectors or a NaN point."""
    if vec.n == 0 or not (np.isfinite(x_px) and np.isfinite(y_px)):
        return 0.0
    return support_count(vec.a, vec.b, vec.c, float(x_px), float(y_px), tol_px) / vec.n


def side_of_touch(left: bool, right: bool, up: bool, down: bool, x_px: float, y_px: float, width_px: float, height_px: float) -> str | None:
    """Of the image borders an (unbounded) region touches, the one nearest its centre: where the course lies.

    "up" is the top row (y = 0), "down" the bottom row, "left" x = 0, "right" x = width. None if none is touched.
    """
    distances = {
        "left": (left, x_px),
        "right": (right, width_px - x_px),
        "up": (up, y_px),
        "down": (down, height_px - y_px),
    }
    touched = [(d, side) for side, (hit, d) in distances.items() if hit]
    return min(touched)[1] if touched else None


def side_of_region(x_min: float, x_max: float, y_min: float, y_max: float, x_px: float, y_px: float,
                   width_px: float, height_px: float) -> str | None:
    """Of the image borders a feasible region's bounding box reaches, the one it lies along for the largest part of
    that border's length: where the course lies (None when it reaches none, i.e. the FOE is in view).

    A sideways course's region is a band along one border that also reaches the two borders beside it for a short
    stretch; the nearest touched border to the estimate (side_of_touch) then flips between them with the hull's y.
    Equal fractions (a corner) go to the border nearest the estimate."""
    left, right, up, down = touches_border(x_min, x_max, y_min, y_max, width_px, height_px)
    along_x = (min(x_max, width_px) - max(x_min, 0.0)) / width_px
    along_y = (min(y_max, height_px) - max(y_min, 0.0)) / height_px
    nearest = {"left": x_px, "right": width_px - x_px, "up": y_px, "down": height_px - y_px}
    touched = [(-along_y, nearest[s], s) for s, hit in (("left", left), ("right", right)) if hit]
    touched += [(-along_x, nearest[s], s) for s, hit in (("up", up), ("down", down)) if hit]
    return min(touched)[2] if touched else None


def side_of_point(x_px: float, y_px: float, width_px: float, height_px: float) -> str | None:
    """For a point estimate: the border it lies beyond (or on), None when strictly inside the image."""
    # Unclamped distances: the border overshot furthest wins (its distance is the most negative).
    return side_of_touch(x_px <= 0.0, x_px >= width_px, y_px <= 0.0, y_px >= height_px, x_px, y_px, width_px, height_px)


@njit
def feasible_region_bbox(a, b, c, x_px, y_px, tol_px, width_px, height_px):
    """Bounding box (x_min, x_max, y_min, y_max) of the image rectangle clipped by every half-plane that contains
    (x_px, y_px): the area the vectors consistent with that point leave for the FOE. Sutherland-Hodgman clipping
    of a convex polygon, so the result stays convex and holds the point."""
    cap = a.size + 5  # clipping a convex polygon by one half-plane adds at most one vertex
    px = np.empty(cap)
    py = np.empty(cap)
    qx = np.empty(cap)
    qy = np.empty(cap)
    px[:4] = np.array([0.0, 0.0, width_px, width_px])
    py[:4] = np.array([0.0, height_px, height_px, 0.0])
    n = 4
    x_min, x_max, y_min, y_max = 0.0, width_px, 0.0, height_px
    for i in range(a.size):
        if a[i] * x_px + b[i] * y_px + c[i] > tol_px:
            continue
        # Most half-planes hold the whole bounding box, hence the polygon: one test at its farthest corner.
        if max(a[i] * x_max, a[i] * x_min) + max(b[i] * y_max, b[i] * y_min) + c[i] <= 0.0:
            continue
        m = 0
        for k in range(n):
            k2 = k + 1 if k + 1 < n else 0
            d1 = a[i] * px[k] + b[i] * py[k] + c[i]
            d2 = a[i] * px[k2] + b[i] * py[k2] + c[i]
            if d1 <= 0.0:
                qx[m] = px[k]
                qy[m] = py[k]
                m += 1
            if (d1 < 0.0 < d2) or (d2 < 0.0 < d1):
                t = d1 / (d1 - d2)
                qx[m] = px[k] + t * (px[k2] - px[k])
                qy[m] = py[k] + t * (py[k2] - py[k])
                m += 1
        if m == 0:  # only roundoff can empty it (the point is inside): keep the last polygon
            continue
        px, qx = qx, px
        py, qy = qy, py
        n = m
        x_min, x_max, y_min, y_max = px[:n].min(), px[:n].max(), py[:n].min(), py[:n].max()
    return x_min, x_max, y_min, y_max


def touches_border(x_min: float, x_max: float, y_min: float, y_max: float, width_px: float,
                   height_px: float) -> tuple[bool, bool, bool, bool]:
    """(left, right, up, down): which image borders a region's bounding box reaches."""
    return (x_min <= BORDER_EPS_PX, x_max >= width_px - BORDER_EPS_PX, y_min <= BORDER_EPS_PX,
            y_max >= height_px - BORDER_EPS_PX)
