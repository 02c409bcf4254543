"""A DVS pixel array as v2e models one (Hu, Liu, Delbruck, CVPR workshops 2021), behind the lens's blur.

Input: log-irradiance frames at increasing times (flat [x*height + y] arrays, natural log). Per frame step (t0, t1]:
1. optics: the lens's point-spread function, a Gaussian of `blur_sigma_px`, applied to the linear irradiance.
   A real edge is never a step at the sensor: measured on the real DAVIS240C roll recording, a pixel fires the
   events of one edge crossing about one crossing time apart (never closer than ~0.6 of one), which only a blur
   of about a pixel reproduces; a sharp edge fires them all at once (`faithpilot bench sim-vs-real`);
2. photoreceptor: a first-order low-pass of the log-irradiance whose cutoff scales with the irradiance (v2e), at
   `photoreceptor_cutoff_hz` for a linear irradiance of 1 (the renderer's brightest surfaces), floored at 1 %;
3. change detector: each crossing of the memorised level +- C (C per pixel and polarity, Gaussian mismatch drawn
   once) emits one event at the linearly interpolated time and moves the level by C; within `refractory_us` of
   the pixel's last event the level moves but nothing is emitted;
4. leak: the memorised level drifts down by `leak_rate_hz` * C_on per second, so a still pixel fires ON events
   at about that rate (v2e's leak events);
5. timestamps: Gaussian jitter of `timestamp_jitter_us` (clipped to the step, the output stays time-sorted);
6. background activity (Poisson per pixel, random polarity) and hot pixels, as before.
The pixels' starting levels spread about the first frame's by `initial_level_spread` thresholds (a running sensor's
pixels differ by their histories). `EventSimSettings.clean_pixels()` turns 1, 2, 4, 5 and the spread off: the ideal
pixel the analytic tests measure against. Frames go through `PixelArray.optics` before `reset` and `step`, so a
caller that sizes its steps by the change the pixels see blurs each frame once.
"""

from __future__ import annotations

import math

import numpy as np

from faithpilot.jit import njit
from faithpilot.sim.settings import EventSimSettings
from faithpilot.types import EVENT_DTYPE

#: Smallest C a mismatch draw may give (a C near zero would fire without bound).
_MIN_THRESHOLD = 0.01
#: The photoreceptor's cutoff never falls below this fraction of photoreceptor_cutoff_hz (v2e floors it too).
_MIN_CUTOFF_FRACTION = 0.01


@njit
def _gaussian_kernel(sigma_px):
    radius = max(1, int(math.ceil(3.0 * sigma_px)))
    k = np.empty(2 * radius + 1)
    for i in range(-radius, radius + 1):
        k[i + radius] = math.exp(-0.5 * (i / sigma_px) ** 2)
    return k / k.sum()


@njit
def _exp_into(values, out):
    """out[i] = exp(values[i]), reusing the last result while the value repeats (a flat area repeats it along a
    column; the same number in gives the same number out, so the result is that of one exp per element)."""
    last_v, last_e = math.nan, math.nan
    for i in range(values.shape[0]):
        v = values[i]
        if v != last_v:
            last_v, last_e = v, math.exp(v)
        out[i] = last_e


@njit(inline="always")
def _add_scaled(acc, weight, values):
    for i in range(acc.shape[0]):
        acc[i] += weight * values[i]


@njit
def blur_log_frame(log_frame, width, height, sigma_px, out):
    """The log of the Gaussian-blurred linear irradiance (separable, borders clamped); flat [x*height + y].

    Each output is the kernel-weighted sum of its 2r+1 neighbours added in kernel order from 0.0, as a loop per
    pixel would add them; the taps are accumulated over whole columns so the loops vectorise."""
    k = _gaussian_kernel(sigma_px)
    r = (k.shape[0] - 1) // 2
    linear = np.empty(width * height)
    _exp_into(log_frame, linear)
    along_y = np.empty_like(linear)
    # y in [lo, hi) reads no clamped neighbour
    lo = min(r, height)
    hi = max(height - r, lo)
    for x in range(width):
        col = linear[x * height:(x + 1) * height]
        dst = along_y[x * height:(x + 1) * height]
        inner = dst[lo:hi]
        inner[:] = 0.0
        for j in range(2 * r + 1):
            _add_scaled(inner, k[j], col[lo - r + j:hi - r + j])
        for y in range(height):
            if lo <= y < hi:
                continue
            acc = 0.0
            for j in range(-r, r + 1):
                acc += k[j + r] * col[min(max(y + j, 0), height - 1)]
            dst[y] = acc
    row = np.empty(height)
    for x in range(width):
        row[:] = 0.0
        for j in range(2 * r + 1):
            src = min(max(x + j - r, 0), width - 1) * height
            _add_scaled(row, k[j], along_y[src:src + height])
        last_a, last_l = math.nan, math.nan
        for y in range(height):
            a = row[y]
            if a != last_a:
                last_a, last_l = a, math.log(a)
            out[x * height + y] = last_l


