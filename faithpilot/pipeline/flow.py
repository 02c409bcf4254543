"""Normal optic flow by local plane fitting on the surface of active events (SAE), one vector per accepted event.

Differences from the authors' dvs_of (faith_reference.md §1.2), each on purpose:
- the fit runs in *undistorted pixel* coordinates, so the flow comes out in px/s at the event's undistorted position
  and every threshold is in px: the speed cap is theirs times f, the determinant cut theirs times f^4;
- the plane has an intercept (fitted, not forced through the centre event), so the centre's timestamp jitter does
  not tilt the plane;
- the gap cut's time scale is the age of the min_points-th youngest neighbour, not the first non-collinear one
  (one jittered near-zero age there truncated whole edges);
- the SAE is explicitly initialised (NEVER_US = "no event yet"), and border pixels use the part of their patch that
  lies on the sensor instead of being rejected;
- with the burst rule on (burst_gap_us > 0, the default), the SAE dates a pixel by the *first* event of a burst:
  an edge fires several same-polarity events while it passes one pixel, and stamping the pixel with the last of
  them flattens the time surface across the edge. A real DAVIS240C pixel fires them about one crossing time
  apart (its edges are blurred over pixels), so at 20-60 px/s a burst lasts 50-300 ms: with a 15 ms cap the real
  roll recording's speeds came out 1.4-1.9x too fast. An event soon after the pixel's previous same-polarity event,
  with no event of the other polarity between (chained: each repeat extends the burst), is a repeat: no fit, no
  stamp. "Soon" is burst_sweeps times the time the pixel's last fitted edge took to cross one pixel, at most
  burst_gap_us (and burst_gap_us before the pixel has a fit); the next edge of a texture fires the other polarity
  first, so it is never taken for a repeat;
- a fit is also refused when its plane explains less than min_plane_r2 of the variance of the patch's ages
  (R^2), a test that does not loosen with the patch's age as the normalised MSE does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.jit import njit
from faithpilot.pipeline.noise import NEVER_US, check_time_map, event_columns, new_time_map
from faithpilot.pipeline.settings import FlowSettings
from faithpilot.queues import count_drop
from faithpilot.types import FLOW_DTYPE


@dataclass
class FlowState:
    #: int64 [2, width, height], per pixel the time of the first event of its newest burst, ON (index 0) and OFF
    #: (index 1); NEVER_US before the first event (the authors' SAE was never initialised).
    sae_us: np.ndarray
    #: int64 [2, width, height], per pixel the time of its newest event, repeats included (where bursts chain).
    seen_us: np.ndarray
    #: float64 [2, width, height], per pixel the time its last fitted edge took to cross one pixel, µs (0: no fit).
    sweep_us: np.ndarray

    @classmethod
    def create(cls, width_px: int, height_px: int) -> "FlowState":
        return cls(new_time_map("FlowState", width_px, height_px, 2), new_time_map("FlowState", width_px, height_px, 2),
                   np.zeros((2, width_px, height_px), dtype=np.float64))


# Running sums of a plane fit in one float64 array: n, Σx, Σy, Στ, Σxx, Σyy, Σxy, Σxτ, Σyτ, Σττ, with x, y the
# offsets from the centre event (px) and τ = -age (µs), so a point can be added or removed in O(1).
_N, _SX, _SY, _ST, _SXX, _SYY, _SXY, _SXT, _SYT, _STT = range(10)


@njit
def _accumulate(sums, dx, dy, tau, weight):
    sums[_N] += weight
    sums[_SX] += weight * dx
    sums[_SY] += weight * dy
    sums[_ST] += weight * tau
    sums[_SXX] += weight * dx * dx
    sums[_SYY] += weight * dy * dy
    sums[_SXY] += weight * dx * dy
    sums[_SXT] += weight * dx * tau
    sums[_SYT] += weight * dy * tau
    sums[_STT] += weight * tau * tau


@njit
def _solve_plane(sums, min_det_px4):
    """Least-squares plane τ = a x + b y + c from the sums. Returns (ok, a, b, c, nmse): a, b in µs/px;
    nmse = mean squared residual / mean(τ)^2, the authors' normalisation (RMS residual as a fraction of the
    patch's mean age), so their 0.25^2 keeps its meaning."""
    n = sums[_N]
    mx, my, mt = sums[_SX] / n, sums[_SY] / n, sums[_ST] / n
    cxx = sums[_SXX] - sums[_SX] * mx
    cyy = sums[_SYY] - sums[_SY] * my
    cxy = sums[_SXY] - sums[_SX] * my
    cxt = sums[_SXT] - sums[_SX] * mt
    cyt = sums[_SYT] - sums[_SY] * mt
    ctt = sums[_STT] - sums[_ST] * mt
    # Centred scatter determinant in px^4: small when the points lie on (nearly) one line.
    det = cxx * cyy - cxy * cxy
    if det < min_det_px4 or det <= 0.0 or mt == 0.0:
        return False, 0.0, 0.0, 0.0, np.inf, 0.0
    a = (cyy * cxt - cxy * cyt) / det
    b = (cxx * cyt - cxy * cxt) / det
    ssr = max(ctt - a * cxt - b * cyt, 0.0)
    r2 = 1.0 - ssr / ctt if ctt > 0.0 else 0.0
    return True, a, b, mt - a * mx - b * my, (ssr / n) / (mt * mt), r2


