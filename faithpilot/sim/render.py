"""Numba ray casting of the scene's log-intensity at every raw pixel of the DVS240.

Each raw pixel gets `supersample²` viewing rays spread over its area, taken through the real lens distortion
(`CameraModel.undistort_normalised`), so straight world edges bend as on the sensor. The pixel value is the log of
the *mean linear* intensity over its rays: a box-filter anti-alias, so an edge sweeping across a pixel changes its
log-intensity gradually and events are not quantised to whole-pixel jumps. To keep the cost near one ray per pixel,
only pixels on an edge (a 4-neighbour sees another surface or a log step above `edge_log`) are supersampled.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np

from faithpilot.camera import CameraModel
from faithpilot.jit import njit
from faithpilot.sim.scene import TEX_ANGLE, Scene

_NO_HIT = 1e30
#: Columns of a texture table from `_texture_tables`: the packed table's (scene.TEX_*), then the cos and sin of
#: TEX_ANGLE, then where the surface's cells sit in the lattice array: offset, first i, first j, count along i and j.
_COS, _SIN, _LAT_OFFSET, _LAT_I0, _LAT_J0, _LAT_NI, _LAT_NJ = range(6, 13)
#: Largest lattice table of one surface, cells (8 bytes each); a finer texture is hashed per ray.
_MAX_LATTICE = 1 << 20


@functools.lru_cache(maxsize=8)
def pixel_rays(camera: CameraModel, supersample: int) -> np.ndarray:
    """Unit viewing rays in the camera optical frame, float64 [width*height*s², 3], pixel-major in [x, y] order
    (pixel (x, y) owns rows (x*height + y)*s² ... +s²-1); sub-rays sit at the centres of an s×s grid in the pixel.
    Read-only and computed once per camera and supersample in a process (a campaign's worker builds a renderer
    per trial; the lens undistortion of 4 x 43200 sub-rays took ~0.3 s of CPU each time)."""
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    xs, ys, ox, oy = np.meshgrid(
        np.arange(camera.width_px, dtype=float),
        np.arange(camera.height_px, dtype=float),
        offsets,
        offsets,
        indexing="ij",
    )
    xn, yn = camera.undistort_normalised((xs + ox).ravel(), (ys + oy).ravel())
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rays.flags.writeable = False
    return rays


@njit(inline="always")
def _hash01(i: np.int64, j: np.int64, seed: np.int64) -> float:
    """Deterministic pseudo-random value in [0, 1) for a lattice cell (a splitmix64-style integer mix)."""
    h = np.uint64((i * 73856093) ^ (j * 19349663) ^ (seed * 83492791)) + np.uint64(0x9E3779B97F4A7C15)
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    h = h ^ (h >> np.uint64(31))
    return float(h >> np.uint64(11)) / 9007199254740992.0


@njit(inline="always")
def _cell(kind, i, j, seed, density):
    """A texture's value at lattice cell (i, j): stripes and checker their sign (0 where culled by density), value
    noise the random value of the lattice point (0 where culled)."""
    if kind == 3:
        return 2.0 * _hash01(i, j, seed) - 1.0 if _hash01(i, j, seed + 2) < density else 0.0
    if _hash01(i, j, seed + 1) >= density:
        return 0.0
    return 1.0 if (i + j) % 2 == 0 else -1.0


@njit(inline="always")
def _lattice_cell(tex, row, lattice, kind, i, j, seed, density):
    """_cell from the surface's precomputed table in `lattice` (see `_texture_table`) when (i, j) lies in it."""
    di = i - np.int64(tex[row, _LAT_I0])
    dj = j - np.int64(tex[row, _LAT_J0])
    nj = np.int64(tex[row, _LAT_NJ])
    if 0 <= di < np.int64(tex[row, _LAT_NI]) and 0 <= dj < nj:
        return lattice[np.int64(tex[row, _LAT_OFFSET]) + di * nj + dj]
    return _cell(kind, i, j, seed, density)