@njit
def _photoreceptor(lp, l1, dt_s, cutoff_hz, out):
    """lp after dt_s of a first-order low-pass toward l1 whose cutoff is cutoff_hz * irradiance (capped at 1)."""
    last_l, last_f, decay = math.nan, math.nan, math.nan
    for i in range(lp.shape[0]):
        if l1[i] != last_l:  # a flat area repeats both exps' arguments
            last_l = l1[i]
            f = cutoff_hz * min(max(math.exp(l1[i]), _MIN_CUTOFF_FRACTION), 1.0)
            if f != last_f:
                last_f, decay = f, math.exp(-2.0 * math.pi * f * dt_s)
        out[i] = l1[i] + (lp[i] - l1[i]) * decay


@njit
def _crossings(l0, l1, ref, c_on, c_off, last_us, t0_us, t1_us, refractory_us, height, leak_thresholds):
    """Threshold crossings of every pixel between two levels (l0 at t0, l1 at t1, flat [x*height + y] arrays),
    while each memorised level leaks down by leak_thresholds * C_on over the step (linearly, so the crossing times
    stay exact: the level rises against the leaking reference). Updates ref and last_us in place; returns unsorted
    (t_us, x, y, p) columns."""
    n_pix = l0.shape[0]
    bound = 0
    for i in range(n_pix):  # the buffers' size: the crossings each pixel can make (most make none: no division)
        d = l1[i] + leak_thresholds * c_on[i] - ref[i]
        if d >= c_on[i]:
            bound += int(d / c_on[i])
        elif -d >= c_off[i]:
            bound += int(-d / c_off[i])
    t_out = np.empty(bound, np.int64)
    x_out = np.empty(bound, np.uint16)
    y_out = np.empty(bound, np.uint16)
    p_out = np.empty(bound, np.int8)
    dt = float(t1_us - t0_us)
    n = 0
    for i in range(n_pix):
        drift = leak_thresholds * c_on[i]
        a, b = l0[i], l1[i] + drift  # relative to the reference as it stood at t0
        slope = b - a
        if slope == 0.0:
            continue
        sign = 1 if slope > 0.0 else -1
        c = c_on[i] if sign > 0 else c_off[i]
        while (b - ref[i]) * sign >= c:
            level = ref[i] + sign * c
            ref[i] = level
            # the invariant |l0 - ref| < C puts every crossing strictly after t0
            t = t0_us + (level - a) / slope * dt
            t_us = min(max(np.int64(round(t)), t0_us + 1), t1_us)
            if t_us - last_us[i] >= refractory_us:
                last_us[i] = t_us
                t_out[n] = t_us
                x_out[n] = i // height
                y_out[n] = i % height
                p_out[n] = sign
                n += 1
        ref[i] -= drift
    return t_out[:n], x_out[:n], y_out[:n], p_out[:n]


