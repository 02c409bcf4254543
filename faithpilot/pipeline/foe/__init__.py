"""Focus-of-expansion estimation: FAITH and the three baselines of the paper behind one signature, plus the
Kalman follow-up.

Inputs are undistorted pixel positions and normal flow in px/s (FLOW_DTYPE). Non-finite and zero vectors are
dropped first. When no estimate is possible (no usable vector, all lines parallel, ...) the answer is the image
centre, i.e. "straight ahead", flagged low_confidence, never an exception.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from faithpilot.pipeline.foe.faith import faith
from faithpilot.pipeline.foe.geometry import Estimate, Vectors, clean_vectors, support_fraction
from faithpilot.pipeline.foe.halfplanes import HalfplaneMemory, halfplanes
from faithpilot.pipeline.foe.intersections import intersections
from faithpilot.pipeline.foe.kalman import FoeTracker
from faithpilot.pipeline.foe.nesw import nesw
from faithpilot.pipeline.settings import FoeSettings
from faithpilot.queues import count_drop

__all__ = ["FoeResult", "FoeTracker", "HalfplaneMemory", "METHODS", "estimate", "estimate_flow", "estimate_vectors"]

METHODS = ("faith", "nesw", "intersections", "halfplanes")
#: Keyword arguments of `estimate` that are not FoeSettings fields.
_CALL_PARAMS = ("memory", "t_us")


@dataclass(frozen=True)
class FoeResult:
    x_px: float
    y_px: float
    #: Fraction (0..1) of the vectors whose half-plane contains (x_px, y_px); the same measure for every method.
    score: float
    #: False when the feasible area (or the method's peak) reaches the image border: the course is outside the view.
    bounded: bool
    #: When unbounded: "left" | "right" | "up" | "down", the border beyond which the course lies.
    side: str | None
    #: "faith" | "nesw" | "intersections" | "halfplanes", with "+fallback" when the fallback answered.
    method: str
    #: The fallback answered, there were fewer than min_vectors vectors, or there was no estimate at all.
    low_confidence: bool
    #: Vectors used (finite, non-zero, after subsampling).
    n_vectors: int
    #: (x_min, x_max, y_min, y_max) px: bounding box of the area the FOE can occupy given the vectors that agree with
    #: FAITH's answer (the image rectangle cut by their half-planes); None for the other methods or no estimate.
    region_px: tuple[float, float, float, float] | None = None


def _run_method(method: str, vec: Vectors, seed: int | None, width_px: float, height_px: float,
                settings: FoeSettings, memory: HalfplaneMemory | None, t_us: int | None) -> Estimate:
    if method == "faith":
        return faith(vec, seed, width_px, height_px, iterations=settings.iterations,
                     max_failures=settings.max_failures, tolerance=settings.tolerance,
                     region_centre=settings.region_centre)
    if method == "nesw":
        return nesw(vec, width_px, height_px)
    if method == "intersections":
        return intersections(vec, seed, width_px, height_px, iterations=settings.intersection_iterations,
                             threshold_px=settings.intersection_threshold_px)
    if method == "halfplanes":
        return halfplanes(vec, width_px, height_px, decay_s=settings.halfplane_decay_s, memory=memory, t_us=t_us)
    raise ValueError(f"unknown FOE method {method!r}; choose one of {', '.join(METHODS)}")


def estimate_vectors(vec: Vectors, settings: FoeSettings, seed: int | None, width_px: float = 240,
                     height_px: float = 180, memory: HalfplaneMemory | None = None,
                     t_us: int | None = None) -> FoeResult:
    """The estimator named by settings.method on already-cleaned vectors, with the fallback applied."""
    if not (width_px > 0 and height_px > 0):
        raise ValueError(f"image size must be positive, got {width_px} x {height_px} px")
    method = settings.method
    est = _run_method(method, vec, seed, width_px, height_px, settings, memory, t_us)
    fallback = method == "faith" and est.ok and not est.bounded and settings.fallback_when_unbounded
    if fallback:
        backup = _run_method("intersections", vec, seed, width_px, height_px, settings, memory, t_us)
        if backup.ok:
            # Keep FAITH's verdict on boundedness and side: it is the better judge of where the course lies.
            est = Estimate(backup.x_px, backup.y_px, est.bounded, est.side, region=est.region)
            method += "+fallback"
        else:
            fallback = False
    if not est.ok:
        est = Estimate(0.5 * width_px, 0.5 * height_px, False, None, ok=False)
    return FoeResult(
        x_px=float(est.x_px),
        y_px=float(est.y_px),
        score=(support_fraction(vec, est.x_px, est.y_px) if est.support is None else est.support) if est.ok else 0.0,
        bounded=est.bounded,
        side=est.side,
        method=method,
        low_confidence=fallback or not est.ok or vec.n < settings.min_vectors,
        n_vectors=vec.n,
        region_px=est.region if est.ok else None,
    )


def estimate(x, y, u, v, method: str = "faith", seed: int | None = None, width_px: float = 240,
             height_px: float = 180, **params) -> FoeResult:
    """FOE of plain arrays: positions px, normal flow px/s.

    params: FoeSettings fields (iterations, max_failures, tolerance, intersection_threshold_px, ...; unknown names
    raise), plus `memory` (a HalfplaneMemory, for the half-plane map's decay across calls) and `t_us` (the time of
    this flow, for that decay). seed None draws from the OS.
    """
    call = {key: params.pop(key) for key in _CALL_PARAMS if key in params}
    settings = FoeSettings(method=method, **params)
    return estimate_vectors(clean_vectors(x, y, u, v), settings, seed, width_px, height_px, **call)


def estimate_flow(flow: np.ndarray, settings: FoeSettings, rng_seed: int | None, width_px: float = 240,
                  height_px: float = 180, memory: HalfplaneMemory | None = None) -> FoeResult:
    """FOE of a FLOW_DTYPE batch: a random subset of settings.max_vectors (seeded) when larger (the rest counted as
    foe.vectors_shed), then the method of settings.method with its fallback. rng_seed None uses settings.seed."""
    missing = [name for name in ("t_us", "x", "y", "u", "v") if flow.dtype.names is None or name not in flow.dtype.names]
    if missing:
        raise ValueError(f"estimate_flow needs a FLOW_DTYPE array; fields {missing} are missing from {flow.dtype}")
    seed = settings.seed if rng_seed is None else rng_seed
    vec = clean_vectors(flow["x"], flow["y"], flow["u"], flow["v"])
    if vec.n > settings.max_vectors:
        count_drop("foe", "vectors_shed", vec.n - settings.max_vectors)
        pick = np.sort(np.random.default_rng(seed).choice(vec.n, settings.max_vectors, replace=False))
        vec = vec.subset(pick)
    t_us = int(flow["t_us"].max()) if flow.size else None
    return estimate_vectors(vec, settings, seed, width_px, height_px, memory, t_us)
