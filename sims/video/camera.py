"""A camera on the robot: lens, CCD sensor, and the image the scene forms on the sensor.

Geometry (chapter 8.7.1). Camera frame: x right, y down, z forward along the optical axis;
normalised image coordinates x = X/Z, y = Y/Z. The lens maps undistorted x_u to distorted x_d
with the plumb_bob (OpenCV) model::

    r2 = x^2 + y^2,  radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

and the sensor samples x_d at site (column c, row r) whose centre lies at
((c + 0.5) site_w, (r + 0.5) site_h) from the sensor's top-left corner, the optical axis hitting
the sensor centre. In site coordinates (site centres at integers, as OpenCV counts pixels)::

    col = fx x_d + cx,  row = fy y_d + cy,  fx = f / site_w,  fy = f / site_h,
    cx = sites_h / 2 - 0.5,  cy = sites_v / 2 - 0.5

so ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` and ``D = [k1, k2, p1, p2, k3]`` reproduce
:meth:`CameraModel.project` with ``cv2.projectPoints``. The sites are not square (10.60 x
8.33 um for the default sensor), so fx != fy.

Pose: the camera sits at ``mount`` (a :class:`sims.world.Pose2D` on the robot), ``height_m``
above the floor, looking along the mount's yaw, tilted up by ``pitch_rad`` (positive = up).
World z is up, the floor is z = 0.

Rendering: each site's undistorted ray is found once per camera (an iterative inverse of the
distortion); only the ray's horizontal angle and its slope (rise per horizontal metre) matter
to a scene of vertical walls, so per frame the camera casts one fine fan of horizontal rays
(4 per site column) through the world, looks each site's wall hit up in that fan (range and
wall coordinate interpolated between the two nearest rays on the same wall, so an occlusion edge
lands within 1/8 site), and sends rays that pass over or under the wall to the ceiling or the
floor. The texture coordinates of every site then sample the scene's
:class:`sims.video.scene.TextureAtlas` in one ``cv2.remap`` (bilinear). Each site shows what
the ray through its centre sees (point sampling, no integration over the site's area). Images
are float32 (rows, cols, 3) linear RGB, 1.0 = white, row 0 at the top; values above 1 (lamps,
lights(t) > 1) are kept for the sensor traits and the analog stage.

Sensor traits (chapter 8.5.2): signal-to-noise ratio, photo response non-uniformity, defective
sites and the bright-column smear of a saturated spot; see :class:`SensorTraits`.

Units: millimetres for sensor and lens dimensions, metres and radians for poses, seconds.
Pure computation, no I/O; the texture atlases and per-camera ray tables are cached.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike

from sims.video import exposure_kernel, pack_kernel
from sims.video.scene import ATLAS_ONE, Appearance, TextureAtlas, bake_atlas
from sims.world import Pose2D, World

__all__ = [
    "CameraModel",
    "Lens",
    "SensorGeometry",
    "SensorTraits",
    "apply_traits",
    "traits_to_yuyv",
    "atlas_for",
]

# Horizontal rays cast per frame for each step between adjacent site columns.
_TABLE_OVERSAMPLING = 4
# ... but never more than this many rays per site column (a steeply pitched camera).
_MAX_FAN_PER_COLUMN = 16
# Fixed-point iterations of the inverse distortion, and the residual that counts as converged.
_UNDISTORT_ITERATIONS = 200
_UNDISTORT_TOL = 1e-10
# Range [m] that stands in for "no wall hit" and an atlas x [texels] outside every block.
_FAR_M = 1e9
_OUTSIDE = -1.0e5
# Value of a hot (stuck bright) defective site.
HOT_LEVEL = 1.0


@dataclass(frozen=True)
class SensorGeometry:
    """A CCD: ``sites_h`` columns by ``sites_v`` rows of photo sites over ``width_mm`` x
    ``height_mm``. The default is the chapter's consumer 1/2" 4:3 sensor, 604 x 576 sites of
    10.60 x 8.33 um (not square)."""

    sites_h: int = 604
    sites_v: int = 576
    width_mm: float = 6.4
    height_mm: float = 4.8

    @property
    def site_w_mm(self) -> float:
        """Horizontal site pitch [mm]."""
        return self.width_mm / self.sites_h

    @property
    def site_h_mm(self) -> float:
        """Vertical site pitch [mm]."""
        return self.height_mm / self.sites_v

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of an image of the whole sensor."""
        return self.sites_v, self.sites_h