@njit(inline="always")
def _pattern(tex: np.ndarray, row: int, s: float, t: float, lattice: np.ndarray) -> float:
    """Texture pattern in [-1, 1] at surface coordinates (s, t) m, for row `row` of a texture table from
    `_texture_table`."""
    kind = int(tex[row, 0])
    if kind == 0:
        return 0.0
    period, density, seed = tex[row, 1], tex[row, 3], np.int64(tex[row, 4])
    ca, sa = tex[row, _COS], tex[row, _SIN]
    a = (s * ca + t * sa) / period
    b = (-s * sa + t * ca) / period
    if kind == 1 or kind == 2:
        i = np.int64(math.floor(a))
        j = np.int64(math.floor(b)) if kind == 2 else np.int64(0)
        return _lattice_cell(tex, row, lattice, kind, i, j, seed, density)
    # value noise: random lattice values (zero where culled by density), smoothstep-bilinear between them
    i0 = np.int64(math.floor(a))
    j0 = np.int64(math.floor(b))
    fa = a - i0
    fb = b - j0
    fa = fa * fa * (3.0 - 2.0 * fa)
    fb = fb * fb * (3.0 - 2.0 * fb)
    acc = 0.0
    for di in range(2):
        for dj in range(2):
            w = (fa if di else 1.0 - fa) * (fb if dj else 1.0 - fb)
            # a culled point adds w * 0.0 = +0.0, which leaves any sum as it was
            acc += w * _lattice_cell(tex, row, lattice, kind, i0 + di, j0 + dj, seed, density)
    return acc


@njit(inline="always")
def _trace(ox, oy, oz, dx, dy, dz, cyl, cyl_tex, pln, pln_tex, lattice, frame, log_sky):
    """Log-intensity seen along one world ray (origin o, unit direction d), and the index of the surface hit
    (planes first, then cylinders; -1 for the sky). `frame` holds the per-pose plane terms of `_frame_terms`."""
    best = _NO_HIT
    surface = -1
    hit_s = 0.0
    hit_t = 0.0
    for k in range(pln.shape[0]):
        den = pln[k, 12] * dx + pln[k, 13] * dy + pln[k, 14] * dz
        if abs(den) < 1e-12:
            continue
        lam = frame[k, 0] / den
        if lam <= 1e-6 or lam >= best:
            continue
        s = frame[k, 1] + lam * (pln[k, 3] * dx + pln[k, 4] * dy + pln[k, 5] * dz)
        if s < 0.0 or s > pln[k, 9]:
            continue
        t = frame[k, 2] + lam * (pln[k, 6] * dx + pln[k, 7] * dy + pln[k, 8] * dz)
        if t < 0.0 or t > pln[k, 10]:
            continue
        best, surface, hit_s, hit_t = lam, k, s, t
    qa = dx * dx + dy * dy
    # a vertical ray misses every pole (a range, not a `break`: numba optimises the pixel loop far worse with one)
    n_cyl = cyl.shape[0] if qa >= 1e-18 else 0
    for k in range(n_cyl):
        # |(o + λd - c)_xy|² = r²: the nearer root with λ > 0, inside the height range
        fx, fy = ox - cyl[k, 0], oy - cyl[k, 1]
        qb = fx * dx + fy * dy
        qc = fx * fx + fy * fy - cyl[k, 2] * cyl[k, 2]
        disc = qb * qb - qa * qc
        if disc < 0.0:
            continue
        root = math.sqrt(disc)
        lam = (-qb - root) / qa
        if lam <= 1e-6:
            lam = (-qb + root) / qa  # inside the pole: its far wall
        if lam <= 1e-6 or lam >= best:
            continue
        z = oz + lam * dz
        if z < cyl[k, 3] or z > cyl[k, 4]:
            continue
        best, surface = lam, pln.shape[0] + k
        hit_s = math.atan2(fy + lam * dy, fx + lam * dx) * cyl[k, 2]
        hit_t = z
    # texture only at the nearest hit (one return: with several, numba optimises the pixel loop far worse)
    value = log_sky
    if surface >= 0 and surface < pln.shape[0]:
        value = pln[surface, 11] + pln_tex[surface, 2] * _pattern(pln_tex, surface, hit_s, hit_t, lattice)
    elif surface >= 0:
        k = surface - pln.shape[0]
        value = cyl[k, 5] + cyl_tex[k, 2] * _pattern(cyl_tex, k, hit_s, hit_t, lattice)
    return value, surface


@njit
def _frame_terms(pln, ox, oy, oz):
    """Per-pose plane terms: n·(origin − o), and the eye's plane coordinates (o − origin)·u, (o − origin)·v."""
    out = np.empty((pln.shape[0], 3))
    for k in range(pln.shape[0]):
        rx, ry, rz = pln[k, 0] - ox, pln[k, 1] - oy, pln[k, 2] - oz
        out[k, 0] = pln[k, 12] * rx + pln[k, 13] * ry + pln[k, 14] * rz
        out[k, 1] = -(pln[k, 3] * rx + pln[k, 4] * ry + pln[k, 5] * rz)
        out[k, 2] = -(pln[k, 6] * rx + pln[k, 7] * ry + pln[k, 8] * rz)
    return out


