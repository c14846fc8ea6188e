"""How the shared 2-D world (:mod:`sims.world`) looks to a camera.

The world's line segments are walls: vertical extrusions from the floor (z = 0) up to
``Appearance.wall_height_m``, where a flat ceiling closes the room. Each wall has a
:class:`Material` (a base linear-RGB reflectance times a deterministic procedural texture:
band-limited value noise at 1.5, 5 and 15 cm cell sizes, optionally mixed with vertical stripes
1-6 cm wide, keyed on a seed), and carries painted markings (:class:`Disc`, :class:`Rectangle`)
given in wall coordinates: ``s_m`` is the distance along the segment from its first endpoint
(x1, y1), ``z_m`` the height above the floor [m]. Walls are two-sided: the paint shows on both
faces (mirrored on the far side). The floor and the ceiling are textured materials too.

:func:`bake_atlas` turns an appearance into one texture image (a :class:`TextureAtlas`) that a
camera samples with ``cv2.remap``: one block per wall, one for the floor and one for the
ceiling, ``Appearance.texel_m`` [m] per texel. Texel values are linear-RGB reflectance times
:data:`ATLAS_ONE` in uint16, so paint brighter than white (a lamp, rgb > 1) keeps its headroom
up to 16x. ``Appearance.lights(t)`` is a global illumination gain the camera multiplies in.

Units: metres, seconds; colours are linear RGB, 1.0 = a white that images at sensor level 1.0
under gain 1. Pure functions, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from sims.world import World

__all__ = [
    "ATLAS_ONE",
    "Appearance",
    "Disc",
    "Material",
    "Rectangle",
    "TextureAtlas",
    "bake_atlas",
    "default_appearance",
    "default_material",
    "material_gain",
    "steady_light",
    "wall_texels",
]

RGB = tuple[float, float, float]

ATLAS_ONE = 4095
"""uint16 atlas value of reflectance 1.0 (headroom up to 65535 / 4095 = 16x)."""

# Texture cell sizes [m] and weights of the value-noise octaves (fine to coarse).
_OCTAVES: tuple[tuple[float, float], ...] = ((0.015, 0.55), (0.05, 0.35), (0.15, 0.25))
# Texture gains below this are raised to it (no surface is perfectly black).
_MIN_GAIN = 0.05
# Vertical stripe widths [m] drawn uniformly from this range.
_STRIPE_WIDTH_M = (0.01, 0.06)
# Texels of replicated border around each atlas block, so bilinear lookups never bleed.
_PAD = 4
# Atlas width [texels] the packer fills before starting a new shelf (wider if a block is).
_ATLAS_WIDTH = 4096
# The floor and ceiling blocks cover the walls, the robot path and the origin plus this [m].
_FLOOR_MARGIN_M = 0.5
# The ceiling's texels are this many times coarser than the walls' and the floor's.
_CEILING_COARSENING = 4
# cv2.remap cannot address a source image larger than this in either direction.
_REMAP_LIMIT = 32767


def steady_light(t: float) -> float:
    """The default illumination: gain 1.0 at every time ``t`` [s]."""
    return 1.0


@dataclass(frozen=True)
class Material:
    """A surface: base reflectance ``rgb`` (linear RGB) times a procedural texture.

    The texture gain is ``1 + contrast * n`` (at least 0.05), where ``n`` is unit-RMS band-limited
    noise, mixed with vertical stripes (``stripes`` in [0, 1] is the stripes' share) and keyed on
    ``seed``; ``contrast = 0`` is a plain, untextured surface.
    """

    rgb: RGB
    contrast: float = 0.35
    stripes: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class Disc:
    """A painted disc on wall ``segment``: centre ``s_m`` along the segment from its first
    endpoint and ``z_m`` above the floor, radius ``radius_m`` [m], flat colour ``rgb``."""

    segment: int
    s_m: float
    z_m: float
    radius_m: float
    rgb: RGB


@dataclass(frozen=True)
class Rectangle:
    """A painted rectangle (poster) on wall ``segment``, centred at ``s_m`` along the segment
    and ``z_m`` above the floor, ``width_m`` along the wall by ``height_m`` [m], colour ``rgb``."""

    segment: int
    s_m: float
    z_m: float
    width_m: float
    height_m: float
    rgb: RGB


Marking = Disc | Rectangle


def default_material(segment: int) -> Material:
    """The material of a wall with no explicit one: a pale tint and a texture keyed on the
    segment index (every third wall striped)."""
    rng = np.random.default_rng(7919 + segment)
    tint = 0.55 + 0.2 * rng.random(3)
    stripes = 0.5 if segment % 3 == 1 else 0.0
    return Material(tuple(float(v) for v in tint), contrast=0.35, stripes=stripes,
                    seed=segment)


@dataclass(frozen=True)
class Appearance:
    """The look of a world: wall height [m], per-segment materials (segments beyond the tuple use
    :func:`default_material`), floor and ceiling materials, painted markings (drawn in order,
    later ones on top), the illumination gain ``lights(t)`` and the texture resolution
    ``texel_m`` [m]."""

    wall_height_m: float = 2.5
    materials: tuple[Material, ...] = ()
    floor: Material = Material((0.30, 0.25, 0.20), contrast=0.45, stripes=0.0, seed=1001)
    ceiling: Material = Material((0.80, 0.80, 0.78), contrast=0.08, stripes=0.0, seed=1002)
    markings: tuple[Marking, ...] = ()
    lights: Callable[[float], float] = steady_light
    texel_m: float = 0.005

    def __post_init__(self) -> None:
        if not (math.isfinite(self.wall_height_m) and self.wall_height_m > 0.0):
            raise ValueError(f"wall height must be > 0, got {self.wall_height_m}")
        if not (math.isfinite(self.texel_m) and self.texel_m > 0.0):
            raise ValueError(f"texel size must be > 0, got {self.texel_m}")

    def material(self, segment: int) -> Material:
        """The material of wall ``segment``."""
        if 0 <= segment < len(self.materials):
            return self.materials[segment]
        return default_material(segment)


def _value_noise(rng: np.random.Generator, rows: int, cols: int, cell: float) -> np.ndarray:
    """Unit-RMS value noise (rows, cols) float32: a Gaussian random grid every ``cell`` texels,
    bicubically interpolated (band-limited to wavelengths of about 2 cells and more)."""
    cell = max(cell, 1.0)
    grid_r = int(math.ceil(rows / cell)) + 4
    grid_c = int(math.ceil(cols / cell)) + 4
    grid = rng.standard_normal((grid_r, grid_c)).astype(np.float32)
    size = (max(int(round(grid_c * cell)), cols + 1), max(int(round(grid_r * cell)), rows + 1))
    up = cv2.resize(grid, size, interpolation=cv2.INTER_CUBIC)
    off = int(round(cell))
    out = up[off:off + rows, off:off + cols]
    rms = float(np.sqrt(np.mean(out * out))) if out.size else 1.0
    return out / (rms if rms > 0 else 1.0)


def _stripes(rng: np.random.Generator, cols: int, texel_m: float) -> np.ndarray:
    """(cols,) float32 of vertical stripes: random widths, random unit-RMS levels."""
    lo, hi = (w / texel_m for w in _STRIPE_WIDTH_M)
    n = int(cols / max(lo, 1.0)) + 2
    widths = rng.uniform(max(lo, 1.0), max(hi, 1.0), n)
    levels = rng.standard_normal(n).astype(np.float32)
    edges = np.cumsum(widths)
    which = np.searchsorted(edges, np.arange(cols) + 0.5)
    return levels[np.minimum(which, n - 1)]


def material_gain(material: Material, rows: int, cols: int, texel_m: float) -> np.ndarray:
    """The texture gain (rows, cols) float32 >= 0 of ``material`` on a texel grid of pitch
    ``texel_m`` [m]: 1 where ``contrast`` is 0, deterministic in ``material.seed``; at least
    0.05."""
    if material.contrast == 0.0 or rows == 0 or cols == 0:
        return np.ones((rows, cols), np.float32)
    rng = np.random.default_rng(material.seed)
    noise = np.zeros((rows, cols), np.float32)
    for cell_m, weight in _OCTAVES:
        noise += weight * _value_noise(rng, rows, cols, cell_m / texel_m)
    noise /= float(np.sqrt(sum(w * w for _, w in _OCTAVES)))
    if material.stripes > 0.0:
        stripes = _stripes(rng, cols, texel_m)[None, :]
        noise = (1.0 - material.stripes) * noise + material.stripes * stripes
    gain = 1.0 + material.contrast * noise
    return np.maximum(gain, _MIN_GAIN, out=gain)


def _coverage(distance_inside: np.ndarray, texel_m: float) -> np.ndarray:
    """Area fraction of a texel whose centre lies ``distance_inside`` [m] inside an edge."""
    return np.clip(distance_inside / texel_m + 0.5, 0.0, 1.0)


def _paint(texels: np.ndarray, marking: Marking, wall_height_m: float, texel_m: float) -> None:
    """Paint ``marking`` into a wall's texels (rows, cols, 3) in place, edges anti-aliased."""
    if isinstance(marking, Disc):
        half_u = half_z = marking.radius_m
    else:
        half_u, half_z = marking.width_m / 2.0, marking.height_m / 2.0
    rows, cols = texels.shape[:2]
    # Texel (i, j) centre: u = (j + 0.5) * texel, z = H - (i + 0.5) * texel.
    j0 = max(int(math.floor((marking.s_m - half_u) / texel_m)) - 1, 0)
    j1 = min(int(math.ceil((marking.s_m + half_u) / texel_m)) + 1, cols)
    i0 = max(int(math.floor((wall_height_m - marking.z_m - half_z) / texel_m)) - 1, 0)
    i1 = min(int(math.ceil((wall_height_m - marking.z_m + half_z) / texel_m)) + 1, rows)
    if j0 >= j1 or i0 >= i1:
        return
    du = (np.arange(j0, j1) + 0.5) * texel_m - marking.s_m
    dz = wall_height_m - (np.arange(i0, i1) + 0.5) * texel_m - marking.z_m
    if isinstance(marking, Disc):
        dist = np.hypot(du[None, :], dz[:, None])
        cover = _coverage(marking.radius_m - dist, texel_m)
    else:
        cover = (_coverage(half_z - np.abs(dz), texel_m)[:, None]
                 * _coverage(half_u - np.abs(du), texel_m)[None, :])
    cover = cover.astype(np.float32)[..., None]
    rgb = np.asarray(marking.rgb, np.float32)
    patch = texels[i0:i1, j0:j1]
    patch *= 1.0 - cover
    patch += cover * rgb


def _surface(material: Material, rows: int, cols: int, texel_m: float) -> np.ndarray:
    """Reflectance (rows, cols, 3) float32 of a textured material, at most 1 (paint may be
    brighter, a surface is not)."""
    gain = material_gain(material, rows, cols, texel_m)
    texels = gain[..., None] * np.asarray(material.rgb, np.float32)
    return np.minimum(texels, 1.0, out=texels)


def wall_texels(world: World, appearance: Appearance, segment: int) -> np.ndarray:
    """Reflectance of wall ``segment`` on its texel grid: (rows, cols, 3) float32, row 0 at the
    top of the wall, column 0 at the segment's first endpoint, ``appearance.texel_m`` apart."""
    x1, y1, x2, y2 = world.segments[segment]
    tau = appearance.texel_m
    cols = max(int(math.ceil(math.hypot(x2 - x1, y2 - y1) / tau)), 1)
    rows = max(int(math.ceil(appearance.wall_height_m / tau)), 1)
    material = appearance.material(segment)
    texels = _surface(material, rows, cols, tau)
    for marking in appearance.markings:
        if marking.segment == segment:
            _paint(texels, marking, appearance.wall_height_m, tau)
    return texels


@dataclass(frozen=True)
class TextureAtlas:
    """Every surface's texels in one uint16 image for ``cv2.remap``.

    ``texels`` is (rows, cols, 3) uint16 = reflectance * :data:`ATLAS_ONE`. Wall ``k``'s texel
    (i, j) (see :func:`wall_texels`, pitch ``texel_m``) sits at atlas (x, y) =
    ``wall_origin[k] + (j, i)``. Floor texel (i, j) covers world x = ``plane_min[0] + (j + 0.5)
    * texel_m``, y = ``plane_min[1] + (i + 0.5) * texel_m`` and sits at ``floor_origin + (j, i)``
    in a block of ``floor_shape`` = (rows, cols); the ceiling likewise at ``ceiling_origin``,
    ``ceiling_shape``, with texel pitch ``ceiling_texel_m``. Both planes cover the rectangle
    ``plane_min`` .. ``plane_max`` [m].
    """

    texels: np.ndarray
    texel_m: float
    wall_height_m: float
    wall_origin: np.ndarray
    floor_origin: tuple[int, int]
    floor_shape: tuple[int, int]
    ceiling_origin: tuple[int, int]
    ceiling_shape: tuple[int, int]
    ceiling_texel_m: float
    plane_min: tuple[float, float]
    plane_max: tuple[float, float]


def _plane_bounds(world: World) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) [m] the floor texture covers: walls, path, origin + margin."""
    xs = [0.0, *world.segments[:, 0], *world.segments[:, 2]]
    ys = [0.0, *world.segments[:, 1], *world.segments[:, 3]]
    if world.path is not None:
        xs += [p[0] for p in world.path.waypoints]
        ys += [p[1] for p in world.path.waypoints]
    m = _FLOOR_MARGIN_M
    return min(xs) - m, min(ys) - m, max(xs) + m, max(ys) + m


def _pack(sizes: list[tuple[int, int]]) -> tuple[list[tuple[int, int]], int, int]:
    """Shelf-pack blocks of (rows, cols); returns their (x, y) origins and the atlas size."""
    width = max([_ATLAS_WIDTH] + [c for _, c in sizes])
    order = sorted(range(len(sizes)), key=lambda k: (-sizes[k][0], -sizes[k][1]))
    origins: list[tuple[int, int]] = [(0, 0)] * len(sizes)
    x = y = shelf = 0
    for k in order:
        rows, cols = sizes[k]
        if x + cols > width:
            x, y, shelf = 0, y + shelf, 0
        origins[k] = (x, y)
        x += cols
        shelf = max(shelf, rows)
    return origins, width, y + shelf


def bake_atlas(world: World, appearance: Appearance) -> TextureAtlas:
    """Render every surface of ``world`` under ``appearance`` into one :class:`TextureAtlas`.

    Deterministic; costs a few hundred milliseconds for the default world, so cameras cache it.
    """
    tau = appearance.texel_m
    blocks = [wall_texels(world, appearance, k) for k in range(len(world.segments))]
    xmin, ymin, xmax, ymax = _plane_bounds(world)
    ceiling_tau = tau * _CEILING_COARSENING
    shapes = []
    for material, pitch in ((appearance.floor, tau), (appearance.ceiling, ceiling_tau)):
        shape = (int(math.ceil((ymax - ymin) / pitch)), int(math.ceil((xmax - xmin) / pitch)))
        blocks.append(_surface(material, *shape, pitch))
        shapes.append(shape)
    padded = [cv2.copyMakeBorder(b, _PAD, _PAD, _PAD, _PAD, cv2.BORDER_REPLICATE)
              for b in blocks]
    origins, width, height = _pack([b.shape[:2] for b in padded])
    if width > _REMAP_LIMIT or height > _REMAP_LIMIT:
        raise ValueError(f"texture atlas {width} x {height} too large: raise texel_m")
    texels = np.zeros((height, width, 3), np.uint16)
    for block, (x, y) in zip(padded, origins, strict=True):
        block *= ATLAS_ONE
        np.clip(block, 0, 65535, out=block)
        texels[y:y + block.shape[0], x:x + block.shape[1]] = np.rint(block)
    inner = [(x + _PAD, y + _PAD) for x, y in origins]
    n = len(world.segments)
    return TextureAtlas(
        texels=texels,
        texel_m=tau,
        wall_height_m=appearance.wall_height_m,
        wall_origin=np.array(inner[:n], dtype=np.float64).reshape(n, 2),
        floor_origin=inner[n],
        floor_shape=shapes[0],
        ceiling_origin=inner[n + 1],
        ceiling_shape=shapes[1],
        ceiling_texel_m=ceiling_tau,
        plane_min=(xmin, ymin),
        plane_max=(xmax, ymax),
    )


def default_appearance(world: World) -> Appearance:
    """The look of :func:`sims.world.default_world` (segment indices as built there: 0-3 room
    walls bottom, right, top, left; 4-7 the box at the bottom wall; 8-11 the rotated box; 12-15
    the taped corner box; 16-23 the pillar).

    Room walls are textured off-white, the boxes cardboard brown (striped), blue-grey and silver
    (the retro-reflective one), the pillar concrete grey. Posters at camera height for colour
    landmarks: red on the top wall, green on the left wall, blue on the right wall, yellow on
    the bottom wall, and a black disc (r = 0.12 m) on a white 0.4 m square on the top wall.
    Walls the table does not cover (another world) get :func:`default_material`.
    """
    n = len(world.segments)
    room = [Material((0.62, 0.60, 0.55), contrast=0.30, stripes=0.0, seed=k) for k in range(4)]
    box1 = [Material((0.45, 0.30, 0.16), contrast=0.40, stripes=0.6, seed=4 + k)
            for k in range(4)]
    box2 = [Material((0.22, 0.30, 0.42), contrast=0.40, stripes=0.0, seed=8 + k)
            for k in range(4)]
    box3 = [Material((0.60, 0.62, 0.65), contrast=0.30, stripes=0.7, seed=12 + k)
            for k in range(4)]
    pillar = [Material((0.50, 0.50, 0.48), contrast=0.45, stripes=0.0, seed=16 + k)
              for k in range(8)]
    table = (room + box1 + box2 + box3 + pillar)[:n]
    materials = tuple(table) + tuple(default_material(k) for k in range(len(table), n))
    markings: list[Marking] = []
    if n >= 4:
        markings = [
            Rectangle(2, 1.5, 0.65, 0.40, 0.50, (0.80, 0.05, 0.05)),   # red, above x = 4.5
            Rectangle(3, 2.0, 0.65, 0.40, 0.50, (0.05, 0.60, 0.10)),   # green, y = 2.0
            Rectangle(1, 1.0, 0.65, 0.40, 0.50, (0.05, 0.10, 0.70)),   # blue, y = 1.0
            Rectangle(0, 1.2, 0.65, 0.40, 0.50, (0.85, 0.70, 0.05)),   # yellow, x = 1.2
            Rectangle(2, 4.0, 0.60, 0.40, 0.40, (0.95, 0.95, 0.95)),   # white square, x = 2.0
            Disc(2, 4.0, 0.60, 0.12, (0.02, 0.02, 0.02)),              # black disc on it
        ]
    return Appearance(materials=materials, markings=tuple(markings))