@dataclass(frozen=True)
class Lens:
    """Focal length [mm] and plumb_bob distortion (applied to normalised coordinates)."""

    focal_length_mm: float = 6.0
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV / ROS plumb_bob order: D = [k1, k2, p1, p2, k3]."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], dtype=np.float64)

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted normalised coordinates (x_d, y_d) of undistorted (``x``, ``y``)."""
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xy = x * y
        xd = x * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy
        return xd, yd

    def undistort(self, xd: np.ndarray, yd: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Invert :meth:`distort` by fixed-point iteration: (x, y, ok); ``ok`` is False where
        the iteration did not converge or landed beyond the fold of the radial polynomial (no
        ray images there)."""
        xd = np.asarray(xd, np.float64)
        yd = np.asarray(yd, np.float64)
        x, y = xd.copy(), yd.copy()
        if not any((self.k1, self.k2, self.p1, self.p2, self.k3)):
            return x, y, np.ones(x.shape, bool)
        for _ in range(_UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
            xy = x * y
            dx = 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x)
            dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                x = np.where(radial > 0, (xd - dx) / radial, np.nan)
                y = np.where(radial > 0, (yd - dy) / radial, np.nan)
            with np.errstate(invalid="ignore", over="ignore"):
                ex, ey = self.distort(x, y)
                err = np.hypot(ex - xd, ey - yd)
            if np.all((err <= _UNDISTORT_TOL) | ~np.isfinite(err)):
                break
        r2 = x * x + y * y
        slope = 1.0 + r2 * (3.0 * self.k1 + r2 * (5.0 * self.k2 + r2 * 7.0 * self.k3))
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(err) & (err <= 1e3 * _UNDISTORT_TOL) & (slope > 0)
        return x, y, ok


@dataclass(frozen=True)
class SensorTraits:
    """Imperfections of the CCD (chapter 8.5.2).

    ``snr_db``: white-referred signal-to-noise ratio, noise sigma = 1.0 / 10**(snr_db / 20)
    (50 dB typical; None = noiseless). ``prnu``: peak-to-peak fractional spread of the sites'
    gains (uniform, fixed per camera from ``seed``). ``defects``: number of defective sites at
    fixed seeded positions, each dead (reads 0) or hot (reads :data:`HOT_LEVEL`). ``smear``: a
    site above 1.0 saturates (clips at 1.0) and its excess charge smears up its column: every
    site above it in the column gains ``smear_fraction`` times the summed excess below it.
    """

    snr_db: float | None = None
    prnu: float = 0.0
    defects: int = 0
    smear: bool = False
    smear_fraction: float = 0.02
    seed: int = 0

    def __post_init__(self) -> None:
        if self.prnu < 0.0 or self.defects < 0 or self.smear_fraction < 0.0:
            raise ValueError("prnu, defects and smear_fraction must be >= 0")


