"""Scenes as data: vertical cylinders (poles) and bounded textured planes, loaded from TOML files.

A scene is emissive and unlit: each surface has a brightness (linear albedo, 0..1] and an optional procedural texture
that modulates its log-intensity by `contrast * pattern`, pattern in [-1, 1]. Texture coordinates are metres on the
surface (planes: along their u and v axes; cylinders: arc length around the axis and height), so a texture's period
is a physical size and its image frequency falls with distance as it should.

`density` (0..1] is the texture-density knob: the fraction of texture cells that carry a pattern; the rest stay at
the surface's plain brightness. Density 0.05 on a plain pole is the paper's "low texture" arena.

Frames: world x, y horizontal, z up, metres (docs/architecture.md).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

SCENES_DIR = Path(__file__).resolve().parent / "scenes"

#: Texture kinds, in the order the renderer's kernel numbers them.
TEXTURE_KINDS = ("uniform", "stripes", "checker", "noise")

#: Columns of the packed texture table handed to the renderer.
TEX_KIND, TEX_PERIOD, TEX_CONTRAST, TEX_DENSITY, TEX_SEED, TEX_ANGLE = range(6)


@dataclass(frozen=True)
class Texture:
    kind: str = "uniform"
    #: Cell size (stripe width, checker square, noise lattice spacing), m.
    period_m: float = 0.1
    #: Log-intensity amplitude: the pattern spans brightness * exp(±contrast).
    contrast: float = 0.5
    #: Fraction of cells that carry the pattern, (0, 1].
    density: float = 1.0
    seed: int = 0
    #: Rotation of the pattern in the surface's (u, v) coordinates, deg (0: stripes vary along u).
    angle_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in TEXTURE_KINDS:
            raise ValueError(f"texture kind {self.kind!r}: expected one of {TEXTURE_KINDS}")
        if not self.period_m > 0.0:
            raise ValueError(f"texture period_m must be > 0, got {self.period_m}")
        if not 0.0 <= self.density <= 1.0:
            raise ValueError(f"texture density must be in [0, 1], got {self.density}")
        if not 0.0 <= self.contrast <= 5.0:
            raise ValueError(f"texture contrast must be in [0, 5], got {self.contrast}")

    def packed(self) -> list[float]:
        return [
            float(TEXTURE_KINDS.index(self.kind)),
            self.period_m,
            self.contrast,
            self.density,
            float(self.seed),
            np.deg2rad(self.angle_deg),
        ]


@dataclass(frozen=True)
class Cylinder:
    """A vertical pole: axis at (x_m, y_m), from z0_m up to z0_m + height_m, sides only (no caps)."""

    x_m: float
    y_m: float
    radius_m: float = 0.25
    height_m: float = 3.0
    z0_m: float = 0.0
    brightness: float = 0.15
    texture: Texture = field(default_factory=Texture)

    def __post_init__(self) -> None:
        if not self.radius_m > 0.0 or not self.height_m > 0.0:
            raise ValueError(f"cylinder radius_m and height_m must be > 0, got {self.radius_m}, {self.height_m}")
        _check_brightness(self.brightness)


@dataclass(frozen=True)
class Plane:
    """A rectangle origin + a·u + b·v for a in [0, size_u_m], b in [0, size_v_m]; u and v orthonormal."""

    origin_m: tuple[float, float, float]
    u_axis: tuple[float, float, float]
    v_axis: tuple[float, float, float]
    size_u_m: float
    size_v_m: float
    brightness: float = 0.5
    texture: Texture = field(default_factory=Texture)

    def __post_init__(self) -> None:
        u, v = np.asarray(self.u_axis, float), np.asarray(self.v_axis, float)
        if u.shape != (3,) or v.shape != (3,) or len(self.origin_m) != 3:
            raise ValueError("plane origin_m, u_axis and v_axis must have 3 components")
        if abs(np.linalg.norm(u) - 1.0) > 1e-6 or abs(np.linalg.norm(v) - 1.0) > 1e-6 or abs(u @ v) > 1e-6:
            raise ValueError(f"plane u_axis {self.u_axis} and v_axis {self.v_axis} must be orthonormal")
        if not self.size_u_m > 0.0 or not self.size_v_m > 0.0:
            raise ValueError(f"plane sizes must be > 0, got {self.size_u_m}, {self.size_v_m}")
        _check_brightness(self.brightness)


@dataclass(frozen=True)
class Scene:
    name: str
    cylinders: tuple[Cylinder, ...] = ()
    planes: tuple[Plane, ...] = ()
    #: Brightness of rays that hit nothing.
    sky_brightness: float = 0.3
    description: str = ""

    def __post_init__(self) -> None:
        _check_brightness(self.sky_brightness)

    @cached_property
    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """float64 tables for the renderer: cylinders (n, 6) [x, y, r, z0, z1, log brightness], their textures
        (n, 6), planes (m, 15) [origin, u, v, size_u, size_v, log brightness, normal u×v], their textures (m, 6)."""
        cyl = np.array(
            [[c.x_m, c.y_m, c.radius_m, c.z0_m, c.z0_m + c.height_m, np.log(c.brightness)] for c in self.cylinders],
            dtype=np.float64,
        ).reshape(-1, 6)
        pln = np.array(
            [[*p.origin_m, *p.u_axis, *p.v_axis, p.size_u_m, p.size_v_m, np.log(p.brightness),
              *np.cross(p.u_axis, p.v_axis)] for p in self.planes],
            dtype=np.float64,
        ).reshape(-1, 15)
        cyl_tex = np.array([c.texture.packed() for c in self.cylinders], dtype=np.float64).reshape(-1, 6)
        pln_tex = np.array([p.texture.packed() for p in self.planes], dtype=np.float64).reshape(-1, 6)
        return cyl, cyl_tex, pln, pln_tex

    def wall_distance_m(self, position_m, direction_xy) -> float:
        """Distance from position_m along the horizontal direction_xy to the first wall (a vertical plane) it meets,
        m; inf if none."""
        p = np.asarray(position_m, dtype=np.float64)
        d = np.array([direction_xy[0], direction_xy[1], 0.0], dtype=np.float64)
        d /= np.linalg.norm(d)
        nearest_m = math.inf
        for plane in self.planes:
            u, v = np.asarray(plane.u_axis), np.asarray(plane.v_axis)
            normal = np.cross(u, v)
            facing = float(normal @ d)
            if abs(normal[2]) > 0.5 or abs(facing) < 1e-12:
                continue  # the floor or a ceiling, or a wall parallel to the ray
            along_m = float(normal @ (np.asarray(plane.origin_m) - p)) / facing
            hit = p + along_m * d - np.asarray(plane.origin_m)
            if 0.0 < along_m < nearest_m and 0.0 <= u @ hit <= plane.size_u_m and 0.0 <= v @ hit <= plane.size_v_m:
                nearest_m = along_m
        return nearest_m

    def wall_segments_xy(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """The walls seen from above: each upright plane's horizontal edge as ((x0, y0), (x1, y1)), m."""
        segments = []
        for plane in self.planes:
            u, v = np.asarray(plane.u_axis), np.asarray(plane.v_axis)
            if abs(np.cross(u, v)[2]) > 0.5:
                continue  # the floor or a ceiling
            along, size = (u, plane.size_u_m) if abs(u[2]) < abs(v[2]) else (v, plane.size_v_m)
            x0, y0 = float(plane.origin_m[0]), float(plane.origin_m[1])
            segments.append(((x0, y0), (x0 + size * float(along[0]), y0 + size * float(along[1]))))
        return segments

    def with_cylinders(self, cylinders) -> "Scene":
        """The same arena with other poles (the closed loop and the ODA replay place their own)."""
        return dataclasses.replace(self, cylinders=tuple(cylinders))

    def with_texture_density(self, factor: float) -> "Scene":
        """Every texture's density scaled by `factor` (clipped to 1): < 1 thins the texture toward plain surfaces."""
        if not factor > 0.0:
            raise ValueError(f"texture density factor must be > 0, got {factor}")

        def scaled(t: Texture) -> Texture:
            return dataclasses.replace(t, density=min(1.0, t.density * factor))

        return dataclasses.replace(
            self,
            cylinders=tuple(dataclasses.replace(c, texture=scaled(c.texture)) for c in self.cylinders),
            planes=tuple(dataclasses.replace(p, texture=scaled(p.texture)) for p in self.planes),
        )