@njit
def _normal_flow_kernel(
    t_us, x, y, p, sae_us, seen_us, sweep_us, ux_px, uy_px,
    radius, min_points, max_age_us, gap_factor, max_nmse, outlier_refits, min_det_px4, min_speed, max_speed,
    burst_gap_us, burst_sweeps, min_r2, fit_stride, out_t, out_x, out_y, out_u, out_v,
):
    """Plane fit per event in time order (of every fit_stride-th event; every event updates the time maps); fills
    the out_* columns, returns (count, out_of_range, out_of_order)."""
    width = ux_px.shape[0]
    height = ux_px.shape[1]
    side = 2 * radius + 1
    # Sort key per neighbour: age in the high bits, its slot in the patch in the low 8 (side^2 <= 121 < 256).
    keys = np.empty(side * side, dtype=np.int64)
    gathered = np.empty(side * side, dtype=np.int64)
    dxs = np.empty(side * side, dtype=np.float64)
    dys = np.empty(side * side, dtype=np.float64)
    taus = np.empty(side * side, dtype=np.float64)
    sums = np.zeros(10, dtype=np.float64)
    # A slot's pixel offsets from the centre, looked up instead of divided out of the slot for every neighbour.
    slot_ox = np.empty(side * side, dtype=np.int64)
    slot_oy = np.empty(side * side, dtype=np.int64)
    for slot in range(side * side):
        slot_ox[slot] = slot // side - radius
        slot_oy[slot] = slot % side - radius
    count = 0
    out_of_range = 0
    out_of_order = 0
    for i in range(t_us.shape[0]):
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        if xi >= width or yi >= height:
            out_of_range += 1
            continue
        ch = 0 if p[i] > 0 else 1
        t = t_us[i]
        seen = seen_us[ch, xi, yi]
        if t < seen:
            out_of_order += 1
            continue
        seen_us[ch, xi, yi] = t
        sweep = sweep_us[ch, xi, yi]
        repeat_us = burst_gap_us if sweep == 0.0 else min(np.float64(burst_gap_us), burst_sweeps * sweep)
        # A repeat within the burst that dated this pixel; an event of the other polarity since ends the burst (the
        # next edge of a texture alternates polarity, so a long burst window cannot swallow it).
        if seen != NEVER_US and t - seen < repeat_us and seen_us[1 - ch, xi, yi] <= seen:
            continue
        sae_us[ch, xi, yi] = t
        if i % fit_stride != 0:
            continue
        # Gather the on-sensor part of the patch (the centre has age 0).
        m = 0
        x0 = max(xi - radius, 0)
        y0 = max(yi - radius, 0)
        for nx in range(x0, min(xi + radius + 1, width)):
            for ny in range(y0, min(yi + radius + 1, height)):
                s = sae_us[ch, nx, ny]
                if s == NEVER_US:
                    continue
                age = t - s
                if age < 0 or age > max_age_us:
                    continue
                gathered[m] = (age << 8) | ((nx - xi + radius) * side + (ny - yi + radius))
                m += 1
        if m < min_points:
            continue
        # Sorted by age, each key placed at its rank (the keys are distinct, the slot is in them): free of the
        # data-dependent branches of an insertion sort, which the CPU mispredicts; done only for a patch that is fitted.
        for j in range(m):
            key = gathered[j]
            rank = 0
            for k in range(m):
                rank += gathered[k] < key
            keys[rank] = key
        # Gap cut: an older edge's passage shows as a jump in age much larger than the local time per pixel.
        # Jumps before index min_points-1 are bounded by that point's age, so at least min_points survive.
        limit = gap_factor * (keys[min_points - 1] >> 8)
        n = min_points
        while n < m and (keys[n] >> 8) - (keys[n - 1] >> 8) <= limit:
            n += 1
        cx = np.float64(ux_px[xi, yi])
        cy = np.float64(uy_px[xi, yi])
        sums[:] = 0.0
        for j in range(n):
            slot = keys[j] & 255
            nx = xi + slot_ox[slot]
            ny = yi + slot_oy[slot]
            dxs[j] = ux_px[nx, ny] - cx
            dys[j] = uy_px[nx, ny] - cy
            taus[j] = -np.float64(keys[j] >> 8)
            _accumulate(sums, dxs[j], dys[j], taus[j], 1.0)
        ok, a, b, c, nmse, r2 = _solve_plane(sums, min_det_px4)
        refits = 0
        while ok and (nmse > max_nmse or r2 < min_r2) and refits < outlier_refits and n > min_points:
            # Drop the point with the largest residual (swap it to the end, downdate the sums) and refit.
            worst = 0
            worst_r = -1.0
            for j in range(n):
                r = abs(a * dxs[j] + b * dys[j] + c - taus[j])
                if r > worst_r:
                    worst_r = r
                    worst = j
            _accumulate(sums, dxs[worst], dys[worst], taus[worst], -1.0)
            n -= 1
            dxs[worst] = dxs[n]
            dys[worst] = dys[n]
            taus[worst] = taus[n]
            ok, a, b, c, nmse, r2 = _solve_plane(sums, min_det_px4)
            refits += 1
        if not ok or nmse > max_nmse or r2 < min_r2:
            continue
        # The flow is along the time gradient g (µs/px) with speed 1/|g|: v = g/|g|^2, scaled to px/s.
        g2 = a * a + b * b
        if g2 == 0.0:
            continue
        speed = 1e6 / np.sqrt(g2)
        if speed > max_speed or speed < min_speed:
            continue
        if burst_gap_us > 0:
            sweep_us[ch, xi, yi] = 1e6 / speed
        out_t[count] = t
        out_x[count] = cx
        out_y[count] = cy
        out_u[count] = 1e6 * a / g2
        out_v[count] = 1e6 * b / g2
        count += 1
    return count, out_of_range, out_of_order