@njit(inline="always")
def _world_dir(r_wc, rays_cam, k):
    cx, cy, cz = rays_cam[k, 0], rays_cam[k, 1], rays_cam[k, 2]
    return (
        r_wc[0, 0] * cx + r_wc[0, 1] * cy + r_wc[0, 2] * cz,
        r_wc[1, 0] * cx + r_wc[1, 1] * cy + r_wc[1, 2] * cz,
        r_wc[2, 0] * cx + r_wc[2, 1] * cy + r_wc[2, 2] * cz,
    )


@njit(inline="always")
def _differs(coarse, hit, p, q, edge_log) -> bool:
    return hit[q] != hit[p] or abs(coarse[q] - coarse[p]) > edge_log


@njit(parallel=True)
def _coarse_pass(centre_rays, r_wc, t_wc, cyl, cyl_tex, pln, pln_tex, lattice, frame, log_sky, coarse, hit):
    ox, oy, oz = t_wc[0], t_wc[1], t_wc[2]
    for p in numba.prange(coarse.shape[0]):
        dx, dy, dz = _world_dir(r_wc, centre_rays, p)
        coarse[p], hit[p] = _trace(ox, oy, oz, dx, dy, dz, cyl, cyl_tex, pln, pln_tex, lattice, frame, log_sky)


@njit(parallel=True)
def _refine_pass(sub_rays, n_sub, width, height, r_wc, t_wc, cyl, cyl_tex, pln, pln_tex, lattice, frame, log_sky,
                 edge_log, coarse, hit, out):
    ox, oy, oz = t_wc[0], t_wc[1], t_wc[2]
    for x in numba.prange(width):
        for y in range(height):
            p = x * height + y
            edge = (
                (x > 0 and _differs(coarse, hit, p, p - height, edge_log))
                or (x < width - 1 and _differs(coarse, hit, p, p + height, edge_log))
                or (y > 0 and _differs(coarse, hit, p, p - 1, edge_log))
                or (y < height - 1 and _differs(coarse, hit, p, p + 1, edge_log))
            )
            if not edge or n_sub == 1:
                out[p] = coarse[p]
                continue
            acc = 0.0
            last_v, last_e = math.nan, math.nan
            for k in range(p * n_sub, (p + 1) * n_sub):
                dx, dy, dz = _world_dir(r_wc, sub_rays, k)
                v = _trace(ox, oy, oz, dx, dy, dz, cyl, cyl_tex, pln, pln_tex, lattice, frame, log_sky)[0]
                if v != last_v:  # sub-rays on one flat patch repeat the value: its exp once
                    last_v, last_e = v, math.exp(v)
                acc += last_e
            out[p] = math.log(acc / n_sub)


def _render(centre_rays, sub_rays, n_sub, width, height, r_wc, t_wc, cyl, cyl_tex, pln, pln_tex, lattice, log_sky,
            edge_log, out, coarse, hit):
    """Two passes: one ray through each pixel centre, then the full sub-ray average only where a pixel differs
    from a 4-neighbour (another surface, or a log step > edge_log): flat areas cost one ray, edges are
    anti-aliased."""
    frame = _frame_terms(pln, t_wc[0], t_wc[1], t_wc[2])
    _coarse_pass(centre_rays, r_wc, t_wc, cyl, cyl_tex, pln, pln_tex, lattice, frame, log_sky, coarse, hit)
    _refine_pass(sub_rays, n_sub, width, height, r_wc, t_wc, cyl, cyl_tex, pln, pln_tex, lattice, frame, log_sky,
                 edge_log, coarse, hit, out)


@njit
def _fill_lattice(lattice, offset, kind, i0, j0, ni, nj, seed, density):
    for di in range(ni):
        for dj in range(nj):
            lattice[offset + di * nj + dj] = _cell(kind, i0 + di, j0 + dj, seed, density)


