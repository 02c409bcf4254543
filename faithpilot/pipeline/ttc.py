"""Time to contact per normal-flow vector, from the focus of expansion.

For a pure translation towards the FOE, a static point at image position p moves with full flow (p - FOE)/τ. Normal
flow keeps only the component along the edge normal n̂, so its vector is ((p - FOE)·n̂ / τ) n̂, and dotting it with
(p - FOE) gives τ = ((x - xf)·u + (y - yf)·v) / (u² + v²), in seconds for positions in px and flow in px/s.
Both components are used: the reference's |(x - xf)/u| breaks on mostly-vertical flow (horizontal edges) and
mixes pixels with normalised units (faith_reference.md §4.2).
"""

from __future__ import annotations

import numpy as np

from faithpilot.jit import njit
from faithpilot.pipeline.settings import TtcSettings
from faithpilot.queues import count_drop
from faithpilot.types import FLOW_DTYPE

#: Why a vector got no TTC (the kernel's reason codes, index = code).
EXCLUSION_REASONS = ("kept", "not_finite", "no_flow", "near_foe", "negative")
_KEPT, _NOT_FINITE, _NO_FLOW, _NEAR_FOE, _NEGATIVE = range(len(EXCLUSION_REASONS))


@njit
def _ttc_kernel(x, y, u, v, foe_x_px, foe_y_px, min_foe_distance_px, max_s, ttc_out, reason_out):
    min_d2 = min_foe_distance_px * min_foe_distance_px
    for i in range(x.shape[0]):
        ttc_out[i] = np.nan
        dx = np.float64(x[i]) - foe_x_px
        dy = np.float64(y[i]) - foe_y_px
        ui = np.float64(u[i])
        vi = np.float64(v[i])
        speed2 = ui * ui + vi * vi
        if not (np.isfinite(dx) and np.isfinite(dy) and np.isfinite(speed2)):
            reason_out[i] = _NOT_FINITE
        elif speed2 == 0.0:
            reason_out[i] = _NO_FLOW
        elif dx * dx + dy * dy < min_d2:
            # Near the FOE both the offset and the flow vanish: their ratio is noise.
            reason_out[i] = _NEAR_FOE
        else:
            tau = (dx * ui + dy * vi) / speed2
            if tau <= 0.0:
                # Flow towards the FOE: not an approaching static point (noise, a mover, or a wrong FOE).
                reason_out[i] = _NEGATIVE
            else:
                reason_out[i] = _KEPT
                ttc_out[i] = min(tau, max_s)


def time_to_contact_with_reasons(
    flow: np.ndarray, foe_x_px: float, foe_y_px: float, settings: TtcSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Like `time_to_contact`, also returning each vector's int8 reason code (an index into EXCLUSION_REASONS).

    Excluded vectors are counted as drops "ttc.<reason>". A non-finite FOE excludes every vector as not_finite.
    """
    if not isinstance(flow, np.ndarray) or flow.dtype != FLOW_DTYPE:
        raise ValueError(f"time_to_contact: flow must be a FLOW_DTYPE array, got {getattr(flow, 'dtype', type(flow))}")
    if flow.ndim != 1:
        raise ValueError(f"time_to_contact: flow must be 1-D, got shape {flow.shape}")
    ttc_s = np.empty(flow.shape[0], dtype=np.float64)
    reasons = np.empty(flow.shape[0], dtype=np.int8)
    _ttc_kernel(
        flow["x"], flow["y"], flow["u"], flow["v"], float(foe_x_px), float(foe_y_px),
        float(settings.min_foe_distance_px), float(settings.max_s), ttc_s, reasons,
    )
    counts = np.bincount(reasons, minlength=len(EXCLUSION_REASONS))
    for code in range(1, len(EXCLUSION_REASONS)):
        if counts[code]:
            count_drop("ttc", EXCLUSION_REASONS[code], int(counts[code]))
    return ttc_s, reasons


def time_to_contact(flow: np.ndarray, foe_x_px: float, foe_y_px: float, settings: TtcSettings) -> np.ndarray:
    """FLOW_DTYPE vectors and the FOE (undistorted px) -> float64 TTC in s, clipped at settings.max_s.

    NaN marks an excluded vector: non-finite input, zero flow, within settings.min_foe_distance_px of the FOE, or a
    non-positive τ (flow pointing towards the FOE). Each exclusion is counted as a drop "ttc.<reason>".
    """
    return time_to_contact_with_reasons(flow, foe_x_px, foe_y_px, settings)[0]
