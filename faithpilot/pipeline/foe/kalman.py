"""Constant-velocity Kalman filter on the FOE (x, y) across batches: the course changes smoothly, estimates jitter.

State (x, y, vx, vy) in px and px/s; the process noise is white acceleration of std `kalman_process_noise_px_per_s2`;
a measurement has std `kalman_measurement_noise_px`, times `kalman_low_confidence_factor` when it is flagged low
confidence (the fallback answered, or too few vectors), so a weak estimate nudges the track instead of moving it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from faithpilot.pipeline.settings import FoeSettings

if TYPE_CHECKING:  # the package imports this module before it defines FoeResult
    from faithpilot.pipeline.foe import FoeResult

#: Prior std of the FOE's image speed when a track starts, px/s (a course sweeping the image in about a second).
_INITIAL_SPEED_STD_PX_PER_S = 200.0

_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


class FoeTracker:
    def __init__(self, settings: FoeSettings):
        self.settings = settings
        self.state: np.ndarray | None = None  # (x, y, vx, vy)
        self.cov: np.ndarray | None = None
        self.t_us: int | None = None

    def reset(self) -> None:
        self.state = self.cov = self.t_us = None

    def _predict(self, t_us: int) -> None:
        dt_s = (t_us - self.t_us) * 1e-6
        if dt_s <= 0.0:
            return
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt_s
        q_axis = self.settings.kalman_process_noise_px_per_s2**2 * np.array(
            [[dt_s**4 / 4.0, dt_s**3 / 2.0], [dt_s**3 / 2.0, dt_s**2]]
        )
        q = np.zeros((4, 4))
        q[np.ix_([0, 2], [0, 2])] = q_axis
        q[np.ix_([1, 3], [1, 3])] = q_axis
        self.state = f @ self.state
        self.cov = f @ self.cov @ f.T + q
        self.t_us = t_us

    def update(self, result: FoeResult, t_us: int) -> FoeResult:
        """Fold one estimate in (taken at t_us) and return it with the filtered x_px, y_px; other fields unchanged.

        An estimate from no vectors (the image-centre placeholder) or a non-finite one only advances the
        prediction; before the first usable one the input is returned."""
        t_us = int(t_us)
        finite = result.n_vectors > 0 and math.isfinite(result.x_px) and math.isfinite(result.y_px)
        sigma_px = self.settings.kalman_measurement_noise_px
        if result.low_confidence:
            sigma_px *= self.settings.kalman_low_confidence_factor
        if self.state is None:
            if not finite:
                return result
            self.state = np.array([result.x_px, result.y_px, 0.0, 0.0])
            self.cov = np.diag([sigma_px**2, sigma_px**2, _INITIAL_SPEED_STD_PX_PER_S**2, _INITIAL_SPEED_STD_PX_PER_S**2])
            self.t_us = t_us
            return result
        if t_us < self.t_us:  # out of order: restart rather than predict backwards
            self.reset()
            return self.update(result, t_us)
        self._predict(t_us)
        if finite:
            innovation = np.array([result.x_px, result.y_px]) - _H @ self.state
            s = _H @ self.cov @ _H.T + np.eye(2) * sigma_px**2
            gain = self.cov @ _H.T @ np.linalg.inv(s)
            self.state = self.state + gain @ innovation
            self.cov = (np.eye(4) - gain @ _H) @ self.cov
        return dataclasses.replace(result, x_px=float(self.state[0]), y_px=float(self.state[1]))