def _texture_tables(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scene's packed cylinder and plane texture tables with the columns the kernel reads beyond the packed
    ones (_COS ... _LAT_NJ), and the lattice array they point into.

    Per textured surface the lattice holds `_cell` of every cell its pattern can reach (from the surface's extent:
    a plane's size, a pole's circumference and height, plus one cell each side), so a ray looks its cells up
    instead of hashing them; a cell outside the table (or a table over _MAX_LATTICE cells, left empty) is hashed
    as before. Both give the same number, so the rendering is unchanged to the bit; the cos and sin are Python's,
    the same libm call as numba's."""
    cyl, cyl_tex, pln, pln_tex = scene.packed
    extents = [((0.0, p[9]), (0.0, p[10])) for p in pln] + [
        ((-math.pi * c[2], math.pi * c[2]), (c[3], c[4])) for c in cyl]
    rows = np.concatenate([pln_tex, cyl_tex]).reshape(-1, 6)
    tables, chunks, offset = [], [], 0
    for tex, ((s0, s1), (t0, t1)) in zip(rows, extents):
        kind, period, density, seed, angle = int(tex[0]), tex[1], tex[3], int(tex[4]), tex[TEX_ANGLE]
        ca, sa = math.cos(angle), math.sin(angle)
        corners = [(s, t) for s in (s0, s1) for t in (t0, t1)]
        a = [(s * ca + t * sa) / period for s, t in corners]
        b = [(-s * sa + t * ca) / period for s, t in corners]
        i0, j0 = math.floor(min(a)) - 1, math.floor(min(b)) - 1
        ni, nj = math.floor(max(a)) + 3 - i0, math.floor(max(b)) + 3 - j0
        if kind == 1:
            j0, nj = 0, 1  # stripes: one cell across
        if kind == 0 or ni * nj > _MAX_LATTICE:
            ni = nj = 0
        lattice = np.empty(ni * nj)
        _fill_lattice(lattice, 0, kind, i0, j0, ni, nj, seed, density)
        chunks.append(lattice)
        tables.append([*tex, ca, sa, offset, i0, j0, ni, nj])
        offset += lattice.size
    tables = np.array(tables, dtype=np.float64).reshape(-1, _LAT_NJ + 1)
    return tables[len(pln):], tables[:len(pln)], np.concatenate([np.zeros(0), *chunks])


class Renderer:
    """Renders a scene through one camera; rays are computed once, each `render` call casts them from a pose."""

    def __init__(self, scene: Scene, camera: CameraModel, supersample: int = 2, edge_log: float = 0.15,
                 threads: int = 1):
        if threads < 0:
            raise ValueError(f"threads must be >= 0 (0 = every core), got {threads}")
        self.threads = threads or numba.config.NUMBA_NUM_THREADS
        self.scene = scene
        self.camera = camera
        self.supersample = supersample
        self.edge_log = edge_log
        self.centre_rays = pixel_rays(camera, 1)
        self.sub_rays = pixel_rays(camera, supersample)
        n_pix = camera.width_px * camera.height_px
        self._coarse = np.empty(n_pix, dtype=np.float64)
        self._hit = np.empty(n_pix, dtype=np.int64)
        cyl, _, pln, _ = scene.packed
        cyl_tex, pln_tex, lattice = _texture_tables(scene)
        self._tables = cyl, cyl_tex, pln, pln_tex, lattice
        self._log_sky = math.log(scene.sky_brightness)

    def render(self, position_m: np.ndarray, r_world_from_camera: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
        """Log-intensity float64 [width, height] of every raw pixel, camera at `position_m` (world, m) with
        orientation `r_world_from_camera` (3x3, optical frame -> world)."""
        position_m = np.ascontiguousarray(position_m, dtype=np.float64)
        r_wc = np.ascontiguousarray(r_world_from_camera, dtype=np.float64)
        if position_m.shape != (3,) or r_wc.shape != (3, 3):
            raise ValueError(f"pose needs position (3,) and rotation (3, 3), got {position_m.shape}, {r_wc.shape}")
        if not (np.all(np.isfinite(position_m)) and np.all(np.isfinite(r_wc))):
            raise ValueError("pose contains NaN or inf")
        if np.abs(r_wc @ r_wc.T - np.eye(3)).max() > 1e-6:
            raise ValueError("r_world_from_camera is not a rotation matrix")
        w, h = self.camera.width_px, self.camera.height_px
        if out is None:
            out = np.empty(w * h, dtype=np.float64)
        cyl, cyl_tex, pln, pln_tex, lattice = self._tables
        numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        _render(self.centre_rays, self.sub_rays, self.supersample**2, w, h, r_wc, position_m, cyl, cyl_tex, pln,
                pln_tex, lattice, self._log_sky, self.edge_log, out, self._coarse, self._hit)
        return out.reshape(w, h)
