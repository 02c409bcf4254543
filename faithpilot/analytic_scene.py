"""An analytic event stream: the camera flies straight along its optical axis towards a textured pole standing in
front of a textured wall whose left half is nearer than its right half. Every surface is a fronto-parallel plane with
a checkerboard texture, so each raw pixel's events are the instants a checker edge (or the pole's silhouette) sweeps
over its undistorted ray: exact, fast, and with known TTC per surface, no renderer needed.

The flight process's kernel warm-up (`faithpilot.pipeline.warmup`), `faithpilot bench batch`, the bench camera and the
tests feed the pipeline with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.types import IMU_DTYPE, make_events


@dataclass(frozen=True)
class ApproachScene:
    """Forward flight at speed_mps; depths are along the optical axis at t = 0, lateral extents in optical x (m)."""

    speed_mps: float = 2.0
    #: The pole: a vertical strip from pole_x_m[0] to pole_x_m[1] (it must straddle the course, x = 0).
    pole_x_m: tuple[float, float] = (-0.20, 0.04)
    pole_depth_m: float = 2.0
    #: The wall behind: x < 0 at wall_left_depth_m, x >= 0 at wall_right_depth_m.
    wall_left_depth_m: float = 6.0
    wall_right_depth_m: float = 12.0
    #: Checker cell size as seen at t = 0, px (each surface's cell in metres follows from its depth).
    cell_px: float = 6.0

    def __post_init__(self):
        if not self.pole_x_m[0] < 0.0 < self.pole_x_m[1]:
            raise ValueError(f"pole_x_m = {self.pole_x_m}: the pole must straddle the course (x = 0)")
        if not 0.0 < self.pole_depth_m < min(self.wall_left_depth_m, self.wall_right_depth_m):
            raise ValueError("the pole must stand in front of the wall")

    def ttc_s(self, t_us: float) -> dict[str, float]:
        """True time to contact of each surface at t_us."""
        t_s = t_us * 1e-6
        return {
            name: depth / self.speed_mps - t_s
            for name, depth in (("pole", self.pole_depth_m), ("wall_left", self.wall_left_depth_m), ("wall_right", self.wall_right_depth_m))
        }


def _checker_light(x_m: np.ndarray, y_m: np.ndarray, cell_m: float) -> np.ndarray:
    return (np.floor(x_m / cell_m) + np.floor(y_m / cell_m)) % 2 == 0


def _line_crossings(s: np.ndarray, other: np.ndarray, depth_m: float, cell_m: float, speed_mps: float,
                    t0_s: float, t1_s: float, ok: np.ndarray):
    """Instants the lines {coordinate = k cell} of a plane at depth_m sweep over rays of slope s (x/z or y/z).

    The ray meets the plane at coordinate s (depth - V t), so line k crosses at t = (depth - k cell / s) / V.
    Yields (pixel indices, t_s, light after the crossing), `other` being the ray's slope on the other axis.
    """
    a = s * (depth_m - speed_mps * t0_s)
    b = s * (depth_m - speed_mps * t1_s)
    k_lo = np.ceil(np.minimum(a, b) / cell_m)
    k_hi = np.floor(np.maximum(a, b) / cell_m)
    count = np.where(ok & (s != 0.0), k_hi - k_lo + 1, 0).astype(np.int64)
    for j in range(int(count.max(initial=0))):
        idx = np.flatnonzero(count > j)
        k = k_lo[idx] + j
        t = (depth_m - k * cell_m / s[idx]) / speed_mps
        # |coordinate| shrinks as the camera approaches: the cell entered is k - 1 for s > 0, k for s < 0.
        entered = k - (s[idx] > 0)
        across = np.floor(other[idx] * (depth_m - speed_mps * t) / cell_m)
        yield idx, t, (entered + across) % 2 == 0


def approach_events(camera: CameraModel, scene: ApproachScene, t0_us: int, t1_us: int, jitter_us: float = 0.0,
                    seed: int = 0) -> np.ndarray:
    """EVENT_DTYPE events in [t0_us, t1_us), time-sorted; ON when a pixel turns light, OFF when it turns dark."""
    xs, ys = np.meshgrid(np.arange(camera.width_px), np.arange(camera.height_px), indexing="ij")
    xs, ys = xs.ravel(), ys.ravel()
    xn, yn = camera.undistort_normalised(xs, ys)
    t0_s, t1_s, v = t0_us * 1e-6, t1_us * 1e-6, scene.speed_mps
    zp = scene.pole_depth_m
    # The pole grows over the image: a pixel sees it from t_enter on (always, if the pole covers it at t0).
    bound = np.where(xn < 0, scene.pole_x_m[0], scene.pole_x_m[1])
    with np.errstate(divide="ignore"):
        t_enter = np.where(xn == 0, -np.inf, (zp - bound / xn) / v)
    t_enter = np.where(np.abs(xn * (zp - v * t0_s)) <= np.abs(bound), -np.inf, t_enter)

    pieces = []
    wall_depth = np.where(xn < 0, scene.wall_left_depth_m, scene.wall_right_depth_m)
    always = np.full(xn.size, np.inf)
    surfaces = [(zp, t_enter, always)]
    surfaces += [(depth, -always, t_enter) for depth in sorted({scene.wall_left_depth_m, scene.wall_right_depth_m})]
    for depth, visible_from, visible_to in surfaces:
        cell_m = scene.cell_px * depth / camera.fx_px
        on_plane = np.ones(xn.size, bool) if depth == zp else wall_depth == depth
        for s, other in ((xn, yn), (yn, xn)):
            for idx, t, light in _line_crossings(s, other, depth, cell_m, v, t0_s, t1_s, on_plane):
                seen = (t >= visible_from[idx]) & (t < visible_to[idx])
                pieces.append((idx[seen], t[seen], light[seen]))
    # The silhouette: where the pole's cell differs from the wall cell it covers, the pixel changes when it enters.
    entering = np.flatnonzero((t_enter >= t0_s) & (t_enter < t1_s))
    te = t_enter[entering]
    wall_cell = scene.cell_px * wall_depth[entering] / camera.fx_px
    pole_cell = scene.cell_px * zp / camera.fx_px
    zw = wall_depth[entering] - v * te
    was = _checker_light(xn[entering] * zw, yn[entering] * zw, wall_cell)
    now = _checker_light(xn[entering] * (zp - v * te), yn[entering] * (zp - v * te), pole_cell)
    change = was != now
    pieces.append((entering[change], te[change], now[change]))

    idx = np.concatenate([p[0] for p in pieces]).astype(np.int64)
    t_us = np.concatenate([p[1] for p in pieces]) * 1e6
    pol = np.where(np.concatenate([p[2] for p in pieces]), 1, -1)
    if jitter_us > 0:
        t_us = t_us + np.random.default_rng(seed).normal(0.0, jitter_us, t_us.size)
    t_us = np.clip(np.rint(t_us), t0_us, t1_us - 1).astype(np.int64)
    order = np.argsort(t_us, kind="stable")
    return make_events(t_us[order], xs[idx[order]], ys[idx[order]], pol[order])


def still_imu(t0_us: int, t1_us: int, rate_hz: float = 1000.0) -> np.ndarray:
    """IMU samples of a camera flying straight and level: no rotation, gravity along the IMU's -y (libcaer y up)."""
    t = np.arange(t0_us, t1_us, int(1e6 / rate_hz), dtype=np.int64)
    imu = np.zeros(t.size, dtype=IMU_DTYPE)
    imu["t_us"] = t
    imu["ay_mps2"] = -9.81
    return imu