def _check_brightness(value: float) -> None:
    if not 0.0 < value <= 1.0:
        raise ValueError(f"brightness must be in (0, 1], got {value}")


# --- TOML ------------------------------------------------------------------------------------------------------


def _texture(data: dict | None, where: str) -> Texture:
    try:
        return Texture(**(data or {}))
    except TypeError as exc:
        raise ValueError(f"{where}.texture: {exc}") from None


def _box_planes(data: dict, where: str) -> list[Plane]:
    """A `[[box]]` entry: the floor and four walls of a rectangular room, one texture each for floor and walls."""
    x0, y0 = data["min_xy_m"]
    x1, y1 = data["max_xy_m"]
    h = float(data.get("height_m", 4.0))
    if not (x1 > x0 and y1 > y0 and h > 0):
        raise ValueError(f"{where}: box needs max_xy_m > min_xy_m and height_m > 0")
    floor_tex = _texture(data.get("floor_texture"), where + ".floor")
    wall_tex = _texture(data.get("wall_texture"), where + ".wall")
    fb = float(data.get("floor_brightness", 0.4))
    wb = float(data.get("wall_brightness", 0.6))
    up = (0.0, 0.0, 1.0)
    return [
        Plane((x0, y0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), x1 - x0, y1 - y0, fb, floor_tex),
        Plane((x0, y0, 0.0), (1.0, 0.0, 0.0), up, x1 - x0, h, wb, wall_tex),
        Plane((x0, y1, 0.0), (1.0, 0.0, 0.0), up, x1 - x0, h, wb, wall_tex),
        Plane((x0, y0, 0.0), (0.0, 1.0, 0.0), up, y1 - y0, h, wb, wall_tex),
        Plane((x1, y0, 0.0), (0.0, 1.0, 0.0), up, y1 - y0, h, wb, wall_tex),
    ]