class PixelArray:
    """The sensor's pixels: feed log-irradiance frames in time order (`reset`, then `step`), get events."""

    def __init__(self, width_px: int, height_px: int, settings: EventSimSettings, rng: np.random.Generator):
        self.width, self.height, self.settings, self.rng = width_px, height_px, settings, rng
        n_pix = width_px * height_px
        c, c_std = settings.contrast_threshold, settings.contrast_threshold_std
        self.c_on = np.maximum(rng.normal(c, c_std, n_pix), _MIN_THRESHOLD)
        self.c_off = np.maximum(rng.normal(c, c_std, n_pix), _MIN_THRESHOLD)
        self.hot_pixels = rng.choice(n_pix, size=min(settings.hot_pixel_count, n_pix), replace=False)
        self.t_us: int | None = None
        self._level = np.empty(n_pix)  # the photoreceptor's output at t_us
        self._next = np.empty(n_pix)
        self._ref = np.empty(n_pix)
        self._last_us = np.empty(n_pix, dtype=np.int64)

    def optics(self, log_frame: np.ndarray) -> np.ndarray:
        """The frame as the lens delivers it to the pixels (a new array when blurred, else log_frame itself)."""
        sigma = self.settings.blur_sigma_px
        if sigma <= 0.0:
            return log_frame
        out = np.empty_like(log_frame)
        blur_log_frame(log_frame, self.width, self.height, sigma, out)
        return out

    def reset(self, t_us: int, seen_frame: np.ndarray) -> None:
        """Start at t_us settled on this frame as the lens delivers it (`optics`): each pixel's level memorised, so
        no events yet."""
        self._level = seen_frame.astype(np.float64, copy=True)
        self._ref = self._level.copy()
        spread = self.settings.initial_level_spread
        if spread > 0.0:
            offset = self.rng.normal(0.0, spread, self._ref.size) * np.where(
                self.rng.random(self._ref.size) < 0.5, self.c_on, self.c_off)
            # strictly between the ON and the OFF threshold: no event fires before the irradiance moves
            self._ref += np.clip(offset, -0.999 * self.c_on, 0.999 * self.c_off)
        self._last_us = np.full(self._level.shape[0], np.iinfo(np.int64).min // 2, dtype=np.int64)
        self.t_us = int(t_us)

    def step(self, t1_us: int, seen_frame: np.ndarray) -> np.ndarray:
        """Events in (t_us, t1_us] as the irradiance the lens delivers (`optics`) moves to seen_frame at t1_us;
        EVENT_DTYPE sorted by time."""
        s, t0_us = self.settings, self.t_us
        if t0_us is None:
            raise RuntimeError("PixelArray.step before reset")
        dt_s = (t1_us - t0_us) * 1e-6
        if s.photoreceptor_cutoff_hz > 0.0:
            _photoreceptor(self._level, seen_frame, dt_s, s.photoreceptor_cutoff_hz, self._next)
        else:
            self._next[:] = seen_frame
        cols = _crossings(self._level, self._next, self._ref, self.c_on, self.c_off, self._last_us, t0_us, t1_us,
                          s.refractory_us, self.height, s.leak_rate_hz * dt_s)
        if s.timestamp_jitter_us > 0.0 and cols[0].size:
            jitter = np.rint(self.rng.normal(0.0, s.timestamp_jitter_us, cols[0].size)).astype(np.int64)
            cols = (np.clip(cols[0] + jitter, t0_us + 1, t1_us),) + cols[1:]
        self._level, self._next = self._next, self._level
        self.t_us = int(t1_us)
        return _sorted(cols, self._noise(t0_us, t1_us))

    def _noise(self, t0_us: int, t1_us: int) -> tuple[np.ndarray, ...]:
        """Background activity and hot pixels in (t0, t1]: Poisson counts, uniform times, random polarity."""
        s, dt_s = self.settings, (t1_us - t0_us) * 1e-6
        n_pix = self._level.shape[0]
        n_ba = self.rng.poisson(s.noise_rate_hz * n_pix * dt_s)
        pix = self.rng.integers(0, n_pix, n_ba)
        if self.hot_pixels.size:
            hot_counts = self.rng.poisson(s.hot_pixel_rate_hz * dt_s, self.hot_pixels.size)
            pix = np.concatenate([pix, np.repeat(self.hot_pixels, hot_counts)])
        t = self.rng.integers(t0_us + 1, t1_us + 1, pix.size, dtype=np.int64)
        p = self.rng.choice(np.array([-1, 1], dtype=np.int8), pix.size)
        h = self.height
        return t, (pix // h).astype(np.uint16), (pix % h).astype(np.uint16), p


def _sorted(*column_sets) -> np.ndarray:
    t = np.concatenate([c[0] for c in column_sets])
    out = np.empty(t.size, dtype=EVENT_DTYPE)
    order = np.argsort(t, kind="stable")
    for name, k in (("t_us", 0), ("x", 1), ("y", 2), ("p", 3)):
        out[name] = np.concatenate([c[k] for c in column_sets])[order]
    return out
