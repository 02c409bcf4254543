"""Normal-flow fields of a purely translating camera, with the FOE known exactly.

A camera moving with velocity T (optical frame) sees a point at depth Z move by (Tz/Z)·(p − FOE) px/s, with
FOE = (cx + fx·Tx/Tz, cy + fy·Ty/Tz) in undistorted pixels. A plane fit only measures the component of that flow
along the local edge normal n, so the normal flow is ((Tz/Z)·(p − FOE)·n)·n. Two textures:
- "dense": positions uniform over the image, edge orientations uniform;
- "sparse-edge": a few long straight edges (mostly upright, like poles and trees, some level), each at its own
  depth, the vectors spread along them, so whole regions of the image carry no flow at all.
Noise: the flow direction is turned by a Gaussian angle, its magnitude scaled by (1 + Gaussian), and a fraction of
vectors is replaced by outliers of random direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.types import make_flow

SCENES = ("dense", "sparse-edge")

#: Depth range of the scene, m (obstacles from a pole's distance to the far treeline).
DEPTH_RANGE_M = (2.0, 12.0)
#: Normal flow slower than this is dropped, as the plane fit drops stale surfaces, px/s.
MIN_SPEED_PX_PER_S = 1.0


@dataclass(frozen=True)
class FlowNoise:
    direction_std_deg: float = 5.0
    magnitude_std: float = 0.1
    outlier_fraction: float = 0.05


NOISE_FREE = FlowNoise(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SyntheticField:
    flow: np.ndarray  # FLOW_DTYPE
    foe_x_px: float
    foe_y_px: float
    course_deg: float  # horizontal angle of the velocity from the optical axis, + to the right
    elevation_deg: float  # vertical angle, + downwards (image y)


def foe_px(camera: CameraModel, course_deg: float, elevation_deg: float) -> tuple[float, float]:
    """FOE in undistorted pixels of a velocity at these angles from the optical axis."""
    return (camera.cx_px + camera.fx_px * np.tan(np.radians(course_deg)),
            camera.cy_px + camera.fy_px * np.tan(np.radians(elevation_deg)))


def course_error_deg(camera: CameraModel, x_px, y_px, true_x_px, true_y_px) -> np.ndarray:
    """Angle between the viewing rays through two pixel positions (pinhole model), degrees."""
    def ray(x, y):
        xn, yn = camera.rays(np.asarray(x, float), np.asarray(y, float))
        r = np.stack([xn, yn, np.ones_like(xn)], axis=-1)
        return r / np.linalg.norm(r, axis=-1, keepdims=True)

    cosine = np.sum(ray(x_px, y_px) * ray(true_x_px, true_y_px), axis=-1)
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def _dense_texture(rng: np.random.Generator, camera: CameraModel, n: int):
    x = rng.uniform(0.0, camera.width_px, n)
    y = rng.uniform(0.0, camera.height_px, n)
    normal_rad = rng.uniform(0.0, np.pi, n)
    depth_m = rng.uniform(*DEPTH_RANGE_M, n)
    return x, y, normal_rad, depth_m


def _edge_orientations_rad(rng: np.random.Generator, k: int) -> np.ndarray:
    """Edge directions: 60 % near upright, 25 % near level, the rest anywhere (outdoor scenes are upright-biased)."""
    kind = rng.choice(3, size=k, p=[0.6, 0.25, 0.15])
    upright = np.pi / 2 + rng.normal(0.0, np.radians(10.0), k)
    level = rng.normal(0.0, np.radians(10.0), k)
    anywhere = rng.uniform(0.0, np.pi, k)
    return np.choose(kind, [upright, level, anywhere])


def _sparse_edge_texture(rng: np.random.Generator, camera: CameraModel, n: int):
    k = int(rng.integers(3, 8))  # edges in view
    centre_x = rng.uniform(0.0, camera.width_px, k)
    centre_y = rng.uniform(0.0, camera.height_px, k)
    along = _edge_orientations_rad(rng, k)
    length_px = rng.uniform(40.0, 160.0, k)
    edge_depth_m = rng.uniform(*DEPTH_RANGE_M, k)
    edge = rng.choice(k, size=n, p=length_px / length_px.sum())
    s = rng.uniform(-0.5, 0.5, n) * length_px[edge]
    jitter = rng.normal(0.0, 0.5, n)  # the edge is a pixel wide
    normal = along[edge] + np.pi / 2
    x = centre_x[edge] + s * np.cos(along[edge]) + jitter * np.cos(normal)
    y = centre_y[edge] + s * np.sin(along[edge]) + jitter * np.sin(normal)
    depth_m = edge_depth_m[edge] * (1.0 + rng.normal(0.0, 0.02, n))
    inside = (x >= 0) & (x < camera.width_px) & (y >= 0) & (y < camera.height_px)
    return x[inside], y[inside], normal[inside], depth_m[inside]


def make_field(rng: np.random.Generator, camera: CameraModel, scene: str, course_deg: float, elevation_deg: float,
               n_vectors: int = 1000, noise: FlowNoise = FlowNoise(), speed_mps: float = 3.0, t_us: int = 0,
               full_flow: bool = False) -> SyntheticField:
    """One flow field; `full_flow` skips the projection on the edge normal (for the full-flow baselines' tests)."""
    if scene == "dense":
        x, y, normal_rad, depth_m = _dense_texture(rng, camera, n_vectors)
    elif scene == "sparse-edge":
        x, y, normal_rad, depth_m = _sparse_edge_texture(rng, camera, n_vectors)
    else:
        raise ValueError(f"unknown synthetic scene {scene!r}; choose one of {', '.join(SCENES)}")
    fx, fy = foe_px(camera, course_deg, elevation_deg)
    tz_mps = speed_mps / np.linalg.norm([np.tan(np.radians(course_deg)), np.tan(np.radians(elevation_deg)), 1.0])
    u = tz_mps / depth_m * (x - fx)
    v = tz_mps / depth_m * (y - fy)
    if not full_flow:
        nx, ny = np.cos(normal_rad), np.sin(normal_rad)
        along_normal = u * nx + v * ny
        u, v = along_normal * nx, along_normal * ny
    speed = np.hypot(u, v)
    keep = speed >= MIN_SPEED_PX_PER_S
    x, y, u, v, speed = x[keep], y[keep], u[keep], v[keep], speed[keep]

    turn = rng.normal(0.0, np.radians(noise.direction_std_deg), x.size)
    scale = np.maximum(1.0 + rng.normal(0.0, noise.magnitude_std, x.size), 0.05)
    angle = np.arctan2(v, u) + turn
    outlier = rng.random(x.size) < noise.outlier_fraction
    angle[outlier] = rng.uniform(-np.pi, np.pi, int(outlier.sum()))
    u = speed * scale * np.cos(angle)
    v = speed * scale * np.sin(angle)
    flow = make_flow(x, y, u, v, t_us=np.full(x.size, t_us, dtype=np.int64))
    return SyntheticField(flow, float(fx), float(fy), float(course_deg), float(elevation_deg))