def scene_from_dict(data: dict, name: str) -> Scene:
    """Build a Scene from parsed TOML: `[[cylinder]]`, `[[plane]]` and `[[box]]` tables (see scenes/*.toml)."""
    known = {"description", "sky_brightness", "cylinder", "plane", "box"}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"scene {name}: unknown keys {sorted(unknown)} (allowed: {sorted(known)})")
    cylinders, planes = [], []
    for i, c in enumerate(data.get("cylinder", [])):
        where = f"scene {name}: cylinder[{i}]"
        c = dict(c)
        tex = _texture(c.pop("texture", None), where)
        try:
            cylinders.append(Cylinder(texture=tex, **c))
        except TypeError as exc:
            raise ValueError(f"{where}: {exc}") from None
    for i, b in enumerate(data.get("box", [])):
        planes += _box_planes(b, f"scene {name}: box[{i}]")
    for i, p in enumerate(data.get("plane", [])):
        where = f"scene {name}: plane[{i}]"
        p = dict(p)
        tex = _texture(p.pop("texture", None), where)
        try:
            planes.append(Plane(texture=tex, **{k: tuple(v) if isinstance(v, list) else v for k, v in p.items()}))
        except TypeError as exc:
            raise ValueError(f"{where}: {exc}") from None
    return Scene(
        name=name,
        cylinders=tuple(cylinders),
        planes=tuple(planes),
        sky_brightness=float(data.get("sky_brightness", 0.3)),
        description=str(data.get("description", "")),
    )


def scene_names() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def load_scene(name_or_path: str | Path) -> Scene:
    """A shipped scene by name (`arena_one_pole`) or any TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = SCENES_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise ValueError(f"unknown scene {name_or_path!r}: shipped scenes are {scene_names()}")
    with path.open("rb") as f:
        return scene_from_dict(tomllib.load(f), path.stem)