@lru_cache(maxsize=16)
def _fixed_pattern(seed: int, prnu: float, defects: int, shape: tuple[int, int]
                   ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """(gain map or None, defect flat indices, defect levels) of a sensor, fixed by ``seed``."""
    rng = np.random.default_rng([seed, 0x5EED])
    gain = None
    if prnu > 0.0:
        gain = (1.0 + prnu * (rng.random(shape) - 0.5)).astype(np.float32)
        gain.setflags(write=False)
    n_sites = shape[0] * shape[1]
    where = rng.choice(n_sites, size=min(defects, n_sites), replace=False)
    levels = np.where(rng.random(where.size) < 0.5, 0.0, HOT_LEVEL).astype(np.float32)
    return gain, where, levels


_NOISE_TABLE_SIZE = 1 << 22


@lru_cache(maxsize=1)
def _noise_table() -> np.ndarray:
    table = np.random.default_rng(0x0153).standard_normal(_NOISE_TABLE_SIZE, dtype=np.float32)
    table.setflags(write=False)
    return table


def _noise(rng: np.random.Generator, shape: tuple[int, ...]) -> tuple[np.ndarray, int]:
    """Unit Gaussian read noise for an image of ``shape``: ``(values, start)``, the image's
    k-th value (C order) takes ``values[start + k]``. A run of a fixed 4 M-value table from a
    random offset (a few times cheaper than drawing; no frame repeats another's pattern)."""
    n = int(np.prod(shape))
    table = _noise_table()
    if n > table.size // 2:
        values = rng.standard_normal(n, dtype=np.float32)
        values.setflags(write=False)
        return values, 0
    return table, int(rng.integers(0, table.size - n))


_NO_GAIN = np.zeros((0, 0), np.float32)
_NO_GAIN.setflags(write=False)
_NO_NOISE = np.zeros(1, np.float32)
_NO_NOISE.setflags(write=False)


def _traits_numpy(image: np.ndarray, gain: np.ndarray | None, traits: SensorTraits,
                  sigma: float, noise: tuple[np.ndarray, int] | None) -> np.ndarray:
    """PRNU, saturation with smear, and read noise in numpy: the compiled pass's fallback
    (:mod:`sims.video.exposure_kernel`)."""
    out = np.array(image, dtype=np.float32, copy=True)
    if gain is not None:
        out *= gain[..., None] if out.ndim == 3 else gain
    if traits.smear:
        over = out > 1.0
        cols = np.flatnonzero(over.any(axis=tuple(a for a in range(out.ndim) if a != 1)))
        if cols.size:                          # only the columns something saturates in
            part = out[:, cols]
            excess = np.maximum(part - 1.0, 0.0)
            below = np.cumsum(excess[::-1], axis=0)[::-1] - excess  # summed excess further down
            np.minimum(part, 1.0, out=part)
            out[:, cols] = part + traits.smear_fraction * below
    if noise is not None:
        table, start = noise
        out += np.float32(sigma) * table[start:start + out.size].reshape(out.shape)
    return out


def apply_traits(image: np.ndarray, traits: SensorTraits, rng: np.random.Generator,
                 rows: slice | None = None, sensor: SensorGeometry | None = None) -> np.ndarray:
    """The sensor's output for the ideal ``image`` (rows, cols) or (rows, cols, 3) float32.

    ``rows`` says which sensor rows ``image`` holds (None = all, e.g. ``slice(0, None, 2)`` for
    the top field), so the fixed patterns (PRNU, defects, from ``traits.seed``) stay put on the
    sensor; ``sensor`` gives the full sensor size (None: ``image`` is the whole sensor).
    Order: PRNU gain, saturation and smear (within the rows given), read noise from ``rng``,
    then defects. Returns a new float32 array.
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3):
        raise ValueError(f"image must be (rows, cols) or (rows, cols, 3), got {image.shape}")
    if sensor is None:
        if rows is not None:
            raise ValueError("rows needs the sensor geometry")
        shape = image.shape[:2]
    else:
        shape = sensor.shape
    row_index = np.arange(shape[0])[rows if rows is not None else slice(None)]
    if (len(row_index), shape[1]) != image.shape[:2]:
        raise ValueError(f"image {image.shape[:2]} does not match sensor rows "
                         f"({len(row_index)}, {shape[1]})")
    gain, where, levels = _fixed_pattern(traits.seed, traits.prnu, traits.defects,
                                         (int(shape[0]), int(shape[1])))
    if gain is not None and rows is not None:
        gain = np.ascontiguousarray(gain[rows])
        gain.setflags(write=False)
    sigma = 0.0 if traits.snr_db is None else 10.0 ** (-traits.snr_db / 20.0)
    noise = _noise(rng, image.shape) if sigma else None
    expose = exposure_kernel.kernel()
    if expose is not None:
        source = np.ascontiguousarray(image, dtype=np.float32)
        out = np.empty_like(source)
        planes = (lambda a: a) if source.ndim == 3 else (lambda a: a[..., None])
        table, start = (_NO_NOISE, 0) if noise is None else noise
        expose(planes(out), planes(source), _NO_GAIN if gain is None else gain, traits.smear,
               traits.smear_fraction, sigma, table, start)
    else:
        out = _traits_numpy(image, gain, traits, sigma, noise)
    if where.size:
        r, c = np.divmod(where, shape[1])
        position = np.searchsorted(row_index, r)
        present = (position < len(row_index)) & (
            row_index[np.minimum(position, len(row_index) - 1)] == r)
        out[position[present], c[present]] = (levels[present, None] if out.ndim == 3
                                              else levels[present])
    return out


def traits_to_yuyv(image: np.ndarray, traits: SensorTraits, rng: np.random.Generator,
                   index: np.ndarray, first: int, stop: int,
                   ycc: np.ndarray) -> np.ndarray | None:
    """``fastpath.sites_to_yuyv(apply_traits(image, traits, rng), ..)`` for a whole colour
    sensor ``image`` (rows, cols, 3) float32 in one compiled sweep
    (:func:`sims.video.pack_kernel.sensor_kernel`): the same traits drawn from ``rng`` in the
    same order, the same codes; uint8 (rows, 2 * len(index)). ``index``, ``first``, ``stop``:
    :func:`sims.video.fastpath.site_index_map`; ``ycc``: its (3, 4) code map. None where
    the kernel cannot be compiled (the caller takes the two steps)."""
    fused = pack_kernel.sensor_kernel()
    if fused is None or image.ndim != 3 or len(index) % 2:
        return None
    rows, cols = image.shape[:2]
    gain, where, levels = _fixed_pattern(traits.seed, traits.prnu, traits.defects, (rows, cols))
    sigma = 0.0 if traits.snr_db is None else 10.0 ** (-traits.snr_db / 20.0)
    table, start = _noise(rng, image.shape) if sigma else (_NO_NOISE, 0)
    defect_rows, defect_cols, defect_levels = _defects_by_row(where, levels, cols)
    out = np.empty((rows, 2 * len(index)), np.uint8)
    fused(out, np.ascontiguousarray(image, dtype=np.float32),
          _NO_GAIN if gain is None else gain, traits.smear, traits.smear_fraction, sigma,
          table, start, defect_rows, defect_cols, defect_levels, index, first, stop, ycc)
    return out


@lru_cache(maxsize=16)
def _defects_by_row_cached(where: bytes, levels: bytes, cols: int
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    flat = np.frombuffer(where, np.int64)
    order = np.argsort(flat, kind="stable")
    rows, columns = np.divmod(flat[order], cols)
    values = np.frombuffer(levels, np.float32)[order].copy()
    arrays = (np.ascontiguousarray(rows), np.ascontiguousarray(columns), values)
    for array in arrays:
        array.setflags(write=False)
    return arrays


def _defects_by_row(where: np.ndarray, levels: np.ndarray, cols: int
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sensor's defects as (rows, columns, levels) sorted by row (cached per pattern)."""
    return _defects_by_row_cached(np.asarray(where, np.int64).tobytes(),
                                  np.asarray(levels, np.float32).tobytes(), cols)


def wall_hits(world: World, atlas: TextureAtlas, pose: Pose2D, angles: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The walls the horizontal rays at ``angles`` [rad, from ``pose``'s yaw] meet in the
    static room: (indices of the rays that hit, the segment each hits, its horizontal range
    [m], the atlas x of the hit point)."""
    ranges, seg = world.raycast_hits(pose, angles, math.inf)
    idx = np.flatnonzero(seg >= 0)
    k = seg[idx]
    a = pose.yaw + angles[idx]
    d = ranges[idx]
    p = world.segments[k, 0:2]
    e = world.segments[k, 2:4] - p
    e_len = np.hypot(e[:, 0], e[:, 1])
    hx = pose.x + d * np.cos(a) - p[:, 0]
    hy = pose.y + d * np.sin(a) - p[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        s_m = np.where(e_len > 0, (hx * e[:, 0] + hy * e[:, 1]) / e_len, 0.0)
    return idx, k, d, atlas.wall_origin[k, 0] + s_m / atlas.texel_m - 0.5


_ATLAS_LOCK = threading.Lock()
_ATLASES: dict[tuple[object, ...], tuple[World, TextureAtlas]] = {}
_ATLAS_CACHE_SIZE = 4


def _atlas_key(world: World, appearance: Appearance) -> tuple[object, ...]:
    """What a baked atlas depends on: the world (by identity) and the appearance without its
    lights (by value), so a changed light schedule does not re-bake the textures."""
    return (id(world), appearance.wall_height_m, appearance.materials, appearance.floor,
            appearance.ceiling, appearance.markings, appearance.texel_m)


def atlas_for(world: World, appearance: Appearance) -> TextureAtlas:
    """The baked texture atlas of ``world`` under ``appearance`` (least recently used of a few
    entries evicted)."""
    key = _atlas_key(world, appearance)
    with _ATLAS_LOCK:
        entry = _ATLASES.pop(key, None)
        if entry is not None and entry[0] is world:
            _ATLASES[key] = entry                      # most recently used last
            return entry[1]
    atlas = bake_atlas(world, appearance)
    with _ATLAS_LOCK:
        while len(_ATLASES) >= _ATLAS_CACHE_SIZE:
            _ATLASES.pop(next(iter(_ATLASES)))
        _ATLASES[key] = (world, atlas)
    return atlas


@dataclass(frozen=True)
class _Rays:
    """Per-site undistorted rays of a camera, as a vertical-wall scene needs them.

    ``phi`` [rad]: horizontal angle of the ray, CCW from the camera's yaw; ``slope``: rise per
    horizontal metre; ``ok``: the site images a ray at all. Table: ``table_angles`` [rad] of the
    horizontal fan relative to the yaw, and per site ``index`` (int) and ``frac`` into it."""

    phi: np.ndarray
    slope: np.ndarray
    ok: np.ndarray
    table_angles: np.ndarray
    index: np.ndarray
    frac: np.ndarray


@dataclass(frozen=True)
class _Plan:
    """Per-site constants of one camera in one atlas for a set of sensor rows (contiguous
    arrays (n_rows, sites_h)).

    ``index``, ``frac``: the site's place in the fan (see :class:`_Rays`). ``slope_tau``: slope
    / texel; wall sites have q = slope_tau * range within [q_lo, q_hi]. Floor/ceiling hit [m]
    relative to the camera in its yaw frame: (gx, gy); the atlas coordinate of world (X, Y) on
    that plane: X * inv_tau + off_x, Y * inv_tau + off_y. ``wall_v`` per wall: the atlas y of
    the camera's height on it."""

    index: np.ndarray
    frac: np.ndarray
    slope_tau: np.ndarray
    q_lo: float
    q_hi: float
    gx: np.ndarray
    gy: np.ndarray
    inv_tau: np.ndarray
    off_x: np.ndarray
    off_y: np.ndarray
    wall_v: np.ndarray

    def rows(self, sel: slice) -> _Plan:
        """The same plan for the sensor rows ``sel`` only (contiguous copies)."""
        cut = {f.name: np.ascontiguousarray(getattr(self, f.name)[sel])
               for f in dataclasses.fields(self) if f.name not in ("q_lo", "q_hi", "wall_v")}
        return dataclasses.replace(self, **cut)


@dataclass(frozen=True)
class CameraModel:
    """A camera on the robot: ``sensor``, ``lens``, ``mount`` (pose on the robot), optical
    centre ``height_m`` above the floor, ``pitch_rad`` (positive tilts the axis up), and
    ``sensor_traits`` that :meth:`expose` applies."""

    sensor: SensorGeometry = field(default_factory=SensorGeometry)
    lens: Lens = field(default_factory=Lens)
    mount: Pose2D = field(default_factory=Pose2D)
    height_m: float = 0.3
    pitch_rad: float = 0.0
    sensor_traits: SensorTraits = field(default_factory=SensorTraits)

    # -- intrinsics -------------------------------------------------------------------------

    @property
    def fx(self) -> float:
        """Focal length in site columns."""
        return self.lens.focal_length_mm / self.sensor.site_w_mm

    @property
    def fy(self) -> float:
        """Focal length in site rows."""
        return self.lens.focal_length_mm / self.sensor.site_h_mm

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) in site coordinates (site centres at integers): the sensor centre."""
        return self.sensor.sites_h / 2.0 - 0.5, self.sensor.sites_v / 2.0 - 0.5

    def intrinsic_matrix(self) -> np.ndarray:
        """K (3, 3) float64 in site units (as a calibration at site resolution would give)."""
        cx, cy = self.principal_point
        return np.array([[self.fx, 0.0, cx], [0.0, self.fy, cy], [0.0, 0.0, 1.0]])

    # -- extrinsics -------------------------------------------------------------------------

    def world_to_camera(self, world: World, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), tvec (3,)) with X_cam = R @ X_world + tvec at time ``t`` [s]."""
        pose = world.sensor_pose(self.mount, t)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        forward = np.array([c, s, 0.0])
        left = np.array([-s, c, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        rot = np.stack([-left, sp * forward - cp * up, cp * forward + sp * up])
        centre = np.array([pose.x, pose.y, self.height_m])
        return rot, -rot @ centre

    def project(self, world: World, points_xyz: ArrayLike, t: float
                ) -> tuple[np.ndarray, np.ndarray]:
        """Sensor-site coordinates (cols, rows) float64 of world points (N, 3) [m] at time
        ``t``, distortion applied; NaN for points at or behind the camera's plane."""
        pts = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
        rot, tvec = self.world_to_camera(world, t)
        cam = pts @ rot.T + tvec
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(z > 0, cam[:, 0] / z, np.nan)
            y = np.where(z > 0, cam[:, 1] / z, np.nan)
        xd, yd = self.lens.distort(x, y)
        cx, cy = self.principal_point
        return self.fx * xd + cx, self.fy * yd + cy

    # -- rendering --------------------------------------------------------------------------

    @cached_property
    def _rays(self) -> _Rays:
        rows, cols = self.sensor.shape
        cx, cy = self.principal_point
        xd = (np.arange(cols, dtype=np.float64) - cx) / self.fx
        yd = (np.arange(rows, dtype=np.float64) - cy) / self.fy
        xd, yd = np.meshgrid(xd, yd)
        x, y, ok = self.lens.undistort(xd, yd)
        x = np.where(ok, x, 0.0)
        y = np.where(ok, y, 0.0)
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        fwd = cp + sp * y            # ray = x * right + y * down + forward, in (fwd, left, up)
        left = -x
        up = sp - cp * y
        if np.any(ok & (fwd <= 0.0)):
            raise ValueError("camera pitched so far that some rays point backwards or straight "
                             "up or down")
        horizontal = np.hypot(fwd, left)
        phi = np.arctan2(left, fwd)
        slope = up / horizontal
        if cols > 1:
            step = float(np.abs(np.diff(phi, axis=1))[ok[:, 1:] & ok[:, :-1]].min())
        else:
            step = 1e-3
        lo, hi = float(phi[ok].min()), float(phi[ok].max())
        step = max(step / _TABLE_OVERSAMPLING, (hi - lo) / (_MAX_FAN_PER_COLUMN * cols))
        n = int(math.ceil((hi - lo) / step)) + 3
        table = lo - step + step * np.arange(n)
        pos = (phi - table[0]) / step
        index = np.rint(pos)
        frac = (pos - index).astype(np.float32)  # in [-0.5, 0.5]
        index = np.clip(index.astype(np.intp), 0, n - 1)
        index[~ok] = n  # the extra "miss" entry every frame table ends with
        frac[~ok] = 0.0
        return _Rays(phi=phi, slope=np.where(ok, slope, 0.0), ok=ok, table_angles=table,
                     index=index, frac=frac)

    @cached_property
    def _plans(self) -> dict[tuple[int, int, int, int], tuple[TextureAtlas, _Plan]]:
        return {}

    def _plan(self, atlas: TextureAtlas, sel: slice) -> _Plan:
        """The per-site plan of ``atlas`` for the sensor rows ``sel`` (cached)."""
        key = (id(atlas), *sel.indices(self.sensor.sites_v))
        entry = self._plans.get(key)
        if entry is not None and entry[0] is atlas:
            return entry[1]
        full = self._full_plan(atlas) if sel != slice(None) else None
        plan = full.rows(sel) if full is not None else self._build_plan(atlas)
        if len(self._plans) >= 8:
            self._plans.clear()
        self._plans[key] = (atlas, plan)
        return plan

    def _full_plan(self, atlas: TextureAtlas) -> _Plan:
        return self._plan(atlas, slice(None))

    def _build_plan(self, atlas: TextureAtlas) -> _Plan:
        rays = self._rays
        h, wall_h, tau = self.height_m, atlas.wall_height_m, atlas.texel_m
        down = rays.slope < 0
        with np.errstate(divide="ignore"):
            dist = np.where(down, h / -rays.slope, (wall_h - h) / rays.slope)
        dist = np.minimum(dist, _FAR_M)
        inv_tau = np.where(down, 1.0 / tau, 1.0 / atlas.ceiling_texel_m)
        xmin, ymin = atlas.plane_min
        ox = np.where(down, atlas.floor_origin[0], atlas.ceiling_origin[0]) - 0.5
        oy = np.where(down, atlas.floor_origin[1], atlas.ceiling_origin[1]) - 0.5
        f32 = np.float32
        return _Plan(
            index=rays.index,
            frac=rays.frac,
            slope_tau=(rays.slope / tau).astype(f32),
            q_lo=-h / tau,
            q_hi=(wall_h - h) / tau,
            gx=(dist * np.cos(rays.phi)).astype(f32),
            gy=(dist * np.sin(rays.phi)).astype(f32),
            inv_tau=inv_tau.astype(f32),
            off_x=(ox - xmin * inv_tau).astype(f32),
            off_y=(oy - ymin * inv_tau).astype(f32),
            wall_v=atlas.wall_origin[:, 1] + (wall_h - h) / tau - 0.5,
        )

    def _fan(self, world: World, atlas: TextureAtlas, plan: _Plan, pose: Pose2D
             ) -> tuple[np.ndarray, ...]:
        """Per fan ray (plus a final miss entry): horizontal range [m] and atlas x of the hit,
        each with its step to the neighbouring ray on the same wall, and the atlas y of the
        camera's height on the wall hit (float32). The static room only (no instant given to
        the world): the atlas textures its walls, and the world's movers are painted over the
        rendered sites by :class:`sims.video.grabber_twin.CameraProducer`."""
        rel = self._rays.table_angles
        n = len(rel)
        rng_m = np.full(n + 1, _FAR_M)
        u = np.full(n + 1, _OUTSIDE)
        v = np.zeros(n + 1)
        seg = np.full(n + 1, -1)
        if len(world.segments):
            idx, k, d, wall_x = wall_hits(world, atlas, pose, rel)
            seg[idx] = k
            rng_m[idx] = d
            u[idx] = wall_x
            v[idx] = plan.wall_v[k]
        # Steps to the neighbouring ray on the same wall (forward, else backward), so a site
        # between two rays interpolates on the wall it hits.
        same = (seg[1:] == seg[:-1]) & (seg[:-1] >= 0)
        forward = np.zeros(n + 1, bool)
        forward[:-1] = same
        backward = np.zeros(n + 1, bool)
        backward[1:] = same & ~forward[1:]
        steps = []
        for values in (rng_m, u):
            diff = np.zeros(n + 1)
            diff[forward] = (values[1:] - values[:-1])[forward[:-1]]
            diff[backward] = (values[1:] - values[:-1])[backward[1:]]
            steps.append(diff)
        f32 = np.float32
        return (rng_m.astype(f32), steps[0].astype(f32), u.astype(f32), steps[1].astype(f32),
                v.astype(f32))

    def render(self, world: World, appearance: Appearance, t: float,
               rows: slice | None = None) -> np.ndarray:
        """The image on the sensor at time ``t`` [s]: float32 (n_rows, sites_h, 3) linear RGB,
        for the sensor rows ``rows`` (None = all; ``slice(0, None, 2)`` = the top field), lit by
        ``appearance.lights(t)``. Sites that image no ray (beyond the distortion's fold) are 0.
        """
        if not 0.0 < self.height_m < appearance.wall_height_m:
            raise ValueError("the camera must be above the floor and below the ceiling")
        atlas = atlas_for(world, appearance)
        plan = self._plan(atlas, slice(None) if rows is None else rows)
        pose = world.sensor_pose(self.mount, t)
        rng_tab, drng_tab, u_tab, du_tab, v_tab = self._fan(world, atlas, plan, pose)

        # Wall hits: q = (z - h) / texel of the wall point each site's ray reaches.
        index, frac = plan.index, plan.frac
        q = drng_tab[index]
        q *= frac
        q += rng_tab[index]
        q *= plan.slope_tau
        wall = cv2.inRange(q, plan.q_lo, plan.q_hi)
        wall_y = v_tab[index]
        wall_y -= q
        wall_x = du_tab[index]
        wall_x *= frac
        wall_x += u_tab[index]
        # Everything else sees the floor or the ceiling.
        map_x, map_y = self._plane_maps(plan, pose, atlas)
        cv2.copyTo(wall_x, wall, map_x)
        cv2.copyTo(wall_y, wall, map_y)

        texels = cv2.remap(atlas.texels, map_x, map_y, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        gain = float(appearance.lights(t)) / ATLAS_ONE
        return np.multiply(texels, np.float32(gain), dtype=np.float32)

    def depth(self, world: World, appearance: Appearance, t: float,
              rows: slice | None = None) -> np.ndarray:
        """Ground-truth depth of :meth:`render`: float32 (n_rows, sites_h), the camera-frame Z
        [m] (along the optical axis, not the range) of the wall, floor or ceiling point the ray
        through each site's centre reaches at time ``t`` [s], decided exactly as :meth:`render`
        decides it (same fan, same interpolation, same wall/floor test). NaN where the site
        images no ray or the ray meets nothing. The static room's: the world's movers are
        not in it."""
        if not 0.0 < self.height_m < appearance.wall_height_m:
            raise ValueError("the camera must be above the floor and below the ceiling")
        atlas = atlas_for(world, appearance)
        sel = slice(None) if rows is None else rows
        plan = self._plan(atlas, sel)
        pose = world.sensor_pose(self.mount, t)
        rng_tab, drng_tab, _, _, _ = self._fan(world, atlas, plan, pose)
        index, frac = plan.index, plan.frac
        wall_range = drng_tab[index]
        wall_range *= frac
        wall_range += rng_tab[index]
        q = wall_range * plan.slope_tau
        wall = (q >= plan.q_lo) & (q <= plan.q_hi)
        horizontal = np.where(wall, wall_range, np.hypot(plan.gx, plan.gy))
        # A ray (x, y, 1) in the camera frame runs 1 / (cos(pitch) cos(phi) + sin(pitch) slope)
        # horizontal metres per metre of Z.
        rays = self._rays
        phi, slope, ok = rays.phi[sel], rays.slope[sel], rays.ok[sel]
        per_z = math.cos(self.pitch_rad) * np.cos(phi) + math.sin(self.pitch_rad) * slope
        z = horizontal * per_z
        z[~ok | (horizontal >= 0.5 * _FAR_M)] = np.nan
        return z.astype(np.float32)

    def _plane_maps(self, plan: _Plan, pose: Pose2D, atlas: TextureAtlas
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Atlas (x, y) float32 of every selected site's floor or ceiling hit (clipped to the
        planes' texture, which covers the walls, the path and the origin with a margin)."""
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        gx, gy = plan.gx, plan.gy
        (xmin, ymin), (xmax, ymax) = atlas.plane_min, atlas.plane_max
        wx = cv2.addWeighted(gx, c, gy, -s, pose.x)
        np.clip(wx, xmin, xmax, out=wx)
        wy = cv2.addWeighted(gx, s, gy, c, pose.y)
        np.clip(wy, ymin, ymax, out=wy)
        inv_tau = plan.inv_tau
        wx *= inv_tau
        wx += plan.off_x
        wy *= inv_tau
        wy += plan.off_y
        return wx, wy

    def expose(self, world: World, appearance: Appearance, t: float,
               rng: np.random.Generator, rows: slice | None = None) -> np.ndarray:
        """:meth:`render` followed by :func:`apply_traits` with this camera's traits."""
        image = self.render(world, appearance, t, rows)
        return apply_traits(image, self.sensor_traits, rng, rows, self.sensor)