def normal_flow(events: np.ndarray, state: FlowState, settings: FlowSettings, camera: CameraModel,
                batch_ms: float | None = None) -> np.ndarray:
    """EVENT_DTYPE (time-sorted) -> FLOW_DTYPE: one vector per event whose local plane fit is accepted.

    x, y = the event's undistorted pixel position (camera.undistortion_table_px), u, v = normal flow px/s there.
    Each event is fitted on its own polarity's SAE. `batch_ms`: the events are one batch of the flight's time grid
    (pipeline.batch_ms); above flow.max_fits_per_s times it, only an even stride is fitted (flow.fits_shed), all of
    them stamping the SAE (a burst's crossing time comes from fitted events only). None (a caller that does not cut
    the stream into timed batches): every event is fitted.
    Events outside the sensor are dropped (flow.out_of_range), as are events older than their pixel's stored time
    (flow.out_of_order)."""
    t_us, x, y, p = event_columns(events, "normal_flow")
    for name, dtype in (("sae_us", np.int64), ("seen_us", np.int64), ("sweep_us", np.float64)):
        check_time_map(getattr(state, name), 3, "normal_flow", f"FlowState.{name}", dtype)
        if getattr(state, name).shape != (2, camera.width_px, camera.height_px):
            raise ValueError(
                f"normal_flow: FlowState.{name} has shape {getattr(state, name).shape}, the camera needs "
                f"(2, {camera.width_px}, {camera.height_px})"
            )
    ux_px, uy_px = camera.undistortion_table_px
    n = t_us.shape[0]
    out_t = np.empty(n, dtype=np.int64)
    out_x = np.empty(n, dtype=np.float32)
    out_y = np.empty(n, dtype=np.float32)
    out_u = np.empty(n, dtype=np.float32)
    out_v = np.empty(n, dtype=np.float32)
    max_fits = 0
    if batch_ms is not None and settings.max_fits_per_s:
        max_fits = max(round(settings.max_fits_per_s * batch_ms / 1000), 1)
    fit_stride = -(-n // max_fits) if 0 < max_fits < n else 1
    if fit_stride > 1:
        count_drop("flow", "fits_shed", n - -(-n // fit_stride))
    count, out_of_range, out_of_order = _normal_flow_kernel(
        t_us, x, y, p, state.sae_us, state.seen_us, state.sweep_us, ux_px, uy_px,
        np.int64(settings.radius_px), np.int64(settings.min_points), np.int64(settings.max_age_us),
        float(settings.gap_factor), float(settings.max_nmse), np.int64(settings.outlier_refits),
        float(settings.min_determinant_px4), float(settings.min_speed_px_per_s), float(settings.max_speed_px_per_s),
        np.int64(settings.burst_gap_us), float(settings.burst_sweeps), float(settings.min_plane_r2),
        np.int64(fit_stride), out_t, out_x, out_y, out_u, out_v,
    )
    if out_of_range:
        count_drop("flow", "out_of_range", int(out_of_range))
    if out_of_order:
        count_drop("flow", "out_of_order", int(out_of_order))
    flow = np.empty(count, dtype=FLOW_DTYPE)
    flow["t_us"] = out_t[:count]
    flow["x"] = out_x[:count]
    flow["y"] = out_y[:count]
    flow["u"] = out_u[:count]
    flow["v"] = out_v[:count]
    return flow
